"""``cloudwing cloud``: the Cloud's control stack as its own process, over Zenoh.

Event-driven by sensor packets.  Tick k: wait for the sensor outcome (the packet, the
relay's notice in lockstep, or the deadline in real time: then mu = 0) -> on_sensor ->
publish P(k) -> wait for the ACK outcome -> on_ack (Bc, then the KFLN prediction).
The Cloud starts at the tick of the first sensor packet it sees, so a Cloud started
mid-flight (after a crash) picks the flight up.  When the UAV's liveliness token goes,
it says so and stops publishing until sensor packets come back.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from cloud_node import telemetry
from cloud_node.cloud import Cloud
from common.airframe import load_named_airframe
from common.measurement import N_MEASUREMENTS
from common.metrics import drop_metrics
from common.packets import (
    AckPacket,
    ControlPacket,
    DecodeError,
    RelayNotice,
    SensorPacket,
    decode,
    encode,
)
from common.recorder import Recorder
from common.scenario import Scenario
from common.tick_inbox import TickInbox
from common.transport import StopFlag, ZenohNode, ZenohOptions, rx_key, tx_key


@dataclass(frozen=True)
class CloudNodeSettings:
    uav_id: str = "uav1"
    timing: str = "realtime"
    sensor_deadline: float = 0.25     # real time: fraction of Ts after the expected arrival
    ack_deadline: float = 0.9         # real time: fraction of Ts after the expected arrival
    stall_timeout_s: float = 2.0      # lockstep
    max_ticks: int | None = None      # stop after this many ticks (default: run until stopped)
    quiet: bool = False


def _say(quiet: bool, msg: str) -> None:
    if not quiet:
        print(f"[cloud] {msg}", file=sys.stderr, flush=True)


def run(sc: Scenario, zopts: ZenohOptions, s: CloudNodeSettings,
        stop: StopFlag | None = None, rec: Recorder | None = None) -> dict[str, Any]:
    stop = stop or StopFlag()
    af = load_named_airframe(sc.flight.airframe)
    Ts_ns = int(round(sc.flight.Ts_s * 1e9))
    lockstep = s.timing == "lockstep"
    box = {"sensor": TickInbox(), "ack": TickInbox(), "reset": False}
    errors: dict[str, int] = {}
    counts = {"sensor_received": 0, "sensor_deadline_misses": 0, "ack_deadline_misses": 0,
              "stalls": 0, "published": 0, "restarts": 0, "late_sensor": 0}
    mu_log: list[int] = []
    one_way_us: list[float] = []
    step_us: list[float] = []
    base = [None]  # monotonic ns of tick 0's expected arrival (min over arrivals)
    node = ZenohNode("cloud", s.uav_id, zopts).open()
    t_log = [0]

    def pump(item: Any) -> None:
        if rec is not None and item.tag in ("sensor", "ack"):
            rec.write("/cloud/rx/sensors" if item.tag == "sensor" else "/cloud/rx/ack",
                      t_log[0] if lockstep else item.t_wall_ns, item.data)
        if item.tag == "alive":
            node_name, up = item.data
            if node_name == "uav":
                _say(s.quiet, "UAV is back" if up else "UAV gone: no more control packets")
                if not up:
                    box["reset"] = True
            return
        try:
            msg = decode(item.data)
        except DecodeError as exc:
            errors[exc.reason] = errors.get(exc.reason, 0) + 1
            return
        if msg.uav_id != s.uav_id:
            errors["other_uav"] = errors.get("other_uav", 0) + 1
            return
        if isinstance(msg, SensorPacket) and item.tag == "sensor":
            counts["sensor_received"] += 1
            if not lockstep:
                one_way_us.append((item.t_wall_ns - msg.t_ns) / 1e3)
                b = item.t_mono_ns - msg.tick * Ts_ns
                base[0] = b if base[0] is None or b < base[0] else base[0]
            box["sensor"].add_packet(msg.tick, msg)
        elif isinstance(msg, AckPacket) and item.tag == "ack":
            box["ack"].add_packet(msg.tick, msg)
        elif isinstance(msg, RelayNotice) and msg.channel in ("sensor", "ack"):
            box[msg.channel].add_notice(msg.tick, msg.reason)
        else:
            errors["unexpected"] = errors.get("unexpected", 0) + 1

    def wait(inbox: TickInbox, k: int, frac: float, miss_key: str) -> None:
        if lockstep:
            deadline = time.monotonic_ns() + int(s.stall_timeout_s * 1e9)
        else:
            deadline = (base[0] or time.monotonic_ns()) + k * Ts_ns + int(frac * Ts_ns)
        while not inbox.resolved(k) and not stop.set:
            if lockstep and not node.alive["uav"]:
                return
            left = deadline - time.monotonic_ns()
            if left <= 0:
                counts["stalls" if lockstep else miss_key] += 1
                return
            item = node.get(left / 1e9)
            if item is not None:
                pump(item)

    cloud: Cloud | None = None
    fresh: Cloud | None = Cloud(af, sc)     # built before going live: LQ design takes a while
    warm = Cloud(af, sc)                     # load every compiled kernel before tick 0
    warm.on_sensor(0, np.zeros(N_MEASUREMENTS))
    warm.on_ack(0, 0)
    k = 0
    ticks_done = 0
    try:
        pub = node.publisher(tx_key(s.uav_id, "control"))
        node.subscribe(rx_key(s.uav_id, "sensor"), "sensor")
        node.subscribe(rx_key(s.uav_id, "ack"), "ack")
        node.watch_alive(("uav", "relay"))
        node.declare_alive()
        _say(s.quiet, f"{s.uav_id}: {s.timing}, controller {sc.controller}; waiting for sensors")
        while not stop.set:
            if s.max_ticks is not None and ticks_done >= s.max_ticks:
                break
            if box["reset"]:
                # the UAV went away: the next sensor packet starts a fresh Cloud state
                box.update(sensor=TickInbox(), ack=TickInbox(), reset=False)
                base[0] = None
                if cloud is not None:
                    counts["restarts"] += 1
                cloud = None
            sensors, acks = box["sensor"], box["ack"]
            if cloud is None:
                item = node.get(0.2)
                if item is not None:
                    pump(item)
                seen = [*sensors.packets, *sensors.notices]   # a lockstep notice counts too
                if seen and not box["reset"]:
                    k = min(seen)
                    cloud = fresh if fresh is not None else Cloud(af, sc)
                    fresh = None
                    _say(s.quiet, f"flying from tick {k}")
                continue
            wait(sensors, k, s.sensor_deadline, "sensor_deadline_misses")
            if stop.set:
                break
            if lockstep and not node.alive["uav"] and not sensors.resolved(k):
                item = node.get(0.2)          # UAV gone: wait for it without publishing
                if item is not None:
                    pump(item)
                continue
            t_log[0] = k * Ts_ns
            pkt = sensors.take(k)
            counts["late_sensor"] += len(sensors.stale)
            sensors.stale.clear()
            t0 = time.perf_counter()
            seq = (cloud.on_sensor(k, None) if pkt is None
                   else cloud.on_sensor(k, pkt.y_array, pkt.ba_report))
            t1 = time.perf_counter()
            mu_log.append(0 if pkt is None else 1)
            behind = sensors.newest > k + 1        # catching up after an outage: do not send
            t_ns = k * Ts_ns if lockstep else time.time_ns()
            if node.alive["uav"] and not behind:
                raw = encode(ControlPacket.from_array(s.uav_id, k, t_ns, Ts_ns, seq))
                pub.put(raw)
                counts["published"] += 1
                if rec is not None:
                    rec.write("/cloud/tx/control", t_ns, raw)
            if rec is not None:
                rec.write("/cloud/estimate", t_ns, telemetry.estimate(k, cloud))
                rec.write("/cloud/references", t_ns, telemetry.references(k, cloud))
                rec.write("/cloud/mpc", t_ns, telemetry.mpc(k, cloud, seq, (t1 - t0) * 1e6))
            if behind or not node.alive["uav"]:
                ack = acks.take(k)
            else:
                wait(acks, k, s.ack_deadline, "ack_deadline_misses")
                ack = acks.take(k)
            acks.stale.clear()
            t2 = time.perf_counter()
            acked_tick = ack.acked_tick if ack is not None else -1
            cloud.on_ack(k, acked_tick)
            step_us.append((t1 - t0 + time.perf_counter() - t2) * 1e6)
            if rec is not None:
                rec.write("/cloud/bc", t_ns, telemetry.bc(k, cloud, acked_tick))
            k += 1
            ticks_done += 1
    finally:
        node.close()
    summary: dict[str, Any] = {"node": "cloud", "uav_id": s.uav_id, "timing": s.timing,
                               "ticks": len(mu_log), **counts, "decode_errors": errors}
    summary.update(drop_metrics("sensor", np.array(mu_log)))
    summary["sensor_deadline_miss_rate"] = counts["sensor_deadline_misses"] / max(len(mu_log), 1)
    if one_way_us:
        summary["latency_sensor_one_way_us_p50"] = float(np.percentile(one_way_us, 50))
        summary["latency_sensor_one_way_us_p99"] = float(np.percentile(one_way_us, 99))
    if step_us:
        summary["cloud_step_us_p50"] = float(np.percentile(step_us, 50))
        summary["cloud_step_us_p99"] = float(np.percentile(step_us, 99))
    return summary
