"""``cloudwing sim``: one in-process flight, metrics as a table or JSON."""

from __future__ import annotations

import argparse
import json
import sys
import time

from cloudwing.deploy.cli.scenario_args import scenario_from_args


def run(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)      # a mistake is told before the flight's imports (2 s)
    from cloudwing.common.metrics import rmse_note
    from cloudwing.deploy.inprocess import fly
    from cloudwing.deploy.runs.rundir import compression_of

    compression = compression_of(args, bool(args.mcap))
    if not args.json:
        print(f"flying '{sc.name}' with {sc.controller}, {sc.flight.duration_s:g} s, "
              f"seed {sc.network.seed} ...", file=sys.stderr)
    rec = None
    from cloudwing.common.recorder import check_trajectory

    check_trajectory(args.trajectory)              # said before the flight, not after it
    if args.mcap:
        from cloudwing.common.channels import register
        from cloudwing.common.recorder import Recorder
        from cloudwing.deploy.runs.rundir import run_metadata
        from cloudwing.netem.profile import scenario_profile

        origin = time.time_ns()                    # virtual times from the real start
        rec = Recorder(args.mcap, "sim", announce=not args.json, metadata=run_metadata(
            sc, scenario_profile(sc), "sim", "inprocess", sc.network.seed, "uav1", origin),
            time_origin_ns=origin, lossless=True,     # offline: wait rather than drop
            compression=compression)
        register(rec, "all", "uav1")
    try:
        flight = fly(sc, recorder=rec)
    finally:
        if rec is not None:
            rec.close()
    # "stable" is of the aircraft, whoever flew it: say how long the onboard hold did
    m = {**flight.metrics, "safe_mode_ticks": int(sum(flight.record.trimmed()["safe_mode"]))}
    if args.trajectory:
        flight.record.save_npz(args.trajectory)
    if args.json:
        print(json.dumps(m))
        return 0
    over = (f" (over {m['rmse_ticks']} of {m['planned_ticks']} ticks)"
            if m["rmse_ticks"] < m["planned_ticks"] or not m["stable"] else "")
    print(f"  altitude RMSE            {m['rmse_altitude_m']:.3f} m{over}{rmse_note(m)}")
    print(f"  max |altitude error|     {m['max_abs_altitude_error_m']:.3f} m")
    print(f"  stable                   {m['stable']}"
          + (f"  ({m['unstable_reason']}; first failure: {m['failure_class']} at t = "
             f"{m['failure_tick'] * sc.flight.Ts_s:.2f} s)" if m["unstable_reason"] else ""))
    if m["safe_mode_ticks"]:
        print(f"  safe mode (onboard hold) {m['safe_mode_ticks']} of {m['ticks']} ticks: the "
              "Cloud's packets stopped coming, so the UAV flew itself")
    print(f"  sensor drops             {m['sensor_drop_rate']:.1%} "
          f"(longest run {m['max_consecutive_drops_sensor']})")
    print(f"  actuator drops           {m['actuator_drop_rate']:.1%} "
          f"(longest run {m['max_consecutive_drops_actuator']})")
    print(f"  ticks                    {m['ticks']} of {m['planned_ticks']}")
    speed = m["ticks"] * sc.flight.Ts_s / max(m["wall_s"], 1e-9)
    shown = f"{speed:.0f}" if speed >= 10 else f"{speed:.2g}"   # a cold first run: 0.06x
    print(f"  wall time                {m['wall_s']:.3f} s ({shown}x real time)")
    return 0
