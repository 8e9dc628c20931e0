"""Wire messages: one dataclass each, msgpack-encoded, versioned, CRC32-protected.

Layout of every message: ``msgpack([kind, version, uav_id, tick, t_ns, *body]) + crc32``
(4 bytes, big-endian, over the msgpack bytes).  The paper's mu is "computed by checking
the checksum": a packet whose CRC fails is a lost packet.  :func:`decode` rejects what
it does not understand with a :class:`DecodeError` whose ``reason`` the nodes count.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from typing import Any, ClassVar

import msgpack
import numpy as np

from common.errors import CloudwingError

SCHEMA_VERSION = 1
MAX_PACKET_BYTES = 64 * 1024
MAX_SEQUENCE = 256
K_SENSOR, K_CONTROL, K_ACK, K_NOTICE, K_RELAY_CONTROL, K_RELAY_REPLY = 1, 2, 3, 4, 5, 6
_CRC = struct.Struct(">I")



class DecodeError(CloudwingError, ValueError):
    """Bytes that are not a message this version understands; ``reason`` is counted."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


def _floats(v: Any, n: int | None, what: str) -> tuple[float, ...]:
    if not isinstance(v, list) or (n is not None and len(v) != n):
        raise DecodeError("bad_field", f"{what} must be a list of {n} numbers")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise DecodeError("bad_field", f"{what} holds a non-number")
        if not math.isfinite(x):
            raise DecodeError("non_finite", f"{what} holds {x}")
        out.append(float(x))
    return tuple(out)


def _int(v: Any, what: str, lo: int = -1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise DecodeError("bad_field", f"{what} must be an integer >= {lo}, got {v!r}")
    return v


def _str(v: Any, what: str, maxlen: int = 64 * 1024) -> str:
    if not isinstance(v, str) or len(v) > maxlen:
        raise DecodeError("bad_field", f"{what} must be a string")
    return v


@dataclass(frozen=True)
class Header:
    uav_id: str
    tick: int
    t_ns: int


@dataclass(slots=True)
class SensorPacket:
    """y(k) of the clock-driven sensors, and what Ba applied at the previous tick."""
    KIND: ClassVar[int] = K_SENSOR
    uav_id: str
    tick: int
    t_ns: int
    y: tuple[float, ...]
    ba_tick: int = -1          # generation tick of the packet Ba played at tick - 1
    ba_index: int = -1
    safe_mode: bool = False

    def body(self) -> list[Any]:
        return [list(self.y), self.ba_tick, self.ba_index, self.safe_mode]

    @classmethod
    def from_body(cls, h: Header, b: list[Any]) -> SensorPacket:
        if len(b) != 4 or not isinstance(b[3], bool):
            raise DecodeError("bad_field", "sensor body")
        return cls(h.uav_id, h.tick, h.t_ns, _floats(b[0], None, "y"), _int(b[1], "ba_tick"),
                   _int(b[2], "ba_index"), b[3])



@dataclass(slots=True, eq=False)
class ControlPacket:
    """P_MPC(k): the whole input sequence (rows: elevator, aileron, rudder, throttle)."""
    KIND: ClassVar[int] = K_CONTROL
    uav_id: str
    tick: int
    t_ns: int
    seq_t_ns: tuple[int, ...]          # timestamp of each row
    u: np.ndarray                      # (rows, 4) float64; never modified once built

    def body(self) -> list[Any]:
        return [list(self.seq_t_ns), np.asarray(self.u, dtype=float).tolist()]

    @classmethod
    def from_body(cls, h: Header, b: list[Any]) -> ControlPacket:
        if len(b) != 2 or not isinstance(b[0], list) or not isinstance(b[1], list):
            raise DecodeError("bad_field", "control body")
        T, rows = b
        if not (1 <= len(rows) <= MAX_SEQUENCE) or len(T) != len(rows):
            raise DecodeError("bad_field", "control sequence length")
        u = np.array([_floats(r, 4, "u row") for r in rows])
        return cls(h.uav_id, h.tick, h.t_ns, tuple(_int(t, "seq_t_ns", 0) for t in T), u)

    @classmethod
    def from_array(cls, uav_id: str, tick: int, t_ns: int, Ts_ns: int,
                   seq: np.ndarray) -> ControlPacket:
        """Row j is for tick ``tick + j``, stamped ``t_ns + j Ts``; ``seq`` is not copied."""
        return cls(uav_id, tick, t_ns, tuple(range(t_ns, t_ns + len(seq) * Ts_ns, Ts_ns)), seq)

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, ControlPacket) and self.uav_id == other.uav_id
                and self.tick == other.tick and self.t_ns == other.t_ns
                and self.seq_t_ns == other.seq_t_ns and np.array_equal(self.u, other.u))


@dataclass(slots=True)
class AckPacket:
    """The UAV's report for tick k: which packet Ba took (``acked_tick`` = k is ACK = 1)."""
    KIND: ClassVar[int] = K_ACK
    uav_id: str
    tick: int
    t_ns: int
    acked_tick: int                    # newest packet taken at this tick, -1 for none
    ba_tick: int = -1
    ba_index: int = -1
    safe_mode: bool = False

    def body(self) -> list[Any]:
        return [self.acked_tick, self.ba_tick, self.ba_index, self.safe_mode]

    @classmethod
    def from_body(cls, h: Header, b: list[Any]) -> AckPacket:
        if len(b) != 4 or not isinstance(b[3], bool):
            raise DecodeError("bad_field", "ack body")
        return cls(h.uav_id, h.tick, h.t_ns, _int(b[0], "acked_tick"), _int(b[1], "ba_tick"),
                   _int(b[2], "ba_index"), b[3])


@dataclass(frozen=True)
class RelayNotice:
    """Lockstep only: the relay tells a receiver that tick's packet will not come now."""
    KIND: ClassVar[int] = K_NOTICE
    uav_id: str
    tick: int
    t_ns: int
    channel: str
    reason: str                        # dropped, corrupted, delayed

    def body(self) -> list[Any]:
        return [self.channel, self.reason]

    @classmethod
    def from_body(cls, h: Header, b: list[Any]) -> RelayNotice:
        if len(b) != 2:
            raise DecodeError("bad_field", "notice body")
        return cls(h.uav_id, h.tick, h.t_ns, _str(b[0], "channel", 16), _str(b[1], "reason", 32))


@dataclass(frozen=True)
class RelayControl:
    """A request to the relay: ``set_profile`` (TOML text) or ``status``."""
    KIND: ClassVar[int] = K_RELAY_CONTROL
    uav_id: str
    tick: int
    t_ns: int
    command: str
    profile_toml: str = ""

    def body(self) -> list[Any]:
        return [self.command, self.profile_toml]

    @classmethod
    def from_body(cls, h: Header, b: list[Any]) -> RelayControl:
        if len(b) != 2:
            raise DecodeError("bad_field", "relay control body")
        return cls(h.uav_id, h.tick, h.t_ns, _str(b[0], "command", 32), _str(b[1], "profile"))


@dataclass(frozen=True)
class RelayReply:
    KIND: ClassVar[int] = K_RELAY_REPLY
    uav_id: str
    tick: int
    t_ns: int
    ok: bool
    message: str
    profile_name: str = ""

    def body(self) -> list[Any]:
        return [self.ok, self.message, self.profile_name]

    @classmethod
    def from_body(cls, h: Header, b: list[Any]) -> RelayReply:
        if len(b) != 3 or not isinstance(b[0], bool):
            raise DecodeError("bad_field", "relay reply body")
        return cls(h.uav_id, h.tick, h.t_ns, b[0], _str(b[1], "message"), _str(b[2], "name", 256))


Message = SensorPacket | ControlPacket | AckPacket | RelayNotice | RelayControl | RelayReply
_TYPES: dict[int, Any] = {c.KIND: c for c in (SensorPacket, ControlPacket, AckPacket,
                                               RelayNotice, RelayControl, RelayReply)}


def encode(msg: Message) -> bytes:
    payload = msgpack.packb([msg.KIND, SCHEMA_VERSION, msg.uav_id, int(msg.tick), int(msg.t_ns),
                             *msg.body()], use_bin_type=True)
    return payload + _CRC.pack(zlib.crc32(payload))


def decode(raw: bytes) -> Message:
    """Bytes from the wire to a message; DecodeError with a countable reason otherwise."""
    if len(raw) > MAX_PACKET_BYTES:
        raise DecodeError("too_large", f"{len(raw)} bytes > {MAX_PACKET_BYTES}")
    if len(raw) < 5:
        raise DecodeError("too_short", f"{len(raw)} bytes")
    payload, crc = raw[:-4], _CRC.unpack(raw[-4:])[0]
    if zlib.crc32(payload) != crc:
        raise DecodeError("bad_crc")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for garbage
        raise DecodeError("not_msgpack", type(exc).__name__) from None
    if not isinstance(obj, list) or len(obj) < 5:
        raise DecodeError("bad_field", "not a message array")
    kind, version = obj[0], obj[1]
    if version != SCHEMA_VERSION:
        raise DecodeError("bad_version", f"{version!r} != {SCHEMA_VERSION}")
    cls = _TYPES.get(kind) if isinstance(kind, int) and not isinstance(kind, bool) else None
    if cls is None:
        raise DecodeError("bad_kind", repr(kind))
    h = Header(_str(obj[2], "uav_id", 128), _int(obj[3], "tick"), _int(obj[4], "t_ns", 0))
    return cls.from_body(h, obj[5:])
