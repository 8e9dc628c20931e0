"""Issues #4 and #8: wire messages round-trip, bad bytes are refused with a countable
reason, and only packets signed by their sender's key and of this flight are accepted."""

from __future__ import annotations

import hashlib
import hmac
import struct
import zlib

import msgpack
import numpy as np
import pytest

from cloudwing.common.auth import generate
from cloudwing.common.packets import (
    SCHEMA_VERSION,
    AckPacket,
    Codec,
    ControlPacket,
    DecodeError,
    Handover,
    RelayControl,
    RelayNotice,
    RelayReply,
    SensorPacket,
    parse,
    peek,
)

MESSAGES = [
    SensorPacket("uav1", 12, 240_000_000, tuple(np.linspace(-1, 1, 11).tolist()), 11, 1, False),
    ControlPacket.from_array("uav1", 12, 240_000_000, 20_000_000,
                             np.array([[-0.1, 0.01, 0.003, 0.57]] * 10)),
    AckPacket("uav1", 12, 1, 12, 12, 0, False),
    RelayNotice("uav1", 12, 1, "sensor", "dropped"),
    RelayControl("uav1", 0, 1, "set_profile", "name = 'x'"),
    RelayReply("uav1", 0, 1, True, "ok", "x"),
    Handover("uav1", 520, 1, "request", "shard3", "standby"),
]
KEYS = generate("uav1")
FLIGHT = KEYS.flight_id
# one codec that holds every key: it signs and verifies every kind
ALL = Codec(FLIGHT, {"uav": KEYS.keys["link"], "cloud": KEYS.keys["link"],
                     "relay": KEYS.keys["relay"], "operator": KEYS.keys["operator"],
                     "hop": KEYS.keys["hop"]})
INSECURE = Codec(7, None)


@pytest.mark.parametrize("codec", [ALL, INSECURE], ids=["signed", "insecure"])
@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(msg, codec):
    assert codec.decode(codec.encode(msg)) == msg
    got, flight = parse(codec.encode(msg))
    assert got == msg and flight == codec.flight_id


def test_control_packet_carries_the_sequence_and_its_timestamps():
    seq = np.arange(40, dtype=float).reshape(10, 4) / 7.0
    p = ALL.decode(ALL.encode(ControlPacket.from_array("u", 5, 100, 20, seq)))
    assert p.u.dtype == np.float64
    np.testing.assert_array_equal(p.u, seq)                # float64 exactly
    assert p.seq_t_ns == tuple(100 + 20 * j for j in range(10))


def _raw(obj, flags: int = 0, version: int = SCHEMA_VERSION) -> bytes:
    head = bytes((version, flags)) + msgpack.packb(obj, use_bin_type=True)
    return head + struct.pack(">I", zlib.crc32(head))


GOOD = [1, "u", 7, 0, 0]


@pytest.mark.parametrize("raw,reason", [
    (b"\x02" * 70_000, "too_large"),
    (b"\x02\x00", "too_short"),
    (INSECURE.encode(MESSAGES[0])[:-1] + b"\x00", "bad_crc"),
    (_raw([*GOOD, [0.0] * 11, -1, -1, False], version=SCHEMA_VERSION + 1), "bad_version"),
    (_raw([99, "u", 7, 0, 0]), "bad_kind"),
    (_raw([*GOOD, ["x"] * 11, -1, -1, False]), "bad_field"),
    (_raw([*GOOD, [0.0] * 10, -1, -1, False]), "bad_field"),          # y of the wrong size
    (_raw([1, "u", 7, 2**40, 0, [0.0] * 11, -1, -1, False]), "bad_field"),   # tick > 2^32
    (_raw([*GOOD, [float("nan")] * 11, -1, -1, False]), "non_finite"),
    (_raw({"a": 1}), "bad_field"),
    (_raw([*GOOD, [0.0] * 11, -1, -1, False], flags=0x80), "bad_field"),
    (_raw([1, "u", 8, 0, 0, [0.0] * 11, -1, -1, False]), "wrong_flight"),
    (b"\x02\x00\xc1\xc1" + b"\x00" * 4, "bad_crc"),
])
def test_bad_bytes_are_refused_with_a_reason(raw, reason):
    with pytest.raises(DecodeError) as exc:
        INSECURE.decode(raw)
    assert exc.value.reason == reason


def test_not_msgpack_with_a_valid_crc():
    head = bytes((SCHEMA_VERSION, 0)) + b"\xc1"             # never valid msgpack
    with pytest.raises(DecodeError) as exc:
        INSECURE.decode(head + struct.pack(">I", zlib.crc32(head)))
    assert exc.value.reason == "not_msgpack"


def _reason(codec: Codec, raw: bytes) -> str:
    with pytest.raises(DecodeError) as exc:
        codec.decode(raw)
    return exc.value.reason


def test_the_secure_codec_refuses_unsigned_foreign_and_misdirected_packets():
    uav = KEYS.codec("uav")
    sensor = MESSAGES[0]
    assert _reason(uav, INSECURE.encode(sensor)) == "unsigned"
    other = generate("uav1").codec("cloud", FLIGHT)            # same flight id, other keys
    assert _reason(uav, other.encode(MESSAGES[1])) == "bad_mac"
    later = KEYS.codec("cloud", FLIGHT + 1)                    # right keys, another flight
    assert _reason(uav, later.encode(MESSAGES[1])) == "wrong_flight"
    # the relay's key cannot make a control packet, nor the link key a relay notice
    relay = KEYS.codec("relay")
    with pytest.raises(ValueError):
        relay.encode(MESSAGES[1])
    forged = bytearray(relay.encode(MESSAGES[3]))
    assert uav.decode(bytes(forged)) == MESSAGES[3]
    forged[-33] = 2                     # claim the Cloud signed it (link id before 2 tags)
    assert _reason(uav, bytes(forged)) == "bad_mac"


def test_the_relay_checks_the_hop_tag_but_cannot_make_a_packet_the_uav_accepts():
    cloud, uav, relay = KEYS.codec("cloud"), KEYS.codec("uav"), KEYS.codec("relay")
    raw = cloud.encode(MESSAGES[1])
    assert uav.decode(raw) == MESSAGES[1]
    assert _reason(relay, raw) == "bad_mac"                    # it holds no link key
    head = relay.decode_hop(raw)                               # but knows it is this flight's
    assert (head.kind, head.tick, head.flight) == (ControlPacket, MESSAGES[1].tick, FLIGHT)
    stranger = generate("uav1").codec("cloud", FLIGHT)
    with pytest.raises(DecodeError) as exc:
        relay.decode_hop(stranger.encode(MESSAGES[1]))
    assert exc.value.reason == "bad_mac"
    # the relay re-tagging a forged packet with the hop key does not fool the UAV
    forged = relay.encode(RelayNotice("uav1", 12, 1, "control", "dropped"))
    assert uav.decode(forged).reason == "dropped"              # a notice is its to send
    body = bytearray(raw)
    end = len(body) - 16 - 17                                  # end of payload + CRC
    body[end - 6] ^= 1                                         # alter the last float ...
    body[end - 4:end] = struct.pack(">I", zlib.crc32(bytes(body[:end - 4])))
    body[-16:] = hmac.new(KEYS.keys["hop"], bytes(body[:-16]), hashlib.sha256).digest()[:16]
    assert relay.decode_hop(bytes(body)).flight == FLIGHT      # ... the hop tag re-made
    assert _reason(uav, bytes(body)) == "bad_mac"              # the sender's tag fails


def test_the_relay_reads_the_header_and_leaves_the_body_to_the_receiver():
    """The relay's fate needs kind, tick and flight; a body a hop-key holder signed is
    forwarded unread, and the receiver refuses it if it is malformed."""
    cloud, uav, relay = KEYS.codec("cloud"), KEYS.codec("uav"), KEYS.codec("relay")
    u = np.zeros((3, 4))
    u[1, 2] = np.nan
    raw = cloud.encode(ControlPacket.from_array("uav1", 7, 140, 20, u))
    assert _reason(uav, raw) == "non_finite"
    head = relay.decode_hop(raw)
    assert (head.kind, head.uav_id, head.tick, head.t_ns) == (ControlPacket, "uav1", 7, 140)
    insecure = INSECURE.encode(ControlPacket.from_array("uav1", 7, 140, 20, u))
    assert peek(insecure)[:4] == head[:4] and _reason(INSECURE, insecure) == "non_finite"


def test_a_packet_is_readable_and_garbage_says_why():
    """Issue #13: the /fields channels' decoder: every field by name, nothing verified;
    bytes that are not a packet give the receiver's reason."""
    import msgpack

    from cloudwing.common.packets import readable

    c = Codec(7, None)
    s = readable(c.encode(SensorPacket("uav1", 3, 60, tuple(float(i) for i in range(11)),
                                       2, 1, False)))
    assert (s["kind"], s["tick"], s["flight_id"], s["ba_index"]) == ("SensorPacket", 3, 7, 1)
    assert s["y"]["h_m"] == 6.0 and not s["signed"]
    u = np.arange(8.0).reshape(2, 4)
    ctl = readable(c.encode(ControlPacket.from_array("uav1", 4, 80, 20, u)))
    assert ctl["kind"] == "ControlPacket" and ctl["u"] == u.tolist()
    assert ctl["seq_t_ns"] == [80, 100]
    good = c.encode(AckPacket("uav1", 5, 100, 5))
    assert readable(good[:-1] + bytes([good[-1] ^ 1]))["error"] == "bad_crc"
    assert readable(b"\x02\x00xx")["kind"] == "unreadable"
    head = bytes([SCHEMA_VERSION, 0]) + msgpack.packb([99, "u", 0, 0, 0])
    assert readable(head + zlib.crc32(head).to_bytes(4, "big"))["error"] == "bad_kind"
