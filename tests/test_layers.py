"""The layering of STYLE.md, checked on the source: who may import whom, and no circle.

``common`` imports no other package; ``uav_node``, ``cloud_node`` and ``netem`` import
``common`` only (and themselves); nothing imports ``deploy``.  Imports inside functions
count too (they are how the CLI stays light), so a circle cannot hide in one.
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
            out[".".join(rel.with_suffix("").parts).removesuffix(".__init__")] = p
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        for node in ast.walk(ast.parse(p.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.module
                     and node.level == 0 else [])
            for tgt in names:
                while tgt and tgt not in mods:
                    tgt = tgt.rpartition(".")[0]
                if tgt and tgt != m:
                    graph[m].add(tgt)
    return graph


def test_layers() -> None:
    graph = _graph()
    assert len(graph) > 50
    bad = [(m, d) for m, deps in graph.items() for d in deps
           if d.split(".")[0] not in ALLOWED[m.split(".")[0]]]
    assert not bad, bad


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
