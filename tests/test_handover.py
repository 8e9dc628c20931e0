"""Issue #10, a shard joining a flying fleet: the Cloud state it is handed (pure parts;
the processes are in tests/test_fleet.py)."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from cloudwing.cloud_node.cloud import Cloud
from cloudwing.cloud_node.design import design
from cloudwing.cloud_node.handover import after_join, decode_state, encode_state
from cloudwing.common.airframe import load_named_airframe
from cloudwing.common.packets import Codec, DecodeError, Handover
from cloudwing.common.scenario import load_scenario
from cloudwing.uav_node.frontend import UavFrontEnd

AF = load_named_airframe("ultrastick25e")
T = 300          # the hand-over tick


def _handed(src: Cloud, dst: Cloud, changes: dict | None = None) -> dict:
    st, got = decode_state(encode_state(src.state(), changes or {}), dst)
    assert got == (changes or {})
    return st


def _fly(sc, hand_over: bool, ticks: int = 700):
    """A closed loop in-process with losses on both links (every 7th sensor packet and
    every 5th ACK and control packet lost); with ``hand_over`` a second Cloud takes over
    at tick T from the first one's state, which follows on (fed the same packets).
    (states, the commander's sequences, the follower's sequences from T)."""
    d = design(AF, sc)
    uav, cloud = UavFrontEnd(AF, sc, 3), Cloud(d, sc)
    other = None
    states, seqs, followed = [], [], []
    for k in range(ticks):
        if hand_over and k == T:
            other = Cloud(d, sc)
            st = _handed(cloud, other)
            other.restore(st)
            cloud.restore(_handed(cloud, other))    # both ends from the decoded state
            cloud, other = other, cloud
        pkt = uav.sense(k, 0)
        pkt = None if k % 7 == 3 else pkt
        ct = cloud.on_sensor(k, pkt)
        seqs.append(ct.seq.copy())
        if other is not None:
            followed.append(other.on_sensor(k, pkt).seq.copy())
        lost = k % 5 == 2
        ack = uav.act(k, [] if lost else [cloud.control_packet(ct, 0)], 0)
        acked = -1 if k % 5 == 4 else ack.acked_tick
        cloud.on_ack(k, acked)
        if other is not None:
            other.on_ack(k, acked)
        uav.advance()
        states.append(uav.x.copy())
    return np.array(states), np.array(seqs), followed


def test_a_handed_over_cloud_flies_the_flight_bit_for_bit_and_stays_in_step():
    sc = load_scenario("paper").with_overrides(network__bc_sync_from_sensor=True)
    ref, ref_seq, _ = _fly(sc, False)
    got, seq, followed = _fly(sc, True)
    assert np.array_equal(got, ref) and np.array_equal(seq, ref_seq)
    assert all(np.array_equal(a, b) for a, b in zip(followed, seq[T:], strict=True))


def test_with_osqp_both_ends_go_on_identically_and_near_the_flight_without_it():
    sc = load_scenario("paper").with_overrides(mpc__Nc=5)
    ref, ref_seq, _ = _fly(sc, False, 500)
    got, seq, followed = _fly(sc, True, 500)
    assert np.array_equal(got[:T], ref[:T])
    assert all(np.array_equal(a, b) for a, b in zip(followed, seq[T:], strict=True))
    # OSQP's own iterate (its z) is not carried over: the solves after the hand-over
    # may differ from those without it at the solver's tolerance (none did in this flight)
    assert float(np.max(np.abs(seq - ref_seq))) <= 1e-4


def _state_bytes(**change) -> tuple[bytes, Cloud]:
    sc = load_scenario("paper")
    c = Cloud(design(AF, sc), sc)
    obj = msgpack.unpackb(encode_state(c.state(), {}), raw=False)
    for k, v in change.items():
        if "." in k:
            a, b = k.split(".")
            obj[a][b] = v
        else:
            obj[k] = v
    return msgpack.packb(obj, use_bin_type=True), c


@pytest.mark.parametrize("change", [
    {"x_lon": b"\0" * 8},                                   # wrong shape
    {"x_lon": np.full(4, np.nan).tobytes()},               # not finite
    {"xi": 1},                                              # an int where a float goes
    {"pid_h": [0.0, 0.0, 0.0]},
    {"resyncs": -1},
    {"bc.i": 99},
    {"bc.sent": [[0, np.zeros((5, 4)).tobytes(), None]] * 50},    # more than Bc keeps
    {"bc.T": list(range(1000))},
    {"warm": [[b"", b"", 1.0], None]},                       # OSQP state for the closed form
    {"set": {"mpc.Nc": [1, 2]}},
    {"v": 2},
    {"extra": 1},
])
def test_a_state_that_is_not_exactly_a_clouds_is_refused(change):
    raw, c = _state_bytes(**change)
    with pytest.raises(DecodeError):
        decode_state(raw, c)


def test_garbage_is_refused_without_allocating_what_it_claims():
    c = Cloud(design(AF, load_scenario("paper")), load_scenario("paper"))
    for raw in (b"", b"\xdd\xff\xff\xff\xff", b"\xc6\x7f\xff\xff\xff", b"\x93\x01"):
        with pytest.raises(DecodeError):
            decode_state(raw, c)


def test_handover_packets_are_signed_by_a_cloud_of_the_flight_and_checked():
    keys = {"uav": b"u" * 32, "cloud": b"c" * 32, "relay": b"r" * 32}
    cloud, other = Codec(5, keys), Codec(6, keys)
    stranger = Codec(5, {**keys, "cloud": b"s" * 32})     # the flight's id, not its key
    req = Handover("uav1", 0, 123, "request", "shard3", "primary")
    assert cloud.decode(cloud.encode(req)) == req
    with pytest.raises(DecodeError, match="wrong_flight"):
        other.decode(cloud.encode(req))
    with pytest.raises(DecodeError, match="bad_mac"):
        cloud.decode(stranger.encode(req))
    with pytest.raises(ValueError, match="no cloud key"):     # a UAV cannot sign one
        Codec(5, {"uav": b"u" * 32}).encode(req)
    with pytest.raises(DecodeError, match="bad_field"):
        cloud.decode(cloud.encode(Handover("uav1", 0, 1, "request", "s", "leader")))


def test_who_does_what_when_a_shard_joins():
    assert after_join("primary", True) == "follow"
    assert after_join("standby", True) == "command"
    assert after_join("primary", False) == after_join("standby", False) == "leave"
