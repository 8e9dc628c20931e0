"""``cloudwing report``: metrics and plots of a recorded flight.

The metrics are computed exactly as ``cloudwing sim`` computes them (``common.metrics``),
so a lockstep run's report equals the in-process flight's ``--json`` (tested).  Beyond
them: the distribution of consecutive drops per channel (N_cpd of eq. (10)) with the
buffer length it implies, packet counts per hop, deadline misses and latencies.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from cloudwing.common.errors import CloudwingError
from cloudwing.common.metrics import flight_metrics, rmse_note, run_lengths, tracking_metrics
from cloudwing.common.packets import DecodeError, SensorPacket, parse
from cloudwing.deploy.runs.flightlog import FlightLog, load


def ticks_of(log: FlightLog) -> np.ndarray:
    for topic in ("/uav/truth", "/cloud/estimate"):
        t = sorted(log.by_tick(topic))
        if t:
            return np.array(t)
    return np.zeros(0, dtype=int)


def _count_decoded(items: list[tuple[int, bytes]], cls: type) -> int:
    n = 0
    for _, data in items:
        try:
            n += isinstance(parse(data)[0], cls)
        except DecodeError:
            pass
    return n


def compute(log: FlightLog) -> dict[str, Any]:
    sc = log.scenario
    ticks = ticks_of(log)
    if len(ticks) == 0:
        from cloudwing.common.errors import CloudwingError

        raise CloudwingError(f"{log.source}: no tick was recorded: the flight never started (a "
                             "node stopped, or was stopped, before its first tick); the "
                             "nodes' logs say why")
    T = "/uav/truth"
    h = log.series(T, "h_m", ticks)
    h_ref = log.series(T, "h_ref_m", ticks)
    if np.all(np.isnan(h_ref)):
        h_ref = log.series("/cloud/references", "h_ref_m", ticks)
    theta = log.series(T, "state.theta_rad", ticks)
    phi = log.series(T, "state.phi_rad", ticks)
    va = log.series(T, "airspeed_m_s", ticks)
    mu = log.series("/cloud/estimate", "mu", ticks)
    ack = log.series("/uav/actuators", "ack", ticks)
    args = (sc.flight.airspeed_mps, sc.flight.Ts_s, sc.ticks, sc.stability)
    short = "the recording ends there"
    if log.incomplete:                   # messages missing anywhere: not the flight's end
        short += " and is incomplete (its recorder dropped messages: see incomplete_files)"
    if log.unfinished:
        short += " (a node stopped without ending its recording: see unfinished_files)"
    if np.all(np.isnan(mu)) or np.all(np.isnan(ack)) or np.all(np.isnan(h)):
        m: dict[str, Any] = tracking_metrics(h, h_ref, theta, phi, va, *args, short=short) \
            if not np.all(np.isnan(h)) else {}
    else:
        m = flight_metrics(h, h_ref, theta, phi, va, mu, ack, *args, short=short)
    out: dict[str, Any] = dict(m)
    from cloudwing.cloud_node.design import loss_strategy  # numba: only once files are read

    n_b = loss_strategy(log.cloud).N_B   # the Cloud's own choice (cloud_node.design)
    ncpd: dict[str, Any] = {}
    for name, arr in (("sensor", mu), ("actuator", ack)):
        if np.all(np.isnan(arr)):
            continue
        runs = run_lengths(arr == 0)
        ncpd[name] = {"histogram": {str(k): v for k, v in sorted(Counter(runs).items())},
                      "max": max(runs) if runs else 0}
    worst = ncpd.get("actuator", {}).get("max", 0)
    out["consecutive_drops"] = ncpd
    out["buffer_length_in_use"] = n_b
    out["buffer_length_implied"] = worst      # eq. (10): N_B = N_cpd <= Np
    out["buffer_covers_worst_run"] = bool(worst <= n_b)
    on_time = log.series("/uav/actuators", "on_time", ticks)
    if not np.all(np.isnan(on_time)):
        late = set(ticks[on_time == 0].tolist())
        out["control_not_on_time"] = len(late)
        decided = [d for d in log.signals.get("/relay/decisions", [])
                   if d["channel"] == "control"]
        # control_not_on_time is the UAV's deadline_misses (lost or late); of them,
        # uav_control_late are those the relay delivered, too late
        if decided:
            lost = {d["tick"] for d in decided if d["outcome"] in ("dropped", "corrupted")}
            out["uav_control_late"] = len(late - lost)
    lat = log.series("/uav/actuators", "latency_us", ticks)
    lat = lat[np.isfinite(lat)]
    if len(lat):
        out["latency_sensor_to_actuator_us_p50"] = float(np.percentile(lat, 50))
        out["latency_sensor_to_actuator_us_p99"] = float(np.percentile(lat, 99))
    solve = log.series("/cloud/mpc", "solve_us", ticks)
    solve = solve[np.isfinite(solve)]
    if len(solve):
        out["cloud_on_sensor_us_p50"] = float(np.percentile(solve, 50))
        out["cloud_on_sensor_us_p99"] = float(np.percentile(solve, 99))
    relay: dict[str, Counter] = {}
    for d in log.signals.get("/relay/decisions", []):
        relay.setdefault(d["channel"], Counter())[d["outcome"]] += 1
    out["relay_decisions"] = {c: dict(v) for c, v in relay.items()}
    out["packets"] = {
        "uav_sent_sensor": len(log.raw.get("/uav/tx/sensors", [])),
        "cloud_received_sensor": _count_decoded(log.raw.get("/cloud/rx/sensors", []),
                                                SensorPacket),
        "cloud_sent_control": len(log.raw.get("/cloud/tx/control", [])),
        "uav_received_control_bytes": len(log.raw.get("/uav/rx/control", [])),
    }
    # every arrival at each node, by bucket, as the nodes counted it (MCAP metadata)
    out["received"] = {node: json.loads(m["json"]) for node in ("uav", "cloud", "relay")
                       if (m := log.meta.get(f"received_{node}"))}
    out["reconfigurations"] = log.signals.get("/cloud/reconfig", [])   # cloud set (#10)
    out["truncated_files"] = log.truncated
    out["incomplete_files"] = log.incomplete
    out["unfinished_files"] = log.unfinished
    if log.incomplete and out.get("stable") is False and "incomplete" not in str(
            out.get("unstable_reason")):      # judged on the gaps of the dropped messages
        out["unstable_reason"] = (f"{out.get('unstable_reason')} (the recording is "
                                  "incomplete: its recorder dropped messages)")
    out["scenario"] = sc.name
    out["controller"] = log.cloud.controller
    out["seed"] = int(log.run.get("seed", sc.network.seed))
    out["timing"] = log.run.get("timing", "")
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def run_fleet(args: argparse.Namespace, members: list[Path]) -> int:
    """A fleet run: every UAV's metrics from its own directory, and the fleet's."""
    if not members:
        raise CloudwingError(f"{args.target}: a fleet run without recordings (flown with "
                             "--no-record?); its fleet.json and fleet.csv are all there is")
    rows = []
    for d in members:
        m = compute(load(d))
        rows.append({"uav_id": d.name, **{k: m.get(k) for k in (
            "seed", "rmse_altitude_m", "stable", "failure_class", "actuator_drop_rate",
            "sensor_drop_rate", "uav_control_late", "ticks")},
            "reconfigurations": m.get("reconfigurations", [])})
    if args.json:
        print(json.dumps({"fleet": rows}))
        return 0
    print(f"report of the fleet run {args.target} ({len(rows)} UAVs; `cloudwing report "
          f"{Path(args.target) / rows[0]['uav_id']}` for one UAV's plots)")
    print(f"  {'UAV':<8} {'RMSE m':>7} {'stable':>6} {'ctl drop':>8} {'sen drop':>8} "
          f"{'late':>5} {'ticks':>6}  reconfigured")
    for r in rows:
        rc = "; ".join(f"tick {c['tick']}: " + ", ".join(f"{a}={b}" for a, b in
                                                         c["set"].items())
                       for c in r["reconfigurations"])
        print(f"  {r['uav_id']:<8} {_fmt(r['rmse_altitude_m']):>7} {_fmt(r['stable']):>6} "
              f"{_fmt(r['actuator_drop_rate']):>8} {_fmt(r['sensor_drop_rate']):>8} "
              f"{_fmt(r['uav_control_late']):>5} {_fmt(r['ticks']):>6}  {rc}")
    rmse = [r["rmse_altitude_m"] for r in rows if r["rmse_altitude_m"] is not None]
    print(f"  fleet: {sum(1 for r in rows if r['stable'])}/{len(rows)} stable, RMSE median "
          f"{_fmt(float(np.median(rmse)) if rmse else None)} m")
    return 0


def run(args: argparse.Namespace) -> int:
    from cloudwing.deploy.runs.rundir import fleet_members

    members = fleet_members(args.target)
    if members is not None:
        return run_fleet(args, members)
    log = load(args.target)
    m = compute(log)
    src = Path(args.target)
    out_dir = Path(args.out) if args.out else (src if src.is_dir() else src.parent) / "report"
    if not args.no_plots:
        from cloudwing.deploy.runs.plots import plots

        m["plots"] = [str(p) for p in plots(log, out_dir, ticks_of(log))]
    if args.json:
        print(json.dumps(m))
        return 0
    print(f"report of {args.target} ({', '.join(f.name for f in log.files)})")
    for k in ("scenario", "controller", "seed", "timing", "rmse_altitude_m",
              "max_abs_altitude_error_m", "stable", "unstable_reason", "failure_class",
              "failure_tick", "rmse_ticks", "reference_steps", "sensor_drop_rate",
              "actuator_drop_rate",
              "max_consecutive_drops_sensor",
              "max_consecutive_drops_actuator", "buffer_length_in_use",
              "buffer_length_implied", "control_not_on_time", "uav_control_late",
              "latency_sensor_to_actuator_us_p50", "latency_sensor_to_actuator_us_p99",
              "cloud_on_sensor_us_p50", "ticks"):
        if k in m:
            print(f"  {k:<36} {_fmt(m[k])}"
                  + (rmse_note(m) if k == "rmse_altitude_m" else ""))
    for name, d in m["consecutive_drops"].items():
        print(f"  consecutive {name} drops (length: count) {d['histogram']}")
    print(f"  packets {m['packets']}")
    print(f"  relay decisions {m['relay_decisions']}")
    for node, buckets in m["received"].items():
        print(f"  received at the {node} (every arrival, by bucket) {buckets}")
    for r in m.get("reconfigurations", []):
        print(f"  reconfigured from tick {r['tick']}: "
              + ", ".join(f"{a}={b}" for a, b in r["set"].items()))
    if "plots" in m:
        print(f"  plots in {out_dir}/: {', '.join(Path(p).name for p in m['plots'])}")
    return 0
