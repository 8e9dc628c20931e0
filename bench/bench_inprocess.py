"""The in-process 60 s flight, this tree against an earlier revision, side by side.

A refactor must not slow the loop every campaign flight runs (issue #7).  Both trees are
run in fresh interpreters, interleaved round by round so a drifting machine slows both
alike; each round flies ``--runs`` 60 s flights (mpc, 30 % loss) after one warm-up and
reports their median; the result is the median over rounds and the ratio.
Run: ``python -m bench.bench_inprocess --against REV`` (default: the commit before the
golden hashes were taken, i.e. the code before the redesign).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SNIPPET = """
import statistics, time
from cloudwing.common.scenario import load_scenario
from cloudwing.deploy.inprocess import fly
sc = load_scenario("paper").with_overrides(network__sensor_loss_rate=0.3,
                                           network__actuator_loss_rate=0.3)
fly(sc)
w = []
for _ in range({runs}):
    t = time.perf_counter(); fly(sc); w.append(time.perf_counter() - t)
print(statistics.median(w))
"""


def _median_wall(tree: Path, runs: int) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", SNIPPET.format(runs=runs)], cwd=tree, env=env,
                         capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise SystemExit(f"flight in {tree} failed:\n{out.stderr[-2000:]}")
    return float(out.stdout.split()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.bench_inprocess", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", default="0480910",
                    help="git revision to compare with (default 0480910, before issue #7)")
    ap.add_argument("--runs", type=int, default=7, help="timed flights per round (default 7)")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default 5)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="cloudwing-bench-") as tmp:
        old = Path(tmp) / "old"
        r = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old),
                            args.against], capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"cannot check out {args.against}: {r.stderr.strip()}")
        try:
            new_w, old_w = [], []
            for i in range(args.rounds):
                old_w.append(_median_wall(old, args.runs))
                new_w.append(_median_wall(ROOT, args.runs))
                print(f"round {i + 1}/{args.rounds}: {args.against} {old_w[-1] * 1e3:.0f} ms, "
                      f"this tree {new_w[-1] * 1e3:.0f} ms", file=sys.stderr)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)],
                           capture_output=True)
    n, o = statistics.median(new_w), statistics.median(old_w)
    print(f"in-process 60 s flight (mpc, 30 % loss), median of {args.rounds} rounds x "
          f"{args.runs} flights: this tree {n * 1e3:.0f} ms, {args.against} {o * 1e3:.0f} ms; "
          f"ratio this/old {n / o:.3f} (< 1 is faster)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
