"""Frozen settings dataclasses built from TOML tables, with every key checked.

A field documents itself through ``field(metadata=...)``: ``doc``, ``min``, ``max``,
``choices``.  :func:`build` refuses unknown keys, wrong types and out-of-range values
with a :class:`ConfigError` naming the dotted key, so a typo never silently falls back
to a default.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from cloudwing.common.errors import ConfigError

T = TypeVar("T")


def setting(default: Any, doc: str, *, min: float | None = None, max: float | None = None,
            choices: tuple[Any, ...] | None = None, min_exclusive: bool = False) -> Any:
    """A dataclass field with its documentation and allowed range."""
    meta = {"doc": doc, "min": min, "max": max, "choices": choices,
            "min_exclusive": min_exclusive}
    if isinstance(default, list):     # tuple fields: frozen settings stay hashable
        default = tuple(default)
    if isinstance(default, dict):
        return dataclasses.field(default_factory=lambda: dict(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def load_toml(path: Path | str) -> dict[str, Any]:
    """Read a TOML file, turning a missing file or a syntax error into a ConfigError."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(str(p), "<file>", "does not exist") from None
    except IsADirectoryError:
        raise ConfigError(str(p), "<file>", "is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), "<file>", f"is not valid TOML ({exc})") from None


def packaged_or_path(name_or_path: str, package: str, what: str) -> Path:
    """A packaged TOML file by name (``paper``, ``bernoulli30``) or any path."""
    from importlib import resources

    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    packaged = Path(str(resources.files(package).joinpath(f"{name_or_path}.toml")))
    if not packaged.exists():
        names = sorted(q.stem for q in packaged.parent.glob("*.toml"))
        raise ConfigError(what, name_or_path,
                          f"is neither a file nor a packaged {what} (packaged: {names})")
    return packaged


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _check_scalar(source: str, key: str, value: Any, typ: Any, meta: dict[str, Any]) -> Any:
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"must be true or false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"must be an integer, got {value!r}")
    elif typ is float:
        if not _is_number(value):
            raise ConfigError(source, key, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(source, key, f"must be finite, got {value!r}")
    elif typ is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"must be a string, got {value!r}")
    lo, hi = meta.get("min"), meta.get("max")
    if lo is not None:
        if meta.get("min_exclusive") and not value > lo:
            raise ConfigError(source, key, f"must be > {lo}, got {value!r}")
        if not meta.get("min_exclusive") and value < lo:
            raise ConfigError(source, key, f"must be >= {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(source, key, f"must be <= {hi}, got {value!r}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(source, key, f"must be one of {list(choices)}, got {value!r}")
    return value


def _convert(source: str, key: str, value: Any, typ: Any, meta: dict[str, Any]) -> Any:
    origin = typing.get_origin(typ)
    if dataclasses.is_dataclass(typ):
        if not isinstance(value, dict):
            raise ConfigError(source, key, f"must be a table, got {value!r}")
        return build(typ, value, source, key)
    if origin in (types.UnionType, typing.Union):
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        if value is None or (isinstance(value, str) and value == "none"):
            return None
        return _convert(source, key, value, args[0], meta)
    if origin is tuple:
        (elt, *rest) = typing.get_args(typ)
        if not isinstance(value, list):
            raise ConfigError(source, key, f"must be a list, got {value!r}")
        if rest and rest[0] is not Ellipsis and len(value) != len(typing.get_args(typ)):
            raise ConfigError(source, key,
                              f"must have {len(typing.get_args(typ))} entries, got {len(value)}")
        return tuple(_check_scalar(source, f"{key}[{i}]", v, elt, meta)
                     for i, v in enumerate(value))
    return _check_scalar(source, key, value, typ, meta)


def build(cls: type[T], table: dict[str, Any], source: str, prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``table``; unknown keys and bad values raise ConfigError."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            moved = getattr(cls, "MOVED", {}).get(key)
            if moved:
                raise ConfigError(source, dotted, f"is no longer a setting here: {moved}")
            known = ", ".join(sorted(fields))
            raise ConfigError(source, dotted, f"is not a known setting (known here: {known})")
        kwargs[key] = _convert(source, dotted, value, hints[key], dict(fields[key].metadata))
    try:
        obj = cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(source, prefix or "<root>", str(exc)) from None
    check = getattr(obj, "validate", None)
    if check is not None:
        check(source, prefix)
    return obj


def to_table(obj: Any) -> dict[str, Any]:
    """The inverse of :func:`build`, for writing the settings a run used back to TOML/JSON."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = to_table(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        elif v is None:
            out[f.name] = "none"
        else:
            out[f.name] = v
    return out


def merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Deep-merge ``override`` into a copy of ``base`` (tables merge, values replace)."""
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def set_dotted(table: dict[str, Any], key: str, value: Any, sep: str = ".") -> None:
    """``table[a][b] = value`` for the key ``a.b`` (sub-tables made as needed)."""
    *path, last = key.split(sep)
    node = table
    for part in path:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError("setting", key, f"{part!r} is a value, not a table")
    node[last] = value


def parse_set(items: list[str]) -> dict[str, Any]:
    """``section.key=value`` pairs (TOML value syntax) as a nested table."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError("--set", item, "must look like section.key=value")
        key, raw = item.split("=", 1)
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw            # a bare word: take it as a string
        set_dotted(out, key.strip(), value)
    return out
