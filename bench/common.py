"""Timing helpers shared by the benchmarks."""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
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
