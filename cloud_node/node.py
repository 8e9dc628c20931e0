"""``cloudwing cloud``: the Cloud's control stack as its own process, over Zenoh.

Event-driven by sensor packets.  Tick k: wait for the sensor outcome (the packet, the
relay's notice in lockstep, or the deadline in real time: then mu = 0) -> ``on_sensor``
-> publish P(k) -> wait for the ACK outcome -> ``on_ack`` (Bc, then the KFLN prediction).
The Cloud starts at the tick of the first sensor packet it sees, so a Cloud started
mid-flight (after a crash) picks the flight up.  When the UAV's liveliness token goes,
it says so and stops publishing until sensor packets come back.  This module is the I/O
around :class:`cloud_node.cloud.Cloud`: the wire, deadlines and records.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from cloud_node import telemetry
from cloud_node.cloud import Cloud
from cloud_node.design import design
from common.airframe import load_named_airframe
from common.measurement import N_MEASUREMENTS
from common.metrics import drop_metrics
from common.packets import (
    AckPacket,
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


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


class CloudNode:
    """The Cloud process of one UAV: a :class:`Cloud` between a Zenoh session and a clock."""

    def __init__(self, sc: Scenario, zopts: ZenohOptions, s: CloudNodeSettings,
                 stop: StopFlag | None = None, rec: Recorder | None = None) -> None:
        self.sc, self.s, self.rec = sc, s, rec
        self.stop = stop or StopFlag()
        self.design = design(load_named_airframe(sc.flight.airframe), sc)  # before going live
        warm = Cloud(self.design, sc, s.uav_id)    # load every compiled kernel before tick 0
        warm.on_sensor(0, SensorPacket(s.uav_id, 0, 0, (0.0,) * N_MEASUREMENTS))
        warm.on_ack(0, 0)
        self.Ts_ns = int(round(sc.flight.Ts_s * 1e9))
        self.lockstep = s.timing == "lockstep"
        self.sensors, self.acks = TickInbox(), TickInbox()
        self.reset = False
        self.errors: dict[str, int] = {}
        self.counts = {"sensor_received": 0, "sensor_deadline_misses": 0,
                       "ack_deadline_misses": 0, "stalls": 0, "published": 0, "restarts": 0,
                       "late_sensor": 0}
        self.mu_log: list[int] = []
        self.one_way_us: list[float] = []
        self.step_us: list[float] = []
        self.base: int | None = None   # monotonic ns of tick 0's expected arrival (min seen)
        self.node = ZenohNode("cloud", s.uav_id, zopts)
        self.t_log = 0

    def say(self, msg: str) -> None:
        if not self.s.quiet:
            print(f"[cloud] {msg}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ the wire
    def pump(self, item: Any) -> None:
        """One arrival: a liveliness change, or a packet decoded into its inbox."""
        if self.rec is not None and item.tag in ("sensor", "ack"):
            self.rec.write("/cloud/rx/sensors" if item.tag == "sensor" else "/cloud/rx/ack",
                           self.t_log if self.lockstep else item.t_wall_ns, item.data)
        if item.tag == "alive":
            node_name, up = item.data
            if node_name == "uav":
                self.say("UAV is back" if up else "UAV gone: no more control packets")
                self.reset = self.reset or not up
            return
        try:
            msg = decode(item.data)
        except DecodeError as exc:
            self.errors[exc.reason] = self.errors.get(exc.reason, 0) + 1
            return
        if msg.uav_id != self.s.uav_id:
            self.errors["other_uav"] = self.errors.get("other_uav", 0) + 1
        elif isinstance(msg, SensorPacket) and item.tag == "sensor":
            self.on_sensor_packet(msg, item)
        elif isinstance(msg, AckPacket) and item.tag == "ack":
            self.acks.add_packet(msg.tick, msg)
        elif isinstance(msg, RelayNotice) and msg.channel in ("sensor", "ack"):
            (self.sensors if msg.channel == "sensor" else self.acks).add_notice(msg.tick,
                                                                               msg.reason)
        else:
            self.errors["unexpected"] = self.errors.get("unexpected", 0) + 1

    def on_sensor_packet(self, msg: SensorPacket, item: Any) -> None:
        self.counts["sensor_received"] += 1
        if not self.lockstep:
            self.one_way_us.append((item.t_wall_ns - msg.t_ns) / 1e3)
            b = item.t_mono_ns - msg.tick * self.Ts_ns
            self.base = b if self.base is None or b < self.base else self.base
        self.sensors.add_packet(msg.tick, msg)

    def wait(self, inbox: TickInbox, k: int, frac: float, miss_key: str) -> None:
        """Until tick k's outcome on ``inbox`` is known or its deadline passes."""
        if self.lockstep:
            deadline = time.monotonic_ns() + int(self.s.stall_timeout_s * 1e9)
        else:
            deadline = (self.base or time.monotonic_ns()) + k * self.Ts_ns + int(
                frac * self.Ts_ns)
        while not inbox.resolved(k) and not self.stop.set:
            if self.lockstep and not self.node.alive["uav"]:
                return
            left = deadline - time.monotonic_ns()
            if left <= 0:
                self.counts["stalls" if self.lockstep else miss_key] += 1
                return
            item = self.node.get(left / 1e9)
            if item is not None:
                self.pump(item)

    def idle(self) -> None:
        item = self.node.get(0.2)
        if item is not None:
            self.pump(item)

    # ------------------------------------------------------------------ one tick
    def first_tick(self) -> int | None:
        """The tick to start flying from, once a sensor packet (or notice) has come."""
        self.idle()
        seen = [*self.sensors.packets, *self.sensors.notices]   # a lockstep notice counts too
        return min(seen) if seen and not self.reset else None

    def tick(self, cloud: Cloud, k: int, pub: Any) -> bool:
        """Fly tick k; False when it must wait (lockstep, the UAV is gone)."""
        s, rec, sensors, acks = self.s, self.rec, self.sensors, self.acks
        self.wait(sensors, k, s.sensor_deadline, "sensor_deadline_misses")
        if self.stop.set:
            return False
        if self.lockstep and not self.node.alive["uav"] and not sensors.resolved(k):
            self.idle()                       # UAV gone: wait for it without publishing
            return False
        self.t_log = k * self.Ts_ns
        pkt = sensors.take(k)
        self.counts["late_sensor"] += len(sensors.stale)
        sensors.stale.clear()
        t0 = time.perf_counter()
        ct = cloud.on_sensor(k, pkt)
        t1 = time.perf_counter()
        self.mu_log.append(ct.mu)
        behind = sensors.newest > k + 1        # catching up after an outage: do not send
        t_ns = k * self.Ts_ns if self.lockstep else time.time_ns()
        raw = None
        if self.node.alive["uav"] and not behind:
            raw = encode(cloud.control_packet(ct, t_ns))
            pub.put(raw)
            self.counts["published"] += 1
        if rec is not None:
            telemetry.write_control(rec, t_ns, ct, cloud.kind, (t1 - t0) * 1e6, raw)
        if not behind and self.node.alive["uav"]:
            self.wait(acks, k, s.ack_deadline, "ack_deadline_misses")
        ack = acks.take(k)
        acks.stale.clear()
        t2 = time.perf_counter()
        bt = cloud.on_ack(k, ack.acked_tick if ack is not None else -1)
        self.step_us.append((t1 - t0 + time.perf_counter() - t2) * 1e6)
        if rec is not None:
            rec.write("/cloud/bc", t_ns, telemetry.bc(bt))
        return True

    def restart(self, cloud: Cloud | None) -> None:
        """The UAV went away: the next sensor packet starts a fresh Cloud state."""
        self.sensors, self.acks, self.reset, self.base = TickInbox(), TickInbox(), False, None
        if cloud is not None:
            self.counts["restarts"] += 1

    def run(self) -> dict[str, Any]:
        s, node = self.s, self.node.open()
        cloud: Cloud | None = None
        k = ticks_done = 0
        try:
            pub = node.publisher(tx_key(s.uav_id, "control"))
            node.subscribe(rx_key(s.uav_id, "sensor"), "sensor")
            node.subscribe(rx_key(s.uav_id, "ack"), "ack")
            node.watch_alive(("uav", "relay"))
            node.declare_alive()
            self.say(f"{s.uav_id}: {s.timing}, controller {self.sc.controller}; "
                     "waiting for sensors")
            while not self.stop.set and (s.max_ticks is None or ticks_done < s.max_ticks):
                if self.reset:
                    self.restart(cloud)
                    cloud = None
                if cloud is None:
                    first = self.first_tick()
                    if first is not None:
                        k, cloud = first, Cloud(self.design, self.sc, s.uav_id)
                        self.say(f"flying from tick {k}")
                    continue
                if self.tick(cloud, k, pub):
                    k += 1
                    ticks_done += 1
        finally:
            node.close()
        return self.summary()

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"node": "cloud", "uav_id": self.s.uav_id,
                               "timing": self.s.timing, "ticks": len(self.mu_log),
                               **self.counts, "decode_errors": self.errors}
        out.update(drop_metrics("sensor", np.array(self.mu_log)))
        out["sensor_deadline_miss_rate"] = (self.counts["sensor_deadline_misses"]
                                            / max(len(self.mu_log), 1))
        if self.one_way_us:
            out["latency_sensor_one_way_us_p50"] = _pct(self.one_way_us, 50)
            out["latency_sensor_one_way_us_p99"] = _pct(self.one_way_us, 99)
        if self.step_us:
            out["cloud_step_us_p50"] = _pct(self.step_us, 50)
            out["cloud_step_us_p99"] = _pct(self.step_us, 99)
        return out


def run(sc: Scenario, zopts: ZenohOptions, s: CloudNodeSettings,
        stop: StopFlag | None = None, rec: Recorder | None = None) -> dict[str, Any]:
    return CloudNode(sc, zopts, s, stop, rec).run()
