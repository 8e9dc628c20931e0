"""Issue #10: the hand-over protocol of :class:`cloud_node.node.CloudFlight`, one piece at a
time.  Three Cloud flights (commander, standby, joiner) and a UAV front-end in one
process; the Zenoh query and the liveliness changes are played by hand (a unit test of
the state machine: the real processes are in tests/test_fleet.py).  Lockstep, so every
outcome is exact."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from cloudwing.cloud_node.cloud import Cloud
from cloudwing.cloud_node.design import design
from cloudwing.cloud_node.handover import DONE_RESEND_S, DONE_TIMEOUT_S, REASK_S, next_epoch
from cloudwing.cloud_node.node import CloudFlight, CloudNodeSettings, Member
from cloudwing.common.airframe import load_named_airframe
from cloudwing.common.auth import generate
from cloudwing.common.flight_model import D
from cloudwing.common.packets import Handover
from cloudwing.common.scenario import load_scenario
from cloudwing.common.transport import Arrival
from cloudwing.uav_node.frontend import UavFrontEnd

AF = load_named_airframe("ultrastick25e")
KEYS = generate("uav1")
SC = load_scenario("paper").with_overrides(flight__duration_s=12.0)
DESIGN = design(AF, SC)
S = CloudNodeSettings(timing="lockstep", quiet=True)


class _Payload:
    def __init__(self, raw: bytes) -> None:
        self.raw = raw

    def to_bytes(self) -> bytes:
        return self.raw


class _Query:
    """One queryable's copy of a request: its reply goes to the asker; the asker's query
    is over when every copy is dropped."""

    def __init__(self, ask: _Ask, raw: bytes) -> None:
        self.ask, self.payload, self.open = ask, _Payload(raw), True

    def reply(self, _key: str, raw: bytes) -> None:
        fleet = self.ask.fleet
        if fleet.lose_replies:
            fleet.lose_replies -= 1
            return
        time.sleep(fleet.reply_delay_s)     # the commander has moved on meanwhile
        self.ask.flight.pump(self.ask.tag, Arrival(("uav1", self.ask.tag), 0, 0, raw))

    def drop(self) -> None:
        if self.open:
            self.open = False
            self.ask.dropped()


class _Ask:
    def __init__(self, fleet: Fleet, flight: CloudFlight, raw: bytes, tag: str) -> None:
        self.fleet, self.flight, self.tag = fleet, flight, tag
        others = [f for i, f in enumerate(fleet.clouds) if f is not flight
                  and f.left_at is None and i not in fleet.dead]
        if tag == "handover_done" and fleet.lose_dones:
            fleet.lose_dones -= 1
            others = []
        self.left = len(others)
        for f in others:
            f.pump("handover_query", Arrival(("uav1", "handover_query"), 0, 0,
                                             _Query(self, raw)))
        if not others:
            self.dropped(force=True)

    def dropped(self, force: bool = False) -> None:
        self.left -= 0 if force else 1
        if self.left <= 0:
            self.flight.pump(self.tag, Arrival(("uav1", self.tag), 0, 0, None))


class Fleet:
    """The CloudNode's part (tokens, asking), by hand."""

    def __init__(self, n: int = 2, sc: Any = SC, inherited: dict | None = None) -> None:
        self.pubs: dict[int, list[bytes]] = {}
        self.clouds: list[CloudFlight] = []
        self.dead: set[int] = set()
        self.tokens: dict[int, str | None] = {}
        self.lose_replies, self.reply_delay_s, self.lose_dones = 0, 0.0, 0
        for i in range(n):
            self.add(sc, standby=i > 0, inherited=inherited)
            self.role(self.clouds[-1], "standby" if i else "cloud")

    def add(self, sc: Any = SC, standby: bool = False, join: str | None = None,
            inherited: dict | None = None) -> CloudFlight:
        i = len(self.clouds)
        out = self.pubs.setdefault(i, [])
        pub = type("Pub", (), {"put": lambda _self, raw: out.append(raw)})()
        m = Member("uav1", KEYS.codec("cloud"), standby=standby, join=join,
                   shard=f"shard{i + 1}")
        f = CloudFlight(DESIGN, sc, S, m, pub, {"uav": True, "relay": True, "cloud": True},
                        lambda item: None)
        f.roles = self
        f.inherited = dict(inherited or {})
        self.clouds.append(f)
        if join is not None:
            self.ask_for(f)
        return f

    # CloudNode's roles; the watchers see the "cloud" token while any live Cloud holds it
    # (its own included), as Zenoh shows one key's tokens to a liveliness subscriber
    def role(self, f: CloudFlight, name: str | None) -> None:
        self.tokens[self.clouds.index(f)] = name
        self.liveliness()

    def liveliness(self) -> None:
        up = any(t == "cloud" for i, t in self.tokens.items() if i not in self.dead)
        for g in self.clouds:
            if g.alive["cloud"] != up:
                g.alive["cloud"] = up
                g.event("alive", ("cloud", up))

    def leave(self, f: CloudFlight) -> None:
        self.role(f, None)

    def ask_for(self, f: CloudFlight) -> None:
        f.prebuilt = f.prebuilt or Cloud(DESIGN, f.sc, f.uav_id, f.m.seed)
        f.join_asked = time.time_ns()
        _Ask(self, f, f.codec.encode(Handover("uav1", 0, f.join_asked, "request",
                                              f.m.shard, f.joining or "")), "handover_reply")

    def joined(self, f: CloudFlight, role: str | None) -> None:
        _Ask(self, f, f.codec.encode(Handover("uav1", f.k, f.join_asked, "done", f.m.shard,
                                              role or "")), "handover_done")

    def kill(self, f: CloudFlight) -> None:
        """SIGKILL: its pending queries end, the others see its token go."""
        self.dead.add(self.clouds.index(f))
        if f.handover_at is not None:
            f.handover_at[2].drop()
        self.liveliness()


def fly(fleet: Fleet, ticks: int, at: dict[int, Any] | None = None
        ) -> tuple[np.ndarray, dict[int, list[int]]]:
    """A lockstep flight; ``at``: tick -> what to do before it.  The UAV takes the
    control packets of the highest epoch it has seen.  (states, epoch -> ticks taken)."""
    uav, ucodec = UavFrontEnd(AF, SC, 0), KEYS.codec("uav")
    epoch, taken, states = 0, {}, []
    for k in range(ticks):
        if at and k in at:
            at[k](fleet)
        live = [f for i, f in enumerate(fleet.clouds) if i not in fleet.dead]
        raw = ucodec.encode(uav.sense(k, 0))
        for f in live:
            f.pump("sensor", Arrival(("uav1", "sensor"), 0, 0, raw))
        for f in live:
            f.advance(time.monotonic_ns())
        pkts = []
        for i in range(len(fleet.clouds)):
            for r in fleet.pubs[i]:
                p = ucodec.decode(r)
                if p.epoch >= epoch:
                    epoch = p.epoch
                    pkts.append(p)
            fleet.pubs[i].clear()
        pkts = [p for p in pkts if p.epoch == epoch]
        ack = ucodec.encode(uav.act(k, pkts, 0))
        for p in pkts:
            taken.setdefault(p.epoch, []).append(k)
        for f in live:
            f.pump("ack", Arrival(("uav1", "ack"), 0, 0, ack))
            f.advance(time.monotonic_ns())
        uav.advance()
        states.append(uav.x.copy())
        assert len({p.tick for p in pkts}) == len(pkts), f"two commanders at tick {k}"
    return np.array(states), taken


REF, _ = fly(Fleet(1), 300)


def test_a_joiner_takes_over_exactly_and_the_old_standby_goes_only_once_it_flies():
    fleet = Fleet()
    states, taken = fly(fleet, 300, {100: lambda fl: fl.add(join="primary")})
    assert np.array_equal(states, REF)
    a, b, j = fleet.clouds
    T = j.handovers[0]["tick"]
    e = next_epoch(0, 3)                     # shard3's first epoch
    assert set(taken) == {0, e} and T == 111 and min(taken[e]) == T and max(taken[0]) < T
    assert a.standby and a.epoch == e and fleet.tokens[0] == "standby"
    assert b.left_at in (T - 1, T) and fleet.tokens[1] is None   # on the joiner's "done"
    assert j.commanding and fleet.tokens[2] == "cloud"


def test_a_commander_that_dies_before_the_handover_leaves_the_standby_in_charge():
    """The standby does not leave on the request; it takes over (above the joiner's
    epoch), and the joiner's next request is answered by it."""
    fleet = Fleet()
    states, taken = fly(fleet, 300, {100: lambda fl: fl.add(join="primary"),
                                     105: lambda fl: fl.kill(fl.clouds[0]),
                                     106: lambda fl: time.sleep(0.15),    # B's grace
                                     150: lambda fl: time.sleep(REASK_S + 0.1)})
    a, b, j = fleet.clouds
    assert b.took_over_at is not None and b.left_at is None
    # A; B's takeover (above the joiner's epoch, which it raised its own to on the
    # request); the joiner's, above B's
    b_epoch = next_epoch(next_epoch(0, 3), 2)
    want = {0, b_epoch, next_epoch(b_epoch, 3)}
    assert set(taken) == want, {e: (min(t), max(t)) for e, t in taken.items()}
    assert j.commanding and j.epoch == max(want) and j.asks == 1
    assert np.array_equal(states, REF)           # in step all along: the same flight


def test_a_joiner_gets_a_state_made_with_the_changes_in_force():
    nc5 = SC.with_overrides(mpc__Nc=5)
    fleet = Fleet(2, nc5, inherited={"mpc.Nc": 5})
    fly(fleet, 200, {60: lambda fl: fl.add(join="standby")})
    a, b, j = fleet.clouds
    assert j.standby and j.cloud is not None and j.cloud.mpc_lon.Nc == 5
    assert a.commanding and b.left_at is not None
    assert j.refused == {}


def test_a_state_with_a_bad_change_is_refused_at_both_ends_and_nothing_moves():
    """A change whose key runs through a value (``outer.altitude.kp.x``) used to raise a
    TypeError out of the joiner's loop: the commander now refuses to send such a state,
    and a joiner refuses to take one (counted, no exception)."""
    import msgpack

    from cloudwing.cloud_node.handover import encode_state

    fleet = Fleet(2, inherited={"outer.altitude.kp.x": 1.0})
    states, taken = fly(fleet, 200, {60: lambda fl: fl.add(join="primary")})
    a, b, j = fleet.clouds
    assert j.cloud is None and a.commanding and a.handovers == []
    assert set(taken) == {0} and np.array_equal(states, REF[:200])
    assert b.left_at is None and not b.commanding
    obj = msgpack.unpackb(encode_state(a.cloud.state(), {}), raw=False)
    obj["set"] = {"outer.altitude.kp.x": 1.0}
    forged = a.codec.encode(Handover("uav1", 200, j.join_asked, "state", "shard1", "primary",
                                     1, msgpack.packb(obj, use_bin_type=True)))
    j.pump("handover_reply", Arrival(("uav1", "handover_reply"), 0, 0, forged))
    assert j.refused == {"handover_bad_field": 1} and j.cloud is None


def test_a_slow_answer_leaves_no_gap_in_the_commanders_token():
    """The commander steps down at T but holds its token until the joiner says it flies:
    an answer that takes longer than a standby's grace (TAKEOVER_GRACE_NS) makes nobody
    take over."""
    fleet = Fleet()
    fleet.reply_delay_s = 0.15
    states, taken = fly(fleet, 250, {100: lambda fl: fl.add(join="primary")})
    a, b, j = fleet.clouds
    assert set(taken) == {0, next_epoch(0, 3)} and a.took_over_at is None
    assert np.array_equal(states, REF[:250])


def test_a_lost_answer_gives_the_uav_back_to_its_commander_then_to_the_joiner():
    """The state never reaches the joiner: the commander that stepped down commands again
    (a higher epoch) when the joiner stays silent, and answers the joiner's next request."""
    fleet = Fleet()
    fleet.lose_replies = 1
    states, taken = fly(fleet, 300, {100: lambda fl: fl.add(join="primary"),
                                     115: lambda fl: time.sleep(DONE_TIMEOUT_S + 0.1),
                                     116: lambda fl: time.sleep(REASK_S + 0.1)})
    a, b, j = fleet.clouds
    first = next_epoch(0, 3)                        # promised to the joiner, never used
    again = next_epoch(first, 1)                    # A commands again
    assert set(taken) == {0, again, next_epoch(again, 3)}, sorted(taken)
    assert j.commanding and a.standby and b.left_at is not None
    # from T until A commands again nobody did: Ba bridged those ticks (N_B = 10)
    gap = set(range(300)) - {k for ticks in taken.values() for k in ticks}
    assert gap and max(gap) - min(gap) < 10 and min(gap) == a.handovers[0]["tick"], gap
    assert float(np.max(np.abs(states[:, D] - REF[:, D]))) < 0.5     # altitude, m


def test_a_standby_joining_after_a_takeover_does_not_take_over_itself():
    """After a takeover the commander holds the commander's token, so a shard joining as
    standby sees it and follows."""
    fleet = Fleet()
    states, taken = fly(fleet, 300, {50: lambda fl: fl.kill(fl.clouds[0]),
                                     51: lambda fl: time.sleep(0.15),
                                     100: lambda fl: fl.add(join="standby")})
    a, b, j = fleet.clouds
    assert b.commanding and j.standby and not j.commanding and j.took_over_at is None
    assert set(taken) == {0, next_epoch(0, 2)}


def test_a_lost_done_is_sent_again_until_the_commander_that_stepped_down_answers():
    """The commander that stepped down would command again after DONE_TIMEOUT_S without
    the joiner's "done": the joiner resends it until that commander answers."""
    fleet = Fleet()
    fleet.lose_dones = 1
    states, taken = fly(fleet, 250, {100: lambda fl: fl.add(join="primary"),
                                     120: lambda fl: time.sleep(DONE_RESEND_S + 0.05)})
    a, b, j = fleet.clouds
    assert j.done_acked and j.done_sends == 1 and a.await_done is None
    assert fleet.tokens[0] == "standby" and b.left_at is not None
    assert set(taken) == {0, next_epoch(0, 3)} and np.array_equal(states, REF[:250])


def test_a_standby_that_lags_behind_still_waits_for_each_ack_in_lockstep():
    """A standby behind the UAV (the sensor packets of later ticks are in, their ACKs not
    yet) waits for each tick's ACK in lockstep, as the commander does.  It used to step Bc
    without it (the real-time rule for catching up after an outage), count the ACK late
    when it came, and so fly differently from the commander after a takeover (the rare
    5e-8 m mismatch of tests/test_fleet.py's join test)."""
    fleet = Fleet()
    a, b = fleet.clouds
    uav, ucodec = UavFrontEnd(AF, SC, 0), KEYS.codec("uav")
    sensors, acks = [], []                # the standby's arrivals, held back three ticks
    # (once it flies: a Cloud starts from the newest packet it sees)
    for k in range(90):
        raw = ucodec.encode(uav.sense(k, 0))
        a.pump("sensor", Arrival(("uav1", "sensor"), 0, 0, raw))
        a.advance(time.monotonic_ns())
        ack = ucodec.encode(uav.act(k, [ucodec.decode(r) for r in fleet.pubs[0]], 0))
        fleet.pubs[0].clear()
        a.pump("ack", Arrival(("uav1", "ack"), 0, 0, ack))
        a.advance(time.monotonic_ns())
        uav.advance()
        sensors.append(raw)
        acks.append(ack)
        if k < 10 or k % 3 == 2:          # its sensor packets first, then the ACKs
            for ch, held in (("sensor", sensors), ("ack", acks)):
                for r in held:
                    b.pump(ch, Arrival(("uav1", ch), 0, 0, r))
                b.advance(time.monotonic_ns())
                held.clear()
    assert b.k == a.k == 90 and "late" not in b.rx["ack"], b.rx["ack"]
    for x, y in ((b.cloud.s_lon, a.cloud.s_lon), (b.cloud.s_lat, a.cloud.s_lat)):
        assert np.array_equal(x.x, y.x) and np.array_equal(x.P, y.P)
    bs, as_ = b.cloud.bc.state(), a.cloud.bc.state()
    assert (bs["tick"], bs["i"]) == (as_["tick"], as_["i"]) and np.array_equal(bs["u"], as_["u"])


def test_a_cloud_whose_flight_is_shorter_than_the_uavs_commands_on_and_says_so():
    """A Cloud stops ticking at its scenario's last tick (no deadline misses after the
    UAV's flight), but not while the UAV's own packets say it flies on."""
    short = SC.with_overrides(flight__duration_s=2.0)          # 100 ticks
    fleet = Fleet(1, short)
    states, taken = fly(fleet, 150)
    assert np.array_equal(states, REF[:150]) and taken[0] == list(range(150))
    assert fleet.clouds[0].past_end_said


def test_a_handover_that_could_only_come_after_the_flight_is_refused():
    short = SC.with_overrides(flight__duration_s=2.0)          # 100 ticks: T = 95 + 11
    fleet = Fleet(2, short)
    states, taken = fly(fleet, 100, {95: lambda fl: fl.add(short, join="primary")})
    a, _, j = fleet.clouds
    assert set(taken) == {0} and a.handover_at is None and not j.handovers
    assert np.array_equal(states, REF[:100])
