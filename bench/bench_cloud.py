"""Cloud step latency and in-process flight speed (issue #3).

Cloud step = KFLN correction + PIDs + MPC (or LQ) + Bc + KFLN prediction, both axes,
timed per tick by the in-process loop itself (its ``cloud_step_us`` column) over a flown
60 s flight with 30 % loss; median and p99 in microseconds, for N_c = 1 (exact box QP)
and N_c = 5 (OSQP).  Then the whole in-process flight's real-time factor.  Goals: p99 <=
200 us; a 60 s flight in <= 0.2 s (>= 300x real time).
Run: ``python -m bench.bench_cloud``.
"""

from __future__ import annotations

import statistics

import numpy as np

from bench.common import percentile

LOSSY = {"network__sensor_loss_rate": 0.3, "network__actuator_loss_rate": 0.3}


def cloud_step_times(overrides: dict) -> list[float]:
    from cloudwing.common.scenario import load_scenario
    from cloudwing.deploy.inprocess import fly

    sc = load_scenario("paper").with_overrides(**LOSSY, **overrides)
    steps = fly(sc, stop_when_diverged=False).record.trimmed()["cloud_step_us"]
    return steps[np.isfinite(steps)].tolist()


def main() -> None:
    from cloudwing.common.scenario import load_scenario
    from cloudwing.deploy.inprocess import fly

    for label, over in (("mpc Nc=1 (exact box QP)", {}),
                        ("mpc Nc=5 (OSQP)", {"mpc__Nc": 5}),
                        ("mpc Nc=1 forced OSQP", {"mpc__solver": "osqp"}),
                        ("lqg-hold", {"controller": "lqg-hold"})):
        cloud_step_times(over)  # warm caches and JIT
        t = cloud_step_times(over)
        print(f"cloud step, {label:<24}: median {statistics.median(t):6.1f} us, "
              f"p99 {percentile(t, 99):6.1f} us  (goal p99 <= 200 us)")
    sc = load_scenario("paper").with_overrides(**LOSSY)
    fly(sc)
    walls = [fly(sc).metrics["wall_s"] for _ in range(7)]
    w = statistics.median(walls)
    print(f"in-process 60 s flight (mpc, 30 % loss): median {w * 1e3:.0f} ms over 7 runs, "
          f"{60.0 / w:.0f}x real time on one core (goal <= 200 ms, >= 300x)")


if __name__ == "__main__":
    main()
