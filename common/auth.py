"""The keys of one flight: what each node holds, on disk, made by ``cloudwing keys``.

Symmetric HMAC-SHA256 keys (the standard library's ``hmac``): signing and verifying a
packet costs a few microseconds in Python, against tens for Ed25519, and every party that
verifies a link also sends on it, so a public key would buy nothing on the UAV-Cloud
link.  Four secrets, 32 random bytes each:

- ``link``: UAV <-> Cloud (sensor packets, ACKs, control packets);
- ``hop``: a second tag on what crosses the relay (UAV, Cloud, relay), so the relay
  drops a stranger's packets instead of turning them into lockstep notices;
- ``relay``: the relay's lockstep notices and its replies to the operator;
- ``operator``: requests to the relay's and the Cloud's control endpoints (``cloudwing
  relay set``, ``cloudwing cloud set``); the Cloud answers under the relay key it holds.

The relay holds no link key: it can lose, delay, duplicate, reorder and corrupt packets,
but not forge or alter one undetected.  ``flight.toml`` (not secret) names the UAV and a
random 63-bit flight id that every packet carries.  See ``docs/security.md``.
"""

from __future__ import annotations

import os
import secrets
import tomllib
from dataclasses import dataclass
from pathlib import Path

from cloudwing.common.errors import ConfigError
from cloudwing.common.packets import Codec

KEY_NAMES = ("link", "hop", "relay", "operator")
# role -> {sender role whose packets it signs or verifies (or "hop"): key name}
HOLDS: dict[str, dict[str, str]] = {
    "uav": {"uav": "link", "cloud": "link", "relay": "relay", "hop": "hop"},
    "cloud": {"uav": "link", "cloud": "link", "relay": "relay", "hop": "hop",
              "operator": "operator"},   # `cloudwing cloud set` requests (issue #10)
    "relay": {"relay": "relay", "operator": "operator", "hop": "hop"},
    "operator": {"operator": "operator", "relay": "relay"},
}
KEY_BYTES = 32


@dataclass(frozen=True)
class FlightKeys:
    uav_id: str
    flight_id: int
    keys: dict[str, bytes]          # key name -> secret (only those this node read)

    def codec(self, role: str, flight_id: int | None = None) -> Codec:
        """The codec of ``role`` for this flight (``flight_id`` overrides the file's)."""
        missing = [n for n in HOLDS[role].values() if n not in self.keys]
        if missing:
            raise ConfigError("keys", missing[0], f"is needed by the {role} and was not read")
        return Codec(self.flight_id if flight_id is None else flight_id,
                     {sender: self.keys[name] for sender, name in HOLDS[role].items()})


def generate(uav_id: str) -> FlightKeys:
    return FlightKeys(uav_id, secrets.randbits(63),
                      {n: secrets.token_bytes(KEY_BYTES) for n in KEY_NAMES})


def write(fk: FlightKeys, out: Path, force: bool = False) -> list[Path]:
    """``flight.toml`` and one ``<name>.key`` (hex, mode 0600) per key; the files."""
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "flight.toml", *(out / f"{n}.key" for n in fk.keys)]
    clash = [p for p in files if p.exists()]
    if clash and not force:
        raise ConfigError(str(clash[0]), "", "exists already; pass --force to replace "
                          "the keys (every node of the flight must then get the new ones)")
    files[0].write_text(f'uav_id = "{fk.uav_id}"\nflight_id = {fk.flight_id}\n')
    for name, key in fk.keys.items():
        p = out / f"{name}.key"
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.fchmod(fd, 0o600)                   # also when --force replaces an older file
        with os.fdopen(fd, "w") as fh:
            fh.write(key.hex() + "\n")
    return files


def flight_uav_id(directory: str | Path) -> str:
    """The UAV id of a key directory (its ``flight.toml``), for tools that need no key."""
    return _meta(Path(directory))[0]


def _meta(d: Path) -> tuple[str, int]:
    meta = d / "flight.toml"
    if not meta.is_file():
        raise ConfigError(str(d), "flight.toml", "is missing: make the keys with "
                          "`cloudwing keys --out DIR` (or run with --insecure)")
    try:
        info = tomllib.loads(meta.read_text())
        return str(info["uav_id"]), int(info["flight_id"])
    except (tomllib.TOMLDecodeError, KeyError, ValueError) as exc:
        raise ConfigError(str(meta), "flight.toml", f"is not a cloudwing key file ({exc})"
                          ) from None


def load(directory: str | Path, role: str) -> FlightKeys:
    """The keys ``role`` needs from a directory made by ``cloudwing keys``."""
    d = Path(directory)
    uav_id, flight_id = _meta(d)
    keys = {}
    for name in sorted(set(HOLDS[role].values())):
        p = d / f"{name}.key"
        if not p.is_file():
            raise ConfigError(str(p), "", f"is missing (the {role} needs it)")
        try:
            key = bytes.fromhex(p.read_text().strip())
        except ValueError:
            raise ConfigError(str(p), name, "is not a hex key") from None
        if len(key) < 16:
            raise ConfigError(str(p), name, f"has {len(key)} bytes; at least 16 are needed")
        keys[name] = key
    return FlightKeys(uav_id, flight_id, keys)
