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

import json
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
    DECODE_REASONS,
    AckPacket,
    Codec,
    DecodeError,
    RelayNotice,
    SensorPacket,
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


AHEAD_TICKS = 100     # packets this far ahead of the Cloud's tick are outside its window

def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


class CloudNode:
    """The Cloud process of one UAV: a :class:`Cloud` between a Zenoh session and a clock."""

    def __init__(self, sc: Scenario, zopts: ZenohOptions, s: CloudNodeSettings, codec: Codec,
                 stop: StopFlag | None = None, rec: Recorder | None = None) -> None:
        self.sc, self.s, self.rec, self.codec = sc, s, rec, codec
        self.stop = stop or StopFlag()
        self.design = design(load_named_airframe(sc.flight.airframe), sc)  # before going live
        warm = Cloud(self.design, sc, s.uav_id)    # load every compiled kernel before tick 0
        warm.on_sensor(0, SensorPacket(s.uav_id, 0, 0, (0.0,) * N_MEASUREMENTS))
        warm.on_ack(0, 0)
        self.Ts_ns = int(round(sc.flight.Ts_s * 1e9))
        self.lockstep = s.timing == "lockstep"
        self.sensors, self.acks = TickInbox(), TickInbox()
        self.reset = False
        self.k: int | None = None      # the tick being flown (None: not flying yet)
        self.jump_to: int | None = None  # secure: the UAV is far ahead; restart there
        self.flown_before = False
        # every arrival on the sensor and ACK keys lands in exactly one bucket
        self.rx: dict[str, dict[str, int]] = {"sensor": {}, "ack": {}}
        self.counts = {"sensor_received": 0, "sensor_deadline_misses": 0,
                       "ack_deadline_misses": 0, "stalls": 0, "published": 0, "restarts": 0}
        self.mu_log: list[int] = []
        self.one_way_us: list[float] = []
        self.step_us: list[float] = []
        self.base: int | None = None   # monotonic ns of tick 0's expected arrival (min seen)
        self.node = ZenohNode("cloud", s.uav_id, zopts, codec.flight_id)
        self.t_log = 0

    def say(self, msg: str) -> None:
        if not self.s.quiet:
            print(f"[cloud] {msg}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ the wire
    def count(self, channel: str, bucket: str, n: int = 1) -> None:
        if n:
            box = self.rx[channel]
            box[bucket] = box.get(bucket, 0) + n

    def pump(self, item: Any) -> None:
        """One arrival: a liveliness change, or a packet into its inbox or a counter."""
        if self.rec is not None and item.tag in ("sensor", "ack"):
            self.rec.write("/cloud/rx/sensors" if item.tag == "sensor" else "/cloud/rx/ack",
                           self.t_log if self.lockstep else item.t_wall_ns, item.data)
        if item.tag == "alive":
            node_name, up = item.data
            if node_name == "uav":
                self.say("UAV is back" if up else "UAV gone: no more control packets")
                self.reset = self.reset or not up
            return
        ch = item.tag
        try:
            msg = self.codec.decode(item.data)
        except DecodeError as exc:
            self.count(ch, exc.reason)
            return
        want = SensorPacket if ch == "sensor" else AckPacket
        if msg.uav_id != self.s.uav_id:
            self.count(ch, "other_uav")
        elif not (isinstance(msg, want) or (isinstance(msg, RelayNotice)
                                            and msg.channel == ch)):
            self.count(ch, "unexpected")
        elif self.k is not None and msg.tick > self.k + AHEAD_TICKS and self.codec.secure \
                and isinstance(msg, SensorPacket):
            self.count(ch, "ahead")            # the UAV's own, far ahead: the Cloud is behind
            self.jump_to = max(self.jump_to or 0, msg.tick)
        elif not self.in_window(msg.tick, ch):
            self.count(ch, "late" if self.k is not None and msg.tick <= self.k
                       else "out_of_window")
        elif isinstance(msg, RelayNotice) and not self.lockstep:
            self.count(ch, "notice_not_lockstep")     # only a lockstep relay makes them
        elif isinstance(msg, RelayNotice):
            self.count(ch, "notice")
            (self.sensors if ch == "sensor" else self.acks).add_notice(msg.tick, msg.reason)
        elif isinstance(msg, SensorPacket):
            self.on_sensor_packet(msg, item)
        elif self.acks.add_packet(msg.tick, msg) != "pending":
            self.count(ch, "duplicate")

    def in_window(self, tick: int, ch: str) -> bool:
        """[k, k + AHEAD_TICKS] of the Cloud's own tick (a tick already taken is late);
        anything before it flies (the newest authenticated packet starts it)."""
        if self.k is None:
            return True
        done = (self.sensors if ch == "sensor" else self.acks).consumed
        return max(self.k, done + 1) <= tick <= self.k + AHEAD_TICKS

    def on_sensor_packet(self, msg: SensorPacket, item: Any) -> None:
        self.counts["sensor_received"] += 1
        if not self.lockstep:
            self.one_way_us.append((item.t_wall_ns - msg.t_ns) / 1e3)
            b = item.t_mono_ns - msg.tick * self.Ts_ns
            self.base = b if self.base is None or b < self.base else self.base
        if self.sensors.add_packet(msg.tick, msg) != "pending":
            self.count("sensor", "duplicate")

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
        # the newest: an old packet replayed before the UAV's own cannot pin the Cloud
        # in the past (and a secure Cloud jumps forward to the UAV's tick anyway)
        return max(seen) if seen and not self.reset else None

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
        self.count("sensor", "used", pkt is not None)
        self.count("sensor", "late", len(sensors.stale))
        sensors.stale.clear()
        t0 = time.perf_counter()
        ct = cloud.on_sensor(k, pkt)
        t1 = time.perf_counter()
        self.mu_log.append(ct.mu)
        behind = sensors.newest > k + 1        # catching up after an outage: do not send
        t_ns = k * self.Ts_ns if self.lockstep else time.time_ns()
        raw = None
        if self.node.alive["uav"] and not behind:
            raw = self.codec.encode(cloud.control_packet(ct, t_ns))
            pub.put(raw)
            self.counts["published"] += 1
        if rec is not None:
            telemetry.write_control(rec, t_ns, ct, cloud.kind, (t1 - t0) * 1e6, raw)
        if not behind and self.node.alive["uav"]:
            self.wait(acks, k, s.ack_deadline, "ack_deadline_misses")
        ack = acks.take(k)
        self.count("ack", "used", ack is not None)
        self.count("ack", "late", len(acks.stale))
        acks.stale.clear()
        t2 = time.perf_counter()
        bt = cloud.on_ack(k, ack.acked_tick if ack is not None else -1)
        self.step_us.append((t1 - t0 + time.perf_counter() - t2) * 1e6)
        if rec is not None:
            rec.write("/cloud/bc", t_ns, telemetry.bc(bt))
        return True

    def restart(self) -> None:
        """The UAV went away: the next sensor packet starts a fresh Cloud state."""
        for ch, box in (("sensor", self.sensors), ("ack", self.acks)):
            self.count(ch, "discarded", len(box.packets) + len(box.stale))
        self.sensors, self.acks, self.reset, self.base = TickInbox(), TickInbox(), False, None
        self.k = self.jump_to = None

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
                if self.jump_to is not None:       # far behind the UAV: start again there
                    self.say(f"tick {k}: the UAV is at tick {self.jump_to}; restarting there")
                    self.restart()
                    cloud = None
                if self.reset:
                    self.restart()
                    cloud = None
                if cloud is None:
                    first = self.first_tick()
                    if first is not None:
                        k, cloud = first, Cloud(self.design, self.sc, s.uav_id)
                        self.counts["restarts"] += int(self.flown_before)  # a new start only
                        self.flown_before = True
                        self.say(f"flying from tick {k}")
                    continue
                self.k = k
                if self.tick(cloud, k, pub):
                    k += 1
                    ticks_done += 1
        finally:
            node.close()
        summary = self.summary()
        if self.rec is not None:           # every arrival's bucket, in the recording too
            self.rec.add_metadata("received_cloud", {"json": json.dumps(summary["received"])})
        return summary

    def received(self) -> dict[str, dict[str, int]]:
        """Every arrival on each key, by bucket (``pending``: unused when it stopped)."""
        out = {}
        for ch, box in (("sensor", self.sensors), ("ack", self.acks)):
            b = dict(self.rx[ch])
            left = len(box.packets) + len(box.stale)
            if left:
                b["pending"] = left
            out[ch] = {**dict(sorted(b.items())), "total": sum(b.values())}
        return out

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"node": "cloud", "uav_id": self.s.uav_id,
                               "timing": self.s.timing, "ticks": len(self.mu_log),
                               **self.counts, "received": self.received(),
                               "late_sensor": self.rx["sensor"].get("late", 0),
                               "decode_errors": {r: n for ch in self.rx.values()
                                                 for r, n in ch.items() if r in DECODE_REASONS}}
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


def run(sc: Scenario, zopts: ZenohOptions, s: CloudNodeSettings, codec: Codec,
        stop: StopFlag | None = None, rec: Recorder | None = None) -> dict[str, Any]:
    return CloudNode(sc, zopts, s, codec, stop, rec).run()
