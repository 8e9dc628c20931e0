"""``cloudwing relay``: forwards tx -> rx per channel through a loss profile (user-space netem).

Runs as a Zenoh router by default (no zenohd binary is needed; a real zenohd can route
instead, with the relay as a client).  The profile can be replaced while flying through
the queryable ``cloudwing/<uav>/relay/control`` (``cloudwing relay set --profile F``);
each change is printed and published on ``cloudwing/<uav>/relay/events``.
"""

from __future__ import annotations

import heapq
import json
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from cloudwing.common.channels import RELAY_IN, RELAY_OUT
from cloudwing.common.errors import ConfigError
from cloudwing.common.heap import settle_heap
from cloudwing.common.packets import Codec, DecodeError, RelayControl, RelayReply, fresh_request
from cloudwing.common.recorder import Recorder
from cloudwing.common.signals import DECISIONS, pack_decisions
from cloudwing.common.transport import (
    Arrival,
    StopFlag,
    ZenohNode,
    ZenohOptions,
    listed,
    relay_control_key,
    relay_events_key,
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
from cloudwing.netem.profile import CHANNEL_NAMES, Profile, profile_from_text
from cloudwing.netem.relay_core import Decision, RelayCore

DRAIN = 256           # with a trunk: arrivals taken before the trunk goes out
RELEASE_EVERY = 32    # a trunk's entries between two looks at the delayed packets


@dataclass(frozen=True)
class RelayNodeSettings:
    uav_id: str = "uav1"
    timing: str = "realtime"
    quiet: bool = False
    # a fleet's relay: what goes to and comes from the Clouds in trunks (common/trunk.py),
    # and (trunk_uavs) to and from a lab's emulators of many UAVs
    trunk: bool = False
    trunk_uavs: bool = False


def _say(quiet: bool, msg: str) -> None:
    if not quiet:
        print(f"[relay] {msg}", file=sys.stderr, flush=True)


@dataclass
class Lane:
    """What the relay holds for one UAV: its loss state, its keys and its outputs."""
    core: RelayCore
    rec: Recorder | None = None
    pubs: dict[str, Any] = field(default_factory=dict)
    events: Any = None
    changes: list[dict[str, Any]] = field(default_factory=list)
    refused: dict[str, int] = field(default_factory=dict)

    def summary(self, timing: str) -> dict[str, Any]:
        core = self.core
        counts = {c: dict(v) for c, v in core.counts.items()}
        if self.rec is not None:           # every packet's outcome, in the recording too
            self.rec.add_metadata("received_relay", {"json": json.dumps(counts)})
        return {"node": "relay", "uav_id": core.uav_id, "timing": timing, "counts": counts,
                "profile": core.profile.name, "profile_changes": self.changes,
                "control_requests_refused": self.refused}


@dataclass(frozen=True)
class LaneSpec:
    """One UAV the relay serves: its id, loss seed, codec and recorder."""
    uav_id: str
    seed: int
    codec: Codec
    rec: Recorder | None = None


def run(profile: Profile, seed: int, Ts_s: float, zopts: ZenohOptions, s: RelayNodeSettings,
        codec: Codec, stop: StopFlag | None = None, rec: Recorder | None = None
        ) -> dict[str, Any]:
    """The relay of one UAV."""
    return run_fleet(profile, Ts_s, zopts, s, [LaneSpec(s.uav_id, seed, codec, rec)],
                     stop)[0]


def run_fleet(profile: Profile, Ts_s: float, zopts: ZenohOptions, s: RelayNodeSettings,
              specs: list[LaneSpec], stop: StopFlag | None = None) -> list[dict[str, Any]]:
    """One relay process for several UAVs, each through its own loss state and seed (so
    each UAV's losses are those of a lone relay with its seed)."""
    stop = stop or StopFlag()
    lockstep = s.timing == "lockstep"
    lanes = {sp.uav_id: Lane(RelayCore(profile, sp.seed, Ts_s, lockstep,
                                       sp.uav_id, sp.codec), sp.rec) for sp in specs}
    Ts_ns = int(round(Ts_s * 1e9))
    first = specs[0]
    node = ZenohNode("relay", first.uav_id, zopts, first.codec.flight_id).open()
    heap: list[tuple[int, int, str, str, bytes]] = []
    seq = 0
    cpu0 = time.process_time()
    # side -> the trunk to it: each side's packets in one message per burst each way
    trunks: dict[str, TrunkWriter] = {}
    dropped: dict[str, int] = {}          # trunk entries not forwarded, by reason
    try:
        for side, on in (("cloud", s.trunk), ("uav", s.trunk_uavs)):
            if on:
                trunks[side] = trunk_writer(node.publisher(trunk_rx_key(side)), lockstep)
                node.subscribe(trunk_tx_key(side), f"trunk:{side}", MAX_TRUNK_BYTES)
        to = {c: side for side, w in CARRIES.items() for c in w["rx"] if side in trunks}
        for uid, lane in lanes.items():
            lane.pubs = {c: trunks[to[c]].lane(uid, c) if c in to else
                         node.publisher(rx_key(uid, c)) for c in CHANNEL_NAMES}
            lane.events = node.publisher(relay_events_key(uid))
            for c in CHANNEL_NAMES:
                node.subscribe(tx_key(uid, c), (uid, c))
            node.queryable(relay_control_key(uid), (uid, "control_query"))
        settle_heap()                       # no full collection in the flight
        for uid, lane in lanes.items():       # tokens after every subscriber (routes first)
            node.declare_alive(uid, lane.core.codec.flight_id)
        _say(s.quiet, f"{listed(list(lanes))}: {s.timing}, profile '{profile.name}', seed "
             + (f"{first.seed}" if len(specs) == 1 else f"{first.seed}.."
                f"{specs[-1].seed}"))
        while not stop.set:
            _release(heap, lanes)
            for w in trunks.values():
                w.flush()
            timeout = 0.1 if not heap else max(0.0, (heap[0][0] - time.monotonic_ns()) / 1e9)
            item = node.get(min(timeout, 0.1))
            taken = 0
            while item is not None:     # all that has come, then one trunk out
                taken += 1
                if isinstance(item.tag, str):          # trunk:<side>
                    seq = _from_trunk(lanes, item, item.tag[6:], Ts_ns, heap, seq, dropped)
                elif item.tag[1] == "control_query":
                    _answer(lanes[item.tag[0]], item, s)
                else:
                    seq = _forward(lanes[item.tag[0]], item.tag[1], item, Ts_ns, heap, seq)
                if heap:
                    _release(heap, lanes)              # delays stay as the profile says
                item = node.get(0.0) if trunks and taken < DRAIN else None
        for w in trunks.values():       # what the last burst left (stopped in a drain)
            w.flush()
    finally:
        node.close()
    out = [lane.summary(s.timing) for lane in lanes.values()]
    out[0].update(node.process_summary())
    if trunks:
        out[0]["trunk"] = trunk_summary(trunks.values(), dropped)
    out[0]["process_cpu_s"] = time.process_time() - cpu0   # while serving (bench/)
    return out


def _from_trunk(lanes: dict[str, Lane], item: Arrival, side: str, Ts_ns: int, heap: list,
                seq: int, dropped: dict[str, int]) -> int:
    """A trunk from a process of ``side``: each packet through its UAV's lane, as if it
    had come on the UAV's own key (the delayed packets that fall due meanwhile go out
    every RELEASE_EVERY entries, so a long trunk does not hold them)."""
    got, _ = arrivals(item, CARRIES[side]["tx"], lanes, dropped)
    for i, a in enumerate(got):
        if heap and i % RELEASE_EVERY == 0:
            _release(heap, lanes)
        uid, ch = a.tag
        seq = _forward(lanes[uid], ch, a, Ts_ns, heap, seq)
    return seq


def _release(heap: list, lanes: dict[str, Lane]) -> None:
    """Put out the delayed packets that are due."""
    now = time.monotonic_ns()
    while heap and heap[0][0] <= now:
        _, _, uid, ch, data = heapq.heappop(heap)
        lane = lanes[uid]
        lane.pubs[ch].put(data)
        if lane.rec is not None:
            lane.rec.write(RELAY_OUT[ch], time.time_ns(), data)


def _answer(lane: Lane, item: Any, s: RelayNodeSettings) -> None:
    """One request to the control endpoint, answered with the relay's signature."""
    core, rec = lane.core, lane.rec
    reply = _control(core, item.data, s, lane.changes, lane.refused)
    if reply.ok and reply.message.startswith("profile"):
        lane.events.put(json.dumps(lane.changes[-1]).encode())
        if rec is not None:
            rec.write("/relay/profile", lane.changes[-1]["t_ns"], lane.changes[-1])
    try:
        item.data.reply(relay_control_key(core.uav_id), core.codec.encode(reply))
    finally:
        item.data.drop()


def _forward(lane: Lane, ch: str, item: Any, Ts_ns: int, heap: list, seq: int) -> int:
    """One packet from a tx key through the loss profile; returns the heap's sequence."""
    core, rec = lane.core, lane.rec
    emits, decisions = core.process(ch, item.data, item.t_mono_ns)
    now = []
    for e in emits:               # out first: a lockstep tick waits on it, not on the file
        if e.due_ns > item.t_mono_ns:
            seq += 1
            heapq.heappush(heap, (e.due_ns, seq, core.uav_id, e.channel, e.data))
        else:
            lane.pubs[e.channel].put(e.data)
            now.append(e)
    if rec is not None:           # in and out; the decisions packed (common/signals.py)
        t_log = item.t_wall_ns
        if core.lockstep and decisions and decisions[-1].tick >= 0:
            t_log = decisions[-1].tick * Ts_ns
        # handed at once, in one call: holding them until no packet waited made the relay
        # hand 2.6 times a tick for its 3 packets, each hand dearer (profile_lockstep --calls)
        held = rec.held
        held.append((RELAY_IN[ch], t_log, item.data))
        for e in now:
            held.append((RELAY_OUT[e.channel], t_log, e.data))
        if decisions:
            rec.held_packed.append((DECISIONS, t_log, pack_decisions(decisions),
                                    len(decisions)))
        rec.hand()
    return seq


def _control(core: RelayCore, query: Any, s: RelayNodeSettings,
             changes: list[dict[str, Any]], refused: dict[str, int]) -> RelayReply:
    """A request to the control endpoint: only a fresh one signed with the operator's key
    counts (its time within FRESH_S of the relay's clock, and later than the last one
    taken, so a captured request cannot be replayed); the reply carries the request's
    time, so the operator can tell it from an old reply."""
    asked = 0

    def reply(ok: bool, msg: str) -> RelayReply:
        return RelayReply(core.uav_id, 0, asked, ok, msg, core.profile.name)
    payload = query.payload
    try:
        req = fresh_request(core.codec, None if payload is None else payload.to_bytes(),
                            core.last_request_ns, time.time_ns())
        asked = core.last_request_ns = req.t_ns
    except DecodeError as exc:
        asked = exc.t_ns
        refused[exc.reason] = refused.get(exc.reason, 0) + 1
        _say(s.quiet, f"refused a control request ({exc.reason})")
        return reply(False, f"refused: {exc} (requests must be fresh and signed with the "
                     "operator key)")
    if req.command == "status":
        return reply(True, "status: " + json.dumps({c: dict(v) for c, v in core.counts.items()}))
    if req.command != "set_profile":
        return reply(False, f"unknown command {req.command!r} (set_profile, status)")
    try:
        profile = profile_from_text(req.profile_toml, "profile sent to the relay")
    except ConfigError as exc:
        return reply(False, str(exc))
    old = core.profile.name
    core.set_profile(profile)
    change = {"t_ns": time.time_ns(), "from": old, "to": profile.name,
              "profile": profile.to_table()}
    changes.append(change)
    _say(s.quiet, f"profile changed while flying: '{old}' -> '{profile.name}'")
    return reply(True, f"profile '{profile.name}' in force")


def send_control(zopts: ZenohOptions, uav_id: str, command: str, codec: Codec,
                 profile_toml: str = "", timeout_s: float = 5.0, key: str | None = None,
                 who: str = "relay") -> RelayReply:
    """Client side of ``cloudwing relay set|status`` (and ``cloud set``: ``key`` its
    control key): signed with the operator key; only a reply signed under the relay key
    is believed."""
    node = ZenohNode("relayctl", uav_id, zopts).open()
    try:
        asked = time.time_ns()
        req = codec.encode(RelayControl(uav_id, 0, asked, command, profile_toml))
        replies = node.session.get(key or relay_control_key(uav_id), payload=req,
                                   timeout=timeout_s)
        for r in replies:
            if r.ok is not None:
                try:
                    msg = codec.decode(r.ok.payload.to_bytes())
                except DecodeError:
                    continue
                if isinstance(msg, RelayReply) and msg.t_ns == asked:   # to this request
                    return msg
        raise ConfigError(who, uav_id, f"did not answer within {timeout_s:g} s (is a {who} "
                          f"for this UAV running and reachable?)")
    finally:
        node.close()


__all__ = ["run", "run_fleet", "send_control", "RelayNodeSettings", "LaneSpec", "Decision"]
