"""Plant steps per second: one Ts step = actuators + 6-DOF RK4 + a sensor sample.

Goal (issue #2): >= 30 000 steps/s on one core, i.e. a 60 s flight's plant in <= 0.1 s.
Run: ``python -m bench.bench_plant`` (add ``--interpreted`` to time the same kernel
with numba disabled, i.e. plain scalar Python).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

from bench.common import median_rate


def measure(steps: int, substeps: int) -> float:
    from cloudwing.common.airframe import load_airframe
    from cloudwing.common.scenario import FlightSettings
    from cloudwing.common.trim import solve_trim
    from cloudwing.uav_node.plant import Plant
    from cloudwing.uav_node.sensors import Sensors

    f = FlightSettings()             # the scenario defaults: 17 m/s, 100 m, Ts = 0.02 s
    af = load_airframe()
    trim = solve_trim(af, airspeed_m_s=f.airspeed_mps, altitude_m=f.trim_altitude_m,
                      gamma_rad=f.gamma_rad)
    plant = Plant.build(af, Ts_s=f.Ts_s, substeps=substeps)
    sensors = Sensors(None, seed=0)
    cmd = trim.surfaces.copy()
    x0 = plant.initial_state(trim)
    plant.step(x0, cmd)  # compile / load the cache outside the timing

    def flight() -> int:
        x = x0
        for _ in range(steps):
            x = plant.step(x, cmd)
            sensors.sample(x)
        return steps

    rate, _ = median_rate(flight)
    return rate


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--substeps", type=int, default=2)
    ap.add_argument("--interpreted", action="store_true",
                    help="also time the kernel with NUMBA_DISABLE_JIT=1 (scalar Python)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(f"{measure(300, a.substeps):.1f}")
        return
    rate = measure(3000, a.substeps)
    print(f"plant+sensors, RK4 x{a.substeps} per Ts, numba: median {rate:,.0f} steps/s "
          f"(goal 30,000); 60 s flight (3000 steps) in {3000 / rate * 1e3:.1f} ms")
    if a.interpreted:
        env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
        out = subprocess.run([sys.executable, "-m", "bench.bench_plant", "--child",
                              "--substeps", str(a.substeps)], env=env, capture_output=True,
                             text=True, check=True)
        slow = float(out.stdout.strip())
        print(f"same kernel interpreted (scalar Python, no numba): median {slow:,.0f} steps/s; "
              f"numba is {rate / slow:.0f}x faster")


if __name__ == "__main__":
    main()
