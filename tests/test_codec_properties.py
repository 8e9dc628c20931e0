"""Issue #8, by property: the codec refuses any bytes with a counted ``DecodeError`` and
nothing else, round-trips every message exactly, and no single-bit error, foreign key or
foreign flight id gets a signed packet verified.

The strategies and the ``check_*`` oracles are module-level so that ``bench.fuzz_codec``
runs the same properties with many more examples.  Each oracle returns a :class:`Report`
(inputs tried, problems found); the tests assert there are no problems.  Keys and flight
id are fixed and every test is derandomized, so CI sees the same examples every run.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from cloudwing.common.auth import HOLDS, KEY_NAMES, FlightKeys
from cloudwing.common.measurement import N_MEASUREMENTS
from cloudwing.common.packets import (
    DECODE_REASONS,
    F_HOP,
    F_SIGNED,
    HANDOVER_ROLES,
    HANDOVER_WHAT,
    HOP_KINDS,
    K_ACK,
    K_CONTROL,
    K_HANDOVER,
    K_SENSOR,
    MAX_EPOCH,
    MAX_FLIGHT_ID,
    MAX_PACKET_BYTES,
    MAX_SEQUENCE,
    MAX_T_NS,
    MAX_TICK,
    ROLE_IDS,
    SCHEMA_VERSION,
    SENDER,
    TAG_BYTES,
    AckPacket,
    Codec,
    ControlPacket,
    DecodeError,
    Handover,
    HopHead,
    RelayControl,
    RelayNotice,
    RelayReply,
    SensorPacket,
    parse,
    peek,
)

MESSAGE_TYPES = (SensorPacket, ControlPacket, AckPacket, RelayNotice, RelayControl, RelayReply,
                 Handover)
# fixed, so the frames (and hence the examples) are the same on every run
KEYS = FlightKeys("uav1", 0x2C10_0D00_F1A6_0001, {
    n: hashlib.sha256(f"cloudwing test {n} key".encode()).digest() for n in KEY_NAMES})
FLIGHT = KEYS.flight_id
CODECS = {role: KEYS.codec(role) for role in HOLDS}          # uav, cloud, relay, operator
INSECURE = Codec(FLIGHT, None)
KEY_OF = {role: KEYS.keys[HOLDS[role][role]] for role in ROLE_IDS}  # the key a role signs with
HOP = KEYS.keys["hop"]
# kind -> the codecs that verify what its sender signs
# (and, for what crosses the relay, the hop tag: the operator refuses a relay notice)
RECEIVERS = {kind: [CODECS[r] for r in HOLDS if sender in HOLDS[r]
                    and (kind not in HOP_KINDS or "hop" in HOLDS[r])]
             for kind, sender in SENDER.items()}
RELAY = CODECS["relay"]
DECODERS: dict[str, Callable[[bytes], Any]] = {
    "insecure": INSECURE.decode, **{r: c.decode for r, c in CODECS.items()},
    "parse": lambda raw: parse(raw)[0],
    "insecure hop": INSECURE.decode_hop,
    "relay hop": RELAY.decode_hop}
VERIFYING = (*CODECS, "relay hop")       # the decoders that check a tag

CI = settings(derandomize=True, database=None, deadline=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@dataclass
class Report:
    """What one oracle call did: ``problems`` break the property; ``gaps`` are accepted
    frames whose only change is a hop tag the receiver holds no key to check (none since
    the codec refuses a hop tag it cannot check: see the tests at the end)."""
    inputs: int = 0
    problems: list[str] = field(default_factory=list)
    gaps: list[str] = field(default_factory=list)


# -- strategies -------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
uav_ids = st.text(max_size=128)
ticks = st.integers(0, MAX_TICK)
stamps = st.integers(0, MAX_T_NS)
opt_ticks = st.integers(-1, MAX_TICK)
indices = st.integers(-1, MAX_SEQUENCE)

sensors = st.builds(SensorPacket, uav_ids, ticks, stamps, st.tuples(*[finite] * N_MEASUREMENTS),
                    opt_ticks, indices, st.booleans())
acks = st.builds(AckPacket, uav_ids, ticks, stamps, opt_ticks, opt_ticks, indices, st.booleans())
notices = st.builds(RelayNotice, uav_ids, ticks, stamps, st.text(max_size=16),
                    st.text(max_size=32))


def relay_controls(max_profile: int) -> st.SearchStrategy[RelayControl]:
    return st.builds(RelayControl, uav_ids, ticks, stamps, st.text(max_size=32),
                     st.text(max_size=max_profile))


def relay_replies(max_message: int) -> st.SearchStrategy[RelayReply]:
    return st.builds(RelayReply, uav_ids, ticks, stamps, st.booleans(),
                     st.text(max_size=max_message), st.text(max_size=256))


def handovers(max_state: int) -> st.SearchStrategy[Handover]:
    return st.builds(Handover, uav_ids, ticks, stamps, st.sampled_from(HANDOVER_WHAT),
                     st.text(max_size=64), st.sampled_from(HANDOVER_ROLES),
                     st.integers(0, MAX_EPOCH), st.binary(max_size=max_state),
                     st.text(max_size=min(max_state, 1024)))


@st.composite
def controls(draw: st.DrawFn, max_rows: int = MAX_SEQUENCE) -> ControlPacket:
    n = draw(st.integers(1, max_rows))
    return ControlPacket(draw(uav_ids), draw(ticks), draw(stamps),
                         tuple(draw(st.lists(stamps, min_size=n, max_size=n))),
                         draw(arrays(np.float64, (n, 4), elements=finite)))


def messages(max_rows: int = MAX_SEQUENCE, max_text: int = 2000) -> st.SearchStrategy:
    """Every message type, any field value within the decoder's limits; the two long
    texts are kept under what fits a 64 KiB packet (EXTREMES has the longest that fit)."""
    return st.one_of(sensors, controls(max_rows), acks, notices, relay_controls(max_text),
                     relay_replies(max_text), handovers(max_text))


small_messages = messages(max_rows=12, max_text=40)


def sender(msg: Any) -> Codec:
    return CODECS[SENDER[msg.KIND]]


def _mac(key: bytes, data: bytes) -> bytes:
    return hmac.new(key, data, hashlib.sha256).digest()[:TAG_BYTES]


def frame(payload: bytes, flags: int | None = None, key: bytes | None = None, link: int = 0,
          hop: bytes | None = None) -> bytes:
    """The wire layout written out independently of the codec: version | flags | payload
    | crc32 | [link id | sender's tag] | [hop tag over everything before it]."""
    if flags is None:
        flags = (F_SIGNED if key is not None else 0) | (F_HOP if hop is not None else 0)
    head = bytes((SCHEMA_VERSION, flags)) + payload
    raw = head + struct.pack(">I", zlib.crc32(head))
    if key is not None:
        raw += bytes((link,))
        raw += _mac(key, raw)
    return raw if hop is None else raw + _mac(hop, raw)


def expected_frame(msg: Any, signed: bool) -> bytes:
    payload = msgpack.packb([msg.KIND, msg.uav_id, FLIGHT, msg.tick, msg.t_ns, *msg.body()],
                            use_bin_type=True)
    if not signed:
        return frame(payload)
    role = SENDER[msg.KIND]
    return frame(payload, key=KEY_OF[role], link=ROLE_IDS[role],
                 hop=HOP if msg.KIND in HOP_KINDS else None)


scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(),
                    st.text(max_size=12), st.binary(max_size=12),
                    st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=8)))
objects = st.recursive(scalars, lambda inner: st.lists(inner, max_size=6)
                       | st.dictionaries(st.text(max_size=4) | st.integers(0, 9), inner,
                                         max_size=3), max_leaves=20)
# values at and just past every limit the decoder checks
edges = st.sampled_from([-2, -1, 0, 1, 4, 10, 11, 12, MAX_SEQUENCE, MAX_SEQUENCE + 1,
                         MAX_TICK, MAX_TICK + 1, MAX_T_NS, MAX_T_NS + 1, 2**64 - 1, -2**63,
                         FLIGHT, FLIGHT + 1, True, False, 0.5, float("nan"), float("inf"),
                         "", "x" * 17, "x" * 33, "x" * 129, "x" * 257, [], [[]], [0.0] * 4,
                         [0.0] * 11, [[0.0] * 4]])
fields = st.one_of(edges, objects)


poison = st.sampled_from([float("nan"), float("inf"), -float("inf"), 1.5, None, True, "x",
                          b"x", -2, MAX_TICK + 1, MAX_T_NS + 1, 2**64 - 1, [], {}])


def _edit(draw: st.DrawFn, node: Any) -> Any:
    """One edit somewhere inside nested lists: descend, replace, delete or insert; at a
    leaf, a poison value (NaN, a bool, one past a limit...) or anything."""
    if not isinstance(node, list) or not node:
        return draw(poison | fields)
    node = list(node)
    i = draw(st.integers(0, len(node) - 1))
    op = draw(st.sampled_from(("into", "into", "replace", "delete", "insert")))
    if op == "into":
        node[i] = _edit(draw, node[i])
    elif op == "replace":
        node[i] = draw(fields)
    elif op == "delete":
        del node[i]
    else:
        node.insert(i, draw(fields))
    return node


def _leaves(node: Any, path: tuple[int, ...] = ()) -> list[tuple[int, ...]]:
    if not isinstance(node, list):
        return [path]
    return [p for i, child in enumerate(node) for p in _leaves(child, (*path, i))]


def _poison(draw: st.DrawFn, obj: list[Any]) -> list[Any]:
    """One leaf, any of them alike, set to a poison value."""
    path = draw(st.sampled_from(_leaves(obj)))
    out = list(obj)
    node = out
    for i in path[:-1]:
        node[i] = list(node[i])
        node = node[i]
    node[path[-1]] = draw(poison)
    return out


@st.composite
def message_objects(draw: st.DrawFn) -> list[Any]:
    """The msgpack array of a valid message with 0-3 edits (a poisoned leaf, or one of
    :func:`_edit`), of this flight or another: reaches every field check."""
    msg = draw(small_messages)
    flight = draw(st.sampled_from([FLIGHT, FLIGHT, FLIGHT, 0, FLIGHT + 1]))
    obj: list[Any] = [msg.KIND, msg.uav_id, flight, msg.tick, msg.t_ns, *msg.body()]
    for _ in range(draw(st.integers(0, 3))):
        obj = _poison(draw, obj) if draw(st.booleans()) else _edit(draw, obj)
    return obj


@st.composite
def reframed(draw: st.DrawFn) -> bytes:
    """Garbage with a valid CRC, and tags made with this flight's keys (or a stranger's),
    so the parser is reached through every codec: what a key holder could send."""
    payload = draw(st.one_of(st.binary(max_size=64), objects.map(msgpack.packb),
                             message_objects().map(msgpack.packb)))
    role = draw(st.sampled_from([None, None, *ROLE_IDS, "stranger"]))
    hop = draw(st.sampled_from([None, HOP, bytes(32)]))
    if role is None:
        flags = draw(st.sampled_from([0, 1, 2, 3, 0x80]) | st.integers(0, 255))
        return frame(payload, flags, hop=hop)
    if role == "stranger":
        return frame(payload, key=draw(st.binary(min_size=16, max_size=32)),
                     link=draw(st.integers(0, 255)), hop=hop)
    return frame(payload, key=KEY_OF[role], link=ROLE_IDS[role], hop=hop)


raw_bytes = st.one_of(
    st.binary(max_size=300),
    st.builds(lambda flags, rest: bytes((SCHEMA_VERSION, flags)) + rest,
              st.sampled_from([0, 1, 2, 3]) | st.integers(0, 255), st.binary(max_size=300)))


@st.composite
def mutated_frames(draw: st.DrawFn) -> tuple[bytes, bytes]:
    """(a genuine frame, signed or not, after 1-4 truncations, tails, overwrites,
    insertions or deletions; the genuine frame)."""
    msg = draw(small_messages)
    genuine = (sender(msg) if draw(st.booleans()) else INSECURE).encode(msg)
    raw = bytearray(genuine)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(("truncate", "tail", "overwrite", "insert", "delete")))
        i = draw(st.integers(0, len(raw)))
        if op == "truncate":
            del raw[i:]
        elif op == "tail":
            raw += draw(st.binary(min_size=1, max_size=40))
        elif op == "insert":
            raw[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif raw:
            i = min(i, len(raw) - 1)
            if op == "overwrite":
                raw[i] = draw(st.integers(0, 255))
            else:
                del raw[i]
    return bytes(raw), genuine


@st.composite
def flipped(draw: st.DrawFn) -> tuple[Any, int]:
    """(a generated message, one bit index into its signed frame)."""
    msg = draw(small_messages)
    return msg, draw(st.integers(0, 8 * len(sender(msg).encode(msg)) - 1))


foreign_keys = st.fixed_dictionaries(
    {n: st.binary(min_size=16, max_size=64) for n in KEY_NAMES})
flight_ids = st.integers(0, MAX_FLIGHT_ID)

# -- oracles ----------------------------------------------------------------------------


def _outcome(name: str, fn: Callable[[bytes], Any], raw: bytes, problems: list[str]) -> Any:
    """The message, or the DecodeError; any other exception is a problem."""
    try:
        return fn(raw)
    except DecodeError as exc:
        if exc.reason not in DECODE_REASONS:
            problems.append(f"{name}: uncounted reason {exc.reason!r} for {raw!r}")
        return exc
    except Exception as exc:  # the property: nothing but DecodeError escapes
        problems.append(f"{name}: {type(exc).__name__}: {exc} for {raw!r}")
        return exc


def _hop_tag_only(raw: bytes, genuine: bytes, codec: Codec) -> bool:
    """``raw`` is ``genuine`` but for its hop tag, and ``codec`` holds no hop key."""
    return (codec.hop is None and len(raw) == len(genuine) and bool(raw[1] & F_HOP)
            and raw[:-TAG_BYTES] == genuine[:-TAG_BYTES])


def _head_of(msg: Any, flight: int) -> HopHead:
    return HopHead(type(msg), msg.uav_id, msg.tick, msg.t_ns, flight)


def check_decoders(raw: bytes, genuine: bytes | None = None) -> Report:
    """Every decoder answers a message (the relay's ``decode_hop``: a header) or a counted
    DecodeError; what one accepts is also what ``parse`` reads (of this flight, unless
    from ``decode_hop``, which leaves the body unread: it reads what ``peek`` reads, and
    a header that ``parse`` agrees with when it can read the body); a verifying decoder
    accepts no mutation of ``genuine`` other than ``genuine`` itself."""
    r = Report(1)
    got = {name: _outcome(name, fn, raw, r.problems) for name, fn in DECODERS.items()}
    read = parse(raw) if isinstance(got["parse"], MESSAGE_TYPES) else None
    for name, msg in got.items():
        hop = "hop" in name
        if not isinstance(msg, (HopHead if hop else MESSAGE_TYPES, Exception)):
            r.problems.append(f"{name}: returned {type(msg).__name__} for {raw!r}")
        if name == "parse" or isinstance(msg, Exception):
            continue
        if hop:
            if msg != peek(raw) or (read is not None and msg != _head_of(*read)):
                r.problems.append(f"{name}: read {msg!r} that peek/parse read as {read!r}")
        elif read is None or read[0] != msg or read[1] != FLIGHT:
            r.problems.append(f"{name}: accepted {msg!r} that parse reads as {read!r}")
        if name in VERIFYING and genuine is not None and raw != genuine:
            where = r.gaps if _hop_tag_only(raw, genuine, CODECS.get(name, RELAY)) else r.problems
            where.append(f"{name}: verified a mutated frame {raw!r} of {genuine!r}")
    r.problems += check_fast_paths(raw)
    return r


def check_fast_paths(raw: bytes, codecs: dict[str, Codec] = CODECS) -> list[str]:
    """Each codec's one-pass decode of the common packet, then its full checks, give what
    the full checks alone give (the same message, or the same refusal and reason)."""
    def verdict(fn: Callable[[bytes], Any]) -> tuple[Any, ...]:
        try:
            m = fn(raw)
        except DecodeError as exc:
            return ("refused", exc.reason, str(exc))
        return ("accepted", type(m), repr(m),     # a float's repr is exact; u's bits too
                m.u.tobytes() if isinstance(m, ControlPacket) else None)

    pairs = [(role, c.decode, c._decode) for role, c in codecs.items()]
    pairs.append(("relay hop", codecs["relay"].decode_hop, codecs["relay"]._decode_hop))
    return [f"{name}: fast decode {fast} != full decode {full} for {raw!r}"
            for name, fn, full_fn in pairs if (fast := verdict(fn)) != (full := verdict(full_fn))]


def check_round_trip(msg: Any) -> Report:
    """Signed by its sender and verified by every holder of that key (and the relay's hop
    check), and unsigned through the insecure codec: the same message back, of the same
    type, the exact bytes of the documented layout, and ``parse`` agrees."""
    r = Report()
    hop = [RELAY.decode_hop] if msg.KIND in HOP_KINDS else []
    for tx, rxs, reads, heads in ((sender(msg), [c.decode for c in RECEIVERS[msg.KIND]],
                                   [parse], hop),
                                  (INSECURE, [INSECURE.decode], [parse],
                                   [INSECURE.decode_hop, peek])):
        r.inputs += 1
        try:
            raw = tx.encode(msg)
            outs = [rx(raw) for rx in rxs]
            read = [fn(raw) for fn in reads]
            headers = [fn(raw) for fn in heads]
        except Exception as exc:  # a failed round trip, whatever the exception
            r.problems.append(f"{type(exc).__name__}: {exc} round-tripping {msg!r}")
            continue
        if raw != expected_frame(msg, tx.secure):
            r.problems.append(f"{raw!r} is not the documented frame of {msg!r}")
        r.problems += [f"read flight {f} != {FLIGHT}" for _, f in read if f != FLIGHT]
        r.problems += [f"read header {h!r} of {msg!r}" for h in headers
                       if h != _head_of(msg, FLIGHT)]
        outs += [m for m, _ in read]
        r.problems += [f"decoded {out!r} != {msg!r}" for out in outs
                       if type(out) is not type(msg) or out != msg]
        if isinstance(msg, ControlPacket):
            r.problems += [f"u is {out.u.dtype} {out.u.shape}" for out in outs
                           if out.u.dtype != np.float64 or out.u.shape != msg.u.shape]
    return r


def expected_flip_reasons(raw: bytes, bit: int, checks_hop: bool) -> set[str]:
    """What a verifier must say when bit ``bit`` of the signed frame ``raw`` flips: CRC32
    catches every single-bit error in version..CRC, the tags the rest.  A flag that moves
    the tags moves the CRC too (2^-32 that it then matches: the other reasons).  The empty
    set: a hop tag the verifier cannot check."""
    byte, n = bit // 8, len(raw)
    hop_at = n - TAG_BYTES if raw[1] & F_HOP else n
    link_at = hop_at - 1 - TAG_BYTES
    if byte == 0:
        return {"bad_version"}
    if byte == 1:
        return {"bad_crc", "too_short", "unsigned", "bad_mac"} if bit % 8 < 2 else {"bad_field"}
    if byte < link_at:
        return {"bad_crc"}
    return {"bad_mac"} if byte < hop_at or checks_hop else set()


def check_bit_flips(raw: bytes, verify: Callable[[bytes], Any], checks_hop: bool,
                    bits: Iterable[int]) -> Report:
    """Each copy of the signed frame ``raw`` with one of ``bits`` flipped is refused by
    ``verify``, for the expected reason."""
    r = Report()
    for bit in bits:
        bad = bytearray(raw)
        bad[bit // 8] ^= 1 << (bit % 8)
        r.inputs += 1
        want = expected_flip_reasons(raw, bit, checks_hop)
        try:
            msg = verify(bytes(bad))
        except DecodeError as exc:
            if exc.reason not in want:
                r.problems.append(f"bit {bit} of {raw!r}: {exc.reason}, expected {sorted(want)}")
            continue
        except Exception as exc:  # only DecodeError may escape
            r.problems.append(f"bit {bit} of {raw!r}: {type(exc).__name__}: {exc}")
            continue
        (r.problems if want else r.gaps).append(f"bit {bit} flipped, {msg!r} verified: {raw!r}")
    return r


def verifiers(msg: Any) -> list[tuple[Callable[[bytes], Any], bool]]:
    """(verify, checks the hop tag) for every party that checks a tag of ``msg``."""
    out = [(c.decode, c.hop is not None) for c in RECEIVERS[msg.KIND]]
    return out + ([(RELAY.decode_hop, True)] if msg.KIND in HOP_KINDS else [])


def check_all_bit_flips(msg: Any, exhaustive: bool = True, bit: int = 0) -> Report:
    """:func:`check_bit_flips` of ``msg``'s signed frame, for every party that verifies
    it: every bit, or only ``bit``."""
    raw = sender(msg).encode(msg)
    r = Report()
    for verify, checks_hop in verifiers(msg):
        one = check_bit_flips(raw, verify, checks_hop, range(8 * len(raw)) if exhaustive
                              else [bit])
        r.inputs += one.inputs
        r.problems += one.problems
        r.gaps += one.gaps
    return r


def _reason(fn: Callable[[bytes], Any], raw: bytes) -> str:
    try:
        got = fn(raw)
    except DecodeError as exc:
        return exc.reason
    except Exception as exc:  # reported, not raised, so the fuzzer can count it
        return f"{type(exc).__name__}: {exc}"
    return f"flight {got.flight}" if isinstance(got, HopHead) else "verified"


def check_foreign(msg: Any, keys: dict[str, bytes], flight: int) -> Report:
    """Another flight's keys never verify (``bad_mac``, whatever flight id they claim; the
    relay's hop check too); this flight's keys with another flight id are
    ``wrong_flight`` (the relay's hop check reads that flight id, for its counter); so is
    an insecure packet of another flight, which a secure codec calls ``unsigned``."""
    role = SENDER[msg.KIND]
    hop = msg.KIND in HOP_KINDS
    tries: list[tuple[Callable[[bytes], Any], bytes, str]] = []
    if keys[HOLDS[role][role]] != KEY_OF[role]:
        for fid in {flight, FLIGHT}:
            raw = FlightKeys("intruder", fid, keys).codec(role).encode(msg)
            tries += [(rx.decode, raw, "bad_mac") for rx in RECEIVERS[msg.KIND]]
            if hop and keys["hop"] != HOP:
                tries.append((RELAY.decode_hop, raw, "bad_mac"))
    if flight != FLIGHT:
        raw = KEYS.codec(role, flight).encode(msg)
        tries += [(rx.decode, raw, "wrong_flight") for rx in RECEIVERS[msg.KIND]]
        if hop:
            tries.append((RELAY.decode_hop, raw, f"flight {flight}"))
        raw = Codec(flight, None).encode(msg)
        tries += [(INSECURE.decode, raw, "wrong_flight"), (CODECS[role].decode, raw, "unsigned")]
    r = Report(len(tries))
    r.problems = [f"{type(msg).__name__} {raw!r}: {got}, expected {want}"
                  for fn, raw, want in tries if (got := _reason(fn, raw)) != want]
    return r


# -- tests ------------------------------------------------------------------------------

LONG = "\u00e9" * 32_000       # 64 000 bytes of UTF-8: about the longest text a packet holds
MESSAGES = [
    SensorPacket("uav1", 12, 240_000_000, tuple(np.linspace(-1, 1, N_MEASUREMENTS).tolist()),
                 11, 1, False),
    ControlPacket.from_array("uav1", 12, 240_000_000, 20_000_000,
                             np.array([[-0.1, 0.01, 0.003, 0.57]] * 10)),
    AckPacket("uav1", 12, 1, 12, 12, 0, True),
    RelayNotice("uav1", 12, 1, "sensor", "dropped"),
    RelayControl("uav1", 0, 1, "set_profile", "name = 'x'"),
    RelayReply("uav1", 0, 1, True, "ok", "x"),
    Handover("uav1", 520, 1, "state", "shard3", "primary", 1, b"\x81\xa1v\x01"),
]
EXTREMES = [
    SensorPacket("u" * 128, MAX_TICK, MAX_T_NS, (5e-324, -1.7976931348623157e308, -0.0,
                                                 *[1e300] * (N_MEASUREMENTS - 3)),
                 MAX_TICK, MAX_SEQUENCE, True),
    ControlPacket("", 0, 0, (MAX_T_NS,) * MAX_SEQUENCE,
                  np.full((MAX_SEQUENCE, 4), -1.7976931348623157e308)),
    AckPacket("\U0001f6e9" * 128, MAX_TICK, MAX_T_NS, -1, -1, -1, False),
    RelayNotice("u", 0, 0, "c" * 16, "r" * 32),
    RelayControl("u", 0, 0, "x" * 32, LONG),
    RelayReply("u", MAX_TICK, MAX_T_NS, False, LONG[:31_000], "n" * 256),
    Handover("u", MAX_TICK, MAX_T_NS, "refused", "s" * 64, "standby", MAX_EPOCH,
             bytes(60_000), "m" * 1024),
]


@settings(CI, max_examples=400)
@given(raw_bytes)
@example(b"")
@example(bytes((SCHEMA_VERSION, 1)) + bytes(MAX_PACKET_BYTES))              # too large
@example(frame(b"", key=KEY_OF["uav"], link=ROLE_IDS["uav"], hop=HOP))      # empty payload
def test_random_bytes_raise_only_counted_decode_errors(raw):
    assert check_decoders(raw).problems == []


@settings(CI, max_examples=400)
@given(mutated_frames())
def test_truncated_extended_and_overwritten_frames_raise_only_decode_errors(case):
    assert check_decoders(*case).problems == []


@settings(CI, max_examples=500)
@given(reframed())
def test_garbage_with_a_valid_crc_and_tags_raises_only_decode_errors(raw):
    assert check_decoders(raw).problems == []


@settings(CI, max_examples=300)
@given(messages())
def test_every_message_round_trips_exactly_signed_and_insecure(msg):
    assert check_round_trip(msg).problems == []


@pytest.mark.parametrize("msg", EXTREMES, ids=lambda m: type(m).__name__)
def test_messages_at_every_field_limit_round_trip(msg):
    assert len(sender(msg).encode(msg)) <= MAX_PACKET_BYTES
    assert check_round_trip(msg).problems == []


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_every_single_bit_flip_of_a_signed_packet_is_refused(msg):
    r = check_all_bit_flips(msg)
    n_bits = 8 * len(sender(msg).encode(msg))
    assert r.inputs == n_bits * len(verifiers(msg)) and r.problems == []


@settings(CI, max_examples=300)
@given(flipped())
def test_a_random_bit_flip_of_a_generated_signed_packet_is_refused(case):
    msg, bit = case
    assert check_all_bit_flips(msg, exhaustive=False, bit=bit).problems == []


@settings(CI, max_examples=150)
@given(small_messages, foreign_keys, flight_ids)
@example(MESSAGES[1], {n: bytes(16) for n in KEY_NAMES}, FLIGHT)
@example(MESSAGES[0], dict(KEYS.keys), 0)
@example(MESSAGES[3], dict(KEYS.keys), MAX_FLIGHT_ID)
@example(MESSAGES[4], {**KEYS.keys, "operator": bytes(16)}, FLIGHT + 1)
def test_another_flights_keys_or_flight_id_never_verify(msg, keys, flight):
    assert check_foreign(msg, keys, flight).problems == []


# -- what the review of this codec found, fixed: the tests that show it -----------------

@pytest.mark.parametrize("msg", [MESSAGES[3], MESSAGES[5]], ids=lambda m: type(m).__name__)
def test_the_operator_refuses_a_relay_packet_whose_hop_tag_was_altered(msg):
    raw = bytearray(RELAY.encode(msg))
    raw[-1] ^= 1
    assert _reason(CODECS["operator"].decode, bytes(raw)) == "bad_mac"


def test_encode_refuses_a_message_the_decoder_would_refuse():
    msg = RelayControl("u", 0, 0, "set_profile", "x" * 65_536)   # within the field's limit
    try:
        raw = CODECS["operator"].encode(msg)
    except ValueError:
        return
    assert _reason(RELAY.decode, raw) != "too_large"


# -- the decoder's fast paths agree with its exact checks --------------------------------

# what msgpack can hand the decoder in a number's place
wire_values = st.one_of(st.floats(), st.floats(allow_nan=False, min_value=1e307),
                        st.integers(), st.integers(-2**70, 2**70), st.booleans(), st.none(),
                        st.text(max_size=3), st.binary(max_size=3))


def _verdict(fn: Callable[..., Any], *args: Any) -> Any:
    try:
        out = fn(*args)
    except DecodeError as exc:
        return ("refused", exc.reason, str(exc))
    return ("accepted", repr(out.tolist() if isinstance(out, np.ndarray) else out))


@CI
@given(st.one_of(st.lists(wire_values, max_size=12),
                 st.lists(st.floats(), min_size=N_MEASUREMENTS, max_size=N_MEASUREMENTS),
                 wire_values))
@example([1e308] * N_MEASUREMENTS)         # finite, but their sum overflows
@example([1.0] * (N_MEASUREMENTS - 1) + [True])
def test_fast_float_and_int_checks_agree_with_the_exact_ones(v):
    from cloudwing.common import packets as P
    for n in (None, N_MEASUREMENTS, 4):
        assert _verdict(P._floats, v, n, "y") == _verdict(P._floats_exact, v, n, "y")
    for x in (v if isinstance(v, list) else [v]):
        assert _verdict(P._int, x, "tick", -1, MAX_TICK) == \
            _verdict(P._int_exact, x, "tick", -1, MAX_TICK)


@CI
@given(st.lists(st.one_of(st.lists(wire_values, min_size=4, max_size=4),
                          st.lists(st.floats(), min_size=4, max_size=4),
                          st.lists(wire_values, max_size=5)), min_size=1, max_size=12),
       st.lists(st.one_of(stamps, wire_values), min_size=1, max_size=12))
@example([[0.0, float("nan"), 1.0, 2.0]], [0])
@example([[0.0, 1.0, 2.0, 3.0], [float("inf"), 1.0, 2.0, 3.0]], [-1, 2**63])
@example([[0.0, 1.0, 2.0, True]], [True])
@example([[1e308, 1e308, 1.0, 2.0]], [0])           # finite, but their sum overflows
def test_fast_control_rows_and_stamps_agree_with_the_exact_checks(rows, T):
    from cloudwing.common import packets as P
    assert _verdict(P._rows, rows) == _verdict(
        lambda: np.array([P._floats_exact(r, 4, "u row") for r in rows]))
    assert _verdict(P._stamps, T) == _verdict(
        lambda: tuple(P._int_exact(t, "seq_t_ns", 0, MAX_T_NS) for t in T))


@CI
@given(st.binary(max_size=200), st.binary(max_size=600))
@example(b"k" * 64, b"")               # a key of exactly one block
@example(b"k" * 65, b"x" * 100)        # a key longer than a block: hashed first
def test_the_codecs_tag_is_hmac_sha256_truncated(key, data):
    from cloudwing.common import packets as P
    assert P._tag(P._prepare(key), data) == _mac(key, data)
    prepared = P._prepare(key)                # the prepared state is never consumed
    assert P._tag(prepared, data) == P._tag(prepared, data) == _mac(key, data)


Y = [0.5] * N_MEASUREMENTS
# the header fields the one-pass decode checks itself, each just out of its range, in a
# packet with good tags (the body: a sensor packet's, or an ACK's)
EDGES = [[K_SENSOR, "u", FLIGHT, MAX_TICK + 1, 1, Y, 1, 0, False],
         [K_SENSOR, "u", FLIGHT, -1, 1, Y, 1, 0, False],
         [K_SENSOR, "u", FLIGHT, 1, -1, Y, 1, 0, False],
         [K_SENSOR, "u", FLIGHT, 1, MAX_T_NS + 1, Y, 1, 0, False],
         [K_SENSOR, "u" * 129, FLIGHT, 1, 1, Y, 1, 0, False],
         [K_SENSOR, b"u", FLIGHT, 1, 1, Y, 1, 0, False],
         [K_SENSOR, "u", FLIGHT + 1, 1, 1, Y, 1, 0, False],
         [K_SENSOR, "u", float(FLIGHT), 1, 1, Y, 1, 0, False],
         [K_SENSOR, "u", FLIGHT, True, 1, Y, 1, 0, False],
         [K_SENSOR, "u", FLIGHT, 1.0, 1, Y, 1, 0, False],
         [True, "u", FLIGHT, 1, 1, Y, 1, 0, False],
         [K_ACK, "u", FLIGHT, 1, 1, 1, 1, MAX_SEQUENCE + 1, False],
         [K_CONTROL, "u", FLIGHT, 1, 1, [1], [[0.0] * 4]],      # signed by the UAV
         [K_SENSOR, "u", -1, 1, 1, Y, 1, 0, False],            # the relay's range
         [K_SENSOR, "u", MAX_FLIGHT_ID + 1, 1, 1, Y, 1, 0, False],
         [K_SENSOR, "u", FLIGHT, 1, 1, Y, 1, 0, False]]         # good: both accept it


# flight id 1: a bool or a float equal to it in value is still not an integer
FLIGHT_1 = {role: FlightKeys(KEYS.uav_id, 1, KEYS.keys).codec(role) for role in HOLDS}


@pytest.mark.parametrize("obj", EDGES, ids=range(len(EDGES)))
def test_the_one_pass_decode_refuses_each_header_field_out_of_range(obj):
    raw = frame(msgpack.packb(obj, use_bin_type=True), key=KEY_OF["uav"],
                link=ROLE_IDS["uav"], hop=HOP)
    assert check_fast_paths(raw) == []
    assert check_decoders(raw).problems == []
    for flight in (True, 1.0, 1):
        raw = frame(msgpack.packb([*obj[:2], flight, *obj[3:]], use_bin_type=True),
                    key=KEY_OF["uav"], link=ROLE_IDS["uav"], hop=HOP)
        assert check_fast_paths(raw, FLIGHT_1) == []


def test_nothing_is_parsed_before_both_tags_are_good_and_nothing_twice(monkeypatch):
    """A stranger's bytes cost the one-pass decode what they cost the full checks: no
    parse of a packet whose sender's tag is bad (even with a good hop tag), and one parse,
    not two, of a packet the quick test doubts (the security review's two findings)."""
    from cloudwing.common import packets as P
    calls = []
    real = P._unpack
    monkeypatch.setattr(P, "_unpack", lambda head: calls.append(1) or real(head))
    body = msgpack.packb([K_SENSOR, "u", FLIGHT, 1, 1, Y, 1, 0, False], use_bin_type=True)
    cloud = CODECS["cloud"]
    forged = frame(body, key=bytes(32), link=ROLE_IDS["uav"], hop=HOP)   # a hop-key holder's
    assert _reason(cloud.decode, forged) == "bad_mac" and calls == []
    notice = frame(body, key=KEY_OF["relay"], link=ROLE_IDS["relay"], hop=HOP)  # wrong kind
    assert _reason(cloud.decode, notice) == "wrong_sender" and calls == [1]
    calls.clear()
    odd = frame(msgpack.packb([K_HANDOVER, "u", FLIGHT, 1, 1], use_bin_type=True),
                key=KEY_OF["cloud"], link=ROLE_IDS["cloud"], hop=HOP)
    assert _reason(RELAY.decode_hop, odd) == f"flight {FLIGHT}" and calls == [1]   # once
