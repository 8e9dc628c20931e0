"""Fleet capacity (issue #10): CPU per UAV-tick of each process, and the real-time fleet.

1. Lockstep (the two cores do not distort it): ``cloudwing fleet --uavs N --uav-procs 1
   --timing lockstep --no-record`` for each N; each process reports its CPU while
   serving; CPU us per UAV-tick = CPU / (N * ticks), and the capacity it implies at 50 Hz
   (UAVs per core = Ts / cost).  Goal for the Cloud: <= 40 us per UAV-tick at N_c = 1.
2. Real time: the whole stack on this host, the fraction of late ticks (deadline misses
   the relay did not cause) per N.  Goal: >= 100 UAVs with <= 1 % late.
``--links``: ``trunk`` (the fleet's default: one message per burst between the relay and
each process, ``common/trunk.py``) and/or ``keys`` (``fleet --no-trunk``: one message per
packet on each UAV's keys), interleaved per size.  Medians over ``--repeats``.  Run:
``python -m bench.bench_fleet [--sizes 1 10 50] [--realtime 10 20 30] [--nc 1 5]
[--links trunk keys] [--duration-s 10] [--repeats 1] [--plot FILE.png] [--record]`` (the
plot: CPU per UAV-tick of each process against the fleet size, per N_c and links;
``--record``: every member recorded, as ``cloudwing fleet`` does unless ``--no-record``).
``--against DIR`` flies each ``--sizes`` lockstep fleet alternately with another checkout's
package (its ``DIR/.venv``) instead, and prints the paired ratios.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).parents[1]


def fly(n: int, timing: str, duration_s: float, nc: int,
        env: dict[str, str] | None = None, links: str = "trunk", record: bool = False,
        python: str = sys.executable) -> dict:
    """One emulated fleet of ``n`` UAVs (``env``: the processes' environment; ``record``:
    every member recorded, as ``fleet`` does by default): each process's CPU, the
    emulator's flight-loop ``wall`` s and its UAVs' median sensor -> actuator ``p50`` us."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "run"
        cmd = [python, "-m", "cloudwing.deploy.cli.main", "fleet", "--uavs", str(n),
               "--uav-procs", "1", "--emulate", "--timing", timing, "--duration-s", str(duration_s),
               "--profile", "lossless", *([] if record else ["--no-record"]), "--out", str(out),
               "--set", f"mpc.Nc={nc}", *(["--no-trunk"] if links == "keys" else [])]
        res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=3600,
                             env=env)
        if res.returncode != 0:
            raise RuntimeError(res.stdout[-1500:] + res.stderr[-1500:])
        fleet = json.loads((out / "fleet.json").read_text())
        cpu = {}
        for node, f in (("relay", "relay"), ("cloud", "cloud"), ("uav", "uavs1")):
            s = json.loads((out / f"{f}.summary.json").read_text())["fleet"]
            cpu[node] = s[0].get("process_cpu_s")
        uavs = json.loads((out / "uavs1.summary.json").read_text())["fleet"]
        p50 = [u["latency_sensor_to_actuator_us_p50"] for u in uavs
               if u.get("latency_sensor_to_actuator_us_p50") is not None]
        return {"fleet": fleet, "cpu": cpu, "wall": uavs[0].get("wall_s"),
                "p50": statistics.median(p50) if p50 else float("nan")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 10, 50])
    ap.add_argument("--realtime", type=int, nargs="*", default=[10, 20, 30])
    ap.add_argument("--nc", type=int, nargs="+", default=[1])
    ap.add_argument("--links", nargs="+", choices=("trunk", "keys"), default=["trunk"])
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--plot", default=None, metavar="FILE.png")
    ap.add_argument("--record", action="store_true",
                    help="record every member (as fleet does by default), not --no-record")
    ap.add_argument("--against", type=Path, default=None, metavar="DIR",
                    help="instead, fly each --sizes lockstep fleet alternately with another "
                         "checkout's package (DIR/.venv) and print the paired ratios (the "
                         "first --links only; no real-time fleets, no plot)")
    a = ap.parse_args(argv)
    if a.against is not None:
        py = a.against / ".venv" / "bin" / "python"
        if not py.exists():
            ap.error(f"--against {a.against}: no .venv/bin/python there")
        return against(a, str(py))
    table: dict[tuple[str, int], dict[int, dict[str, float]]] = {}
    ticks = int(round(a.duration_s / 0.02))
    rec = "recording on" if a.record else "no recording"
    print(f"lockstep, {a.duration_s:g} s flights ({ticks} ticks), {rec}, CPU us per UAV-tick "
          f"(median of {a.repeats}); UAVs per core at 50 Hz = 20000 us / cost; the fleet's "
          "wall per tick and its UAVs' sensor -> actuator p50")
    print(f"{'links':>5} {'N_c':>3} {'UAVs':>5} {'cloud us':>9} {'relay us':>9} {'uav us':>8} "
          f"{'cloud UAVs/core':>16} {'wall us/tick':>13} {'p50 us':>8}")
    for nc in a.nc:
        for n in a.sizes:
            runs: dict[str, list[dict]] = {m: [] for m in a.links}
            for _ in range(a.repeats):          # interleaved: the hour's noise hits both
                for m in a.links:
                    runs[m].append(fly(n, "lockstep", a.duration_s, nc, links=m,
                                       record=a.record))
            for m in a.links:
                us = {k: statistics.median(r["cpu"][k] * 1e6 / (n * ticks) for r in runs[m])
                      for k in ("cloud", "relay", "uav")}
                table.setdefault((m, nc), {})[n] = us
                wall = statistics.median(r["wall"] for r in runs[m]) / ticks * 1e6
                p50 = statistics.median(r["p50"] for r in runs[m])
                print(f"{m:>5} {nc:>3} {n:>5} {us['cloud']:>9.0f} {us['relay']:>9.0f} "
                      f"{us['uav']:>8.0f} {20000 / us['cloud']:>16.0f} {wall:>13.0f} "
                      f"{p50:>8.0f}", flush=True)
    if a.realtime:
        print(f"\nreal time, {a.duration_s:g} s, lossless, relay + Cloud + one UAV emulator on "
              "this host: late ticks (deadline misses the relay did not cause)")
        for n in a.realtime:
            late: dict[str, list[float]] = {m: [] for m in a.links}
            for _ in range(a.repeats):
                for m in a.links:
                    agg = fly(n, "realtime", a.duration_s, a.nc[0], links=m,
                              record=a.record)["fleet"]["aggregate"]
                    late[m].append(agg["late"] / max(agg["ticks"], 1))
            print(f"  {n:>4} UAVs: " + ", ".join(
                f"{statistics.median(v):6.1%} late ({m})" for m, v in late.items()),
                flush=True)
    if a.plot:
        plot(table, a.plot)
        print(f"\nplot: {a.plot}")
    return 0


def against(a: argparse.Namespace, other: str) -> int:
    """Each size's lockstep fleet flown ``--repeats`` times by this checkout and by
    ``other``'s interpreter, alternately (the order turned every other round): this one's
    over the other's, paired by round, for the wall per tick, the UAVs' sensor -> actuator
    p50 and each process's CPU, with the median's 95 % interval (bench.common.median_ci)."""
    from bench.common import abba, paired

    rec = "recording on" if a.record else "no recording"
    for nc in a.nc:
        for n in a.sizes:
            runs: dict[str, list[dict]] = {"this": [], "other": []}
            for i in range(a.repeats):
                for name, py in abba([("this", sys.executable), ("other", other)], i):
                    runs[name].append(fly(n, "lockstep", a.duration_s, nc, links=a.links[0],
                                          record=a.record, python=py))
                print(f"  {n} UAVs, round {i + 1}/{a.repeats}", file=sys.stderr, flush=True)
            print(f"{n} UAVs, N_c = {nc}, {a.links[0]}, {rec}, {a.duration_s:g} s lockstep, "
                  f"this checkout over {a.against} (median of {a.repeats} paired ratios, "
                  "95 % interval, rounds where this one was lower):")
            keys = [("wall per tick", lambda r: r["wall"]), ("sensor -> actuator p50",
                                                            lambda r: r["p50"])]
            keys += [(f"{k} CPU", lambda r, k=k: r["cpu"][k]) for k in ("cloud", "relay", "uav")]
            for what, get in keys:       # a fleet with no latency (NaN) is left out
                p = paired([get(r) for r in runs["this"]], [get(r) for r in runs["other"]])
                if p is None:
                    print(f"  {what:>24}: none measured")
                    continue
                mid, lo, hi, lower, _ = p
                print(f"  {what:>24}: {mid:.3f} ({lo:.3f} to {hi:.3f}; lower in {lower})",
                      flush=True)
    return 0


def plot(table: dict[tuple[str, int], dict[int, dict[str, float]]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    procs = ("cloud", "relay", "uav")
    fig, axes = plt.subplots(1, len(procs), figsize=(11, 3.8), sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, proc in zip(axes, procs, strict=True):    # small multiples: one per process
        for i, ((links, nc), rows) in enumerate(sorted(table.items())):
            ns = sorted(rows)
            ax.plot(ns, [rows[n][proc] for n in ns], "-o" if links == "trunk" else "--s",
                    color=colours[i % len(colours)], label=f"{links}, N_c = {nc}")
        if proc == "cloud":
            ax.axhline(40, color="k", lw=0.8)
            ax.text(1, 44, "goal: 40 us", fontsize=8)
        ax.set_xscale("log")
        ax.set_title(proc)
        ax.set_xlabel("UAVs in the process (lockstep)")
    axes[0].set_ylabel("CPU per UAV-tick [us]")
    axes[0].legend(fontsize=7)
    fig.suptitle("cloudwing fleet: CPU per UAV-tick of each process")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
