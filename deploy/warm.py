"""Every compiled kernel, compiled once, before the nodes start.

numba compiles a kernel on its first call and caches it (``common/kernels.py``).  With a
cold cache (a fresh machine, a new version, any edit of the kernels' sources) each node
compiles its own on start: about a minute of CPU here.  A Cloud that is compiling is not
alive when its UAV starts, so on a fresh machine ``make demo`` flew its whole flight on
Ba and safe mode, and two test workers' nodes compiled the same kernels side by side.  So
a launcher (``demo``, ``fleet``, the test stacks) calls :func:`ensure_warm` first: one
process compiles, with a line that says so, and every node loads.  ``cloudwing warm``
does it ahead on a host that runs nodes by hand.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import Any

from cloudwing.common import kernels

WARM_TICKS_S = 0.5              # flight per warm-up case: past the first losses and ACKs
LOSSY = {"sensor_loss_rate": 0.3, "actuator_loss_rate": 0.3, "ack_loss_rate": 0.3, "seed": 1}


def warm_cases() -> list[dict[str, Any]]:
    """Scenario overrides whose short flights call every kernel (each controller at
    N_c = 1 and 5, on a lossy link; the lateral loop onboard)."""
    from cloudwing.common.scenario import CONTROLLERS

    out: list[dict[str, Any]] = []
    for c in CONTROLLERS:
        for nc in (1, 5):
            out.append({"controller": c, "mpc": {"Nc": nc}, "network": LOSSY})
    out.append({"controller": "mpc", "lateral": {"placement": "onboard"},
                "reference": {"heading_deg": 30.0}, "network": LOSSY})
    return out


def fly_warm_cases() -> None:
    """Fly every warm-up case in process (each kernel compiles, or loads, on its call)."""
    from cloudwing.common.scenario import load_scenario
    from cloudwing.deploy.inprocess import fly

    for over in warm_cases():
        over = {**over, "flight": {"duration_s": WARM_TICKS_S}}
        fly(load_scenario("paper", over), stop_when_diverged=False)


def entry_kernels() -> dict[str, set[str]]:
    """The kernels Python code calls, by module (``cloudwing.<folder>.<name>``): numba
    dispatchers named outside any kernel's body, in their own module or where imported.
    The helpers only other kernels call are compiled into their callers' cache, and a
    cached caller never touches them."""
    import ast
    from pathlib import Path

    root = Path(kernels.__file__).resolve().parents[1]
    trees = {f"cloudwing.{d}.{f.stem}": ast.parse(f.read_text())
             for d, f in kernels.kernel_sources(root)}

    def is_kernel(n: ast.AST) -> bool:
        return isinstance(n, ast.FunctionDef) and any("njit" in ast.unparse(d)
                                                       for d in n.decorator_list)

    def made(n: ast.AST) -> list[str]:           # _pid = njit(cache=True)(pid_update)
        if (isinstance(n, ast.Assign) and isinstance(n.value, ast.Call)
                and "njit" in ast.unparse(n.value.func)):
            return [t.id for t in n.targets if isinstance(t, ast.Name)]
        return []

    jitted = {m: {n.name for n in ast.walk(t) if is_kernel(n)}
              | {x for n in ast.walk(t) for x in made(n)} for m, t in trees.items()}
    used: dict[str, set[str]] = {m: set() for m in trees}
    for m, tree in trees.items():
        inside = {id(x) for n in ast.walk(tree) if is_kernel(n) for x in ast.walk(n)}
        local = {n: (m, n) for n in jitted[m]}           # name here -> (module, kernel)
        modules = {}                                     # alias here -> kernel module
        for x in ast.walk(tree):
            if isinstance(x, ast.ImportFrom) and x.module in trees:
                local |= {a.asname or a.name: (x.module, a.name) for a in x.names}
            elif isinstance(x, ast.ImportFrom) and x.module:
                modules |= {a.asname or a.name: f"{x.module}.{a.name}" for a in x.names
                            if f"{x.module}.{a.name}" in trees}
        for x in ast.walk(tree):
            if id(x) in inside:
                continue
            if isinstance(x, ast.Name) and isinstance(x.ctx, ast.Load) and x.id in local:
                used[local[x.id][0]].add(local[x.id][1])
            elif (isinstance(x, ast.Attribute) and isinstance(x.value, ast.Name)
                  and x.value.id in modules):
                used[modules[x.value.id]].add(x.attr)
    return {m: jitted[m] & used[m] for m in trees if jitted[m] & used[m]}


def uncompiled() -> list[str]:
    """The entry kernels that hold no compiled signature in this process: after
    :func:`fly_warm_cases`, a kernel it missed."""
    import importlib

    out = []
    for module, names in entry_kernels().items():
        mod = importlib.import_module(module)
        out += [f"{module}.{n}" for n in sorted(names) if not getattr(mod, n).signatures]
    return out


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def ensure_warm(say: Callable[[str], None] = _say, force: bool = False) -> list[str]:
    """Compile every kernel unless the cache is marked warm; the entry kernels the warm-up
    flights missed (the cache is marked warm only when there are none)."""
    if kernels.is_warm() and not force:
        return []
    where = os.environ.get("NUMBA_CACHE_DIR", "numba's default cache")
    say(f"compiling the flight kernels into {where}, or loading those it holds (a minute "
        "or two when it holds none: a first run of this checkout)")
    t0 = time.monotonic()
    fly_warm_cases()
    missed = uncompiled()
    if missed:
        say(f"not compiled by the warm-up flights (the nodes will compile them): "
            f"{', '.join(missed)}")
        return missed
    why = kernels.mark_warm()
    say(f"kernels ready in {time.monotonic() - t0:.0f} s"
        + (f" (the cache could not be marked warm, so the next start checks again: {why})"
           if why else ""))
    return []


def run(args: argparse.Namespace) -> int:
    """``cloudwing warm``."""
    if not args.force and kernels.is_warm():
        print("the flight kernels are already compiled (--force to fly the warm-up again)")
        return 0
    return 1 if ensure_warm(force=args.force) else 0
