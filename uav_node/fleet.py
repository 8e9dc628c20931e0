"""``cloudwing uav --fleet DIR``: many UAV front-ends in one process, for a lab that
emulates a fleet on a few cores (issue #10).  A real deployment runs one UAV per host.

Each member is a :class:`uav_node.node.UavNode` (its own front-end, seed, keys, Ba,
records); they share one Zenoh session and one clock.  Tick k: every member samples and
sends -> the process waits until every member's control outcome of tick k is known (or
the deadline: in real time the actuation deadline, in lockstep the stall timeout; a
member whose Cloud or relay is gone does not wait) -> every member acts and ACKs.  So
each member's tick is exactly a lone UAV's: in lockstep, bit for bit.  With ``trunk``
the members' packets to and from the relay go in one message per burst each way
(``common/trunk.py``; the relay with ``--trunk-uavs``).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from typing import Any

from cloudwing.common.errors import PeersTimeout
from cloudwing.common.heap import settle_heap
from cloudwing.common.packets import Codec
from cloudwing.common.progress import ProgressFile
from cloudwing.common.recorder import Recorder
from cloudwing.common.scenario import Scenario
from cloudwing.common.transport import (
    StopFlag,
    ZenohNode,
    ZenohOptions,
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
from cloudwing.uav_node.frontend import LateralFactory
from cloudwing.uav_node.node import (
    DRAIN_MAX,
    OVERRUN_NS,
    WAIT_SAY_S,
    UavNode,
    UavNodeSettings,
    waited,
)


def _missing(down: list[UavNode]) -> str:
    """``the Cloud of 3 UAVs (uav2 ...)``: what the UAVs still waiting lack, by peer."""
    by: dict[str, list[str]] = {}
    for m in down:
        by.setdefault(m.missing(), []).append(m.s.uav_id)
    return "; ".join(f"the {what} of {len(ids)} UAV{'s' if len(ids) > 1 else ''} ({ids[0]}"
                     + (" ...)" if len(ids) > 1 else ")") for what, ids in by.items())


@dataclass
class UavMember:
    uav_id: str
    seed: int
    codec: Codec
    rec: Recorder | None = None
    trajectory: str | None = None


class UavFleet:
    """The members' :class:`UavNode` objects over one session and one clock."""

    def __init__(self, sc: Scenario, zopts: ZenohOptions, s: UavNodeSettings,
                 members: list[UavMember], stop: StopFlag | None = None,
                 lateral: LateralFactory | None = None) -> None:
        self.sc, self.s, self.stop = sc, s, stop or StopFlag()
        self.trunk: TrunkWriter | None = None
        self.trunk_dropped: dict[str, int] = {}   # trunk entries not delivered, by reason
        self.lockstep = s.timing == "lockstep"
        self.members = {m.uav_id: UavNode(sc, m.seed, zopts, _member_settings(s, m),
                                          m.codec, self.stop, m.rec, lateral)
                        for m in members}
        first = members[0]
        self.node = ZenohNode("uav", first.uav_id, zopts, first.codec.flight_id)
        self.pubs: dict[str, tuple[Any, Any]] = {}
        self.Ts_ns = int(round(sc.flight.Ts_s * 1e9))
        self.overruns = 0

    def say(self, msg: str) -> None:
        if not self.s.quiet:
            print(f"[uav] {msg}", file=sys.stderr, flush=True)

    def open(self) -> None:
        node = self.node.open()
        if self.s.trunk:
            first = next(iter(self.members))
            self.trunk = trunk_writer(node.publisher(trunk_tx_key("uav", f"uavs-{first}")),
                                      self.lockstep)
            node.subscribe(trunk_rx_key("uav"), "trunk", MAX_TRUNK_BYTES)
        for u, m in self.members.items():
            m.node = node
            fid = m.codec.flight_id
            if self.trunk is not None:
                self.pubs[u] = (self.trunk.lane(u, "sensor"), self.trunk.lane(u, "ack"))
            else:
                self.pubs[u] = (node.publisher(tx_key(u, "sensor")),
                                node.publisher(tx_key(u, "ack")))
                node.subscribe(rx_key(u, "control"), (u, "control"))
            m.alive = node.watch_alive(("cloud", "relay", "standby"), uav_id=u, flight_id=fid,
                                       tag=(u, "alive"))
        settle_heap()                 # no full collection in the flight (common/heap.py)
        for u, m in self.members.items():     # tokens after every subscriber (routes first)
            node.declare_alive(u, m.codec.flight_id)

    def route(self, item: Any) -> list[UavNode]:
        """An arrival to the members it is for; returns them."""
        if item.tag == "trunk":
            return self.unpack_trunk(item)
        uid, ch = item.tag
        m = self.members[uid]
        if ch == "control":
            m.pump(item)
        return [m]

    def unpack_trunk(self, item: Any) -> list[UavNode]:
        """The relay's trunk: each control packet to its member, as if it had come on the
        member's own key (a UAV not of this process: counted, dropped)."""
        got, _ = arrivals(item, CARRIES["uav"]["rx"], self.members, self.trunk_dropped)
        out = []
        for a in got:
            m = self.members[a.tag[0]]
            m.pump(a)
            out.append(m)
        return out

    def flush(self) -> None:
        if self.trunk is not None:
            self.trunk.flush()

    def wait_for_peers(self) -> None:
        n = len(self.members)
        self.say(f"{n} UAVs: {self.s.timing}, {self.sc.ticks} ticks; waiting for relay and "
                 "Cloud")
        t0 = time.monotonic()
        end, t_say = t0 + self.s.wait_for_peers_s, t0 + WAIT_SAY_S
        early: list[Any] = []
        while not self.stop.set:
            down = [m for m in self.members.values() if not m.ready()]
            if not down:
                break
            now = time.monotonic()
            if now > end:
                if self.lockstep:
                    raise PeersTimeout(f"{_missing(down)} not alive after "
                                       f"{self.s.wait_for_peers_s:g} s (--wait-for-peers-s)")
                self.say(f"{_missing(down)} not alive yet: they fly on Ba and safe mode")
                break
            if now > t_say:
                t_say += WAIT_SAY_S
                self.say(f"still waiting for {_missing(down)} ({waited(now - t0, self.s)})")
            item = self.node.get(0.05)
            if item is not None and (item.tag == "trunk" or item.tag[1] == "control"):
                early.append(item)
        time.sleep(0.3)   # let the routes of the peers' subscribers settle (paper-notes §10)
        for item in early:
            self.route(item)

    def await_all(self, k: int, t_k: int, active: list[UavNode]) -> None:
        """Until every active member's control outcome of tick k is known, or the
        deadline; a lockstep member whose peers are gone does not hold the others."""
        if self.lockstep:
            deadline = time.monotonic_ns() + int(self.s.stall_timeout_s * 1e9)
        else:
            deadline = t_k + int(self.s.actuation_deadline * self.Ts_ns)
        waiting = {m.s.uav_id for m in active if not m.control.resolved(k)
                   and not (self.lockstep and not m.peers_up())}
        while waiting and not self.stop.set:
            left = deadline - time.monotonic_ns()
            if left <= 0:
                for u in waiting:
                    m = self.members[u]
                    m.counts["stalls" if self.lockstep else "deadline_misses"] += 1
                break
            item = self.node.get(left / 1e9)
            if item is None:
                continue
            for m in self.route(item):
                u = m.s.uav_id
                if u in waiting and (m.control.resolved(k)
                                     or (self.lockstep and not m.peers_up())):
                    waiting.discard(u)
        if not self.lockstep:
            for _ in range(DRAIN_MAX * len(active)):   # what is already queued, boundedly
                item = self.node.get(0.0)
                if item is None:
                    break
                self.route(item)

    def pace(self, t_k: int, active: list[UavNode]) -> None:
        """Real time: wait for tick k's start (one clock for the fleet)."""
        if self.lockstep:
            return
        now = time.monotonic_ns()
        if now < t_k:
            time.sleep((t_k - now) / 1e9)
        elif now - t_k > OVERRUN_NS:
            self.overruns += 1
            for m in active:
                m.counts["overruns"] += 1

    def tick(self, k: int, t_k: int, active: list[UavNode]) -> None:
        for m in active:
            m.look_for_cloud(k)
        self.pace(t_k, active)
        sent = [m.begin(k, self.pubs[m.s.uav_id][0]) for m in active]
        self.flush()
        self.await_all(k, t_k, active)
        for m, t_sent in zip(active, sent, strict=True):
            if not m.finish(k, t_sent, self.pubs[m.s.uav_id][1]):
                m.finished = True
        self.flush()
        for m in active:           # the records once every ACK of the burst is out (#13)
            if m.rec is not None:
                m.rec.hand()

    def progress(self, k: int, active: list[UavNode]) -> None:
        members = self.members.values()
        on_time = sum(m.counts["control_on_time"] for m in members) / max(
            len(members) * (k + 1), 1)
        self.say(f"t = {(k + 1) * self.sc.flight.Ts_s:5.1f} s  {len(active)} UAVs flying, "
                 f"control on time {on_time:.0%}"
                 + (f", {self.overruns} late ticks" if self.overruns else ""))

    def run(self) -> list[dict[str, Any]]:
        members = list(self.members.values())
        try:
            self.open()
            self.wait_for_peers()
            t0 = time.monotonic_ns()
            for m in members:
                m.t0 = t0
            t_start, cpu0 = time.perf_counter(), time.process_time()
            next_progress = self.s.progress_every_s
            flown, Ts, n = ProgressFile(self.s.progress_file), self.sc.flight.Ts_s, 0
            for k in range(self.sc.ticks):
                active = [m for m in members if not m.finished]
                if self.stop.set or not active:
                    break
                self.tick(k, t0 + k * self.Ts_ns, active)
                n = k + 1                     # ticks flown
                flown.update(n * Ts)
                if n * Ts >= next_progress:
                    next_progress += self.s.progress_every_s
                    self.progress(k, active)
            flown.close(n * Ts)
            wall, cpu = time.perf_counter() - t_start, time.process_time() - cpu0
        finally:
            self.node.close()
        out = []
        for m in members:
            m.counts["wall_s"] = wall
            if m.s.trajectory:
                m.record.save_npz(m.s.trajectory)
            out.append(m.summary())
            if m.rec is not None:          # every arrival's bucket, in the recording too
                m.rec.add_metadata("received_uav", {"json": json.dumps(
                    {"control": out[-1]["received_control"]})})
        if out:
            out[0]["process_cpu_s"] = cpu
            out[0].update(self.node.process_summary())
            if self.trunk is not None:
                out[0]["trunk"] = trunk_summary([self.trunk], self.trunk_dropped)
        return out


def _member_settings(s: UavNodeSettings, m: UavMember) -> UavNodeSettings:
    import dataclasses

    return dataclasses.replace(s, uav_id=m.uav_id, trajectory=m.trajectory, quiet=True,
                               progress_file=None)


def run_fleet(sc: Scenario, zopts: ZenohOptions, s: UavNodeSettings, members: list[UavMember],
              stop: StopFlag | None = None, lateral: LateralFactory | None = None
              ) -> list[dict[str, Any]]:
    return UavFleet(sc, zopts, s, members, stop, lateral).run()
