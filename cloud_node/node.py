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

import dataclasses
import heapq
import json
import sys
import threading
import time
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import numpy as np

from cloudwing.cloud_node import telemetry
from cloudwing.cloud_node.cloud import Cloud, in_flight
from cloudwing.cloud_node.design import design
from cloudwing.cloud_node.handover import (
    ASK_TIMEOUT_S,
    ASKS,
    DONE_RESEND_S,
    DONE_SENDS,
    DONE_TIMEOUT_S,
    MARGIN_TICKS,
    MAX_AHEAD_TICKS,
    REASK_S,
    after_join,
    changes_of,
    decode_state,
    encode_state,
    next_epoch,
    shard_index,
)
from cloudwing.common import kernels, wellknown
from cloudwing.common.airframe import load_named_airframe
from cloudwing.common.heap import settle_heap
from cloudwing.common.measurement import N_MEASUREMENTS
from cloudwing.common.metrics import drop_metrics
from cloudwing.common.packets import (
    DECODE_REASONS,
    FRESH_S,
    AckPacket,
    Codec,
    DecodeError,
    Handover,
    RelayNotice,
    SensorPacket,
)
from cloudwing.common.recorder import Recorder
from cloudwing.common.scenario import Scenario
from cloudwing.common.tick_inbox import TickInbox
from cloudwing.common.transport import (
    Arrival,
    StopFlag,
    ZenohNode,
    ZenohOptions,
    cloud_control_key,
    cloud_handover_key,
    listed,
    rx_key,
    tx_key,
)
from cloudwing.common.trunk import (
    CARRIES,
    MAX_TRUNK_BYTES,
    TrunkWriter,
    arrivals,
    trunk_rx_key,
    trunk_tx_key,
)
from cloudwing.common.trunk import summary as trunk_summary
from cloudwing.common.trunk import writer as trunk_writer

SILENT_HINT_S = 5.0      # nothing from an up relay this long: say what is usually wrong


@dataclass(frozen=True)
class CloudNodeSettings:
    uav_id: str = "uav1"
    timing: str = "realtime"
    sensor_deadline: float = 0.25     # real time: fraction of Ts after the expected arrival
    ack_deadline: float = 0.9         # real time: fraction of Ts after the expected arrival
    stall_timeout_s: float = 2.0      # lockstep
    max_ticks: int | None = None      # stop after this many ticks (default: run until stopped)
    quiet: bool = False
    quiet_ids: bool = True            # a lone Cloud's messages do not name its UAV
    # issue #10: a hot standby follows the same sensor packets and ACKs (its KFLN and Bc
    # in step) without publishing, and takes over with a higher epoch of its own
    # (cloud_node.handover.next_epoch: a lone standby's are 1, 1026, ...) when the primary's
    # liveliness token goes
    standby: bool = False
    epoch: int = 0                    # the epoch this Cloud commands with (the primary's)
    # a fleet's Cloud (``--fleet``); its UAVs' packets to and from the relay in trunks
    # (common/trunk.py)
    fleet: bool = False
    trunk: bool = False


AHEAD_TICKS = 100     # packets this far ahead of the Cloud's tick are outside its window
DRAIN = 256           # arrivals taken in one burst before the flights they touched fly
COMPACT_PER_FLIGHT = 4  # the wake-up heap is rid of its stale entries past this many a flight
# a standby acts on the primary's absence only after this, and only if it still sees the
# UAV and the relay: its own link's loss takes every token away at once (issue #10 review).
# 3 ticks: with the detection of the death (a loaded CI machine: up to about 5 ticks) and
# the next tick it stays within N_B = 10; 0.1 s (5 ticks) once gave 11 there
TAKEOVER_GRACE_NS = 60_000_000
TIMERS = ("takeover", "reask", "resend_done", "done_timeout")   # CloudFlight.on_<name>

def _printable(text: str) -> str:
    """A name or message from the wire, safe for one log line."""
    return "".join(c if c.isprintable() else "?" for c in text)[:80]


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


@dataclass
class Member:
    """One UAV a Cloud process serves: its id, its packet codec and its recorder."""
    uav_id: str
    codec: Codec
    rec: Recorder | None = None
    standby: bool = False              # this process is the UAV's hot standby
    seed: int | None = None            # the UAV's seed (its reference variation); None: sc's
    join: str | None = None            # a shard joining in flight: primary | standby
    shard: str = ""                    # this process's shard name (a hand-over's)


class CloudFlight:
    """The Cloud of one UAV as a state machine: a :class:`Cloud` between arrivals and a
    clock, never blocking, so one process can serve a fleet.  Per tick k: ``sensor``
    (wait for the sensor outcome or its deadline) -> ``on_sensor`` -> publish P(k) ->
    ``ack`` (wait for the ACK outcome) -> ``on_ack``.  :meth:`advance` goes as far as the
    arrivals allow and returns when it must next be woken (None: on an arrival)."""

    def __init__(self, cloud_design: Any, sc: Scenario, s: CloudNodeSettings, m: Member,
                 pub: Any, alive: dict[str, bool], post: Any = None) -> None:
        self.sc, self.s, self.m, self.rec, self.codec = sc, s, m, m.rec, m.codec
        self.uav_id, self.design, self.pub, self.alive = m.uav_id, cloud_design, pub, alive
        self.Ts_ns = int(round(sc.flight.Ts_s * 1e9))
        self.lockstep = s.timing == "lockstep"
        self.sensors, self.acks = TickInbox(), TickInbox()
        self.reset = False
        self.uav_seen = False          # its token once seen: a later one is "back"
        self.past_end_said = False
        self.cloud: Cloud | None = None
        self.phase = "start"            # start | sensor | ack
        self.deadline: int | None = None   # monotonic ns the phase gives up at (None: unset)
        self.scheduled: int | None = None  # the wake-up the process holds for this flight
        self.k = 0
        self.flying: int | None = None  # the tick being flown (None: not flying yet)
        self.jump_to: int | None = None  # secure: the UAV is far ahead; restart there
        self.flown_before = False
        self.ticks_done = 0
        # the tick's sensor half, for its ACK half: (CloudTick, t_ns, seconds it took)
        self.pending: tuple[Any, int, float] | None = None
        self.sent = False                  # P(k) of the pending tick went out
        # every arrival on the sensor and ACK keys lands in exactly one bucket
        self.rx: dict[str, dict[str, int]] = {"sensor": {}, "ack": {}}
        self.counts = {"sensor_received": 0, "sensor_deadline_misses": 0,
                       "ack_deadline_misses": 0, "stalls": 0, "published": 0, "restarts": 0}
        self.mu_log: list[int] = []
        self.heard = -1                # the newest tick of a sensor or ACK packet taken
        # real time: the ticks of each deadline miss, for the summary to leave out those
        # after the UAV's last word if it has gone (:meth:`after_the_uav`)
        self.missed: dict[str, list[int]] = {"sensor_deadline_misses": [],
                                             "ack_deadline_misses": []}
        self.one_way_us: list[float] = []
        self.step_us: list[float] = []
        self.base: int | None = None   # monotonic ns of tick 0's expected arrival (min seen)
        self.t_log = 0
        self.prefix = "" if s.quiet_ids else f"{self.uav_id}: "
        self.epoch = s.epoch
        # the epochs this Cloud commands with are its own (cloud_node.handover.next_epoch)
        self.index = shard_index(m.shard) or (1 if m.standby else 0)
        self.standby = m.standby
        self.commanding = not self.standby   # a standby publishes once it has taken over
        self.took_over_at: int | None = None
        # monotonic ns by name (TIMERS): check the primary's absence; a joiner's next
        # request, its "done" resent; a commander that stepped down gives up waiting
        self.timers: dict[str, int] = {}
        self.post = post                   # puts an arrival in the process's inbox
        self.last_request_ns = 0           # the operator's last request taken (no replays)
        self.switch_at: tuple[int, dict[str, Any], dict[str, Any]] | None = None
        self.building = False              # a change's controllers are being built
        self.reconfigs: list[dict[str, Any]] = []
        self.refused: dict[str, int] = {}  # control requests refused, by reason
        # shard hand-over (cloud_node.handover): a joiner waits for the state it goes on
        # from; a Cloud asked for it answers at tick T and then commands, follows or leaves
        self.joining = m.join
        self.join_asked = 0                # t_ns of this joiner's request (the answer's)
        self.inherited: dict[str, Any] = {}   # in-flight changes in force when handed over
        self.handover_at: tuple[int, Handover, Any, int] | None = None  # T, req, query, asked
        self.last_handover_ns = 0
        self.joiner_seen: int | None = None   # a standby: the joiner's request (its t_ns)
        self.asks = 0                      # a joiner: requests that ended without a state
        # its Cloud, built before it is needed: a joiner's before the state comes, the
        # others' before tick 0 (a fleet's N constructions, 0.5 ms each, in its first
        # burst made every UAV's first ticks late)
        self.prebuilt: Cloud | None = None
        # a commander that stepped down for a joiner: its request's t_ns, until the joiner
        # says it flies (timer "done_timeout"); it keeps the commander's token meanwhile
        self.await_done: int | None = None
        self.done_taken: int | None = None  # the joiner's "done" it answered
        # a joiner as primary: its "done" resent until the stepped-down commander answers
        self.done_acked = True
        self.done_sends = 0
        self.handovers: list[dict[str, Any]] = []
        self.left_at: int | None = None    # the tick this Cloud stopped serving the UAV
        self.last_published: int | None = None
        self.epochs_published: set[int] = set()   # the epochs it commanded with
        self.roles: Any = None             # CloudNode's: role(), leave(), joined(), ask_for()

    def say(self, msg: str, level: str = "info") -> None:
        """Print a log line, and record it (``/log``, foxglove.Log) at the tick's log time."""
        if not self.s.quiet:
            print(f"[cloud] {self.prefix}{msg}", file=sys.stderr, flush=True)
        wellknown.write_log(self.rec, self.t_log if self.lockstep else time.time_ns(),
                            f"cloud {self.uav_id}", msg, level)

    def refuse(self, reason: str) -> None:
        """Count a request (``cloud set``, a hand-over) refused, by reason."""
        self.refused[reason] = self.refused.get(reason, 0) + 1

    # ------------------------------------------------------------------ the wire
    def count(self, channel: str, bucket: str, n: int = 1) -> None:
        if n:
            box = self.rx[channel]
            box[bucket] = box.get(bucket, 0) + n

    def pump(self, ch: str, item: Any) -> None:
        """One arrival: a liveliness change, or a packet into its inbox or a counter."""
        if self.left_at is not None:       # no longer this Cloud's UAV
            if ch in ("handover_query", "control_query"):
                item.data.drop()
            elif ch == "built":
                item.data[3](False, "this Cloud no longer serves the UAV (a shard joined)")
            return
        if self.rec is not None and ch in ("sensor", "ack"):   # handed after the answers
            self.rec.hold("/cloud/rx/sensors" if ch == "sensor" else "/cloud/rx/ack",
                          self.t_log if self.lockstep else item.t_wall_ns, item.data)
        if ch not in ("sensor", "ack"):
            self.event(ch, item.data)
            return
        try:
            msg = self.codec.decode(item.data)
        except DecodeError as exc:
            self.count(ch, exc.reason)
            return
        want = SensorPacket if ch == "sensor" else AckPacket
        if msg.uav_id != self.uav_id:
            self.count(ch, "other_uav")
        elif not (isinstance(msg, want) or (isinstance(msg, RelayNotice)
                                            and msg.channel == ch)):
            self.count(ch, "unexpected")
        elif self.flying is not None and msg.tick > self.flying + AHEAD_TICKS \
                and self.codec.secure and isinstance(msg, SensorPacket):
            self.count(ch, "ahead")            # the UAV's own, far ahead: the Cloud is behind
            self.jump_to = max(self.jump_to or 0, msg.tick)
        elif not self.in_window(msg.tick, ch):
            self.count(ch, "late" if self.flying is not None and msg.tick <= self.flying
                       else "out_of_window")
        elif isinstance(msg, RelayNotice) and not self.lockstep:
            self.count(ch, "notice_not_lockstep")     # only a lockstep relay makes them
        elif isinstance(msg, RelayNotice):
            self.count(ch, "notice")
            (self.sensors if ch == "sensor" else self.acks).add_notice(msg.tick, msg.reason)
        else:                                  # the UAV's own sensor packet or ACK
            self.heard = msg.tick if msg.tick > self.heard else self.heard
            if isinstance(msg, SensorPacket):
                self.on_sensor_packet(msg, item)
            elif self.acks.add_packet(msg.tick, msg) != "pending":
                self.count(ch, "duplicate")

    def event(self, ch: str, data: Any) -> None:
        """Not a packet: a liveliness change, an operator's request, built controllers."""
        if ch == "control_query":
            self.on_request(data)
        elif ch == "built":
            self.on_built(*data)
        elif ch == "handover_query":
            self.on_handover_request(data)
        elif ch == "handover_reply":
            self.on_handover_reply(data)
        elif ch == "handover_done":
            self.on_done_reply(data)
        elif ch == "alive":
            node_name, up = data
            if node_name == "uav":
                self.say(("UAV is back" if self.uav_seen else "UAV is up") if up
                         else "UAV gone: no more control packets")
                self.uav_seen = self.uav_seen or up
                self.reset = self.reset or not up
            elif node_name == "cloud" and not self.commanding:
                self.set_timer("takeover", None if up else TAKEOVER_GRACE_NS)

    def in_window(self, tick: int, ch: str) -> bool:
        """[k, k + AHEAD_TICKS] of the Cloud's own tick (a tick already taken is late);
        anything before it flies (the newest authenticated packet starts it)."""
        if self.flying is None:
            return True
        done = (self.sensors if ch == "sensor" else self.acks).consumed
        return max(self.flying, done + 1) <= tick <= self.flying + AHEAD_TICKS

    def on_sensor_packet(self, msg: SensorPacket, item: Any) -> None:
        self.counts["sensor_received"] += 1
        if not self.lockstep:
            self.one_way_us.append((item.t_wall_ns - msg.t_ns) / 1e3)
            b = item.t_mono_ns - msg.tick * self.Ts_ns
            self.base = b if self.base is None or b < self.base else self.base
        if self.sensors.add_packet(msg.tick, msg) != "pending":
            self.count("sensor", "duplicate")

    # ------------------------------------------------------------------ the clock
    def waiting(self, inbox: TickInbox, frac: float, miss_key: str, now: int) -> bool:
        """Whether tick k's outcome on ``inbox`` is still to come: not known, its deadline
        (set when the wait began) not passed, and (lockstep) the UAV still there."""
        if inbox.resolved(self.k):
            return False
        if self.deadline is None:
            self.deadline = now + int(self.s.stall_timeout_s * 1e9) if self.lockstep else (
                (self.base or now) + self.k * self.Ts_ns + int(frac * self.Ts_ns))
        if self.lockstep and not self.alive["uav"]:
            return False
        if now >= self.deadline:
            self.counts["stalls" if self.lockstep else miss_key] += 1
            if not self.lockstep:
                self.missed[miss_key].append(self.k)
            return False
        return True

    def advance(self, now: int, hand: bool = True) -> int | None:
        """Fly as far as the arrivals allow; the monotonic ns to be woken at (None: when
        something arrives).  ``hand``: the step's records handed too (:meth:`hand`), else
        the caller hands them once every answer of its burst is out (#13)."""
        if self.left_at is not None:
            if hand:                         # what came before it left (#13: held)
                self.hand()
            return None
        if self.timers:
            for name in TIMERS:              # in this order when several are due
                at = self.timers.get(name)
                if at is not None and now >= at:
                    del self.timers[name]
                    getattr(self, f"on_{name}")()
        at = self.fly(now)
        if hand:                             # this step's records, its answer out (#13)
            self.hand()
        if not self.timers:                  # the usual tick: no timer set
            return at
        return min([*self.timers.values(), *([] if at is None else [at])], default=None)

    def hand(self) -> None:
        """What this flight recorded since its last hand (:meth:`Recorder.hand`)."""
        if self.rec is not None:
            self.rec.hand()

    def set_timer(self, name: str, after_ns: int | None) -> None:
        """Timer ``name`` (TIMERS) due ``after_ns`` from now; None: cancelled."""
        if after_ns is None:
            self.timers.pop(name, None)
        else:
            self.timers[name] = time.monotonic_ns() + after_ns

    def on_reask(self) -> None:
        if self.roles is not None:
            self.roles.ask_for(self)

    def on_resend_done(self) -> None:
        if self.roles is not None:
            self.roles.joined(self, "primary")

    def on_done_timeout(self) -> None:
        """The joiner never said it flies: command again, above the epoch it was given."""
        self.await_done = None
        self.commanding, self.standby = True, False
        self.epoch = next_epoch(self.epoch, self.index)
        self.say(f"tick {self.k}: the joining shard did not confirm; commanding again "
                 f"with epoch {self.epoch}", "warning")

    def on_takeover(self) -> None:
        """The primary's token has been gone for TAKEOVER_GRACE_NS: take over only if this
        standby still sees the UAV and the relay, i.e. it is the primary that went, not
        this standby's own link (then every token goes at once)."""
        if not self.commanding and not self.alive.get("cloud", False) and \
                self.alive["uav"] and self.alive["relay"] and self.cloud is not None \
                and self.joining is None and self.left_at is None and self.await_done is None:
            self.take_over()

    def fly(self, now: int) -> int | None:
        s = self.s
        while s.max_ticks is None or self.ticks_done < s.max_ticks:
            if self.phase == "start":
                if not self.start():
                    return None
            if self.phase == "sensor":
                if self.waiting(self.sensors, s.sensor_deadline, "sensor_deadline_misses",
                                now):
                    return self.deadline
                self.deadline = None
                if self.lockstep and not self.alive["uav"] and not self.sensors.resolved(
                        self.k):
                    self.phase = "start"          # UAV gone: wait for it without publishing
                    return None
                if not self.on_sensor():
                    continue                      # behind (real time) or the UAV gone: no ACK
            if self.phase == "ack":
                if self.waiting(self.acks, s.ack_deadline, "ack_deadline_misses", now):
                    return self.deadline
                self.deadline = None
                self.on_ack()
            now = time.monotonic_ns()
        return None

    # ------------------------------------------------------- reconfiguration (#10)
    def on_request(self, query: Any) -> None:
        """``cloudwing cloud set``: a fresh request signed with the operator key, whose
        keys may change in flight (:data:`cloud_node.cloud.IN_FLIGHT`); the new
        controllers are built on a thread, off the control path, and switched in at a
        tick boundary (``at_tick``, or the next one)."""
        from cloudwing.cloud_node.cloud import lateral_key
        from cloudwing.common.errors import ConfigError
        from cloudwing.common.packets import RelayReply, fresh_request

        asked = 0

        def reply(ok: bool, msg: str) -> None:
            try:
                query.reply(cloud_control_key(self.uav_id),
                            self.codec.encode(RelayReply(self.uav_id, 0, asked, ok, msg)))
            except Exception as exc:        # a Zenoh error: the operator hears nothing
                self.say(f"could not answer the operator: {exc}", "error")
            finally:
                query.drop()
        payload = query.payload
        try:
            req = fresh_request(self.codec, None if payload is None else payload.to_bytes(),
                                self.last_request_ns, time.time_ns())
            asked = self.last_request_ns = req.t_ns
            body = json.loads(req.profile_toml) if req.command == "reconfigure" else None
            if not isinstance(body, dict) or not isinstance(body.get("set"), dict):
                return reply(False, f"unknown request {req.command!r} (reconfigure)")
            changes, at = body["set"], body.get("at_tick")
            why = self.not_in_flight(changes)
            if why:
                return reply(False, why)
            aboard = [k for k in changes if lateral_key(k)]
            if aboard and self.sc.lateral.placement == "onboard":
                return reply(False, f"{aboard[0]} belongs to the lateral loop, which flies "
                             "onboard the UAV here (lateral.placement = onboard)")
            if at is not None and (not isinstance(at, int) or at < 0):
                return reply(False, f"at_tick must be a tick >= 0, got {at!r}")
            sc = self.sc.with_changes(changes)
        except DecodeError as exc:
            asked = exc.t_ns
            self.refuse(exc.reason)
            return reply(False, f"refused: {exc} (requests must be fresh and signed with the "
                         "operator key)")
        except ConfigError as exc:
            return reply(False, str(exc))
        except ValueError as exc:            # the body is not JSON
            return reply(False, f"refused: {exc}")
        if self.handover_at is not None or self.joining is not None:
            return reply(False, "a shard hand-over is under way (tick "
                         f"{self.handover_at[0] if self.handover_at else '?'}); send this "
                         "after it")
        if self.switch_at is not None or self.building:
            tick = self.switch_at[0] if self.switch_at is not None else "the next boundary"
            return reply(False, f"a change is already scheduled (tick {tick}); send this one "
                         "after it is in force")
        cloud = self.cloud or Cloud(self.design, sc, self.uav_id, self.m.seed)
        post, uid = self.post, self.uav_id
        self.building = True

        def build() -> None:          # OSQP setup and friends, off the control path
            try:
                parts: Any = cloud.controllers(sc)
            except Exception as exc:  # the operator hears why, not a timeout
                parts = f"{type(exc).__name__}: {exc}"
            post(Arrival((uid, "built"), time.monotonic_ns(), time.time_ns(),
                         (parts, changes, at, reply)))
        threading.Thread(target=build, name=f"reconfigure-{uid}", daemon=True).start()

    def not_in_flight(self, changes: dict[str, Any]) -> str:
        """Why these changes cannot be made in flight ("" if they can): a key that is not
        a setting at all is said to be one (a misspelling), not merely a fixed one."""
        from cloudwing.cloud_node.cloud import in_flight
        from cloudwing.common.errors import ConfigError

        bad = {k: v for k, v in changes.items() if not in_flight(k)}
        if not bad:
            return ""
        try:                                 # one scenario built, however many keys
            self.sc.with_changes(bad)
        except ConfigError as exc:      # not a setting (misspelt, moved, inside a value)
            if exc.detail.startswith(("is not a known setting", "is no longer a setting")) \
                    or exc.key not in bad:
                return f"--set {exc.key} {exc.detail}"
        return (f"{next(iter(bad))} cannot change in flight (these can: mpc.Nc and the MPC "
                "weights, outer.altitude.*, outer.heading.*)")

    def on_built(self, parts: dict[str, Any] | str, changes: dict[str, Any], at: int | None,
                 reply: Any) -> None:
        self.building = False
        if isinstance(parts, str):
            return reply(False, f"the new controllers could not be built: {parts}")
        k = self.k if self.phase == "start" else self.k + 1       # the next tick boundary
        if at is not None and at < k:        # a standby switched late would leave its twin
            return reply(False, f"tick {at} has passed (the next boundary is tick {k}); "
                         "give a later --at-tick, or none to switch at the next boundary")
        tick = at if at is not None else k
        ends = self.after_flight(tick)
        if ends:
            return reply(False, ends)
        if self.handover_at is not None and tick >= self.handover_at[0]:
            return reply(False, f"a shard hand-over is scheduled at tick "
                         f"{self.handover_at[0]}; send this after it")
        self.switch_at = (tick, parts, changes)
        reply(True, f"{', '.join(f'{a}={b}' for a, b in changes.items())} in force from tick "
              f"{tick}")

    def maybe_switch(self) -> None:
        """At tick k's boundary: switch in the new controllers if their tick has come."""
        if self.switch_at is None or self.switch_at[0] > self.k:
            return
        _, parts, changes = self.switch_at
        self.switch_at = None
        if self.cloud is not None:
            self.cloud.switch(parts)
        self.sc = parts["sc"]
        rec = {"tick": self.k, "set": changes}
        self.reconfigs.append(rec)
        if self.rec is not None:
            self.rec.write("/cloud/reconfig", self.k * self.Ts_ns if self.lockstep
                           else time.time_ns(), rec)
        self.say(f"tick {self.k}: reconfigured: "
                 + ", ".join(f"{a}={b}" for a, b in changes.items()))

    def start(self) -> bool:
        """At a tick boundary: restart if the UAV went away or is far ahead; the first tick
        is that of the newest sensor packet (or notice) seen.  False: not flying yet."""
        if self.jump_to is not None:       # far behind the UAV: start again there
            self.say(f"tick {self.k}: the UAV is at tick {self.jump_to}; restarting there")
            self.restart()
        if self.reset:
            self.restart()
        if self.left_at is not None:
            return False
        if self.cloud is not None and self.k >= self.sc.ticks:
            # the UAV's last tick is sc.ticks - 1: no deadline after it, unless its own
            # packets say it flies on (a longer --duration-s than this Cloud's)
            if not self.sensors.resolved(self.k):
                return False
            if not self.past_end_said:
                self.past_end_said = True
                self.say(f"tick {self.k}: the UAV flies past this Cloud's scenario "
                         f"({self.sc.ticks} ticks): do both have the same --duration-s?",
                         "warning")
        if self.cloud is None and self.joining is not None:
            return False                   # a joining shard starts from the state it is given
        if self.cloud is None:
            # the newest: an old packet replayed before the UAV's own cannot pin the Cloud
            # in the past (and a secure Cloud jumps forward to the UAV's tick anyway)
            seen = [*self.sensors.packets, *self.sensors.notices]
            if not seen:
                return False
            ready, self.prebuilt = self.prebuilt, None
            self.k, self.cloud = max(seen), (
                ready if ready is not None and ready.sc is self.sc
                else Cloud(self.design, self.sc, self.uav_id, self.m.seed))
            self.counts["restarts"] += int(self.flown_before)  # a new start only
            self.flown_before = True
            self.say(f"flying from tick {self.k}")
        self.flying = self.k
        self.maybe_switch()
        if self.handover_at is not None and self.handover_at[0] <= self.k:
            self.hand_over()
        if not self.commanding and not self.alive.get("cloud", False) and \
                "takeover" not in self.timers:   # flying, and no primary in sight: check soon
            self.set_timer("takeover", TAKEOVER_GRACE_NS)
        self.phase = "sensor"
        return True

    # ------------------------------------------------------------------ one tick
    def on_sensor(self) -> bool:
        """The sensor half of tick k: the KFLN update, PID and MPC, P(k) out.  False when
        no ACK is to be waited for (the tick is then finished here)."""
        k, rec, sensors, cloud = self.k, self.rec, self.sensors, self.cloud
        assert cloud is not None
        self.t_log = k * self.Ts_ns
        pkt = sensors.take(k)
        self.count("sensor", "used", pkt is not None)
        self.count("sensor", "late", len(sensors.stale))
        sensors.stale.clear()
        t0 = time.perf_counter()
        ct = cloud.on_sensor(k, pkt)
        t1 = time.perf_counter()
        self.mu_log.append(ct.mu)
        # catching up after an outage (real time): do not send, nor wait for the ACK.  In
        # lockstep every ACK comes (or the relay's notice of it): a standby that lags
        # behind the UAV waits for each, or its Bc and KFLN would leave the commander's
        behind = sensors.newest > k + 1
        t_ns = k * self.Ts_ns if self.lockstep else time.time_ns()
        self.pending, self.sent = (ct, t_ns, t1 - t0), False
        raw = self.publish() if self.alive["uav"] and not behind and self.commanding else None
        if rec is not None:
            telemetry.hold_control(rec, t_ns, ct, cloud.kind, (t1 - t0) * 1e6, raw)
        self.phase = "ack"
        if (behind and not self.lockstep) or not self.alive["uav"]:
            self.on_ack()
            return False
        return True

    def publish(self) -> bytes:
        """P(k) of the pending tick, with this Cloud's epoch."""
        assert self.cloud is not None and self.pending is not None
        ct, t_ns, _ = self.pending
        pkt = self.cloud.control_packet(ct, t_ns)
        pkt.epoch = self.epoch
        raw = self.codec.encode(pkt)
        self.pub.put(raw)
        self.counts["published"] += 1
        self.last_published = ct.tick
        self.epochs_published.add(self.epoch)
        self.sent = True
        return raw

    def take_over(self) -> None:
        """The primary is gone: command from now on, with a higher epoch, starting with
        the tick whose ACK is awaited (its P(k) is computed already)."""
        self.commanding, self.epoch = True, next_epoch(self.epoch, self.index)
        self.took_over_at = self.k
        if self.roles is not None:
            self.roles.role(self, "cloud")
        self.say(f"tick {self.k}: the primary Cloud is gone; taking over with epoch "
                 f"{self.epoch}")
        if self.phase == "ack" and self.pending is not None and not self.sent \
                and self.alive["uav"]:
            raw = self.publish()
            if self.rec is not None:
                self.rec.write("/cloud/tx/control", self.pending[1], raw)

    def on_ack(self) -> None:
        """The ACK half of tick k: Bc (Algorithm 1), then the KFLN's prediction."""
        k, acks, cloud = self.k, self.acks, self.cloud
        assert cloud is not None and self.pending is not None
        _, t_ns, sensor_s = self.pending
        ack = acks.take(k)
        self.count("ack", "used", ack is not None)
        self.count("ack", "late", len(acks.stale))
        acks.stale.clear()
        t2 = time.perf_counter()
        bt = cloud.on_ack(k, ack.acked_tick if ack is not None else -1)
        self.step_us.append((sensor_s + time.perf_counter() - t2) * 1e6)
        if self.rec is not None:
            telemetry.hold_bc(self.rec, t_ns, bt)
        self.pending = None
        self.k += 1
        self.ticks_done += 1
        self.phase = "start"

    # ------------------------------------------------------- shard hand-over (#10)
    def on_handover_request(self, query: Any) -> None:
        """A joining shard's request for this UAV, or its ``done`` once it flies.  Only a
        signed, fresh one counts; anything else is counted and dropped unanswered.  The
        commander answers at tick T = the next boundary + MARGIN_TICKS with its state and
        then commands on or steps down to standby; the standby raises its epoch (a later
        takeover of its own must outrank the joiner) and leaves on the joiner's ``done``,
        so a hand-over that fails leaves the UAV as it was."""
        payload = query.payload
        try:
            req = self.codec.decode(b"" if payload is None else payload.to_bytes())
        except DecodeError as exc:
            req, why = None, exc.reason
        else:
            why = ("ignored" if self.joining is not None else     # its own, or another's
                   "not_a_request" if not isinstance(req, Handover) or req.what == "state"
                   or req.uav_id != self.uav_id or shard_index(req.shard) is None else "")
        if not why and isinstance(req, Handover) and req.what == "done":
            if self.on_joined(req):            # the commander that stepped down: it heard
                self.answer(query, Handover(self.uav_id, self.k, req.t_ns, "done",
                                            self.m.shard, "primary"))
                return
            why = "ignored"
        elif not why and isinstance(req, Handover) and (
                abs(time.time_ns() - req.t_ns) > FRESH_S * 1e9
                or req.t_ns <= self.last_handover_ns):
            why = "stale"
        if why or not isinstance(req, Handover):
            if why != "ignored":
                self.refuse(f"handover_{why}")
            query.drop()
            return
        self.last_handover_ns = req.t_ns
        name = _printable(req.shard)
        if not self.commanding:           # the commander answers; this standby waits
            query.drop()
            if self.cloud is None or self.left_at is not None:
                return
            self.joiner_seen = req.t_ns
            if req.role == "primary":      # its own takeover must outrank the joiner's epoch
                self.epoch = max(self.epoch, next_epoch(self.epoch, shard_index(req.shard) or 1))
            self.say(f"tick {self.k}: shard {name} joins as this UAV's {req.role}; this "
                     "standby leaves once it flies")
            return
        k = self.k if self.phase == "start" else self.k + 1       # the next tick boundary
        if self.switch_at is not None:
            k = max(k, self.switch_at[0] + 1)           # the change in force first
        busy = self.cannot_hand_over(k + MARGIN_TICKS)
        if busy:
            self.answer(query, Handover(self.uav_id, self.k, req.t_ns, "refused", req.shard,
                                        req.role, message=busy))
            return
        self.handover_at = (k + MARGIN_TICKS, req, query, time.monotonic_ns())
        self.say(f"tick {self.k}: shard {name} joins as this UAV's {req.role}; hands over "
                 f"at tick {k + MARGIN_TICKS}")

    def after_flight(self, tick: int) -> str:
        """Why nothing can be scheduled at ``tick`` (the flight ends before it), or ""."""
        return (f"the flight ends at tick {self.sc.ticks - 1}, before tick {tick}"
                if tick >= self.sc.ticks else "")

    def cannot_hand_over(self, T: int) -> str:
        """Why this commander refuses a hand-over at tick T, or ""."""
        if self.cloud is None or self.left_at is not None:
            return "not flying this UAV"
        if T >= self.sc.ticks:
            return self.after_flight(T)
        if self.handover_at is not None:
            return f"a hand-over is scheduled at tick {self.handover_at[0]}"
        if T - MARGIN_TICKS - self.k > MAX_AHEAD_TICKS:
            return f"a change is scheduled at tick {T - MARGIN_TICKS - 1}, too far ahead"
        return ""

    def answer(self, query: Any, msg: Handover) -> bool:
        try:
            query.reply(cloud_handover_key(self.uav_id), self.codec.encode(msg))
            return True
        except Exception as exc:            # a Zenoh error: the joiner hears nothing
            self.say(f"could not answer the hand-over request: {exc}", "error")
            return False
        finally:
            query.drop()

    def hand_over(self) -> None:
        """At tick T's boundary: answer with the state, and take the new role (unless the
        request has expired meanwhile or the state cannot be sent: then nothing changes)."""
        assert self.handover_at is not None and self.cloud is not None
        _, req, query, asked = self.handover_at
        self.handover_at = None
        if time.monotonic_ns() - asked > ASK_TIMEOUT_S / 2 * 1e9:   # well before it gives up
            query.drop()
            self.say(f"tick {self.k}: the hand-over to {_printable(req.shard)} expired")
            return
        try:
            raw = encode_state(self.cloud.state(), self.changes_in_force())
            st, _ = decode_state(raw, self.cloud)
            self.cloud.restore(st)         # both ends go on from the same decoded state
        except (DecodeError, ValueError) as exc:
            self.answer(query, Handover(self.uav_id, self.k, req.t_ns, "refused", req.shard,
                                        req.role, message=f"state not sendable: {exc}"))
            return
        epoch = (next_epoch(self.epoch, shard_index(req.shard) or 1) if req.role == "primary"
                 else self.epoch)
        role = after_join(req.role, True)
        before = self.commanding, self.standby, self.epoch
        if role == "follow":               # before the answer: the joiner's "done" may
            # come at once; the commander's token stays until it does
            self.commanding, self.standby, self.epoch = False, True, epoch
            self.await_done = req.t_ns
            self.set_timer("done_timeout", int(DONE_TIMEOUT_S * 1e9))
        if not self.answer(query, Handover(self.uav_id, self.k, req.t_ns, "state", req.shard,
                                           req.role, epoch, raw)):
            self.commanding, self.standby, self.epoch = before
            self.await_done = None
            self.set_timer("done_timeout", None)
            return
        self.handovers.append({"tick": self.k, "shard": req.shard, "joined_as": req.role,
                               "this_cloud": role})
        if role == "follow":
            self.say(f"tick {self.k}: shard {_printable(req.shard)} commands now (epoch "
                     f"{epoch}); following as its standby")

    def on_joined(self, done: Handover) -> bool:
        """The joiner flies: the commander that stepped down gives up the commander's
        token (True: it says so in its answer, which the joiner waits for); the old
        standby (the one that saw its request) leaves."""
        if self.await_done is not None and self.await_done == done.t_ns:
            self.await_done, self.done_taken = None, done.t_ns
            self.set_timer("done_timeout", None)
            if self.roles is not None:
                self.roles.role(self, "standby")
            return True
        if self.done_taken == done.t_ns:       # a resent one: its answer was lost
            return True
        if self.commanding or self.joiner_seen != done.t_ns or self.left_at is not None:
            return False
        self.handovers.append({"tick": self.k, "shard": done.shard, "joined_as": done.role,
                               "this_cloud": "leave"})
        self.leave()
        return False

    def changes_in_force(self) -> dict[str, Any]:
        out = dict(self.inherited)
        for r in self.reconfigs:
            out.update(r["set"])
        return out

    def leave(self) -> None:
        self.left_at = self.k
        self.timers.clear()
        if self.roles is not None:
            self.roles.leave(self)
        self.say(f"tick {self.k}: no longer serving this UAV (a shard joined)")

    def asked_for_nothing(self) -> None:
        """A joiner's query ended without a state: ask again, up to ASKS times."""
        self.asks += 1
        if self.asks < ASKS:
            self.set_timer("reask", int(REASK_S * 1e9))
            return
        self.say(f"no Cloud of this UAV handed it over after {ASKS} requests; not serving it",
                 "error")
        self.joining = None
        self.leave()

    def on_handover_reply(self, data: bytes | None) -> None:
        """A joiner: the commander's answer (or None: the query is over)."""
        if self.joining is None or self.cloud is not None:
            return
        if data is None:
            self.asked_for_nothing()
            return
        try:
            msg = self.codec.decode(data)
            if not isinstance(msg, Handover) or msg.t_ns != self.join_asked \
                    or msg.uav_id != self.uav_id or msg.role != self.joining \
                    or msg.what == "request":
                raise DecodeError("not_an_answer")
            if msg.what == "refused":
                self.say(f"hand-over refused: {_printable(msg.message)}", "error")
                return
            changes = changes_of(msg.state)
            sc = self.sc
            cloud = self.prebuilt
            if changes or cloud is None:
                if not all(in_flight(k) for k in changes):
                    raise DecodeError("bad_field", "a change that cannot be made in flight")
                sc = sc.with_changes(changes)
                cloud = Cloud(self.design, sc, self.uav_id, self.m.seed)
            st, _ = decode_state(msg.state, cloud)
            cloud.restore(st)
        except (DecodeError, ValueError) as exc:     # ConfigError is a ValueError
            self.refuse(f"handover_{getattr(exc, 'reason', 'bad_state')}")
            self.say(f"hand-over answer refused: {exc}", "error")
            return
        self.start_from(cloud, sc, changes, msg)

    def on_done_reply(self, data: bytes | None) -> None:
        """A joiner as primary: the stepped-down commander's answer to its ``done`` (or
        None: that query is over); resent, DONE_RESEND_S apart, until it comes."""
        if self.done_acked:
            return
        if data is not None:
            try:
                msg = self.codec.decode(data)
            except DecodeError:
                return
            if isinstance(msg, Handover) and msg.what == "done" and msg.role == "primary" \
                    and msg.t_ns == self.join_asked and msg.uav_id == self.uav_id:
                self.done_acked = True
            return
        self.done_sends += 1
        if self.done_sends < DONE_SENDS:
            self.set_timer("resend_done", int(DONE_RESEND_S * 1e9))
        else:
            self.say("the Cloud this shard took over from did not answer its 'done'; it "
                     "will command again", "warning")

    def start_from(self, cloud: Cloud, sc: Scenario, changes: dict[str, Any],
                   msg: Handover) -> None:
        """A joiner: fly from tick T with the state handed over; its token now, then the
        ``done`` that lets the old standby go."""
        T = msg.tick
        for ch, box in (("sensor", self.sensors), ("ack", self.acks)):
            self.count(ch, "before_handover", box.skip_to(T))
        self.cloud, self.sc, self.k, self.inherited = cloud, sc, T, changes
        self.flown_before, self.epoch, self.prebuilt = True, msg.epoch, None
        primary = self.joining == "primary"
        role, self.joining = self.joining, None
        self.commanding, self.standby = primary, not primary
        if primary:
            self.took_over_at = T
            self.done_acked = False        # until the commander that stepped down answers
        self.handovers.append({"tick": T, "shard": msg.shard, "joined_as": msg.role,
                               "this_cloud": "joined"})
        if self.roles is not None:
            self.roles.role(self, "cloud" if primary else "standby")
            self.roles.joined(self, role)
        self.say(f"tick {T}: handed over; "
                 + (f"commanding with epoch {msg.epoch}" if primary else
                    "following as the standby"))

    def restart(self) -> None:
        """The UAV went away: the next sensor packet starts a fresh Cloud state."""
        for ch, box in (("sensor", self.sensors), ("ack", self.acks)):
            self.count(ch, "discarded", len(box.packets) + len(box.stale))
        self.sensors, self.acks, self.reset, self.base = TickInbox(), TickInbox(), False, None
        self.flying = self.jump_to = None
        self.cloud = None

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

    def after_the_uav(self) -> int:
        """Real time, the UAV gone: how many of this Cloud's last ticks came after the
        newest one heard from it.  Its clock ran on until the UAV's token went (a UAV
        stopped early, or flying a shorter --duration-s), and those ticks are not the
        flight's: counted, they read as sensor drops and deadline misses (16 % of a
        lossless fleet's sensors, interrupted after 8 s).  A UAV whose last packets were
        lost before it left loses those ticks from the figures too: from here the two
        cannot be told apart.  A Cloud that flew to its scenario's end flew only the
        flight's ticks (it stops there): nothing is left out."""
        if self.lockstep or self.alive.get("uav", False) or not self.mu_log \
                or self.k >= self.sc.ticks:
            return 0
        newest = self.k if self.phase == "ack" else self.k - 1    # of the last mu entry
        return max(0, min(len(self.mu_log), newest - self.heard))

    def summary(self) -> dict[str, Any]:
        trail = self.after_the_uav()
        mu = self.mu_log[:len(self.mu_log) - trail]
        counts = dict(self.counts)
        if trail:
            for key, ticks in self.missed.items():
                counts[key] -= sum(1 for t in ticks if t > self.heard)
        out: dict[str, Any] = {"node": "cloud", "uav_id": self.uav_id,
                               "timing": self.s.timing, "ticks": len(mu),
                               "ticks_after_the_uav_left": trail,
                               "standby": self.standby, "epoch": self.epoch,
                               "took_over_at_tick": self.took_over_at,
                               "reconfigurations": self.reconfigs,
                               "handovers": self.handovers, "left_at_tick": self.left_at,
                               "last_published_tick": self.last_published,
                               "commanded_epochs": sorted(self.epochs_published),
                               "control_requests_refused": self.refused,
                               **counts, "received": self.received(),
                               "late_sensor": self.rx["sensor"].get("late", 0),
                               "decode_errors": {r: n for ch in self.rx.values()
                                                 for r, n in ch.items() if r in DECODE_REASONS}}
        out.update(drop_metrics("sensor", np.array(mu)))
        out["sensor_deadline_miss_rate"] = (counts["sensor_deadline_misses"]
                                            / max(len(mu), 1))
        if self.one_way_us:
            out["latency_sensor_one_way_us_p50"] = _pct(self.one_way_us, 50)
            out["latency_sensor_one_way_us_p99"] = _pct(self.one_way_us, 99)
        if self.step_us:
            out["cloud_step_us_p50"] = _pct(self.step_us, 50)
            out["cloud_step_us_p99"] = _pct(self.step_us, 99)
        if self.rec is not None:           # every arrival's bucket, in the recording too
            self.rec.add_metadata("received_cloud", {"json": json.dumps(out["received"])})
        return out


class CloudNode:
    """One Cloud process: one Zenoh session, and a :class:`CloudFlight` per UAV it serves
    (one, or a fleet's).  Arrivals go to their UAV's flight; a heap of deadlines wakes the
    flights whose wait has run out."""

    def __init__(self, sc: Scenario, zopts: ZenohOptions, s: CloudNodeSettings,
                 members: list[Member], stop: StopFlag | None = None) -> None:
        self.sc, self.s = sc, s
        self.members = [dataclasses.replace(m, standby=m.standby or s.standby) for m in members]
        self.stop = stop or StopFlag()
        self.design = design(load_named_airframe(sc.flight.airframe), sc)  # before going live
        kernels.say_if_cold("cloud")
        warm = Cloud(self.design, sc, members[0].uav_id)  # every compiled kernel, before tick 0
        warm.on_sensor(0, SensorPacket(members[0].uav_id, 0, 0, (0.0,) * N_MEASUREMENTS))
        warm.on_ack(0, 0)
        first = members[0]
        self.node = ZenohNode("standby" if s.standby else "cloud", first.uav_id, zopts,
                              first.codec.flight_id)
        self.flights: dict[str, CloudFlight] = {}
        self.subs: dict[str, list[Any]] = {}
        self.tokens: dict[str, Any] = {}
        self.trunk: TrunkWriter | None = None      # --trunk: the burst's control packets
        # trunk entries not delivered, by reason (a UAV this process does not serve, junk)
        self.trunk_dropped: dict[str, int] = {}

    # ------------------------------------------------- roles (shard hand-over, #10)
    def role(self, f: CloudFlight, name: str | None) -> None:
        """Hold the liveliness token of ``name`` (cloud, standby; None: none) for f's UAV."""
        old = self.tokens.pop(f.uav_id, None)
        if name is not None:
            self.tokens[f.uav_id] = self.node.declare_alive(f.uav_id, f.codec.flight_id, name)
        if old is not None:                # after the new one: never no token at all
            self.node.undeclare(old)

    def leave(self, f: CloudFlight) -> None:
        """Stop serving f's UAV: its token, publisher, subscriptions and queryables go
        (its liveliness watch stays: it is how the process would hear of the UAV)."""
        self.role(f, None)
        for sub in self.subs.pop(f.uav_id, []):
            self.node.undeclare(sub)

    def ask_for(self, f: CloudFlight) -> None:
        """A joining shard's request for f's UAV, to the Clouds serving it."""
        if f.prebuilt is None:             # restoring the state is then all that is left
            f.prebuilt = Cloud(self.design, f.sc, f.uav_id, f.m.seed)
        f.join_asked = time.time_ns()
        req = Handover(f.uav_id, 0, f.join_asked, "request", f.m.shard, f.joining or "")
        self.node.ask(cloud_handover_key(f.uav_id), f.codec.encode(req),
                      (f.uav_id, "handover_reply"), ASK_TIMEOUT_S)
        f.say(f"joining as its {f.joining}: asked its Clouds for the state")

    def joined(self, f: CloudFlight, role: str | None) -> None:
        """A joiner flies: tell the UAV's Clouds, so its old standby goes and the
        commander it took over from gives up the commander's token."""

        done = Handover(f.uav_id, f.k, f.join_asked, "done", f.m.shard, role or "")
        self.node.ask(cloud_handover_key(f.uav_id), f.codec.encode(done),
                      (f.uav_id, "handover_done"), DONE_RESEND_S)

    def say(self, msg: str) -> None:
        if not self.s.quiet:
            print(f"[cloud] {msg}", file=sys.stderr, flush=True)

    def open(self) -> None:
        node = self.node.open()
        if self.s.trunk:
            name = f"{self.node.name}-{self.members[0].shard or self.members[0].uav_id}"
            self.trunk = trunk_writer(node.publisher(trunk_tx_key("cloud", name)),
                                      self.s.timing == "lockstep")
            node.subscribe(trunk_rx_key("cloud"), "trunk", MAX_TRUNK_BYTES)
        for m in self.members:
            # what it declares for this UAV, given up if it leaves the UAV (a shard joined)
            if self.trunk is not None:
                pub: Any = self.trunk.lane(m.uav_id, "control")
                self.subs[m.uav_id] = []
            else:
                pub = node.publisher(tx_key(m.uav_id, "control"))
                self.subs[m.uav_id] = [
                    pub, node.subscribe(rx_key(m.uav_id, "sensor"), (m.uav_id, "sensor")),
                    node.subscribe(rx_key(m.uav_id, "ack"), (m.uav_id, "ack"))]
            self.subs[m.uav_id] += [
                node.queryable(cloud_control_key(m.uav_id), (m.uav_id, "control_query")),
                node.queryable(cloud_handover_key(m.uav_id), (m.uav_id, "handover_query"))]
            # every Cloud watches the commander's token: a hand-over can make it the standby
            alive = node.watch_alive(("uav", "relay", "cloud"), uav_id=m.uav_id,
                                     flight_id=m.codec.flight_id, tag=(m.uav_id, "alive"))
            f = self.flights[m.uav_id] = CloudFlight(self.design, self.sc, self.s, m, pub,
                                                     alive, node.post)
            f.roles = self
            # a joiner's too, before the heap is settled: restoring its state is then all
            # that is left when the answer comes (ask_for)
            f.prebuilt = Cloud(self.design, f.sc, m.uav_id, m.seed)
        settle_heap()                      # no full collection in the flight
        # the tokens last: a UAV starts when it sees one, and every subscriber of the
        # process must exist by then (a sensor packet of tick 0 had no route yet).  A
        # joining shard holds its role's token before it asks (tokens of a role are one
        # to the watchers while any holds it: the commander can give its own up)
        for m in self.members:               # a joiner's once it has the state
            if m.join is None:
                self.role(self.flights[m.uav_id], "standby" if m.standby else "cloud")
        for m in self.members:
            if m.join is not None:
                self.ask_for(self.flights[m.uav_id])
        self.say(f"{listed([m.uav_id for m in self.members])}: {self.s.timing}, controller "
                 f"{self.sc.controller}, lateral loop {self.sc.lateral.placement}"
                 + ("; hot standby (silent until the primary's token goes)"
                    if self.s.standby else "") + "; waiting for sensors")

    def run(self) -> list[dict[str, Any]]:
        flights = self.flights
        wake: list[tuple[int, str]] = []          # (monotonic ns, uav): deadlines, lazily
        cpu0 = None
        try:
            self.open()
            cpu0 = time.process_time()
            left = set(flights)               # the flights still to finish: O(1) a wake
            quiet_since: int | None = time.monotonic_ns()   # until the first packet
            self._burst(flights.values(), wake, left)
            while not self.stop.set and left:
                # what has arrived first (without waiting once a wait has run out): a packet
                # that came while this process flew its other UAVs resolves its tick,
                # rather than being judged late at a deadline it met
                now = time.monotonic_ns()
                timeout = 0.2 if not wake else max(0.0, min(0.2, (wake[0][0] - now) / 1e9))
                item = self.node.get(timeout)
                if quiet_since is not None:
                    quiet_since = self._silent(quiet_since, item, now)
                if item is not None:
                    self._take(item, wake, left)
                    if self.stop.set or not left:
                        break
                now = time.monotonic_ns()
                due: dict[str, CloudFlight] = {}
                while wake and wake[0][0] <= now:   # then the waits that have run out
                    at, uid = heapq.heappop(wake)
                    f = flights[uid]
                    if at == f.scheduled:
                        f.scheduled = None
                        self._fly(f, now, wake, left)
                        due[uid] = f
                self._answered(due.values())
        finally:
            self.node.close()
        out = [f.summary() for f in flights.values()]
        if out:
            # the process's inbox and scheduling, not one flight's
            out[0].update(self.node.process_summary())
        if out and self.trunk is not None:
            out[0]["trunk"] = trunk_summary([self.trunk], self.trunk_dropped)
        if out and cpu0 is not None:     # the process's CPU while serving (bench/ per UAV-tick)
            out[0]["process_cpu_s"] = time.process_time() - cpu0
        return out

    def _take(self, item: Arrival | None, wake: list[tuple[int, str]], left: set[str]) -> None:
        """Everything that has arrived (from ``item`` on, at most DRAIN), then each flight
        it touched once: a burst (a tick of a fleet) is decoded in a row and flown in a
        row, which keeps each loop's code and data in the caches."""
        touched: dict[str, CloudFlight] = {}
        taken = 0
        while item is not None:
            if item.tag == "trunk":
                taken += self._unpack_trunk(item, touched)
            else:
                uid, ch = item.tag
                f = touched[uid] = self.flights[uid]
                f.pump(ch, item)
                taken += 1
            item = self.node.get(0.0) if taken < DRAIN else None
        self._burst(touched.values(), wake, left)

    def _burst(self, fs: Collection[CloudFlight], wake: list[tuple[int, str]],
               left: set[str]) -> None:
        """Each of ``fs`` flown once, then :meth:`_answered`."""
        if not fs:
            return
        for f in fs:
            self._fly(f, time.monotonic_ns(), wake, left)
        self._answered(fs)

    def _fly(self, f: CloudFlight, now: int, wake: list[tuple[int, str]],
             left: set[str]) -> None:
        """One flight advanced at ``now``, its records held for :meth:`_answered`."""
        self._schedule(f, f.advance(now, hand=False), wake)
        self._finished(f, left)

    def _answered(self, fs: Collection[CloudFlight]) -> None:
        """The answers of the flights just flown sent (the trunk flushed), and only then
        their records handed: a member's recording never holds up another's answer (#13;
        a flight flown twice in one burst hands both steps' records at once, their log
        times unchanged)."""
        if self.trunk is not None:
            self.trunk.flush()
        for f in fs:
            f.hand()

    def _silent(self, since: int, item: Arrival | None, now: int) -> int | None:
        """Until the first packet: once a UAV, its relay and its commanding Cloud have all
        been up for SILENT_HINT_S with nothing from them, say once what usually causes it
        (None: no more checks).  ``since``: when that began (reset while any is down, so
        a UAV or a primary that starts late is not a silence)."""
        if item is not None and (item.tag == "trunk" or item.tag[1] in ("sensor", "ack")):
            return None
        up = [f.uav_id for f in self.flights.values()
              if f.alive.get("uav") and f.alive.get("relay") and f.alive.get("cloud")]
        if not up:
            return now
        if now - since < SILENT_HINT_S * 1e9:
            return since
        self.say(f"{listed(up)} and the relay are up, but no packet has come in "
                 f"{SILENT_HINT_S:g} s: "
                 + ("a fleet's relay and its Clouds must agree on trunks (this Cloud "
                    f"{'has' if self.s.trunk else 'has no'} --trunk; start the relay "
                    f"{'with' if self.s.trunk else 'without'} it)" if self.s.fleet else
                    "is the relay serving this flight's UAV id and keys?"))
        return None

    def _unpack_trunk(self, item: Arrival, touched: dict[str, CloudFlight]) -> int:
        """A trunk from the relay: each packet to its UAV's flight, as if it had come on
        the UAV's own key (a UAV this process does not serve: counted, dropped); returns
        the entries taken, which count against the burst's DRAIN."""
        got, n = arrivals(item, CARRIES["cloud"]["rx"], self.flights, self.trunk_dropped)
        for a in got:
            uid, ch = a.tag
            f = touched[uid] = self.flights[uid]
            f.pump(ch, a)
        return max(1, n)

    def _finished(self, f: CloudFlight, left: set[str]) -> None:
        if (self.s.max_ticks is not None and f.ticks_done >= self.s.max_ticks) \
                or f.left_at is not None:
            left.discard(f.uav_id)

    def _schedule(self, f: CloudFlight, at: int | None, wake: list[tuple[int, str]]) -> None:
        """One live heap entry per flight: the wake-up its last ``advance`` asked for (an
        older entry is stale, and skipped when it pops).  A lockstep deadline moves later
        every phase (now + the stall timeout), so stale entries piled up, 2 N a tick for a
        stall timeout's worth of ticks, and popping them cost a fleet Cloud 5 % of its
        CPU: past COMPACT_PER_FLIGHT entries a flight, the stale ones are dropped at once
        (the wake-ups and ``advance`` calls stay exactly as they were)."""
        if at is not None and at != f.scheduled:
            heapq.heappush(wake, (at, f.uav_id))
            f.scheduled = at
            if len(wake) > COMPACT_PER_FLIGHT * len(self.flights):
                flights = self.flights
                wake[:] = [e for e in wake if flights[e[1]].scheduled == e[0]]
                heapq.heapify(wake)


def run(sc: Scenario, zopts: ZenohOptions, s: CloudNodeSettings, codec: Codec,
        stop: StopFlag | None = None, rec: Recorder | None = None) -> dict[str, Any]:
    """The Cloud of one UAV."""
    return CloudNode(sc, zopts, s, [Member(s.uav_id, codec, rec)], stop).run()[0]


def run_fleet(sc: Scenario, zopts: ZenohOptions, s: CloudNodeSettings, members: list[Member],
              stop: StopFlag | None = None) -> list[dict[str, Any]]:
    """One Cloud process for several UAVs: each summary as a lone Cloud's."""
    return CloudNode(sc, zopts, s, members, stop).run()
