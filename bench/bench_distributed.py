"""Distributed runs over Zenoh on loopback (issue #4).

1. Lockstep real-time factor: a 60 s flight (paper, 30 % Bernoulli) as three processes,
   flight-loop wall time measured by the UAV.  Goal >= 20x.
2. Real time: sensor -> actuator latency (UAV clock, through relay, Cloud, relay) p50/p99
   and missed actuation deadlines at 0 % loss.  Goals p99 <= 3 ms, misses <= 0.1 %.
Run: ``python -m bench.bench_distributed [--realtime-s 30] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from deploy.launch.stack import fly_stack


def one(argv: list[str], timing: str) -> dict:
    with tempfile.TemporaryDirectory() as d:
        st, _ = fly_stack(argv, timing, Path(d), timeout_s=600)
        assert st.uav is not None
        res = st.uav.result()
        if res is None:
            raise RuntimeError((Path(d) / "uav.log").read_text()[-2000:])
        return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--realtime-s", type=float, default=30.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    walls = [one(["--loss-rate", "0.3", "--duration-s", "60"], "lockstep")["wall_s"]
             for _ in range(a.repeats)]
    w = statistics.median(walls)
    print(f"lockstep over Zenoh, 60 s flight, 30 % loss: median {w:.2f} s wall over "
          f"{a.repeats} runs = {60.0 / w:.1f}x real time (goal >= 20x)")
    r = one(["--loss-rate", "0", "--duration-s", str(a.realtime_s)], "realtime")
    print(f"real time, {a.realtime_s:g} s at 0 % loss: sensor->actuator latency p50 "
          f"{r['latency_sensor_to_actuator_us_p50'] / 1e3:.2f} ms, p99 "
          f"{r['latency_sensor_to_actuator_us_p99'] / 1e3:.2f} ms (goal p99 <= 3 ms); "
          f"missed deadlines {r['deadline_misses']} of {r['ticks']} "
          f"({r['deadline_miss_rate']:.2%}, goal <= 0.1 %); overruns {r['overruns']}")


if __name__ == "__main__":
    main()
