"""Cloud step latency and in-process flight speed (issue #3).

Cloud step = KFLN correction + PIDs + MPC (or LQ) + Bc + KFLN prediction, both axes,
timed per call over a flown 60 s flight with 30 % loss; median and p99 in microseconds,
for N_c = 1 (exact box QP) and N_c = 5 (OSQP).  Then the whole in-process flight's real-
time factor.  Goals: p99 <= 200 us; a 60 s flight in <= 0.2 s (>= 300x real time).
Run: ``python -m bench.bench_cloud``.
"""

from __future__ import annotations

import statistics
import time

from bench.common import percentile


def cloud_step_times(overrides: dict) -> list[float]:
    from common.scenario import load_scenario
    from deploy.inprocess import MemoryLink, build_nodes, scenario_profile

    sc = load_scenario("paper").with_overrides(network__sensor_loss_rate=0.3,
                                               network__actuator_loss_rate=0.3, **overrides)
    uav, cloud = build_nodes(sc, 0)
    link = MemoryLink(scenario_profile(sc), 0, sc.flight.Ts_s)
    times = []
    pc = time.perf_counter
    for k in range(sc.ticks):
        y = uav.sample(k)
        link.send("sensor", k, y)
        got = link.receive("sensor", k)
        t0 = pc()
        seq = cloud.on_sensor(k, got[0][1] if got else None, uav.ba.report)
        t1 = pc()
        link.send("control", k, seq)
        acked = uav.actuate(k, link.receive("control", k))
        t2 = pc()
        cloud.on_ack(k, acked)
        t3 = pc()
        times.append((t1 - t0 + t3 - t2) * 1e6)
        uav.advance()
    return times


def main() -> None:
    from common.scenario import load_scenario
    from deploy.inprocess import fly

    for label, over in (("mpc Nc=1 (exact box QP)", {}),
                        ("mpc Nc=5 (OSQP)", {"mpc__Nc": 5}),
                        ("mpc Nc=1 forced OSQP", {"mpc__solver": "osqp"}),
                        ("lqg-hold", {"controller": "lqg-hold"})):
        cloud_step_times(over)  # warm caches and JIT
        t = cloud_step_times(over)
        print(f"cloud step, {label:<24}: median {statistics.median(t):6.1f} us, "
              f"p99 {percentile(t, 99):6.1f} us  (goal p99 <= 200 us)")
    sc = load_scenario("paper").with_overrides(network__sensor_loss_rate=0.3,
                                               network__actuator_loss_rate=0.3)
    fly(sc)
    walls = [fly(sc).metrics["wall_s"] for _ in range(7)]
    w = statistics.median(walls)
    print(f"in-process 60 s flight (mpc, 30 % loss): median {w * 1e3:.0f} ms over 7 runs, "
          f"{60.0 / w:.0f}x real time on one core (goal <= 200 ms, >= 300x)")


if __name__ == "__main__":
    main()
