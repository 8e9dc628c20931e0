"""Issue #4: wire messages round-trip and bad bytes are refused with a countable reason."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from common.packets import (
    SCHEMA_VERSION,
    AckPacket,
    ControlPacket,
    DecodeError,
    RelayControl,
    RelayNotice,
    RelayReply,
    SensorPacket,
    decode,
    encode,
)

MESSAGES = [
    SensorPacket("uav1", 12, 240_000_000, tuple(np.linspace(-1, 1, 11).tolist()), 11, 1, False),
    ControlPacket.from_array("uav1", 12, 240_000_000, 20_000_000,
                             np.array([[-0.1, 0.01, 0.003, 0.57]] * 10)),
    AckPacket("uav1", 12, 1, 12, 12, 0, False),
    RelayNotice("uav1", 12, 1, "sensor", "dropped"),
    RelayControl("uav1", 0, 1, "set_profile", "name = 'x'"),
    RelayReply("uav1", 0, 1, True, "ok", "x"),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(msg):
    assert decode(encode(msg)) == msg


def test_control_packet_carries_the_sequence_and_its_timestamps():
    seq = np.arange(40, dtype=float).reshape(10, 4) / 7.0
    p = decode(encode(ControlPacket.from_array("u", 5, 100, 20, seq)))
    assert p.u.dtype == np.float64
    np.testing.assert_array_equal(p.u, seq)                # float64 exactly
    assert p.seq_t_ns == tuple(100 + 20 * j for j in range(10))


def _raw(obj) -> bytes:
    import struct
    import zlib

    payload = msgpack.packb(obj, use_bin_type=True)
    return payload + struct.pack(">I", zlib.crc32(payload))


@pytest.mark.parametrize("raw,reason", [
    (b"\x01" * 70_000, "too_large"),
    (b"\x01\x02", "too_short"),
    (encode(MESSAGES[0])[:-1] + b"\x00", "bad_crc"),
    (_raw([1, SCHEMA_VERSION + 1, "u", 0, 0, [0.0] * 11, -1, -1, False]), "bad_version"),
    (_raw([99, SCHEMA_VERSION, "u", 0, 0]), "bad_kind"),
    (_raw([1, SCHEMA_VERSION, "u", 0, 0, ["x"] * 11, -1, -1, False]), "bad_field"),
    (_raw([1, SCHEMA_VERSION, "u", 0, 0, [float("nan")] * 11, -1, -1, False]), "non_finite"),
    (_raw({"a": 1}), "bad_field"),
    (b"\xc1\xc1\xc1\xc1" + b"\x00" * 4, "bad_crc"),
])
def test_bad_bytes_are_refused_with_a_reason(raw, reason):
    with pytest.raises(DecodeError) as exc:
        decode(raw)
    assert exc.value.reason == reason


def test_not_msgpack_with_a_valid_crc():
    import struct
    import zlib

    payload = b"\xc1"                         # never valid msgpack
    with pytest.raises(DecodeError) as exc:
        decode(payload + struct.pack(">I", zlib.crc32(payload)))
    assert exc.value.reason == "not_msgpack"
