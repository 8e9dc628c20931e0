"""Timing helpers shared by the benchmarks."""

from __future__ import annotations

import contextlib
import json
import math
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


def median_rate(fn: Callable[[], int], repeats: int = 7) -> tuple[float, list[float]]:
    """Run ``fn`` (which returns how many items it did) ``repeats`` times; items per second."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = fn()
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates), rates


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    k = min(len(s) - 1, max(0, int(round(q / 100.0 * (len(s) - 1)))))
    return s[k]


def median_ci(values: list[float], level: float = 0.95) -> tuple[float, float, float]:
    """The median of ``values`` and a distribution-free confidence interval for it (the
    order statistics the sign test gives: no assumption on the machine's noise), at least
    ``level``; with too few values for that level, the whole range."""
    s, n = sorted(values), len(values)
    if n == 0 or any(v != v for v in s):
        raise ValueError("no values, or a NaN among them (its order is undefined)")
    cdf, j = 0.0, 0           # j: the largest with P(Binomial(n, 1/2) < j) <= (1-level)/2
    for i in range(n):
        cdf += math.comb(n, i) / 2 ** n
        if cdf > (1 - level) / 2:
            break
        j = i + 1
    lo, hi = (s[j - 1], s[n - j]) if j >= 1 else (s[0], s[-1])
    return statistics.median(s), lo, hi


CI_MIN_VALUES = 6    # the fewest values whose median has a 95 % interval (1 - 2/64)


def abba(items: list[Any], i: int) -> list[Any]:
    """Round ``i``'s order of interleaved runs: as given, reversed every other round, so no
    run always comes first (the machine's drift within a round hits each alike)."""
    return items if i % 2 == 0 else items[::-1]


def paired(xs: list[float], ys: list[float]) -> tuple[float, float, float, int, int] | None:
    """The ratios x/y of runs paired by round (NaN pairs left out): their median, its 95 %
    interval (:func:`median_ci`), how many were below 1 and how many there were; None if
    none."""
    ratios = [x / y for x, y in zip(xs, ys, strict=True)]
    ratios = [r for r in ratios if r == r]
    if not ratios:
        return None
    mid, lo, hi = median_ci(ratios)
    return mid, lo, hi, sum(r < 1 for r in ratios), len(ratios)


def fly_nodes(argv: list[str], timing: str) -> dict[str, Any]:
    """One flight of the three-node stack in a throw-away run directory: the summaries of
    the UAV, the Cloud and the relay (the relay's first lane), and ``mcap_bytes``, the
    size of its recordings; the UAV's log when it did not finish."""
    from cloudwing.deploy.launch.stack import fly_stack

    with tempfile.TemporaryDirectory() as d:
        st, _ = fly_stack(argv, timing, Path(d), timeout_s=600)
        out = {n: getattr(st, n).result() for n in ("uav", "cloud", "relay")}
        if out["uav"] is None:
            raise RuntimeError((Path(d) / "uav.log").read_text()[-2000:])
        size = sum(p.stat().st_size for p in Path(d).glob("*.mcap"))
    for n, s in out.items():
        out[n] = s[0] if isinstance(s, list) else s
    return {**out, "mcap_bytes": size}


# A sitecustomize for the nodes only: each named method's main-thread CPU per call
# (thread_time, two clock reads a call, about a microsecond here, are in every figure) and
# the main thread's whole CPU ("main thread"), written to OUT/<role>.json at exit.  It
# reads the node's own command line, so the nodes must be exec'd.
_SITE = '''
import atexit, importlib, json, os, sys, time
ROLE = next((r for r in CALLS if f"cli.main {r} " in " ".join(sys.orig_argv) + " "), None)
if ROLE:
    acc = {}
    def wrap(mod, cls, name):
        m = importlib.import_module(mod)
        c = getattr(m, cls) if cls else m          # no class: a module's function
        f = getattr(c, name)
        label = f"{cls or mod.rsplit('.', 1)[1]}.{name}"
        def timed(*args, **kw):
            t = time.thread_time_ns()
            try:
                return f(*args, **kw)
            finally:
                e = acc.setdefault(label, [0, 0])
                e[0] += time.thread_time_ns() - t
                e[1] += 1
        setattr(c, name, timed)
    for m, c, n in CALLS[ROLE]:
        wrap(m, c, n)
    t0 = time.thread_time_ns()
    def dump():
        acc["main thread"] = [time.thread_time_ns() - t0, 1]
        with open(os.path.join(OUT, ROLE + ".json"), "w") as fh:
            json.dump(acc, fh)
    atexit.register(dump)
    _exit = os._exit
    def exiting(code):
        dump()
        _exit(code)
    os._exit = exiting
'''


@contextlib.contextmanager
def timed_methods(calls: dict[str, list[tuple[str, str, str]]]
                  ) -> Iterator[Callable[[str], dict[str, list[int]]]]:
    """Nodes started meanwhile (from this process's environment, which it sets and then
    restores) time the methods ``calls`` names for their role (uav, cloud, relay:
    (module, class, method), or (module, "", function) for a function its callers find
    on the module); yields the reader of a role's timings, label -> [main-thread
    ns, calls], with "main thread" the main thread's whole CPU."""
    from cloudwing.deploy.launch.zygote import SPAWN_ENV

    with tempfile.TemporaryDirectory() as d:
        Path(d, "sitecustomize.py").write_text(f"CALLS = {calls!r}\nOUT = {d!r}\n" + _SITE)
        saved = {k: os.environ.get(k) for k in ("PYTHONPATH", SPAWN_ENV)}
        os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [d, saved["PYTHONPATH"]]))
        os.environ[SPAWN_ENV] = "exec"

        def read(role: str) -> dict[str, list[int]]:
            out = Path(d, f"{role}.json")
            if not out.exists():
                raise SystemExit(f"the {role} process wrote no timings")
            return json.loads(out.read_text())
        try:
            yield read
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


def call_rows(acc: dict[str, list[int]], units: int, alone: dict[str, float]
              ) -> Iterator[tuple[str, float, float, float, float | None]]:
    """A role's timed methods (``timed_methods``' reader), costliest first: label, calls
    per unit (tick or UAV-tick), us per call, us per unit, and the same call's us in a warm
    loop (``alone``) where there is one."""
    for label, (ns, n) in sorted(acc.items(), key=lambda kv: -kv[1][0]):
        if label != "main thread":
            yield label, n / units, ns / max(n, 1) / 1e3, ns / 1e3 / units, alone.get(label)


def paper_cloud() -> Any:
    """A lone Cloud of the paper scenario, designed (for the warm-loop timings)."""
    from cloudwing.cloud_node.cloud import Cloud
    from cloudwing.cloud_node.design import design
    from cloudwing.common.airframe import load_named_airframe
    from cloudwing.common.scenario import load_scenario

    sc = load_scenario("paper")
    return Cloud(design(load_named_airframe(sc.flight.airframe), sc), sc)
