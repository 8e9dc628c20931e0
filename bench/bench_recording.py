"""Recording overhead (issue #5, #13): lockstep real-time factor over Zenoh with and without
MCAP recording on all three nodes, and MCAP bytes per flight-minute.  Goal: recording
costs <= 10 %.

``--against DIR`` runs the same flights from another checkout too (with its own
``DIR/.venv``), alternating checkout and recording on/off flight by flight, so a machine
whose speed drifts (here by 30 % within minutes) slows both alike; the cost is reported
per checkout as the ratio of medians and as the median of the paired ratios (each
recorded flight against the unrecorded one flown beside it, the order turned every other
round), and the two checkouts' flights of each mode side by side (this checkout's wall over
the other's, paired by round: the same code without recording is the control, about 1).
Each paired median comes with its 95 % distribution-free interval (the sign test's order
statistics): the goal is called met only when the whole interval is at or under 10 %.

To compare with the code of a commit::

    git worktree add /tmp/before REV && python -m venv /tmp/before/.venv \\
        && /tmp/before/.venv/bin/pip install -q -e /tmp/before
    python -m bench.bench_recording --against /tmp/before --repeats 7

Run: ``python -m bench.bench_recording [--repeats 3] [--duration-s 60] [--against DIR]
[--cat-writers] [--rt-priority N]`` (N: every node in SCHED_FIFO, see ``--rt-priority`` in
the README).  It also prints each node's CPU per tick, and the whole run's wall time (start
to exit, the files finished); ``--cat-writers`` flies a third way, recording with every
writer process replaced by ``cat``, which tells the nodes' own recording work from their
writers'.

``--writer-rates 4 8 12 16`` instead measures the writer alone: a real-time recorder fed
4000-byte messages at each rate (MB/s) for ``--writer-s`` seconds, with the messages it
had to drop (it never blocks its node), median of ``--repeats``.  A 50-UAV Cloud in real
time writes about 7 MB/s.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import CI_MIN_VALUES, abba, fly_nodes, paired

ROOT = Path(__file__).resolve().parents[1]


# --cat-writers: a node's writer process replaced by ``cat`` (reads its pipe, drops it), to
# tell the nodes' own recording work from what their writers take while the flight runs
_CAT_SITE = """
import subprocess
_Popen = subprocess.Popen
class _Cat(_Popen):
    def __init__(self, args, *a, **k):
        if isinstance(args, list) and "cloudwing.common.recorder" in args:
            args, k["stdout"] = ["cat"], subprocess.DEVNULL
        super().__init__(args, *a, **k)
subprocess.Popen = _Cat
"""
NODES = ("uav", "cloud", "relay")


def flight(tree: Path, mode: str, duration_s: float, rt_priority: int = 0,
           exec_nodes: bool = False) -> dict[str, Any]:
    """One flight of ``tree``'s package (``mode``: off, on, or cat: recording with the
    writers replaced by ``cat``), flown by this checkout's ``bench.common.fly_nodes`` under
    that checkout's interpreter: the UAV's flight-loop ``wall`` s, MCAP ``size``, the whole
    run's wall ``run_s`` (from the nodes' start to the last one's exit, its recordings
    finished: a writer's work after the flight, such as the JSON signals it makes from the
    packed frames, is in it) and each node's ``cpu`` s (its process, while it flew).
    ``exec_nodes``: the nodes exec'd rather than forked by the fork server (as ``cat``
    needs, so that each reads the site that swaps its writer: every mode alike then)."""
    from cloudwing.deploy.launch.zygote import SPAWN_ENV

    py = tree / ".venv" / "bin" / "python" if tree != ROOT else Path(sys.executable)
    rt = ["--rt-priority", str(rt_priority)] if rt_priority else []
    with tempfile.TemporaryDirectory() as site:
        env = dict(os.environ)
        if exec_nodes or mode == "cat":
            env[SPAWN_ENV] = "exec"
        if mode == "cat":
            Path(site, "sitecustomize.py").write_text(_CAT_SITE)
            env["PYTHONPATH"] = os.pathsep.join(filter(None, [site, env.get("PYTHONPATH")]))
        out = subprocess.run([str(py), "-m", "bench.bench_recording", "--one-flight",
                              "0" if mode == "off" else "1", str(duration_s), *rt],
                             cwd=ROOT, capture_output=True, text=True, timeout=1800, env=env)
    if out.returncode != 0:
        raise SystemExit(f"{tree}: flight failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _one_flight(record: str, duration_s: str, rt_priority: int) -> None:
    argv = ["--loss-rate", "0.3", "--duration-s", duration_s,
            *(["--rt-priority", str(rt_priority)] if rt_priority else [])]
    t0 = time.monotonic()
    res = fly_nodes(argv if record == "1" else [*argv, "--no-record"], "lockstep")
    print(json.dumps({"wall": res["uav"]["wall_s"], "size": res["mcap_bytes"],
                      "run_s": time.monotonic() - t0,
                      "cpu": {n: res[n].get("process_cpu_s") for n in NODES}}))


def writer_drops(mb_s: float, seconds: float, out: Path) -> tuple[int, int]:
    """(dropped, written) of a real-time Recorder fed ``mb_s`` MB/s for ``seconds``."""
    from cloudwing.common.recorder import Recorder

    rec = Recorder(out, "bench", announce=False)
    rec.raw("/p", fields=False)
    blob, n, t0 = bytes(4000), 0, time.monotonic()
    while (elapsed := time.monotonic() - t0) < seconds:
        while n * len(blob) < mb_s * 1e6 * elapsed:
            rec.write("/p", n, blob)
            n += 1
        time.sleep(0.005)
    rec.close()
    if rec.error:
        raise SystemExit(f"writer failed: {rec.error}")
    return rec.dropped, rec.written


def writer_table(rates: list[float], seconds: float, repeats: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for mb_s in rates:
            drops = [writer_drops(mb_s, seconds, Path(tmp) / f"{mb_s}-{i}.mcap")
                     for i in range(repeats)]
            med = statistics.median(d for d, _ in drops)
            print(f"writer at {mb_s:g} MB/s for {seconds:g} s: dropped "
                  f"{', '.join(str(d) for d, _ in drops)} of ~{drops[0][0] + drops[0][1]} "
                  f"messages (median {med:g})", flush=True)


def _verdict(hi: float, n: int) -> str:
    """The goal as the interval of the paired cost tells it, not one noisy median (below
    CI_MIN_VALUES rounds the 'interval' is only the range: no verdict)."""
    if n < CI_MIN_VALUES:
        return f"not shown (too few rounds for a 95 % interval: --repeats {CI_MIN_VALUES} or more)"
    return ("met (the whole interval)" if hi <= 1.10 else
            "not shown (the interval reaches past it: more --repeats, or a quieter hour)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--against", type=Path, default=None, metavar="DIR",
                    help="another checkout (with DIR/.venv) to fly alternately")
    ap.add_argument("--writer-rates", type=float, nargs="+", default=None, metavar="MB_S",
                    help="measure the writer alone at these rates instead of flights")
    ap.add_argument("--writer-s", type=float, default=3.0, help="seconds per writer rate")
    ap.add_argument("--cat-writers", action="store_true",
                    help="also fly with every writer replaced by cat (reads its pipe, keeps "
                         "nothing): the nodes' own recording work against the writers' (the "
                         "nodes of every flight exec'd then, not forked)")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="fly the nodes in SCHED_FIFO at priority N (root or CAP_SYS_NICE)")
    ap.add_argument("--one-flight", nargs=2, metavar=("RECORD", "S"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.writer_rates:
        if min(a.writer_rates) <= 0 or a.writer_s <= 0 or a.repeats < 1:
            ap.error("--writer-rates, --writer-s and --repeats must be positive")
        writer_table(a.writer_rates, a.writer_s, a.repeats)
        return 0
    if a.one_flight:
        _one_flight(*a.one_flight, a.rt_priority)
        return 0
    trees = {"this checkout": ROOT}
    if a.against is not None:
        if not (a.against / ".venv" / "bin" / "python").exists():
            ap.error(f"--against {a.against}: no .venv/bin/python there (see --help)")
        trees[str(a.against)] = a.against.resolve()
    modes = ("off", "on", "cat") if a.cat_writers else ("off", "on")
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {t: {m: [] for m in modes} for t in trees}
    order = [(name, tree, m) for name, tree in trees.items() for m in modes]
    for i in range(a.repeats):          # interleaved, so machine drift hits all alike;
        for name, tree, m in abba(order, i):
            runs[name][m].append(flight(tree, m, a.duration_s, a.rt_priority,
                                        exec_nodes=a.cat_writers))
        print(f"  round {i + 1}/{a.repeats}", file=sys.stderr, flush=True)
    d, ticks = a.duration_s, a.duration_s / 0.02
    rt = f", --rt-priority {a.rt_priority}" if a.rt_priority else ""
    for name, r in runs.items():
        def med(m: str, key: str, r: dict = r) -> float:
            return statistics.median(f[key] for f in r[m])
        off = med("off", "wall")
        print(f"{name}: lockstep {d:g} s flight, 30 % loss{rt}, median of {a.repeats}: without "
              f"recording {off:.2f} s ({d / off:.1f}x)")
        for m in modes[1:]:
            on = med(m, "wall")
            mid, lo, hi, _, n = paired([f["wall"] for f in r[m]], [f["wall"] for f in r["off"]])
            what = "with recording" if m == "on" else "with the writers replaced by cat"
            print(f"{name}: {what} {on:.2f} s ({d / on:.1f}x): costs "
                  f"{100 * (on / off - 1):+.1f} % (medians), {100 * (mid - 1):+.1f} % "
                  f"(paired; 95 % interval {100 * (lo - 1):+.1f} to {100 * (hi - 1):+.1f} %)"
                  + (f", goal <= 10 %: {_verdict(hi, n)}" if m == "on" else ""))
        cpu = {m: [statistics.median(f["cpu"][n] for f in r[m]) / ticks * 1e6 for n in NODES]
               for m in modes}
        print(f"{name}: nodes' CPU per tick (uav/cloud/relay, medians): " + "; ".join(
            f"{m} {'/'.join(f'{c:.0f}' for c in cpu[m])} us" for m in modes))
        r_off, r_on = med("off", "run_s"), med("on", "run_s")
        print(f"{name}: the whole run (nodes' start to exit, recordings finished): without "
              f"recording {r_off:.2f} s, with {r_on:.2f} s ({r_on - r_off:+.2f} s, medians)")
        print(f"{name}: MCAP per flight-minute (uav + cloud + relay): "
              f"{med('on', 'size') / 1e6 * 60 / d:.2f} MB")
    if a.against is not None:       # the two checkouts' flights of one round, side by side
        this, other = runs["this checkout"], runs[str(a.against)]
        for m in modes:
            mid, lo, hi, lower, n = paired([f["wall"] for f in this[m]],
                                           [f["wall"] for f in other[m]])
            print(f"this checkout against {a.against}, {m}: wall {mid:.3f} (median of "
                  f"{n} paired ratios, 95 % interval {lo:.3f} to {hi:.3f}; faster in {lower})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
