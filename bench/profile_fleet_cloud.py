"""Where a fleet Cloud's CPU goes, per call, inside the running process (issue #10).

cProfile multiplies the cost of small calls (each of its events reads a clock), so its
shares mislead for a Cloud whose UAV-tick is some 400 small calls.  This flies
``cloudwing fleet --uavs N --uav-procs 1 --emulate --timing lockstep --no-record`` with a
``sitecustomize`` (in a temporary directory on ``PYTHONPATH``, for the Cloud process only)
that times a handful of methods with the main thread's CPU clock, and prints each one's
CPU per call and per UAV-tick, beside the process's whole CPU per UAV-tick.  Then the same
calls in a tight loop in this process (warm caches, nothing else running): the ratio is
what the running fleet's cache misses and core sharing cost.  Nested rows include their
children (``advance`` holds ``flight.on_sensor``, which holds ``cloud.on_sensor`` and
``publish``, which holds ``encode``).

Run: ``python -m bench.profile_fleet_cloud [--uavs 50] [--duration-s 10]``.  It prints;
it never asserts.
"""

from __future__ import annotations

import argparse
import sys
import timeit

from bench.bench_fleet import fly
from bench.common import call_rows, paper_cloud, timed_methods

TIMED = [("cloudwing.cloud_node.node", "CloudFlight", m) for m in
         ("advance", "pump", "on_sensor", "on_ack", "publish")] + [
    ("cloudwing.cloud_node.cloud", "Cloud", "on_sensor"),
    ("cloudwing.cloud_node.cloud", "Cloud", "on_ack"),
    ("cloudwing.common.packets", "Codec", "decode"),
    ("cloudwing.common.packets", "Codec", "encode"),
    ("cloudwing.common.transport", "ZenohNode", "get")]

def in_fleet(uavs: int, duration_s: float) -> tuple[dict[str, list[int]], float]:
    """bench_fleet's lockstep fleet (N_c = 1), its Cloud's methods timed."""
    with timed_methods({"cloud": TIMED}) as timings:
        cpu = fly(uavs, "lockstep", duration_s, 1)["cpu"]["cloud"]
        return timings("cloud"), cpu


def tight_loop() -> dict[str, float]:
    """The codec and the Cloud's two halves alone, µs per call (best of 5)."""
    import numpy as np

    from cloudwing.common.auth import generate
    from cloudwing.common.packets import AckPacket, ControlPacket, SensorPacket

    keys = generate("uav1")
    uav, cloud_codec = keys.codec("uav"), keys.codec("cloud")
    sensor = SensorPacket("uav1", 123, 10**18, tuple(np.linspace(0, 1, 11).tolist()), 122, 1)
    raw = [uav.encode(sensor), uav.encode(AckPacket("uav1", 123, 10**18, 123, 122, 1))]
    ctl = ControlPacket.from_array("uav1", 123, 10**18, 20_000_000, np.full((10, 4), 0.1))
    c = paper_cloud()
    n = 5000

    def per_call(f: object) -> float:
        return min(timeit.repeat(f, number=n, repeat=5)) / n * 1e6   # type: ignore[arg-type]
    k = [0]

    def sense() -> None:
        c.on_sensor(k[0], sensor)

    def ack() -> None:
        c.on_ack(k[0], k[0])
        k[0] += 1
    return {"Codec.decode": (per_call(lambda: cloud_codec.decode(raw[0]))
                             + per_call(lambda: cloud_codec.decode(raw[1]))) / 2,
            "Codec.encode": per_call(lambda: cloud_codec.encode(ctl)),
            "Cloud.on_sensor": per_call(sense), "Cloud.on_ack": per_call(ack)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--uavs", type=int, default=50)
    ap.add_argument("--duration-s", type=float, default=10.0)
    a = ap.parse_args(argv)
    acc, cpu = in_fleet(a.uavs, a.duration_s)
    uav_ticks = a.uavs * int(round(a.duration_s / 0.02))
    alone = tight_loop()
    print(f"one Cloud process, {a.uavs} UAVs, lockstep, {uav_ticks} UAV-ticks: "
          f"{cpu / uav_ticks * 1e6:.0f} us of process CPU per UAV-tick (all threads), "
          f"{acc['main thread'][0] / 1e3 / uav_ticks:.0f} us in the main thread")
    print(f"{'call':22} {'calls/UAV-tick':>14} {'us/call':>8} {'us/UAV-tick':>12} "
          f"{'alone us/call':>14} {'ratio':>6}")
    for label, calls, per, per_unit, solo in call_rows(acc, uav_ticks, alone):
        print(f"{label:22} {calls:14.2f} {per:8.1f} {per_unit:12.1f} "
              + (f"{solo:14.1f} {per / solo:6.1f}" if solo else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
