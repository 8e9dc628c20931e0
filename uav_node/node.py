"""``cloudwing uav``: the UAV front-end as its own process, over Zenoh.

Per tick, the order of paper-notes §11 (the same ``UavFrontEnd`` calls as the in-process loop):
``sense`` and publish the sensor packet -> wait for the control outcome of tick k ->
``act`` on every control packet that has arrived, publish the ACK -> ``advance``.

Real time: the clock drives; P(k) is applied as soon as it arrives (event-driven
actuators), or Ba plays at the actuation deadline.  Lockstep: virtual time; the outcome
of tick k is the packet or the relay's notice.  When the Cloud (or the relay) is gone the
UAV does not wait: Ba plays out, then the safe mode of :mod:`uav_node.failsafe`.
This module is the I/O around the front-end: the wire, the clock, deadlines, records.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from cloudwing.common import kernels, wellknown
from cloudwing.common.airframe import load_named_airframe
from cloudwing.common.errors import PeersTimeout
from cloudwing.common.flight_model import PHI, THETA, D
from cloudwing.common.heap import settle_heap
from cloudwing.common.measurement import Y_VA
from cloudwing.common.metrics import StopEnvelope, drop_metrics, tracking_metrics
from cloudwing.common.packets import (
    DECODE_REASONS,
    MAX_SEQUENCE,
    Codec,
    ControlPacket,
    DecodeError,
    RelayNotice,
)
from cloudwing.common.progress import ProgressFile
from cloudwing.common.recorder import Recorder
from cloudwing.common.reference import AltitudeReference
from cloudwing.common.scenario import Scenario
from cloudwing.common.tick_inbox import TickInbox
from cloudwing.common.tick_record import TickRecord
from cloudwing.common.transport import StopFlag, ZenohNode, ZenohOptions, rx_key, tx_key
from cloudwing.uav_node import telemetry
from cloudwing.uav_node.frontend import LateralFactory, UavFrontEnd
from cloudwing.uav_node.plant import N_PLANT

OVERRUN_NS = 2_000_000         # real time: a tick started this late is an overrun
LATE_WINDOW = MAX_SEQUENCE     # control packets older than this many ticks cannot matter
DRAIN_MAX = 256                # arrivals read after the wait for one tick, at most
WAIT_SAY_S = 5.0               # before the first tick: say what is missing this often


def waited(seconds: float, s: UavNodeSettings) -> str:
    """How long a UAV has waited for its peers, against its limit, for the waiting lines."""
    limit = ", no limit" if math.isinf(s.wait_for_peers_s) else f" of {s.wait_for_peers_s:g} s"
    return f"{seconds:.0f} s{limit}, --wait-for-peers-s"


@dataclass(frozen=True)
class UavNodeSettings:
    uav_id: str = "uav1"
    timing: str = "realtime"              # realtime | lockstep
    actuation_deadline: float = 0.6       # fraction of Ts after the sample (real time)
    stall_timeout_s: float = 2.0          # lockstep: give up on a tick's outcome after this
    wait_for_peers_s: float = 30.0        # before the first tick: relay and Cloud tokens
    progress_every_s: float = 5.0
    trajectory: str | None = None         # .npz of every tick (common.tick_record)
    quiet: bool = False
    trunk: bool = False                   # an emulator of many: trunks (uav_node.fleet)
    progress_file: str | None = None      # flight seconds flown, for a launcher


class UavNode:
    """One flight of the UAV process: the front-end between a Zenoh session and a clock."""

    def __init__(self, sc: Scenario, seed: int, zopts: ZenohOptions, s: UavNodeSettings,
                 codec: Codec, stop: StopFlag | None = None, rec: Recorder | None = None,
                 lateral: LateralFactory | None = None) -> None:
        self.sc, self.seed, self.s, self.rec, self.codec = sc, seed, s, rec, codec
        if rec is not None:
            telemetry.declare_view(rec, sc.view)
        self.stop = stop or StopFlag()
        af = load_named_airframe(sc.flight.airframe)
        self.uav = UavFrontEnd(af, sc, seed, s.uav_id, lateral)
        kernels.say_if_cold("uav")
        warm = UavFrontEnd(af, sc, seed, s.uav_id, lateral)   # compile every kernel first
        warm.act(0, [], warm.sense(0, 0).t_ns)
        warm.advance()
        self.href = AltitudeReference(sc, seed)
        self.Ts = sc.flight.Ts_s
        self.Ts_ns = int(round(self.Ts * 1e9))
        self.lockstep = s.timing == "lockstep"
        self.record = TickRecord(sc.ticks, self.Ts, N_PLANT)
        self.control = TickInbox()
        self.envelope = StopEnvelope(sc.stability, sc.flight.airspeed_mps)
        self.k = 0                     # the tick being flown: the acceptance window's anchor
        # every arrival on the control key lands in exactly one of these
        self.rx: dict[str, int] = {}
        self.counts: dict[str, Any] = {
            "control_received": 0, "control_on_time": 0, "deadline_misses": 0, "stalls": 0,
            "overruns": 0, "safe_mode_ticks": 0, "notices": 0}
        self.node = ZenohNode("uav", s.uav_id, zopts, codec.flight_id)
        self.alive = self.node.alive   # the Cloud's and relay's tokens (a fleet's: per UAV)
        self.finished = False          # a fleet member that stopped (left the envelope)
        self.epoch = 0                 # the highest authenticated Cloud epoch seen
        self.epochs: dict[int, dict[str, int]] = {}   # epoch -> ticks its packets were taken
        self.t_log = 0                 # log time of the tick being flown (virtual in lockstep)
        self.t0 = 0                    # monotonic ns of tick 0
        self.pacing = False            # lockstep with nobody to wait on: the clock drives
        self.was_lost = False

    def say(self, msg: str, level: str = "info") -> None:
        """Print a log line, and record it (``/log``, foxglove.Log) at the tick's log time."""
        if not self.s.quiet:
            print(f"[uav] {msg}", file=sys.stderr, flush=True)
        wellknown.write_log(self.rec, self.t_log if self.lockstep else time.time_ns(),
                            f"uav {self.s.uav_id}", msg, level)

    # ------------------------------------------------------------------ the wire
    def count(self, bucket: str) -> None:
        self.rx[bucket] = self.rx.get(bucket, 0) + 1

    def pump(self, item: Any) -> None:
        """One arrival on the control key: into the inbox, or counted with why not.  Only
        authenticated packets of this flight, with a tick in [k - LATE_WINDOW, k] of the
        UAV's own clock, are kept: nothing else can move its time or its buffer."""
        if item.tag == "alive":
            return
        if self.rec is not None:       # handed with the tick's records (telemetry.hold_tick)
            self.rec.hold("/uav/rx/control", self.t_log if self.lockstep else item.t_wall_ns,
                          item.data)
        try:
            msg = self.codec.decode(item.data)
        except DecodeError as exc:
            self.count(exc.reason)
            return
        if msg.uav_id != self.s.uav_id:
            self.count("other_uav")
        elif not isinstance(msg, ControlPacket | RelayNotice) or (
                isinstance(msg, RelayNotice) and msg.channel != "control"):
            self.count("unexpected")
        elif msg.tick > self.k:
            self.count("out_of_window")                # from the future: no honest sender
        elif msg.tick < self.k - LATE_WINDOW:
            self.count("stale")                        # too old to matter
        elif isinstance(msg, RelayNotice) and not self.lockstep:
            self.count("notice_not_lockstep")          # only a lockstep relay makes them
        elif isinstance(msg, RelayNotice):
            self.counts["notices"] += 1
            self.count("notice")
            self.control.add_notice(msg.tick, msg.reason)
        elif msg.epoch < self.epoch:
            self.count("old_epoch")                    # a Cloud superseded by a newer one
        else:
            if msg.epoch > self.epoch:                 # a standby took over (issue #10)
                self.epoch = msg.epoch
                for _ in range(self.control.discard(lambda p: p[0].epoch < msg.epoch)):
                    self.count("superseded")
                self.say(f"tick {self.k}: commanded by the Cloud of epoch {msg.epoch} now")
            self.counts["control_received"] += 1
            if self.control.add_packet(msg.tick, (msg, item.t_mono_ns)) == "duplicate":
                self.count("duplicate")

    def peers_up(self) -> bool:
        return self.cloud_up() and self.alive["relay"]

    def ready(self) -> bool:
        """Before the first tick: the relay and the *primary* Cloud (a standby's token
        can come first, and the primary might not have subscribed yet)."""
        return self.alive["cloud"] and self.alive["relay"]

    def missing(self) -> str:
        """Which of ``ready``'s peers has no token yet, for the waiting lines."""
        return " and the ".join(n for n, up in (("relay", self.alive["relay"]),
                                               ("Cloud", self.alive["cloud"])) if not up) \
            or "relay and Cloud"

    def cloud_up(self) -> bool:
        """A Cloud is there: the primary, or a hot standby (issue #10)."""
        return self.alive["cloud"] or self.alive.get("standby", False)

    def wait_for_peers(self) -> None:
        """Until relay and Cloud are alive; arrivals meanwhile are kept, not dropped."""
        s = self.s
        self.say(f"{s.uav_id}: {s.timing}, {self.sc.ticks} ticks of {self.Ts * 1e3:.0f} ms, "
                 f"seed {self.seed}, lateral loop {self.sc.lateral.placement}; waiting for "
                 "relay and Cloud")
        t0 = time.monotonic()
        t_wait, t_say = t0 + s.wait_for_peers_s, t0 + WAIT_SAY_S
        early: list[Any] = []
        while not self.ready() and not self.stop.set:
            now = time.monotonic()
            if now > t_wait:
                if self.lockstep:
                    raise PeersTimeout(f"the {self.missing()} not alive after "
                                       f"{s.wait_for_peers_s:g} s (--wait-for-peers-s)")
                self.say(f"the {self.missing()} not alive yet: flying on Ba and safe mode")
                break
            if now > t_say:
                t_say += WAIT_SAY_S
                self.say(f"still waiting for the {self.missing()} ({waited(now - t0, s)})")
            item = self.node.get(0.05)
            if item is not None and item.tag != "alive":
                early.append(item)
        time.sleep(0.3)   # let the routes of the peers' subscribers settle (paper-notes §10)
        for item in early:
            self.pump(item)

    # ----------------------------------------------------------------- the clock
    def pace(self, k: int) -> int:
        """Wait for tick k's start when the clock drives; its monotonic time."""
        peers = self.peers_up()
        if self.lockstep and not peers and not self.pacing:
            self.t0 = time.monotonic_ns() - k * self.Ts_ns   # nobody to wait on: clock drives
        self.pacing = self.lockstep and not peers
        t_k = self.t0 + k * self.Ts_ns
        if not self.lockstep or self.pacing:
            now = time.monotonic_ns()
            if now < t_k:
                time.sleep((t_k - now) / 1e9)
            elif now - t_k > OVERRUN_NS and not self.lockstep:
                self.counts["overruns"] += 1
        return t_k

    def await_control(self, k: int, t_k: int) -> None:
        """Until tick k's control outcome is known, its deadline passes, or peers leave."""
        if self.lockstep:
            deadline = time.monotonic_ns() + int(self.s.stall_timeout_s * 1e9)
        else:
            deadline = t_k + int(self.s.actuation_deadline * self.Ts_ns)
        while not self.control.resolved(k) and not self.stop.set:
            if self.lockstep and not self.peers_up():
                return
            left = deadline - time.monotonic_ns()
            if left <= 0:
                self.counts["stalls" if self.lockstep else "deadline_misses"] += 1
                break
            item = self.node.get(left / 1e9)
            if item is not None:
                self.pump(item)
        for _ in range(DRAIN_MAX if not self.lockstep else 0):   # what is already queued,
            item = self.node.get(0.0)                   # boundedly (a flood cannot hold
            if item is None:                            # the actuation back)
                return
            self.pump(item)

    def now_ns(self, k: int) -> int:
        return k * self.Ts_ns if self.lockstep else time.time_ns()

    # ------------------------------------------------------------------ one tick
    def tick(self, k: int, pub_s: Any, pub_a: Any) -> bool:
        """Fly tick k; False when the flight must stop (it left the envelope)."""
        self.look_for_cloud(k)
        t_k = self.pace(k)
        sent = self.begin(k, pub_s)
        self.await_control(k, t_k)
        flying = self.finish(k, sent, pub_a)
        if self.rec is not None:       # the tick's records, its ACK out (#13)
            self.rec.hand()
        return flying

    def look_for_cloud(self, k: int) -> None:
        uav = self.uav
        uav.cloud_lost = not self.cloud_up()
        if uav.cloud_lost != self.was_lost:
            self.say(f"tick {k}: Cloud {'gone' if uav.cloud_lost else 'back'}")
            self.was_lost = uav.cloud_lost

    def begin(self, k: int, pub_s: Any) -> int:
        """Tick k's sample: y(k) sensed, signed and sent; the monotonic ns it left."""
        self.k = k
        t_ns = self.t_log = self.now_ns(k)
        raw = self.codec.encode(self.uav.sense(k, t_ns))
        pub_s.put(raw)
        if self.rec is not None:
            self.rec.held.append(("/uav/tx/sensors", t_ns, raw))
        return time.monotonic_ns()

    def finish(self, k: int, sent: int, pub_a: Any) -> bool:
        """Tick k's actuation: every control packet that came into Ba, the ACK out, the
        records held (for the caller's ``rec.hand()``, once its ACKs are out); False when
        the flight must stop (it left the envelope)."""
        uav, rec = self.uav, self.rec
        arrived = self.control.take_all(k)
        latency = float("nan")
        for pkt, t_arr in arrived:
            if pkt.tick == k:
                self.counts["control_on_time"] += 1
                latency = (t_arr - sent) / 1e3
        on_time = latency == latency
        ba_before = uav.ba.tick
        ack = uav.act(k, [p for p, _ in arrived], self.now_ns(k))
        self.account_offers(k, arrived, ba_before)
        raw = self.codec.encode(ack)
        pub_a.put(raw)
        h_ref = self.href(k)
        if rec is not None:
            telemetry.hold_tick(rec, k * self.Ts_ns if self.lockstep else ack.t_ns, k,
                                self.Ts, uav, raw, ack.acked_tick, h_ref, on_time, latency,
                                self.sc.view)
        self.counts["safe_mode_ticks"] += int(uav.safe_mode)
        telemetry.record_tick(self.record, k, uav, h_ref, on_time, latency)
        if self.diverged(k):          # x(k), as the in-process loop checks it
            return False
        uav.advance()
        return True

    def account_offers(self, k: int, arrived: list[Any], ba_before: int) -> None:
        """Each packet offered to Ba: used (taken, on time or late) or displaced (Ba held a
        newer one).  Ba takes the newer of any two, so the taken ones are those newer than
        everything before them in tick order."""
        best = ba_before
        for pkt, _ in sorted(arrived, key=lambda a: a[0].tick):
            if pkt.tick > best:
                best = pkt.tick
                self.count("used" if pkt.tick == k else "used_late")
                e = self.epochs.setdefault(pkt.epoch, {"first_tick": k, "last_tick": k,
                                                       "used": 0})
                e["last_tick"], e["used"] = k, e["used"] + 1
            else:
                self.count("displaced")

    def received(self) -> dict[str, int]:
        """Every arrival on the control key, by bucket (``pending``: still unoffered when
        the flight ended); ``total`` is their sum."""
        out = dict(self.rx)
        left = len(self.control.packets) + len(self.control.stale)
        if left:
            out["pending"] = left
        return {**dict(sorted(out.items())), "total": sum(out.values())}

    def diverged(self, k: int) -> bool:
        """Stop a flight that left the envelope, as the in-process loop does."""
        # a finite sum has finite terms; only a non-finite one is looked into
        xs = self.uav.x.tolist()
        if not math.isfinite(sum(xs)) and not all(map(math.isfinite, xs)):
            self.say(f"tick {k}: the plant state is no longer finite; stopping")
            return True
        if not self.envelope.contains(-xs[D] - self.href(k), xs[THETA], xs[PHI],
                                      float(self.uav.y[Y_VA])):   # floats: numpy's cost more
            self.say(f"tick {k}: the aircraft left the flight envelope; stopping")
            self.counts["left_envelope_at_tick"] = k
            return True
        return False

    def progress(self, k: int) -> None:
        n, uav = self.record.n, self.uav
        self.say(f"t = {n * self.Ts:5.1f} s  h = {-uav.x[D]:6.1f} m (ref {self.href(k):.0f})  "
                 f"control on time {self.counts['control_on_time'] / max(n, 1):.0%}"
                 + ("  SAFE MODE" if uav.safe_mode else ""))

    def run(self) -> dict[str, Any]:
        """Fly the scenario as the UAV process; returns the summary it also prints."""
        s, node = self.s, self.node.open()
        try:
            pub_s = node.publisher(tx_key(s.uav_id, "sensor"))
            pub_a = node.publisher(tx_key(s.uav_id, "ack"))
            node.subscribe(rx_key(s.uav_id, "control"), "control")
            node.watch_alive(("cloud", "relay", "standby"))
            settle_heap()              # no full collection in the flight (common/heap.py)
            node.declare_alive()
            self.wait_for_peers()
            self.t0 = time.monotonic_ns()
            next_progress = s.progress_every_s
            flown = ProgressFile(s.progress_file)
            t_start, cpu_start = time.perf_counter(), time.process_time()
            for k in range(self.sc.ticks):
                if self.stop.set:
                    break
                self.k = k
                if not self.tick(k, pub_s, pub_a):
                    break
                flown.update((k + 1) * self.Ts)
                if (k + 1) * self.Ts >= next_progress:
                    next_progress += s.progress_every_s
                    self.progress(k)
            flown.close(self.record.n * self.Ts)
            self.counts["wall_s"] = time.perf_counter() - t_start
            self.counts["process_cpu_s"] = time.process_time() - cpu_start   # bench/
        finally:
            node.close()
        if s.trajectory:
            self.record.save_npz(s.trajectory)
        # the process's inbox and scheduling (a fleet's: fleet.py)
        summary = {**self.summary(), **node.process_summary()}
        if self.rec is not None:           # every arrival's bucket, in the recording too
            self.rec.add_metadata("received_uav", {"json": json.dumps(
                {"control": summary["received_control"]})})
        return summary

    def why_short(self) -> str:
        """Why a flight has fewer ticks than planned, for its verdict."""
        if "left_envelope_at_tick" in self.counts or not self.stop.set:
            return "left the flight envelope"
        return "interrupted: the node was asked to stop"

    def summary(self) -> dict[str, Any]:
        r, sc = self.record.trimmed(), self.sc
        x = r["state"]
        m = tracking_metrics(-x[:, D], r["h_ref_m"], x[:, THETA], x[:, PHI], r["airspeed_m_s"],
                             sc.flight.airspeed_mps, sc.flight.Ts_s, sc.ticks, sc.stability,
                             self.why_short())
        m.update(drop_metrics("actuator", r["on_time"]))
        lat = r["latency_us"][np.isfinite(r["latency_us"])]
        m.update({
            "node": "uav", "uav_id": self.s.uav_id, "timing": self.s.timing, **self.counts,
            "deadline_miss_rate": self.counts["deadline_misses"] / max(self.record.n, 1),
            "received_control": self.received(),
            "epochs": {str(e): v for e, v in sorted(self.epochs.items())},
            "decode_errors": {r: n for r, n in self.rx.items() if r in DECODE_REASONS},
            "latency_sensor_to_actuator_us_p50": float(np.percentile(lat, 50))
            if len(lat) else None,
            "latency_sensor_to_actuator_us_p99": float(np.percentile(lat, 99))
            if len(lat) else None,
            "latency_sensor_to_actuator_us_p999": float(np.percentile(lat, 99.9))
            if len(lat) else None,
            "latency_sensor_to_actuator_us_max": float(lat.max()) if len(lat) else None,
        })
        return m


def run(sc: Scenario, seed: int, zopts: ZenohOptions, s: UavNodeSettings, codec: Codec,
        stop: StopFlag | None = None, rec: Recorder | None = None,
        lateral: LateralFactory | None = None) -> dict[str, Any]:
    """Fly the scenario as the UAV process; returns the summary it also prints."""
    return UavNode(sc, seed, zopts, s, codec, stop, rec, lateral).run()
