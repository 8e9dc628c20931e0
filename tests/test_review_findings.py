"""Issue #8, found by review: each a way a packet from outside could once hurt a node."""

from __future__ import annotations

import os
import stat
import time

import msgpack
import pytest

from cloudwing.common.auth import generate
from cloudwing.common.packets import SCHEMA_VERSION, AckPacket, Codec, RelayControl, SensorPacket
from cloudwing.common.scenario import load_scenario
from cloudwing.common.transport import Arrival, ZenohOptions
from cloudwing.netem.profile import ChannelSpec, LossSpec, Profile
from cloudwing.netem.relay_core import STALE_TICKS, RelayCore

KEYS = generate("uav1")
UAV, RELAY = KEYS.codec("uav"), KEYS.codec("relay")
GE = Profile(sensor=ChannelSpec(loss=LossSpec(model="gilbert_elliott", p=0.1, r=0.5)))


def sensor(tick: int, codec: Codec = UAV) -> bytes:
    return codec.encode(SensorPacket("uav1", tick, 0, (0.0,) * 11))


def test_a_negative_tick_cannot_crash_the_relay():
    import struct
    import zlib

    head = bytes((SCHEMA_VERSION, 0)) + msgpack.packb(
        [1, "uav1", 0, -1, 0, [0.0] * 11, -1, -1, False], use_bin_type=True)
    core = RelayCore(GE, 0, 0.02, False, "uav1", Codec(0, None))
    emits, decisions = core.process("sensor", head + struct.pack(">I", zlib.crc32(head)), 0)
    assert decisions[0].outcome == "undecodable"


def test_the_relay_gives_no_fate_to_a_replay_of_the_past_nor_to_the_wrong_channel():
    core = RelayCore(GE, 0, 0.02, False, "uav1", RELAY)
    core.process("sensor", sensor(60_000), 0)
    t0 = time.perf_counter()
    for t in range(100):                  # old ticks: once O(tick) each under Gilbert-Elliott
        core.process("sensor", sensor(t), 0)
    assert time.perf_counter() - t0 < 5.0
    assert core.counts["sensor"]["stale"] == 100
    core.process("sensor", sensor(60_000 - STALE_TICKS), 0)      # inside the window: a fate
    assert core.counts["sensor"]["stale"] == 100
    core.process("control", UAV.encode(AckPacket("uav1", 60_001, 0, 1)), 0)
    assert core.counts["control"]["wrong_channel"] == 1


class _Query:
    def __init__(self, raw: bytes) -> None:
        self.payload = type("P", (), {"to_bytes": lambda _self: raw})()


def test_an_operator_request_is_taken_once_and_only_when_fresh():
    from cloudwing.netem.relay import RelayNodeSettings, _control

    op = KEYS.codec("operator")
    core = RelayCore(GE, 0, 0.02, False, "uav1", RELAY)
    refused: dict[str, int] = {}
    changes: list = []
    s = RelayNodeSettings(quiet=True)
    req = op.encode(RelayControl("uav1", 0, time.time_ns(), "status"))
    ok = _control(core, _Query(req), s, changes, refused)
    assert ok.ok and ok.t_ns == op.decode(req).t_ns            # it answers this request
    again = _control(core, _Query(req), s, changes, refused)     # the same bytes, replayed
    assert not again.ok and refused == {"stale": 1}
    old = op.encode(RelayControl("uav1", 0, time.time_ns() - 3600 * 10**9, "status"))
    assert not _control(core, _Query(old), s, changes, refused).ok
    assert refused == {"stale": 2}


def test_an_arrival_at_the_cloud_is_counted_once():
    """A second copy of sensor k arriving after k was taken: `late`, not also `duplicate`."""
    from cloudwing.cloud_node.node import CloudFlight, CloudNodeSettings, Member

    sc = load_scenario("paper", {"flight": {"duration_s": 1.0}})
    node = CloudFlight(None, sc, CloudNodeSettings(quiet=True), Member("uav1", UAV), None,
                       {"uav": True, "relay": True})
    node.flying = 5

    def arrive(raw: bytes) -> None:
        node.pump("sensor", Arrival(("uav1", "sensor"), time.monotonic_ns(), time.time_ns(),
                                    raw))
    arrive(sensor(5))
    node.count("sensor", "used", node.sensors.take(5) is not None)    # as tick() does
    arrive(sensor(5))
    arrive(sensor(5))
    got = node.received()["sensor"]
    assert got["total"] == 3 and got.get("late") == 2 and got.get("pending", 0) == 0, got


def test_keys_forced_over_an_open_file_are_private_again(tmp_path):
    from cloudwing.common.auth import write

    write(generate("uav1"), tmp_path)
    os.chmod(tmp_path / "link.key", 0o644)
    write(generate("uav1"), tmp_path, force=True)
    assert stat.S_IMODE((tmp_path / "link.key").stat().st_mode) == 0o600


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_relay_notices_count_only_in_lockstep(mode):
    from cloudwing.common.packets import RelayNotice
    from cloudwing.uav_node.node import UavNode, UavNodeSettings

    sc = load_scenario("paper", {"flight": {"duration_s": 1.0}})
    uav = UavNode(sc, 0, ZenohOptions(), UavNodeSettings(quiet=True, timing=mode), UAV)
    raw = RELAY.encode(RelayNotice("uav1", 0, 0, "control", "dropped"))
    uav.pump(Arrival("control", time.monotonic_ns(), time.time_ns(), raw))
    want = "notice" if mode == "lockstep" else "notice_not_lockstep"
    assert uav.received() == {want: 1, "total": 1}
    assert uav.control.resolved(0) == (mode == "lockstep")


def test_a_cloud_that_has_left_its_uav_records_what_came_before(tmp_path):
    """Issue #13: the Cloud holds its arrivals' records until its step is done; one that
    has left its UAV (a shard took it over) hands them at its next step, not at its end."""
    from cloudwing.cloud_node.node import CloudFlight, CloudNodeSettings, Member
    from cloudwing.common.recorder import Recorder, iter_file

    sc = load_scenario("paper", {"flight": {"duration_s": 1.0}})
    rec = Recorder(tmp_path / "cloud.mcap", "cloud", announce=False)
    rec.raw("/cloud/rx/sensors", fields=False)
    node = CloudFlight(None, sc, CloudNodeSettings(quiet=True), Member("uav1", UAV, rec),
                       None, {"uav": True, "relay": True})
    node.flying = 5
    try:
        node.pump("sensor", Arrival(("uav1", "sensor"), time.monotonic_ns(), time.time_ns(),
                                    sensor(5)))
        assert len(rec.held) == 1                 # held: the step is not done
        node.left_at = 5                          # as leave() does
        node.advance(time.monotonic_ns())
        assert not rec.held and rec.written == 1
    finally:
        rec.close()
    assert [t for t, *_ in iter_file(tmp_path / "cloud.mcap")] == ["/cloud/rx/sensors"]


class _Events:
    """What a burst did, in its order (the fakes of a fleet's members below append to it)."""

    def __init__(self) -> None:
        self.log: list[tuple[str, str]] = []

    def rec(self, who: str) -> object:
        import types

        return types.SimpleNamespace(hand=lambda: self.log.append(("hand", who)))


def _phases(log: list[tuple[str, str]]) -> tuple[list[str], list[str], list[str]]:
    """The members that answered before the trunk was flushed, those handed before it,
    and those handed after it."""
    flushed = log.index(("flush", "trunk"))
    return (sorted(w for e, w in log[:flushed] if e == "answer"),
            sorted(w for e, w in log[:flushed] if e == "hand"),
            sorted(w for e, w in log[flushed:] if e == "hand"))


def test_a_fleet_cloud_hands_its_burst_s_records_once_every_answer_is_out():
    """Issue #13: in a fleet's burst no member's recording holds up another's answer: the
    Cloud flies every member, sends the trunk, and only then hands their records."""
    import types

    from cloudwing.cloud_node.node import CloudFlight, CloudNode

    ev = _Events()

    def flight(uid: str) -> CloudFlight:
        f = CloudFlight.__new__(CloudFlight)
        f.uav_id, f.rec, f.left_at, f.timers, f.scheduled = uid, ev.rec(uid), None, {}, None
        f.fly = lambda now: ev.log.append(("answer", uid))
        return f

    node = types.SimpleNamespace(
        trunk=types.SimpleNamespace(flush=lambda: ev.log.append(("flush", "trunk"))),
        _schedule=lambda f, at, wake: None, _finished=lambda f, left: None)
    node._fly = types.MethodType(CloudNode._fly, node)      # the real ones, as run() uses
    node._answered = types.MethodType(CloudNode._answered, node)
    CloudNode._burst(node, [flight("uav1"), flight("uav2"), flight("uav3")], [], set())
    members = ["uav1", "uav2", "uav3"]
    assert _phases(ev.log) == (members, [], members), ev.log


def test_a_fleet_emulator_hands_its_tick_s_records_once_every_ack_is_out():
    """Issue #13, the UAVs' side: the emulator sends every member's ACK (its trunk), then
    hands the members' records of the tick."""
    import types

    from cloudwing.uav_node.fleet import UavFleet

    ev = _Events()

    def member(uid: str) -> object:
        return types.SimpleNamespace(
            s=types.SimpleNamespace(uav_id=uid), rec=ev.rec(uid), finished=False,
            look_for_cloud=lambda k: None, begin=lambda k, pub: 0,
            finish=lambda k, sent, pub: ev.log.append(("answer", uid)) or True)

    active = [member("uav1"), member("uav2")]
    fleet = types.SimpleNamespace(
        pubs={m.s.uav_id: (None, None) for m in active}, pace=lambda t_k, a: None,
        await_all=lambda k, t_k, a: None, flush=lambda: ev.log.append(("flush", "trunk")))
    UavFleet.tick(fleet, 3, 0, active)
    log = ev.log[ev.log.index(("answer", "uav1")):]    # after the sensors' flush
    assert _phases(log) == (["uav1", "uav2"], [], ["uav1", "uav2"]), ev.log


def test_a_lone_uav_hands_its_tick_s_records_after_its_ack():
    """Issue #13: the lone UAV node holds its tick's records (``hold_tick`` in ``finish``,
    which a fleet's emulator shares) and hands them once its ACK is out."""
    import types

    from cloudwing.uav_node.node import UavNode

    ev = _Events()
    uav = types.SimpleNamespace(
        rec=ev.rec("uav1"), look_for_cloud=lambda k: None, pace=lambda k: 0,
        begin=lambda k, pub: 0, await_control=lambda k, t_k: None,
        finish=lambda k, sent, pub: ev.log.append(("answer", "uav1")) or True)
    assert UavNode.tick(uav, 3, None, None) is True
    assert ev.log == [("answer", "uav1"), ("hand", "uav1")]
