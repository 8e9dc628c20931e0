"""Wire messages: one dataclass each, msgpack-encoded, versioned, CRC32-protected, signed.

Layout of every packet (``docs/channels.md``)::

    version (1 byte, 2) | flags (1 byte; bit 0: signed, bit 1: hop-tagged)
    | msgpack([kind, uav_id, flight_id, tick, t_ns, *body]) | crc32 (4 bytes, big-endian,
    over everything before it) | [signed: link id (1 byte) | sender's HMAC-SHA256 tag
    (16 bytes, over everything before it)] | [hop-tagged: HMAC-SHA256 tag under the hop
    key (16 bytes, over everything before it)]

The paper's mu is "computed by checking the checksum": a packet whose CRC or MAC fails
is a lost packet.  MAVLink 2 signing is the model (a link id, a truncated SHA-256 over
the whole packet); the tick plays the part of its timestamp, and the flight id binds a
packet to one flight.  :class:`Codec` is the only place that sees keys; it rejects what
it does not understand or cannot verify with a :class:`DecodeError` whose ``reason``
the nodes count.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
import zlib
from dataclasses import dataclass, fields
from itertools import chain
from typing import Any, ClassVar, NamedTuple

import msgpack
import numpy as np

from cloudwing.common.errors import CloudwingError
from cloudwing.common.measurement import MEASUREMENT_NAMES, N_MEASUREMENTS

SCHEMA_VERSION = 2
MAX_TICK = 2**32 - 1          # 2.7 years at 50 Hz: no honest tick is larger
MAX_T_NS = 2**63 - 1
MAX_FLIGHT_ID = 2**63 - 1
MAX_PACKET_BYTES = 64 * 1024
MAX_SEQUENCE = 256
MAX_EPOCH = 2**31 - 1
K_SENSOR, K_CONTROL, K_ACK, K_NOTICE, K_RELAY_CONTROL, K_RELAY_REPLY = 1, 2, 3, 4, 5, 6
K_HANDOVER = 7
_CRC = struct.Struct(">I")



class DecodeError(CloudwingError, ValueError):
    """Bytes that are not a message this version understands; ``reason`` is counted."""
    t_ns = 0                  # a refused request's own time (fresh_request), else 0

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


def _floats(v: Any, n: int | None, what: str) -> tuple[float, ...]:
    """A list of n finite numbers.  Fast path for the encoder's own (floats only, with a
    finite sum: an inf or NaN makes the sum inf or NaN; finite values whose sum overflows
    take the exact path, which accepts them); anything else gets :func:`_floats_exact`,
    and both agree on every input (tests/test_codec_properties.py)."""
    if type(v) is list and (n is None or len(v) == n) and _finite_floats(v):
        return tuple(v)
    return _floats_exact(v, n, what)


def _finite_floats(v: list[Any]) -> bool:
    """Floats only, with a finite sum (so no inf or NaN): the fast paths' test."""
    return (not v or set(map(type, v)) == {float}) and math.isfinite(sum(v))


def _floats_exact(v: Any, n: int | None, what: str) -> tuple[float, ...]:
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


def _int(v: Any, what: str, lo: int = -1, hi: int = MAX_TICK) -> int:
    if type(v) is int and lo <= v <= hi:      # fast path (a bool's type is bool, not int)
        return v
    return _int_exact(v, what, lo, hi)


def _int_exact(v: Any, what: str, lo: int = -1, hi: int = MAX_TICK) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise DecodeError("bad_field", f"{what} must be an integer in [{lo}, {hi}], got {v!r}")
    return v


def _str(v: Any, what: str, maxlen: int = 64 * 1024) -> str:
    if not isinstance(v, str) or len(v) > maxlen:
        raise DecodeError("bad_field", f"{what} must be a string")
    return v


class Header(NamedTuple):        # (a frozen dataclass costs a microsecond per packet)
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
        return cls(h.uav_id, h.tick, h.t_ns, _floats(b[0], N_MEASUREMENTS, "y"),
                   _int(b[1], "ba_tick"), _int(b[2], "ba_index", -1, MAX_SEQUENCE), b[3])



@dataclass(slots=True, eq=False)
class ControlPacket:
    """P_MPC(k): the whole input sequence (rows: elevator, aileron, rudder, throttle)."""
    KIND: ClassVar[int] = K_CONTROL
    uav_id: str
    tick: int
    t_ns: int
    seq_t_ns: tuple[int, ...]          # timestamp of each row
    u: np.ndarray                      # (rows, 4) float64; never modified once built
    # issue #10: which Cloud sent it; the UAV follows the highest authenticated epoch, and
    # each Cloud has epochs of its own, so a standby that takes over and a primary never
    # interleave.  Epoch 0 (a lone Cloud) is not on the wire: packets as before.
    epoch: int = 0

    def body(self) -> list[Any]:
        b = [list(self.seq_t_ns), np.asarray(self.u, dtype=float).tolist()]
        return [*b, int(self.epoch)] if self.epoch else b

    @classmethod
    def from_body(cls, h: Header, b: list[Any]) -> ControlPacket:
        if len(b) not in (2, 3) or not isinstance(b[0], list) or not isinstance(b[1], list):
            raise DecodeError("bad_field", "control body")
        T, rows = b[0], b[1]
        epoch = _int(b[2], "epoch", 1, MAX_EPOCH) if len(b) == 3 else 0
        if not (1 <= len(rows) <= MAX_SEQUENCE) or len(T) != len(rows):
            raise DecodeError("bad_field", "control sequence length")
        u = _rows(rows)                   # rows first: a bad row is what is reported
        return cls(h.uav_id, h.tick, h.t_ns, _stamps(T), u, epoch)

    @classmethod
    def from_array(cls, uav_id: str, tick: int, t_ns: int, Ts_ns: int,
                   seq: np.ndarray) -> ControlPacket:
        """Row j is for tick ``tick + j``, stamped ``t_ns + j Ts``; ``seq`` is not copied."""
        return cls(uav_id, tick, t_ns, tuple(range(t_ns, t_ns + len(seq) * Ts_ns, Ts_ns)), seq)

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, ControlPacket) and self.uav_id == other.uav_id
                and self.tick == other.tick and self.t_ns == other.t_ns
                and self.seq_t_ns == other.seq_t_ns and np.array_equal(self.u, other.u)
                and self.epoch == other.epoch)


def _rows(rows: list[Any]) -> np.ndarray:
    """u of a control body; one pass for the encoder's own rows of four floats (a finite
    sum, as in _floats), the exact check of each row for anything else (the same outcome:
    tests/test_codec_properties.py)."""
    if all(type(r) is list and len(r) == 4 for r in rows):
        flat = list(chain.from_iterable(rows))
        if _finite_floats(flat):
            return np.array(flat).reshape(len(rows), 4)
    return np.array([_floats_exact(r, 4, "u row") for r in rows])


def _stamps(T: list[Any]) -> tuple[int, ...]:
    """The rows' timestamps: one pass for the encoder's own, else each checked."""
    if all(type(t) is int for t in T) and 0 <= min(T) and max(T) <= MAX_T_NS:
        return tuple(T)
    return tuple(_int_exact(t, "seq_t_ns", 0, MAX_T_NS) for t in T)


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
                   _int(b[2], "ba_index", -1, MAX_SEQUENCE), b[3])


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


HANDOVER_WHAT = ("request", "state", "refused", "done")
HANDOVER_ROLES = ("primary", "standby")


@dataclass(frozen=True)
class Handover:
    """Between Cloud shards (issue #10): a joining shard's ``request`` to serve a UAV as
    its ``role``, and the commanding Cloud's answer: the ``state`` to go on from at tick
    ``tick`` with ``epoch`` (:mod:`cloud_node.handover`), or ``refused`` with a reason;
    then the joiner's ``done`` (it flies).  Signed by a Cloud of the flight; an answer
    and the ``done`` echo the request's ``t_ns``."""
    KIND: ClassVar[int] = K_HANDOVER
    uav_id: str
    tick: int
    t_ns: int
    what: str
    shard: str
    role: str
    epoch: int = 0
    state: bytes = b""
    message: str = ""

    def body(self) -> list[Any]:
        return [self.what, self.shard, self.role, self.epoch, self.state, self.message]

    @classmethod
    def from_body(cls, h: Header, b: list[Any]) -> Handover:
        if len(b) != 6 or b[0] not in HANDOVER_WHAT or b[2] not in HANDOVER_ROLES \
                or not isinstance(b[4], bytes):
            raise DecodeError("bad_field", "handover body")
        return cls(h.uav_id, h.tick, h.t_ns, b[0], _str(b[1], "shard", 64), b[2],
                   _int(b[3], "epoch", 0, MAX_EPOCH), b[4], _str(b[5], "message", 1024))


Message = (SensorPacket | ControlPacket | AckPacket | RelayNotice | RelayControl
           | RelayReply | Handover)
_TYPES: dict[int, Any] = {c.KIND: c for c in (SensorPacket, ControlPacket, AckPacket,
                                               RelayNotice, RelayControl, RelayReply,
                                               Handover)}


# every reason Codec.decode gives, for the nodes' per-reason counters (STYLE 14)
DECODE_REASONS = ("too_large", "too_short", "bad_version", "bad_crc", "unsigned", "bad_mac",
                  "not_msgpack", "bad_kind", "bad_field", "non_finite", "wrong_sender",
                  "wrong_flight")

# who sends each kind: the key that must have signed it (common.auth)
SENDER = {K_SENSOR: "uav", K_ACK: "uav", K_CONTROL: "cloud", K_NOTICE: "relay",
          K_RELAY_CONTROL: "operator", K_RELAY_REPLY: "relay", K_HANDOVER: "cloud"}
ROLE_IDS = {"uav": 1, "cloud": 2, "relay": 3, "operator": 4}      # the link id on the wire
ROLES = {v: k for k, v in ROLE_IDS.items()}
_LINK_ID = {kind: ROLE_IDS[role] for kind, role in SENDER.items()}   # who must sign a kind
_LINK = {kind: bytes((link,)) for kind, link in _LINK_ID.items()}     # as on the wire
TAG_BYTES = 16           # HMAC-SHA256 truncated to 128 bits
_SIG = 1 + TAG_BYTES     # link id + tag
F_SIGNED = 1
F_HOP = 2


_BLOCK = 64             # SHA-256's block: HMAC's pads (RFC 2104)
_IPAD = bytes(range(256)).translate(bytes(x ^ 0x36 for x in range(256)))
_OPAD = bytes(range(256)).translate(bytes(x ^ 0x5C for x in range(256)))


def _prepare(key: bytes) -> tuple[Any, Any]:
    """A key's HMAC-SHA256 state, set up once per Codec: SHA-256 after the inner and after
    the outer padded key (RFC 2104; a key longer than a block is hashed first).  Each
    packet's tag starts from copies of the two."""
    if len(key) > _BLOCK:
        key = hashlib.sha256(key).digest()
    key = key.ljust(_BLOCK, b"\0")
    return hashlib.sha256(key.translate(_IPAD)), hashlib.sha256(key.translate(_OPAD))


def _tag(prepared: tuple[Any, Any], data: bytes) -> bytes:
    """HMAC-SHA256/128 of ``data``, equal to ``hmac.new(key, data, 'sha256')`` (tested):
    from hashlib's own SHA-256 copies, at half the cost of an ``hmac.HMAC`` copy, its
    update and digest (0.8 against 1.8 us here).  Not ``hmac.digest``: its one-shot
    OpenSSL call sets the key up again for every packet, and releases the GIL, which a
    node's Zenoh callback threads are waiting for."""
    inner, outer = prepared
    h = inner.copy()
    h.update(data)
    o = outer.copy()
    o.update(h.digest())
    return o.digest()[:TAG_BYTES]


# one Packer for every frame: msgpack.packb builds a new one per call (1.5 us here).  Its
# pack holds the GIL throughout and resets itself on an error, so threads can share it.
_PACK = msgpack.Packer(use_bin_type=True).pack
_PREFIX = tuple(bytes((SCHEMA_VERSION, flags)) for flags in range(4))


def _frame(msg: Message, flight_id: int, key: Any, hop: Any) -> bytes:
    """``key``, ``hop``: prepared HMAC states (:func:`_prepare`), or None."""
    tick, t_ns = msg.tick, msg.t_ns
    if not (-1 <= tick <= MAX_TICK and 0 <= t_ns <= MAX_T_NS):
        raise ValueError(f"tick {tick} or t_ns {t_ns} out of the wire's range")
    payload = _PACK([msg.KIND, msg.uav_id, flight_id, int(tick), int(t_ns), *msg.body()])
    if len(payload) > MAX_PACKET_BYTES - 64:
        raise ValueError(f"a {type(msg).__name__} of {len(payload)} bytes does not fit in "
                         f"a packet ({MAX_PACKET_BYTES} bytes)")
    head = _PREFIX[(F_SIGNED if key is not None else 0) | (F_HOP if hop is not None else 0)] \
        + payload
    framed = head + _CRC.pack(zlib.crc32(head))
    if key is not None:
        framed += _LINK[msg.KIND]
        framed += _tag(key, framed)
    if hop is not None:
        framed += _tag(hop, framed)
    return framed


@dataclass(slots=True)
class _Parts:
    head: bytes               # version, flags, payload (CRC checked)
    signed_end: int           # bytes covered by the sender's tag
    link: int                 # the sender's link id (0: unsigned)
    tag: bytes | None
    hop_tag: bytes | None


def _split(raw: bytes) -> _Parts:
    """The parts of a frame, its CRC checked (nothing verified, nothing parsed)."""
    if len(raw) > MAX_PACKET_BYTES:
        raise DecodeError("too_large", f"{len(raw)} bytes > {MAX_PACKET_BYTES}")
    if len(raw) < 7:
        raise DecodeError("too_short", f"{len(raw)} bytes")
    if raw[0] != SCHEMA_VERSION:
        raise DecodeError("bad_version", f"{raw[0]} != {SCHEMA_VERSION}")
    flags = raw[1]
    if flags & ~(F_SIGNED | F_HOP):
        raise DecodeError("bad_field", f"flags {flags:#x}")
    signed, hop = bool(flags & F_SIGNED), bool(flags & F_HOP)
    n = len(raw)
    hop_end = n - (TAG_BYTES if hop else 0)
    end = hop_end - (_SIG if signed else 0)
    if end < 7:
        raise DecodeError("too_short", f"{n} bytes for a signed packet")
    head, crc = raw[:end - 4], _CRC.unpack(raw[end - 4:end])[0]
    if zlib.crc32(head) != crc:
        raise DecodeError("bad_crc")
    return _Parts(head, hop_end - TAG_BYTES if signed else end, raw[end] if signed else 0,
                  raw[end + 1:hop_end] if signed else None, raw[hop_end:] if hop else None)


class HopHead(NamedTuple):
    """What the relay reads of a packet: its kind's class, header and flight id; the body
    is left unread (it is the receiver's to check, and costs most of a control packet's
    parse)."""
    kind: type
    uav_id: str
    tick: int
    t_ns: int
    flight: int


def _unpack(head: bytes) -> Any:
    try:
        return msgpack.unpackb(head[2:], raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for garbage
        raise DecodeError("not_msgpack", type(exc).__name__) from None


def _check_head(obj: Any) -> tuple[type, Header, int, list[Any]]:
    """A parsed message array's kind, header and flight id checked; the body not."""
    if not isinstance(obj, list) or len(obj) < 5:
        raise DecodeError("bad_field", "not a message array")
    kind = obj[0]
    cls = _TYPES.get(kind) if isinstance(kind, int) and not isinstance(kind, bool) else None
    if cls is None:
        raise DecodeError("bad_kind", repr(kind))
    flight = _int(obj[2], "flight_id", 0, MAX_FLIGHT_ID)
    h = Header(_str(obj[1], "uav_id", 128), _int(obj[3], "tick", 0, MAX_TICK),
               _int(obj[4], "t_ns", 0, MAX_T_NS))
    return cls, h, flight, obj


def _parse(head: bytes) -> tuple[Message, int]:
    return _message(_unpack(head))


def _message(obj: Any) -> tuple[Message, int]:
    """(message, flight id) of a parsed array, header and body checked."""
    cls, h, flight, _ = _check_head(obj)
    return cls.from_body(h, obj[5:]), flight


def _hop_head(head: bytes) -> HopHead:
    return _hop_of(_unpack(head))


def _hop_of(obj: Any) -> HopHead:
    cls, h, flight, _ = _check_head(obj)
    return HopHead(cls, h.uav_id, h.tick, h.t_ns, flight)


def parse(raw: bytes) -> tuple[Message, int]:
    """(message, flight id) without checking who signed it: for reading one's own
    recordings."""
    return _parse(_split(raw).head)


def peek(raw: bytes) -> HopHead:
    """The insecure relay's read: :func:`parse` but for the body, which it leaves
    unread."""
    return _hop_head(_split(raw).head)


HOP_KINDS = (K_SENSOR, K_CONTROL, K_ACK, K_NOTICE)     # what crosses the relay
_SIGNED_HOP = F_SIGNED | F_HOP
_FAST_MIN = 7 + _SIG + TAG_BYTES    # the shortest signed, hop-tagged frame (as in _split)
_FAST_LINK = {kind: _LINK_ID[kind] for kind in HOP_KINDS}


def _fast_crc(raw: bytes) -> tuple[bytes, int]:
    """A signed, hop-tagged frame of a good size and version (:meth:`Codec._one_pass`):
    (version, flags and payload; the CRC's end), or the refusal _split gives."""
    end = len(raw) - _FAST_MIN + 7                # as in _split
    head = raw[:end - 4]
    if zlib.crc32(head) != int.from_bytes(raw[end - 4:end], "big"):
        raise DecodeError("bad_crc")
    return head, end


def _quick_head(obj: Any) -> bool:
    """Whether ``obj`` is a message array whose kind, uav id, flight id, tick and t_ns
    _check_head would take as they are (False: let it decide)."""
    if type(obj) is not list or len(obj) < 5:
        return False
    kind, uav_id, flight, tick, t_ns = obj[0], obj[1], obj[2], obj[3], obj[4]
    return type(kind) is int and kind in _TYPES and type(flight) is int \
        and 0 <= flight <= MAX_FLIGHT_ID and type(uav_id) is str and len(uav_id) <= 128 \
        and type(tick) is int and 0 <= tick <= MAX_TICK \
        and type(t_ns) is int and 0 <= t_ns <= MAX_T_NS


class Codec:
    """The only place that sees keys (STYLE 12): frames, signs and verifies the messages of
    one flight.  ``keys`` maps a sender role (uav, cloud, relay, operator) to its HMAC key;
    a message is signed with its sender's key and accepted only if signed by it and
    carrying this flight's id.  A ``hop`` key (UAV, Cloud and relay hold it) adds a second
    tag to what crosses the relay, so the relay can tell its flight's packets from a
    stranger's without being able to forge one the other end accepts.  ``keys=None`` is
    the explicit ``--insecure`` codec: it signs nothing and accepts unsigned packets (and
    still checks the flight id)."""

    def __init__(self, flight_id: int, keys: dict[str, bytes] | None) -> None:
        if not 0 <= flight_id <= MAX_FLIGHT_ID:
            raise ValueError(f"flight id must be in [0, 2^63), got {flight_id}")
        self.flight_id = flight_id
        self.keys = None if keys is None else dict(keys)
        self.hop = None if keys is None else keys.get("hop")
        self._prep = {} if keys is None else {r: _prepare(k) for r, k in keys.items()}
        self._hop = self._prep.get("hop")
        # the sender keys by link id (the wire's byte), for both decodes
        self._links = tuple(self._prep.get(ROLES.get(link, "")) for link in range(256))

    @property
    def secure(self) -> bool:
        return self.keys is not None

    def encode(self, msg: Message) -> bytes:
        if self.keys is None:
            return _frame(msg, self.flight_id, None, None)
        role = SENDER[msg.KIND]
        key = self._prep.get(role)
        if key is None:
            raise ValueError(f"this codec holds no {role} key to sign a {type(msg).__name__}")
        return _frame(msg, self.flight_id, key, self._hop if msg.KIND in HOP_KINDS else None)

    def _check_hop(self, raw: bytes, p: _Parts) -> None:
        if p.hop_tag is None:
            raise DecodeError("unsigned", "no hop tag")
        if not hmac.compare_digest(p.hop_tag, _tag(self._hop, raw[:len(raw) - TAG_BYTES])):
            raise DecodeError("bad_mac", "hop tag")

    def decode(self, raw: bytes) -> Message:
        """Bytes from the wire to a message of this flight, signed by its sender; else a
        DecodeError with a countable reason.  Tags are checked before the bytes are
        parsed, so nothing of an unauthenticated packet is looked at."""
        if self._one_pass(raw):
            msg = self._decode_fast(raw)
            if msg is not None:
                return msg
        return self._decode(raw)

    def _one_pass(self, raw: bytes) -> bool:
        """A signed, hop-tagged frame of a good size and version, to a codec with the hop
        key: what the one-pass decodes take."""
        return self._hop is not None and _FAST_MIN <= len(raw) <= MAX_PACKET_BYTES \
            and raw[1] == _SIGNED_HOP and raw[0] == SCHEMA_VERSION

    def _decode_fast(self, raw: bytes) -> Message | None:
        """:meth:`_decode` in one pass for what a node receives all the time: a signed,
        hop-tagged packet.  Its checks come in :meth:`_decode`'s order, and where that
        order fixes the outcome (a bad CRC, an unknown link, a bad sender tag) it refuses
        as :meth:`_decode` does, at the same cost; a bad hop tag (the full path reports a
        parse error first) gives None and :meth:`_decode` decides.  Nothing is parsed
        before both tags are good, and the array is parsed once: a header the quick test
        doubts goes through :meth:`_decode`'s own checks (:meth:`_tail`).  Both agree on
        every input (tests/test_codec_properties.py)."""
        n = len(raw)
        head, end = _fast_crc(raw)
        link = raw[end]
        key = self._links[link]
        if key is None:
            raise DecodeError("bad_mac", f"no key for link id {link}")
        if not hmac.compare_digest(raw[end + 1:n - TAG_BYTES],
                                   _tag(key, raw[:n - 2 * TAG_BYTES])):
            raise DecodeError("bad_mac")
        if not hmac.compare_digest(raw[n - TAG_BYTES:], _tag(self._hop, raw[:n - TAG_BYTES])):
            return None
        obj = _unpack(head)
        if _quick_head(obj) and _FAST_LINK.get(obj[0]) == link and obj[2] == self.flight_id:
            return _TYPES[obj[0]].from_body(Header(obj[1], obj[3], obj[4]), obj[5:])
        return self._tail(obj, link)

    def _tail(self, obj: Any, link: int) -> Message:
        """What :meth:`_decode` does once both tags of a signed, hop-tagged packet are
        good: the array's checks, the body's, the kind's and the flight's."""
        msg, flight = _message(obj)
        if msg.KIND not in HOP_KINDS:
            raise DecodeError("bad_field", f"a hop tag on a {type(msg).__name__}")
        self._check(msg, flight, link)
        return msg

    def _decode(self, raw: bytes) -> Message:
        p = _split(raw)
        if self.keys is not None:
            if p.tag is None:
                raise DecodeError("unsigned")
            key = self._links[p.link]
            if key is None:
                raise DecodeError("bad_mac", f"no key for link id {p.link}")
            if not hmac.compare_digest(p.tag, _tag(key, raw[:p.signed_end])):
                raise DecodeError("bad_mac")
            if p.hop_tag is not None and self.hop is None:
                raise DecodeError("bad_mac", "a hop tag this node cannot check")
        msg, flight = _parse(p.head)     # the sender's tag covers the flags: hop or not
        if self.keys is not None and self.hop is not None and msg.KIND in HOP_KINDS:
            self._check_hop(raw, p)
        elif p.hop_tag is not None:
            raise DecodeError("bad_field", f"a hop tag on a {type(msg).__name__}")
        self._check(msg, flight, p.link)
        return msg

    def decode_hop(self, raw: bytes) -> HopHead:
        """The relay's check: the kind, header and flight id (any flight: the caller counts
        another flight's) of a packet that carries a valid hop tag.  The sender's tag is
        not its to check, and the body it leaves unread: what a hop-key holder signed is
        forwarded for the receiver to refuse if it is malformed."""
        if self._one_pass(raw):
            return self._decode_hop_fast(raw)
        return self._decode_hop(raw)

    def _decode_hop_fast(self, raw: bytes) -> HopHead:
        """:meth:`_decode_hop` of a signed, hop-tagged packet in one pass, in its order and
        with its refusals (tested): CRC, hop tag, then the array, parsed once."""
        n = len(raw)
        head, _ = _fast_crc(raw)
        if not hmac.compare_digest(raw[n - TAG_BYTES:], _tag(self._hop, raw[:n - TAG_BYTES])):
            raise DecodeError("bad_mac", "hop tag")
        obj = _unpack(head)
        if _quick_head(obj):
            return HopHead(_TYPES[obj[0]], obj[1], obj[3], obj[4], obj[2])
        return _hop_of(obj)

    def _decode_hop(self, raw: bytes) -> HopHead:
        p = _split(raw)
        if self.keys is not None:
            if self.hop is None:
                raise ValueError("this codec holds no hop key")
            self._check_hop(raw, p)
        return _hop_head(p.head)

    def _check(self, msg: Message, flight: int, link: int) -> None:
        if self.keys is not None and _LINK_ID[msg.KIND] != link:
            raise DecodeError("wrong_sender", f"{type(msg).__name__} signed by "
                              f"{ROLES.get(link)}")
        if flight != self.flight_id:
            raise DecodeError("wrong_flight", f"{flight:#x} != {self.flight_id:#x}")


FRESH_S = 30.0          # an operator request older or newer than this is refused


def fresh_request(codec: Codec, raw: bytes | None, last_ns: int, now_ns: int) -> RelayControl:
    """An operator's request to the relay or the Cloud: only one signed with the operator
    key, its time within FRESH_S of the receiver's clock and later than the last one taken
    (``last_ns``), so a captured request cannot be replayed; else a DecodeError."""
    if raw is None:
        raise DecodeError("too_short", "empty request")
    req = codec.decode(raw)
    if abs(now_ns - req.t_ns) > FRESH_S * 1e9 or req.t_ns <= last_ns:
        exc = DecodeError("stale", "a request that is not fresh (replayed?)")
        exc.t_ns = req.t_ns           # the refusal names the request it answers
        raise exc
    if not isinstance(req, RelayControl):
        raise DecodeError("bad_kind", "not a control request")
    return req


# the body fields of each kind, in wire order: every message's dataclass fields after the
# header's (uav_id, tick, t_ns) are its body, as ``body()`` writes it
_BODY_NAMES: dict[int, tuple[str, ...]] = {
    kind: tuple(f.name for f in fields(cls))[3:] for kind, cls in _TYPES.items()}


def readable(raw: bytes) -> dict[str, Any]:
    """A packet's fields as plain JSON for a viewer (the ``<topic>/fields`` channels): the
    frame's CRC checked and its msgpack unpacked, nothing validated and the signature *not*
    verified (a recording is read without keys; the receiver's verdict is in its counts),
    or why it could not be read (corrupted or foreign bytes).  Cheap: the recorder's writer
    calls it for every packet."""
    out: dict[str, Any] = {"bytes": len(raw)}
    try:
        head = _split(raw).head
        obj = msgpack.unpackb(head[2:], raw=False, strict_map_key=True)
    except DecodeError as exc:
        out.update(kind="unreadable", error=exc.reason)
        return out
    except Exception:                   # msgpack raises several types for garbage
        out.update(kind="unreadable", error="not_msgpack")
        return out
    names = _BODY_NAMES.get(obj[0]) if isinstance(obj, list) and len(obj) >= 5 else None
    if names is None or isinstance(obj[0], bool):
        out.update(kind="unreadable", error="bad_kind")
        return out
    out.update(kind=_TYPES[obj[0]].__name__, signed=bool(raw[1] & F_SIGNED),
               hop_tagged=bool(raw[1] & F_HOP), uav_id=obj[1], flight_id=obj[2],
               tick=obj[3], t_ns=obj[4])
    out.update(zip(names, obj[5:], strict=False))
    y = out.get("y")
    if obj[0] == K_SENSOR and isinstance(y, list) and len(y) == len(MEASUREMENT_NAMES):
        out["y"] = dict(zip(MEASUREMENT_NAMES, y, strict=True))     # by name, as /uav/sensors
    return out
