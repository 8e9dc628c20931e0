"""Distributed runs over Zenoh on loopback (issues #4, #8 and #9): mutual TLS + access
control + signed packets (the default), signed packets on plain TCP (``--no-tls``) and
neither (``--insecure``), side by side.

1. Lockstep real-time factor: a 60 s flight (paper, 30 % Bernoulli) as three processes,
   flight-loop wall time measured by the UAV.  Goal >= 20x.
2. Real time: sensor -> actuator latency (UAV clock, through relay, Cloud, relay) p50/p99
   and missed actuation deadlines at 0 % loss.  Goals p99 <= 3 ms, misses <= 0.1 %.
The modes alternate, so a drifting machine slows all alike; medians over ``--repeats``
and their ratios (TLS + ACL against plain TCP is the cost of #9, plain TCP against
insecure the cost of #8's signatures).  ``tls-fifo`` is ``tls`` with every node's threads in
SCHED_FIFO (``--rt-priority 10``, issue #13), which needs root or CAP_SYS_NICE.
Run: ``python -m bench.bench_distributed [--realtime-s 30] [--repeats 3] [--no-record]
[--modes tls tcp insecure tls-fifo]``.
"""

from __future__ import annotations

import argparse
import statistics

from bench.common import fly_nodes

MODES = {"tls": [], "tcp": ["--no-tls"], "insecure": ["--insecure"],
         # TLS with every node's threads in SCHED_FIFO (--rt-priority; root or CAP_SYS_NICE)
         "tls-fifo": ["--rt-priority", "10"]}
DEFAULT_MODES = ["tls", "tcp", "insecure"]


def one(argv: list[str], timing: str) -> dict:
    out = fly_nodes(argv, timing)
    if "--rt-priority" in argv:       # a refused priority would compare normal with normal
        want = f"fifo {argv[argv.index('--rt-priority') + 1]}"
        got = {n: out[n].get("scheduling") for n in ("uav", "cloud", "relay")}
        if set(got.values()) != {want}:
            raise SystemExit(f"tls-fifo: the nodes ran {got}, not {want!r} (SCHED_FIFO needs "
                             "root or CAP_SYS_NICE)")
    return out["uav"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--realtime-s", type=float, default=30.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-record", action="store_true", help="no MCAP recording (default on)")
    ap.add_argument("--modes", nargs="+", choices=tuple(MODES), default=DEFAULT_MODES,
                    help="default: tls tcp insecure; tls-fifo is tls with --rt-priority 10")
    a = ap.parse_args(argv)
    rec = ["--no-record"] if a.no_record else []
    modes = {m: MODES[m] for m in a.modes}
    walls: dict[str, list[float]] = {m: [] for m in modes}
    rt: dict[str, list[dict]] = {m: [] for m in modes}
    for _ in range(a.repeats):
        for m, extra in modes.items():
            walls[m].append(one(["--loss-rate", "0.3", "--duration-s", "60", *extra, *rec],
                                "lockstep")["wall_s"])
            rt[m].append(one(["--loss-rate", "0", "--duration-s", str(a.realtime_s), *extra,
                              *rec], "realtime"))
    wall = {m: statistics.median(walls[m]) for m in modes}
    for m in modes:
        print(f"lockstep over Zenoh, 60 s flight, 30 % loss, {m:<8}: median {wall[m]:.2f} s "
              f"wall over {a.repeats} runs = {60.0 / wall[m]:.1f}x real time (goal >= 20x)")
    p50, p99 = {}, {}
    for m in modes:
        r = rt[m]
        p50[m] = statistics.median(x["latency_sensor_to_actuator_us_p50"] for x in r) / 1e3
        p99[m] = statistics.median(x["latency_sensor_to_actuator_us_p99"] for x in r) / 1e3
        miss = sum(x["deadline_misses"] for x in r)
        ticks = sum(x["ticks"] for x in r)
        print(f"real time, {a.realtime_s:g} s at 0 % loss, {m:<8}: sensor->actuator latency "
              f"p50 {p50[m]:.2f} ms, p99 {p99[m]:.2f} ms (medians of {a.repeats}; goal p99 <= "
              f"3 ms); missed deadlines {miss} of {ticks} ({miss / max(ticks, 1):.2%})")
    for a_m, b_m, what in (("tls", "tcp", "TLS + ACL vs plain TCP"),
                           ("tcp", "insecure", "signatures vs none"),
                           ("tls-fifo", "tls", "SCHED_FIFO vs normal scheduling")):
        if a_m in modes and b_m in modes:
            print(f"  {what}: lockstep speed {wall[b_m] / wall[a_m]:.3f} (1 = free), "
                  f"real-time p50 {p50[a_m] / p50[b_m]:.3f}, p99 {p99[a_m] / p99[b_m]:.3f}")
    return 0


if __name__ == "__main__":
    main()
