"""How long a lockstep stack takes to end: its nodes asked to stop all at once (their
writers finish the recordings side by side, ``Stack.stop``) against one after another.

Each round flies the same lockstep flight (recording on) once each way, in turn, and times
the whole run (``bench.common.fly_nodes``: the nodes' start to the last one's exit, the
files finished).  Prints medians and the median paired difference; never asserts.

Run: ``python -m bench.bench_stop [--rounds 8] [--duration-s 30]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from bench.common import fly_nodes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--duration-s", type=float, default=30.0)
    a = ap.parse_args(argv)
    if a.rounds < 1 or a.duration_s <= 0:
        ap.error("--rounds and --duration-s must be positive")
    from cloudwing.deploy.launch import stack

    stop = stack.Stack.stop
    ways = {"one after another": False, "side by side": True}
    res: dict[str, list[float]] = {w: [] for w in ways}
    try:
        for i in range(a.rounds):
            for way, together in ways.items():
                stack.Stack.stop = lambda st, together=together: stop(st, together)
                t0 = time.monotonic()
                fly_nodes(["--loss-rate", "0.3", "--duration-s", f"{a.duration_s:g}"],
                          "lockstep")
                res[way].append(time.monotonic() - t0)
            print(f"  round {i + 1}/{a.rounds}", file=sys.stderr, flush=True)
    finally:
        stack.Stack.stop = stop
    for way, v in res.items():
        print(f"{way}: the whole run of a {a.duration_s:g} s lockstep flight, recording on: "
              f"{statistics.median(v):.2f} s (median of {a.rounds})")
    diff = statistics.median(b - x for x, b in zip(*res.values(), strict=True))
    print(f"side by side minus one after another, paired: {diff:+.2f} s (median)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
