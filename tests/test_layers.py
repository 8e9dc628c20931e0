"""The layering of STYLE.md, checked on the source: who may import whom, and no circle.

``common`` imports no other package; ``uav_node``, ``cloud_node`` and ``netem`` import
``common`` only (and themselves); nothing imports ``deploy``.  Imports inside functions
count too (they are how the CLI stays light), so a circle cannot hide in one.  Every
folder installs under the one import package ``cloudwing`` (issue #13), so a bare
``import common`` is an error here even though it works from the source tree.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "uav_node", "cloud_node", "netem", "deploy", "scenarios")
ALLOWED = {"common": {"common"}, "uav_node": {"common", "uav_node"},
           "cloud_node": {"common", "cloud_node"}, "netem": {"common", "netem"},
           "scenarios": {"scenarios"}, "deploy": set(PACKAGES)}


def _modules() -> dict[str, Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        rel = p.relative_to(ROOT)
        if rel.parts[0] in PACKAGES:
            name = ".".join(rel.with_suffix("").parts).removesuffix(".__init__")
            out[f"cloudwing.{name}"] = p
    return out


def _package(module: str) -> str:
    return module.removeprefix("cloudwing.").split(".")[0]


def _imports(p: Path) -> list[str]:
    return [name for node in ast.walk(ast.parse(p.read_text()))
            for name in ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module] if isinstance(node, ast.ImportFrom) and node.module
                         and node.level == 0 else [])]


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        for tgt in _imports(p):
            while tgt and tgt not in mods:
                tgt = tgt.rpartition(".")[0]
            if tgt and tgt != m:
                graph[m].add(tgt)
    return graph


def test_layers() -> None:
    graph = _graph()
    assert len(graph) > 50
    bad = [(m, d) for m, deps in graph.items() for d in deps
           if _package(d) not in ALLOWED[_package(m)]]
    assert not bad, bad


def test_no_bare_top_level_import() -> None:
    """``import common`` would collide with another distribution's ``common``."""
    files = [p for p in ROOT.rglob("*.py") if p.relative_to(ROOT).parts[0] in
             (*PACKAGES, "tests", "bench")]
    bare = [(str(p.relative_to(ROOT)), name) for p in files for name in _imports(p)
            if name.split(".")[0] in PACKAGES]
    assert not bare, bare


def test_no_import_circle() -> None:
    graph = _graph()
    state: dict[str, int] = {}          # 1 on the path, 2 done
    circles: list[str] = []

    def visit(v: str, path: list[str]) -> None:
        state[v] = 1
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                circles.append(" -> ".join([*path[path.index(w):], v, w]) if w in path
                               else f"{v} -> {w}")
            elif w not in state:
                visit(w, [*path, v])
        state[v] = 2

    for v in sorted(graph):
        if v not in state:
            visit(v, [])
    assert not circles, circles
