"""``cloudwing replay``: put a recorded flight back on Zenoh, or re-run its Cloud.

Republishing: every recorded packet channel goes to the Zenoh key it travelled on, with
its recorded timing scaled by ``--speed`` (lockstep recordings carry virtual time k*Ts,
so they replay at real-time pace), so a live tool or a new Cloud can subscribe as if the
flight were happening.

``--rerun-cloud``: the recorded sensor packets, in the recorded mu pattern, and the
recorded ACKs are fed to a fresh Cloud in process (optionally with ``--set`` changes);
its control sequences are compared with the recorded ones, tick by tick.  An unchanged
controller reproduces them exactly: a regression tool for controller changes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from cloudwing.common.airframe import load_named_airframe
from cloudwing.common.channels import INPUTS
from cloudwing.common.errors import CloudwingError
from cloudwing.common.packets import DecodeError, SensorPacket, parse
from cloudwing.common.settings import merge
from cloudwing.deploy.runs.flightlog import FlightLog, load

SENT = ("/uav/tx/sensors", "/uav/tx/ack", "/cloud/tx/control", "/relay/out/sensor",
        "/relay/out/control", "/relay/out/ack")


def rerun_cloud(log: FlightLog, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    sc = log.cloud                      # the Cloud's own, if the UAV flew another
    if overrides:
        from cloudwing.common.scenario import Scenario, scenario_table
        from cloudwing.common.settings import build

        sc = build(Scenario, merge(scenario_table(sc), overrides), "--set")
    est = log.by_tick("/cloud/estimate")
    mpc = log.by_tick("/cloud/mpc")
    bc = log.by_tick("/cloud/bc")
    if not est or not mpc:
        has_cloud = any(f.name.startswith("cloud") for f in log.files)
        raise CloudwingError(
            f"{log.source}: no Cloud tick "
            "recorded (/cloud/estimate, /cloud/mpc): "
            + ("the Cloud never flew a tick (the flight stopped before it began)" if has_cloud
               else "give the run directory or the Cloud's file"))
    packets: dict[int, SensorPacket] = {}
    for _, data in log.raw.get("/cloud/rx/sensors", []):
        try:
            msg, _ = parse(data)   # one's own recording: read, not verified
        except DecodeError:
            continue
        if isinstance(msg, SensorPacket):
            packets.setdefault(msg.tick, msg)
    from cloudwing.cloud_node.cloud import Cloud  # numba: only once files are read
    from cloudwing.cloud_node.design import design

    cloud = Cloud(design(load_named_airframe(sc.flight.airframe), sc), sc,
                  log.run.get("uav_id", "uav1"))
    ticks = sorted(mpc)
    diffs: list[dict[str, Any]] = []
    worst = 0.0
    for k in ticks:
        mu = est.get(k, {}).get("mu", 0)
        pkt = packets.get(k) if mu else None
        if mu and pkt is None:
            raise CloudwingError(f"tick {k}: mu = 1 recorded but its sensor packet is missing")
        seq = cloud.on_sensor(k, pkt).seq
        rec = _sequence(mpc[k]["sequence"])
        d = float(np.max(np.abs(seq - rec))) if seq.shape == rec.shape else float("inf")
        if d > 0.0:
            diffs.append({"tick": k, "max_abs_diff": d})
        worst = max(worst, d)
        cloud.on_ack(k, bc.get(k, {}).get("acked_tick", -1))
    return {"ticks": len(ticks), "first_tick": ticks[0], "last_tick": ticks[-1],
            "identical": not diffs, "differing_ticks": len(diffs),
            "first_differing_tick": diffs[0]["tick"] if diffs else None,
            "max_abs_diff": worst, "differences": diffs}


def _sequence(seq: dict[str, list[float]] | list[list[float]]) -> np.ndarray:
    """A recorded P(k), (N_B, 4): one column per input (recordings since the Foxglove check
    of issue #13), or rows of four (earlier ones)."""
    if isinstance(seq, dict):
        return np.array([seq[n] for n in INPUTS]).T
    return np.array(seq)


def republish(log: FlightLog, args: argparse.Namespace) -> int:
    topics = args.topics or [t for t in SENT if t in log.raw]
    unknown = [t for t in topics if t not in log.raw]
    if unknown:
        raise CloudwingError(f"not in the recording: {unknown} (recorded packet channels: "
                             f"{sorted(log.raw)})")
    if not args.speed > 0:
        raise CloudwingError(f"--speed must be > 0, got {args.speed}")
    events = sorted((t_ns, topic, data) for topic in topics for t_ns, data in log.raw[topic])
    if not events:
        raise CloudwingError("nothing to replay")
    uav_id = args.uav_id or log.run.get("uav_id", "uav1")
    sessions = _sessions(args, uav_id, [log.keys[t] for t in topics])
    try:
        pubs = {}
        for topic in topics:
            key = log.keys[topic]
            if args.uav_id:
                parts = key.split("/")
                parts[1] = args.uav_id
                key = "/".join(parts)
            pubs[topic] = (sessions.get(_writer(key)) or sessions[""]).publisher(key)
        time.sleep(0.5)            # let subscribers match before the first packet
        t0_rec, t0 = events[0][0], time.monotonic()
        span = (events[-1][0] - t0_rec) / 1e9 / args.speed
        print(f"replaying {len(events)} packets on {len(topics)} keys over {span:.1f} s "
              f"(x{args.speed:g})", file=sys.stderr)
        for i, (t_ns, topic, data) in enumerate(events):
            due = t0 + (t_ns - t0_rec) / 1e9 / args.speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pubs[topic].put(data)
            if i % 2000 == 0 and i:
                print(f"  {i} / {len(events)}", file=sys.stderr)
    finally:
        for node in sessions.values():
            node.close()
    print(json.dumps({"replayed": len(events), "topics": topics}))
    return 0


def _writer(key: str) -> str:
    """The node that writes a Zenoh key (and whose certificate may): the UAV or the Cloud
    its own tx keys, the relay every rx key (``common/transport.py``'s layout)."""
    _root, _uav, node, direction, *_ = key.split("/")
    return node if direction == "tx" else "relay"


def _sessions(args: argparse.Namespace, uav_id: str, keys: list[str]) -> dict[str, Any]:
    """One plain session, or with --keys one TLS session per writer, each with that
    node's certificate: the router's access control lets a certificate write only its
    own node's keys, so a replay into a secure router needs all of them."""
    from cloudwing.common.pki import TlsFiles
    from cloudwing.common.transport import ZenohNode, zenoh_options

    if args.insecure or args.no_tls:
        return {"": ZenohNode("replay", uav_id,
                              replace(zenoh_options(args), block_puts=True)).open()}
    if not args.keys:
        raise CloudwingError("replay: --keys DIR is needed to publish into a secure router "
                             "(the certificates of the nodes whose packets are replayed), or "
                             "--insecure / --no-tls for a plain TCP router")
    out = {}
    try:
        for role in dict.fromkeys(_writer(k) for k in keys):
            # a replay loses nothing: its puts block rather than drop
            out[role] = ZenohNode(f"replay-{role}", uav_id, replace(
                zenoh_options(args, TlsFiles.of(args.keys, role)), block_puts=True)).open()
    except BaseException:
        for node in out.values():
            node.close()
        raise
    return out


def run_fleet(args: argparse.Namespace, members: list[Path]) -> int:
    """``replay --rerun-cloud`` of a fleet run: every UAV's Cloud re-run from its own
    recordings; exit 1 if any differs."""
    from cloudwing.common.settings import parse_set

    if not args.rerun_cloud:
        raise CloudwingError(f"{args.target} is a fleet run: republish one UAV's recordings "
                             f"(cloudwing replay {Path(args.target) / 'uav1'}), or re-run "
                             "every UAV's Cloud with --rerun-cloud")
    if not members:
        raise CloudwingError(f"{args.target}: a fleet run without recordings")
    results = {}
    for d in members:
        res = rerun_cloud(load(d), parse_set(args.set) if args.set else None)
        results[d.name] = res
        if not args.json:
            print(f"  {d.name:<8} ticks {res['first_tick']}..{res['last_tick']}: "
                  + ("identical" if res["identical"] else
                     f"{res['differing_ticks']} ticks differ (first {res['first_differing_tick']},"
                     f" max |diff| {res['max_abs_diff']:.3e})"), flush=True)
    same = all(r["identical"] for r in results.values())
    if args.json:
        print(json.dumps({"fleet": results}))
    else:
        print(f"fleet: {sum(r['identical'] for r in results.values())}/{len(results)} UAVs' "
              "Clouds identical")
    return 0 if same else 1


def run(args: argparse.Namespace) -> int:
    from cloudwing.deploy.runs.rundir import fleet_members

    members = fleet_members(args.target)
    if members is not None:
        return run_fleet(args, members)
    log = load(args.target)
    if args.rerun_cloud:
        from cloudwing.common.settings import parse_set

        res = rerun_cloud(log, parse_set(args.set) if args.set else None)
        if args.json:
            print(json.dumps(res))
        else:
            print(f"re-ran the Cloud over ticks {res['first_tick']}..{res['last_tick']} "
                  f"({res['ticks']} ticks)")
            if res["identical"]:
                print("  identical: every control sequence equals the recorded one")
            else:
                print(f"  {res['differing_ticks']} ticks differ; first at tick "
                      f"{res['first_differing_tick']}; max |diff| {res['max_abs_diff']:.3e}")
                for d in res["differences"][:20]:
                    print(f"    tick {d['tick']:6d}  max |diff| {d['max_abs_diff']:.3e}")
        return 0 if res["identical"] else 1
    return republish(log, args)
