"""MCAP flight recorder: every packet as bytes on the wire, every signal as JSON.

The control loop never writes the file. ``Recorder.write`` serialises a message (orjson
for the JSON channels: NaN becomes null, numpy arrays are lists) and appends a small
frame to a buffer that goes, a few times a second or every 64 KiB, down a pipe to a
writer *process* (``python -m cloudwing.common.recorder``) that owns the MCAP file. So
encoding, chunking and compression never hold this process's GIL, a full pipe never
blocks (frames wait, and past 16 MiB new messages are dropped and counted; a
``lossless`` recorder first waits up to LOSSLESS_WAIT_S for its writer), and a node
killed with SIGKILL leaves a complete file: the writer sees the pipe close and finishes
it.  The writer is scheduled SCHED_IDLE and reads its pipe a few times a second (issue
#13: on two cores every microsecond it runs is taken from a lockstep flight's critical
path).  For the same reason a node holds a step's records (``hold``, ``held``) and hands
them over in one call (``hand``) once its answer is out.

While the flight runs, the writer files what it reads as it came: one message of the
node's bytes per read, on ``/cloudwing/stream`` (a *stream file*).  It closes a chunk and
flushes at least every ``flush_every_s`` (+ NAP_S), so a killed writer leaves a file
readable up to its last chunk (``iter_file`` reads it, ``cloudwing recover`` finishes it).
When the node's pipe closes, the writer makes the recording's channels from the stream
(:func:`finish`, with foxglove-sdk's compiled MCAP writer) and renames the finished file
over the stream file.  A tick's JSON signals come as one packed frame (in ``write_all``,
with the tick's packets: the numbers they are made of, :mod:`common.signals`); the
finished file holds their JSON messages, the same bytes at the same log times as if the
node had written each.

Raw packet channels use message encoding ``msgpack`` (the bytes exactly as sent or
received, CRC included); signal channels use ``json`` with a ``jsonschema`` schema, which
Foxglove and other MCAP viewers plot.  Log times are integer nanoseconds (virtual time
k*Ts in lockstep and in-process runs, wall-clock time in real time); every JSON message
carries its ``tick``.
"""

from __future__ import annotations

import errno
import fcntl
import itertools
import json
import os
import select
import struct
import subprocess
import sys
import time
from collections.abc import Container, Iterable, Iterator
from pathlib import Path
from typing import Any

import orjson
from mcap.reader import NonSeekingReader, make_reader

from cloudwing.common.errors import CloudwingError
from cloudwing.common.signals import (
    PACKED_TOPICS,
    TOPICS,
    UAV_TICK,
    VIEW_META,
    VIEW_TOPICS,
    PackedError,
    expand,
    uav_tick_state,
)

PROFILE_KEY = "cloudwing"
_MSG = struct.Struct("<BHqI")        # kind 3 (7), channel id (packed kind), log time, length
_CTL = struct.Struct("<BI")          # kind 1/2/4, length of a JSON body
K_RAW, K_JSON, K_MSG, K_META, K_TYPED, K_END, K_PACKED = 1, 2, 3, 4, 5, 6, 7
FLUSH_BYTES = 64 * 1024
FLUSH_EVERY_S = 0.2
NAP_S = 0.25          # the writer waits this long after its pipe wakes it (1 MiB of pipe)
READ_BYTES = 1 << 20  # the most the writer reads at once (the pipe's size, if granted)
RETRY_S = 0.01        # a node whose pipe was full tries again after this
MAX_PENDING = 16 * 1024 * 1024
HOLD_MAX = 64           # messages a node holds before a hand(): a few ticks' arrivals
LOSSLESS_WAIT_S = 1.0   # a lossless recorder waits this long for its writer, then drops
# chunks compressed with LZ4 by default: the writers share the nodes' two cores, and a
# lockstep flight's recording cost +7.6 % of its wall time (medians; +5.0 % paired) with
# LZ4 against +9.2 % (+9.3 %) with zstd, for files 30 % larger (9.3 against 7.2 MB per
# flight-minute): bench_recording --against, 5 interleaved 60 s flights each.  Every MCAP
# reader takes both
COMPRESSIONS = ("lz4", "zstd")   # foxglove's MCAPCompression.Lz4 and .Zstd
COMPRESSION = "lz4"
DROPPED_META = "recorder_dropped"     # metadata of a file with messages dropped
# metadata the writer adds when its node's pipe closed without the node's end: the node
# died (SIGKILL, or its interpreter died before its clean-up: a Python exception still
# ends the recording), and what it had not yet handed over is missing (its drops too)
UNFINISHED_META = "recorder_unfinished"
# metadata the writer adds when it could not read some packed frames (a node's bug): each
# such frame's signals are left out whole, and the rest of the flight is recorded
BAD_FRAMES_META = "recorder_bad_frames"
_ORJ = orjson.OPT_SERIALIZE_NUMPY
Message = tuple[str, int, Any]              # topic, log time (ns), bytes or a JSON dict
Packed = tuple[int, int, bytes, int]         # kind, log time, payload, messages it makes
_BYTES = (bytes, bytearray)
_PACK_MSG = _MSG.pack
_dumps = orjson.dumps


def writable(path: Path, what: str) -> None:
    """Make ``path``'s folder and check a file can be written there (a RecordingError
    naming ``what`` if not), before a flight whose output would otherwise be lost at its
    end.  The probe is a temporary file beside it: nothing is left behind."""
    import tempfile

    try:
        if path.is_dir():
            raise IsADirectoryError(21, "it is a directory")
        if path.exists() and not os.access(path, os.W_OK):
            raise PermissionError(13, "the file is not writable")
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=".cloudwing-probe-"):
            pass
    except OSError as exc:
        raise RecordingError(f"{path}: cannot write {what} there "
                             f"({exc.strerror or exc})") from None


def check_trajectory(path: str | None) -> None:
    """``--trajectory``, checked before the flight (sim and the UAV node)."""
    if path:
        writable(Path(path), "the trajectory (--trajectory)")


class Holding:
    """What a node records through (a :class:`Recorder`, or a live view's ``Tee``): it holds
    a step's records (``held``: messages, ``held_packed``: packed frames) and hands them
    over in one call (``hand``, each class's own) once its answer is out."""

    def __init__(self) -> None:
        self.held: list[Message] = []         # what the node holds for its next hand()
        self.held_packed: list[Packed] = []

    def write(self, topic: str, log_time_ns: int, data: bytes | dict[str, Any]) -> None:
        """Record one message; never raises in the caller's loop, and never blocks unless
        lossless (then at most lossless_wait_s, once: see _catch_up)."""
        self.held.append((topic, log_time_ns, data))
        self.hand()

    def write_all(self, msgs: list[Message] | tuple, packed: list[Packed] | tuple = ()) -> None:
        """Record messages (topic, log time, data) in their order, then packed frames
        (kind, log time, payload, messages): a tick's signals as the numbers they are made
        of (:mod:`common.signals`), whose JSON messages the writer makes when the recording
        ends.  After what the node holds, in one :meth:`hand`.  As :meth:`write`."""
        self.held += msgs
        self.held_packed += packed
        self.hand()

    def hold(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Keep a message (bytes, which cannot change meanwhile) for the next :meth:`hand`:
        an arrival, recorded once the node has answered it; past HOLD_MAX held, handed now,
        so what strangers send can hold no more than that."""
        held = self.held
        held.append((topic, log_time_ns, data))
        if len(held) >= HOLD_MAX:
            self.hand()

    def hand(self) -> None:
        """Record what is held, in one call."""
        raise NotImplementedError


class Recorder(Holding):
    """One MCAP file of one process.  ``raw``/``signal`` register, ``write`` records."""

    def __init__(self, output: str | Path, node: str, *,
                 metadata: dict[str, dict[str, str]] | None = None,
                 flush_every_s: float = 1.0, chunk_size: int = 256 * 1024,
                 announce: bool = True, time_origin_ns: int = 0,
                 lossless: bool = False, compression: str = COMPRESSION,
                 lossless_wait_s: float = LOSSLESS_WAIT_S,
                 memory_max: int | None = None) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
        self.node = node
        # lossless (an in-process sim, a lockstep node: exactness, not timeliness): past
        # MAX_PENDING the caller waits for the writer, now at a normal share of the CPU,
        # instead of dropping; a real-time node never waits (it drops and counts)
        self.lossless = lossless
        self.lossless_wait_s = lossless_wait_s
        self.gave_up = False      # lossless, but its writer did not catch up in time
        # added to every log time: virtual times (k*Ts in lockstep) start at the flight's
        # real start, not at 1970; 0 in real time, where log times are the wall clock
        self.time_origin_ns = time_origin_ns
        self.path = Path(output)
        writable(self.path, "the recording")    # said now, not by the writer after the flight
        r, w = os.pipe()
        try:
            fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 1 << 20)   # 1 MiB of slack (Linux)
        except OSError:
            pass
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "cloudwing.common.recorder", str(self.path), node,
             str(flush_every_s), str(chunk_size), compression,
             *([str(memory_max)] if memory_max is not None else [])],
            stdin=r, close_fds=True)
        os.close(r)
        os.set_blocking(w, False)
        self._w = w
        self._open = True         # False once the writer is gone or the input has ended
        self._buf = bytearray()
        self._last = time.monotonic()
        self._full = False
        self._ids: dict[str, int] = {}
        self._packed_ok: set[int] = set()    # packed kinds whose topics are all declared
        super().__init__()
        self.written = 0
        self.sent_bytes = 0       # handed to the writer (its end's work grows with it)
        self.dropped = 0          # refused: the writer could not keep up
        self.lost = 0             # written after the writer died
        self.lost_bytes = 0       # unsent frames when it died
        self.error: str | None = None
        for name, data in (metadata or {}).items():
            self._ctl(K_META, {"name": name, "data": data})
        if announce:
            print(f"[{node}] recording to {self.path}", file=sys.stderr, flush=True)

    def _ctl(self, kind: int, body: dict[str, Any]) -> None:
        data = orjson.dumps(body)
        self._buf += _CTL.pack(kind, len(data))
        self._buf += data

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record (e.g. a node's counters at the end of its run)."""
        self._ctl(K_META, {"name": name, "data": data})

    def raw(self, topic: str, zenoh_key: str = "", fields: bool = True) -> str:
        """A channel of packets as bytes on the wire (msgpack message encoding), and with
        ``fields`` its ``<topic>/fields`` (the packets decoded by the writer process)."""
        self._ids[topic] = len(self._ids) + 1
        self._ctl(K_RAW, {"id": self._ids[topic], "topic": topic, "key": zenoh_key,
                          "fields": fields})
        return topic

    def signal(self, topic: str, schema: dict[str, Any]) -> str:
        """A JSON channel with its JSON Schema."""
        self._ids[topic] = len(self._ids) + 1
        self._ctl(K_JSON, {"id": self._ids[topic], "topic": topic, "schema": schema})
        return topic

    def typed(self, topic: str, schema_name: str, schema_encoding: str, schema: bytes,
              message_encoding: str) -> str:
        """A channel of a well-known schema (e.g. foxglove.LocationFix in protobuf)."""
        self._ids[topic] = len(self._ids) + 1
        self._ctl(K_TYPED, {"id": self._ids[topic], "topic": topic, "name": schema_name,
                            "schema_encoding": schema_encoding, "schema": schema.hex(),
                            "encoding": message_encoding})
        return topic

    def hand(self) -> None:
        """Record what the node has held (``held``: messages, ``held_packed``: packed
        frames) since the last hand, in one call: a node holds its records of a step and
        hands them once its answer is out (the Cloud after P(k), the UAV after its ACK),
        not on the way to it (issue #13: each call on a lockstep flight's loop costs
        5-8 us, and the Cloud made three of its four a tick before its answer)."""
        msgs, packed = self.held, self.held_packed
        if not msgs and not packed:
            return
        self.held, self.held_packed = [], []
        n = len(msgs)
        for p in packed:
            n += p[3]
        if not self._open:                # writer gone or input ended: counted only
            self.lost += n
            return
        if len(self._buf) >= MAX_PENDING and self._refuse(n):
            return
        buf, ids, origin = self._buf, self._ids, self.time_origin_ns
        for topic, t, data in msgs:
            if not isinstance(data, _BYTES):
                data = _dumps(data, option=_ORJ)
            buf += _PACK_MSG(K_MSG, ids[topic], t + origin, len(data))
            buf += data
        for kind, t, payload, _ in packed:
            if kind not in self._packed_ok:
                self._declared(kind)
            buf += _PACK_MSG(K_PACKED, kind, t + origin, len(payload))
            buf += payload
        self.written += n
        self._due()

    def _declared(self, kind: int) -> None:
        """The first frame of a kind: every topic it makes must have been declared (a
        node's bug otherwise, said at once, not by the writer after the flight)."""
        missing = [t for t in TOPICS[kind] if t not in self._ids]
        if missing:
            raise KeyError(f"packed kind {kind} makes undeclared topics {missing}")
        self._packed_ok.add(kind)

    def _refuse(self, n: int) -> bool:
        """The backlog is past MAX_PENDING: True when ``n`` new messages are refused
        (whole: the stream stays framed), False when a lossless recorder caught up."""
        if self.lossless and self._catch_up():
            return False
        if self.error is not None:    # the writer died meanwhile
            self.lost += n
        else:
            self.dropped += n
        return True

    def _due(self) -> None:
        """Hand the buffer on when it is large or old enough; a full pipe (the writer is
        napping) is tried again after RETRY_S, not on every message."""
        since = time.monotonic() - self._last
        if (len(self._buf) >= FLUSH_BYTES and (not self._full or since >= RETRY_S)) or \
                since >= FLUSH_EVERY_S:
            self._flush(block=False)

    def _catch_up(self) -> bool:
        """Lossless: wait, the writer at a normal CPU share, until half the backlog is sent
        (True).  A writer that does not get there within lossless_wait_s (stopped, hung, or
        starved where leaving SCHED_IDLE is not permitted) makes this recorder lossy from
        then on: its drops are counted and named in the file (False)."""
        _foreground(self._proc.pid)
        end = time.monotonic() + self.lossless_wait_s
        while self.error is None and time.monotonic() < end:
            self._flush(block=False)
            if len(self._buf) < MAX_PENDING // 2:
                return True
            time.sleep(0.001)
        self.lossless = False
        self.gave_up = self.error is None
        return False

    def _flush(self, block: bool) -> None:
        self._last = time.monotonic()
        self._full = False
        sent, gone = 0, ""
        with memoryview(self._buf) as view:
            while sent < len(view):
                try:
                    sent += os.write(self._w, view[sent:])
                except BlockingIOError:
                    if not block:
                        self._full = True
                        break
                    time.sleep(0.001)
                except OSError as exc:      # never into the node's loop: counted, said
                    gone = ("the writer process is gone" if exc.errno == errno.EPIPE
                            else f"could not write to the writer process ({exc.strerror})")
                    break
        if gone:
            self.error = gone
            self._open = False
            self.lost_bytes += len(self._buf) - sent
            self._buf.clear()
        else:
            del self._buf[:sent]
        self.sent_bytes += sent

    def end_input(self) -> None:
        """Send what is left and close the pipe: the writer then finishes the file.  A
        fleet's recorders are all ended before any is waited for (:meth:`close`), so
        their writers finish together.  Messages it had to drop are named in the file
        (metadata ``recorder_dropped``), so a reader knows the file is incomplete."""
        if self._w < 0:
            return
        try:
            self.hand()                 # what the node still held (its last step)
        except Exception as exc:        # never stops the end: said, and the file is ended
            print(f"[{self.node}] recorder: could not record what was held ({exc})",
                  file=sys.stderr, flush=True)
        if self.dropped:
            self._ctl(K_META, {"name": DROPPED_META, "data": {"messages": str(self.dropped)}})
        self._ctl(K_END, {})            # the writer knows the node ended, not died
        try:
            self._flush(block=True)
        finally:
            os.close(self._w)
            self._w = -1
            self._open = False
            _foreground(self._proc.pid)

    def close(self) -> None:
        try:
            self.end_input()
        finally:
            limit = 60 + self.sent_bytes / FINISH_BYTES_S
            try:     # its end makes the channels of the whole stream (FINISH_BYTES_S)
                self._proc.wait(timeout=limit)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
                Path(f"{self.path}{PART_SUFFIX}").unlink(missing_ok=True)
                self.error = (f"the writer did not finish within {limit:.0f} s and was "
                              f"stopped: {self.path} is its stream file (`cloudwing recover "
                              f"{self.path}` finishes it)")
        if self._proc.returncode != 0 and self.error is None:
            self.error = f"writer exited with {self._proc.returncode}"
        if self.dropped or self.error:
            said = [self.error] if self.error else []
            if self.dropped:
                said.append(f"{self.dropped} messages dropped (the writer could not keep up"
                            + (f" within {self.lossless_wait_s:g} s" if self.gave_up else "") + ")")
            if self.lost or self.lost_bytes:
                said.append(f"{self.lost} messages and {self.lost_bytes} unsent bytes not "
                            "recorded after it")
            print(f"[{self.node}] recorder: {'; '.join(said)}", file=sys.stderr, flush=True)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_UNPACK_MSG = struct.Struct("<HqI").unpack_from
_UNPACK_LEN = struct.Struct("<I").unpack_from


# issue #13: beside every packet channel, its fields as JSON (``<topic>/fields``), decoded
# by the writer process, off the node's loop; the raw bytes stay as they travelled
FIELDS_SUFFIX = "/fields"
FIELDS_SCHEMA = {
    "type": "object", "additionalProperties": True,
    "description": "the packet's fields, decoded by the recorder (CRC checked, signature "
                   "not verified); kind 'unreadable' with the error for bytes that are not "
                   "a packet (corrupted or foreign)",
    "properties": {"bytes": {"type": "integer"}, "kind": {"type": "string"},
                   "error": {"type": "string"}, "signed": {"type": "boolean"},
                   "hop_tagged": {"type": "boolean"}, "flight_id": {"type": "integer"},
                   "uav_id": {"type": "string"}, "tick": {"type": "integer"},
                   "t_ns": {"type": "integer"}},
    "required": ["bytes", "kind"]}

# While the flight runs the writer files its node's bytes as they came, each read as one
# message on STREAM_TOPIC, and makes the recording's channels from them when the recording
# ends (issue #13: on two cores, a foxglove ``log`` per packet, some 18 a tick, took a tenth
# of a lockstep flight's wall time from it; one per read is next to nothing).  The finished
# file replaces the stream file only once it is whole, so at any moment the file at the
# recording's path is one of the two, readable up to its last chunk (iter_file makes the
# channels of a stream file, and ``cloudwing recover`` makes a finished file of it).
STREAM_TOPIC = "/cloudwing/stream"
STREAM_ENCODING = "cloudwing.stream"
STREAM_LAYOUT = ("the bytes its node sent its writer (common/recorder.py: frames of kind, "
                 "channel, log time, length), in file order; iter_file reads them, and "
                 "`cloudwing recover` makes a finished recording of them")
# the stream is kept in the writer's memory up to this much (6-10 min of a node's flight:
# 3-5 MB a flight-minute), so the end need not read it back; past it, the end reads it
# from the stream file (LZ4: cheap), so a long flight does not grow the writer
STREAM_MEMORY_MAX = 32 * 1024 * 1024
PART_SUFFIX = ".part"        # the finished file while it is made, beside the stream file
FINISH_BYTES_S = 2e6         # a node waits for its writer's end at least this fast
PACKED_TOPIC = "/cloudwing/packed"     # files of 41f5ecd-32f8d38 hold their frames there


def signal_messages(kind: int, payload: bytes, t_ns: int = 0,
                    view: Any = None) -> list[tuple[str, bytes]]:
    """A packed frame's messages (topic, bytes), all of them or a PackedError: what the
    writer files at the end, a reader of a stream file makes, and a live view shows.  Its
    JSON signals, and with ``view`` (:class:`common.wellknown.View`, the recording's
    VIEW_META) a UAV tick's aircraft on the map and in 3D, at log time ``t_ns``."""
    try:
        out = [(topic, _dumps(m, option=_ORJ)) for topic, m in expand(kind, payload)]
    except (TypeError, orjson.JSONEncodeError) as exc:
        raise PackedError(f"packed kind {kind}: {exc}") from None
    if view is not None and kind == UAV_TICK:
        k, x = uav_tick_state(payload)
        return view.messages(k, t_ns, x) + out
    return out


def view_of(meta: dict[str, str], declared: Container[str]) -> Any:
    """The View of a recording's VIEW_META, for a reader whose channels are ``declared``:
    None unless every VIEW_TOPICS channel is (then the ticks keep their signals, without
    the aircraft, rather than each frame dropped as bad), or if the metadata cannot be read
    (the recording then goes on without the aircraft's well-known messages)."""
    from cloudwing.common.wellknown import View

    if not all(t in declared for t in VIEW_TOPICS):
        return None
    try:
        return View(meta)
    except (KeyError, TypeError, ValueError):
        return None


Frame = tuple[int, int, int, Any]     # kind, channel id (packed: its kind), log time, data
_CTL_KINDS = frozenset((K_RAW, K_JSON, K_META, K_TYPED, K_END))


class Frames:
    """The frames of a node's stream, fed in pieces cut anywhere (a pipe's reads, a stream
    file's messages): whole frames out, the rest kept for the next piece.  A control
    frame's data is its JSON body (channel id and time 0)."""

    def __init__(self) -> None:
        self.rest = b""

    def feed(self, piece: bytes) -> list[Frame]:
        buf = self.rest + piece if self.rest else bytes(piece)
        out: list[Frame] = []
        pos, n = 0, len(buf)
        while pos < n:
            kind = buf[pos]
            if kind == K_MSG or kind == K_PACKED:
                if pos + _MSG.size > n:
                    break
                cid, t_ns, ln = _UNPACK_MSG(buf, pos + 1)
                end = pos + _MSG.size + ln
                if end > n:
                    break
                out.append((kind, cid, t_ns, buf[pos + _MSG.size:end]))
            else:
                if kind not in _CTL_KINDS:
                    raise ValueError(f"frame kind {kind} at byte {pos} of a piece is none "
                                     "a node sends")
                if pos + _CTL.size > n:
                    break
                end = pos + _CTL.size + _UNPACK_LEN(buf, pos + 1)[0]
                if end > n:
                    break
                out.append((kind, 0, 0, json.loads(buf[pos + _CTL.size:end])))
            pos = end
        self.rest = buf[pos:]
        return out


def _open_mcap(path: str, chunk_size: int, compression: str) -> tuple[Any, Any, Any]:
    """(foxglove module, context, writer) of a new MCAP file, written by foxglove-sdk's
    compiled (Rust) MCAP writer rather than the pure-Python ``mcap`` writer (issue #13: on
    two cores the writers' CPU is taken from the nodes').  Files are read back with
    ``mcap``.  One thread: compression worker threads would compete for the cores."""
    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    opts = MCAPWriteOptions(profile=PROFILE_KEY, chunk_size=chunk_size,
                            compression=getattr(MCAPCompression, compression.capitalize()),
                            compression_threads=0)
    ctx = foxglove.Context()
    return foxglove, ctx, foxglove.open_mcap(path, allow_overwrite=True, context=ctx,
                                             writer_options=opts)


def _raw_channel(ctx: Any, topic: str, encoding: str, metadata: dict[str, str]) -> Any:
    """A schema-less channel (schema id 0: the bytes as they travelled).  The public Channel
    refuses a schema-less non-JSON channel; this is the method it calls itself
    (foxglove-sdk is pinned to the tested minor version)."""
    return ctx._create_channel(topic, message_encoding=encoding, schema=None,
                               metadata=metadata)


class _Stream:
    """The writer while the flight runs: each read of the pipe, as it came, one message of
    STREAM_TOPIC; kept in memory too, up to ``memory_max`` bytes."""

    def __init__(self, path: str, node: str, chunk_size: int, compression: str,
                 memory_max: int) -> None:
        self.path = path
        # the stream file itself, held and locked until this process ends (so `cloudwing
        # recover` leaves it alone): the end reads it back through this, whatever the path
        # has become meanwhile.  Locked before it is written (foxglove truncates in place)
        self.fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RecordingError(f"{path}: `cloudwing recover` is finishing this file; "
                                 "record elsewhere, or when it is done") from None
        Path(f"{path}{PART_SUFFIX}").unlink(missing_ok=True)   # a writer's before it, killed
        _fg, self._ctx, self.writer = _open_mcap(path, chunk_size, compression)
        self.writer.write_metadata("recorder", {"node": node, "stream": STREAM_LAYOUT})
        self._ch = _raw_channel(self._ctx, STREAM_TOPIC, STREAM_ENCODING,
                                {"layout": STREAM_LAYOUT})
        self.kept: list[bytes] | None = []
        self.kept_bytes, self.memory_max = 0, memory_max

    def add(self, piece: bytes) -> None:
        self._ch.log(piece, log_time=time.time_ns())
        if self.kept is not None:
            self.kept_bytes += len(piece)
            if self.kept_bytes > self.memory_max:
                self.kept = None             # the end reads the file instead
            else:
                self.kept.append(piece)

    def pieces(self) -> Iterator[bytes]:
        """The whole stream, once the stream file is closed (read back: every error said)."""
        if self.kept is not None:
            yield from self.kept
            return
        with os.fdopen(os.dup(self.fd), "rb") as fh:
            yield from _pieces_of(fh, strict=True)


class _Sink:
    """The finished MCAP file: the node's channels, made from its stream's frames."""

    def __init__(self, path: str, chunk_size: int, compression: str) -> None:
        self._fg, self._ctx, self.writer = _open_mcap(path, chunk_size, compression)
        self.ended = False           # the node's end frame came (it did not die)
        self.topics: dict[str, int] = {}     # topic -> the node's channel id
        self.ids: dict[int, Any] = {}        # the node's channel id -> its channel
        self.fields: dict[int, Any] = {}     # the node's channel id -> its /fields channel
        self.bad_frames = 0          # packed frames it could not read (left out whole)
        self.bad_first = ""
        self._readable: Any = None
        self.view: Any = None        # the aircraft's messages, once VIEW_META has come

    def frame(self, kind: int, cid: int, t_ns: int, data: Any) -> None:
        if kind == K_MSG:
            self.ids[cid].log(data, log_time=t_ns)
            fch = self.fields.get(cid)
            if fch is not None:
                fch.log(self._fields(data), log_time=t_ns)
        elif kind == K_PACKED:
            self.packed(cid, t_ns, data)
        else:
            self.declare(kind, data)

    def _fields(self, data: bytes) -> bytes:
        if self._readable is None:   # imported only by a writer whose node records packets
            from cloudwing.common.packets import readable
            self._readable = readable
        try:
            return orjson.dumps(self._readable(data))
        except (TypeError, orjson.JSONEncodeError):   # e.g. msgpack bin in garbage
            return orjson.dumps({"bytes": len(data), "kind": "unreadable",
                                 "error": "not_json"})

    def packed(self, kind: int, t_ns: int, payload: bytes) -> None:
        """A packed frame's JSON messages, each into its channel.  A frame that cannot be
        read, or that makes a topic the node never declared, is left out whole and
        counted; the rest of the flight is still recorded."""
        try:
            out = [(self.ids[self.topics[topic]], data)
                   for topic, data in signal_messages(kind, payload, t_ns, self.view)]
        except (PackedError, KeyError) as exc:
            self.bad_frames += 1
            self.bad_first = self.bad_first or f"{type(exc).__name__}: {exc}"
            return
        for ch, data in out:
            ch.log(data, log_time=t_ns)

    def declare(self, kind: int, b: dict[str, Any]) -> None:
        """A control frame: a channel declared, metadata, or the node's end."""
        if kind in (K_RAW, K_JSON, K_TYPED):
            self.topics[b["topic"]] = b["id"]
        if kind == K_RAW:
            self.ids[b["id"]] = _raw_channel(self._ctx, b["topic"], "msgpack",
                                             {"zenoh_key": b["key"]})
            if b.get("fields", True):
                self.fields[b["id"]] = self.channel(
                    b["topic"] + FIELDS_SUFFIX, "json",
                    (b["topic"] + FIELDS_SUFFIX, "jsonschema",
                     json.dumps(FIELDS_SCHEMA).encode()))
        elif kind == K_JSON:
            self.ids[b["id"]] = self.channel(b["topic"], "json", (
                b["topic"], "jsonschema", json.dumps(b["schema"]).encode()))
        elif kind == K_TYPED:
            self.ids[b["id"]] = self.channel(b["topic"], b["encoding"], (
                b["name"], b["schema_encoding"], bytes.fromhex(b["schema"])))
        elif kind == K_META:
            self.writer.write_metadata(b["name"], b["data"])
            if b["name"] == VIEW_META:
                self.view = view_of(b["data"], self.topics)
        elif kind == K_END:
            self.ended = True

    def channel(self, topic: str, encoding: str, schema: tuple[str, str, bytes]) -> Any:
        return self._fg.Channel(topic, message_encoding=encoding, context=self._ctx,
                                schema=self._fg.Schema(name=schema[0], encoding=schema[1],
                                                       data=schema[2]))

    def close(self, *, cut_short: bool = False) -> None:
        """The metadata of what went wrong, then the summary."""
        if self.bad_frames:
            self.writer.write_metadata(BAD_FRAMES_META, {
                "frames": str(self.bad_frames), "first": self.bad_first,
                "reason": "packed frames the writer could not read were left out whole"})
        if cut_short and not self.ended:     # a stream with the node's end is whole
            self.writer.write_metadata(CUT_SHORT_META, {"reason": (
                "made by `cloudwing recover` from a stream file that ends before its node's "
                "end (its writer was killed): the flight up to the stream's last complete "
                "chunk, the rest is missing")})
        elif not self.ended:
            self.writer.write_metadata(UNFINISHED_META, {"reason": (
                "the node stopped without ending its recording (killed, or its process died "
                "before its clean-up ran): what "
                f"it had not yet handed to the writer (about {FLUSH_EVERY_S:g} s and the "
                "records it held of its last step, or a backlog it was dropping from) is "
                "missing")})
        self.writer.close()


# metadata of a file `cloudwing recover` made of a stream file whose writer did not finish
CUT_SHORT_META = "recorder_cut_short"


def finish(pieces: Iterable[bytes], out: str | Path, node: str, *,
           chunk_size: int = 256 * 1024, compression: str = COMPRESSION,
           cut_short: bool = False) -> None:
    """The finished recording ``out`` from a node's stream (its pieces in order): every
    channel, its packets' ``/fields`` and its packed frames' JSON signals, in the order
    they came.  Written to ``out`` + PART_SUFFIX (removed if it fails) and renamed over
    ``out`` once whole."""
    part = f"{out}{PART_SUFFIX}"
    try:
        sink = _Sink(part, chunk_size, compression)
        sink.writer.write_metadata("recorder", {"node": node})
        frames = Frames()
        for piece in pieces:
            for f in frames.feed(piece):
                sink.frame(*f)
        sink.close(cut_short=cut_short)
    except BaseException:
        Path(part).unlink(missing_ok=True)
        raise
    os.replace(part, out)


def _background() -> None:
    """Run only when the cores are otherwise idle (SCHED_IDLE): a writer woken by its
    pipe must never preempt a control loop on a two-core machine (nice 19 alone still
    let it delay the nodes' wake-ups).  Falls back to nice 19 where not permitted."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        try:
            os.nice(19)
        except OSError:
            pass


def _foreground(pid: int) -> None:
    """The flight is over: the writer's finishing work (the channels, the /fields, the
    summary) gets a normal share of the CPU, so a still-busy machine cannot starve it past
    close()'s wait and leave the stream file unfinished."""
    try:
        os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):     # not permitted, or already gone: it still ends
        pass


def nap_after(read_bytes: int, pipe_bytes: int) -> float:
    """The writer's nap after a read of ``read_bytes``: NAP_S lets the pipe gather (fewer,
    larger wake-ups), but a read as large as the pipe means the last nap was too long for
    this rate, so the next read comes at once and a fast node's backlog cannot grow past
    MAX_PENDING while its writer sleeps."""
    return 0.0 if read_bytes >= pipe_bytes else NAP_S


def _writer_main(path: str, node: str, flush_every_s: float, chunk_size: int,
                 compression: str, memory_max: int = STREAM_MEMORY_MAX) -> int:
    """The writer process: its stdin to a stream file while the flight runs, then, on EOF,
    the finished recording in its place."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the node closes the pipe; then we finish
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _background()
    try:
        stream = _Stream(path, node, chunk_size, compression, memory_max)
    except RecordingError as exc:
        print(f"[{node}] recorder: {exc}", file=sys.stderr, flush=True)
        return 1
    last = time.monotonic()
    dirty = False
    broken: Exception | None = None     # the stream file could not be written (disk full)
    try:                      # what the node could set (F_SETPIPE_SZ can be refused)
        pipe_bytes = min(READ_BYTES, fcntl.fcntl(0, fcntl.F_GETPIPE_SZ))
    except (AttributeError, OSError):
        pipe_bytes = 64 * 1024
    while True:
        # an open chunk is closed flush_every_s after the last close, however quiet
        wait = max(0.0, flush_every_s - (time.monotonic() - last)) if dirty else flush_every_s
        if select.select([0], [], [], wait)[0]:
            piece = os.read(0, READ_BYTES)    # whatever the node has sent, in one go
            if not piece:
                break
            if broken is not None:
                continue          # still read, so that the node never waits for us
            dirty = True
            stream.add(piece)
            if nap := nap_after(len(piece), pipe_bytes):
                time.sleep(nap)   # after the work, not before a read: EOF is seen at once
        if dirty and time.monotonic() - last >= flush_every_s:
            dirty, last = False, time.monotonic()
            try:
                stream.writer.flush()
            except Exception as exc:     # foxglove says so at the flush after a failed log
                broken = exc
                print(f"[{node}] recorder: cannot write {path} ({exc}); the rest of the "
                      f"flight is not recorded: `cloudwing recover {path}` keeps what is "
                      "up to its last chunk", file=sys.stderr, flush=True)
    if broken is not None:
        try:
            stream.writer.close()
        except Exception:      # the same failure, said once above
            pass
        return 1
    try:
        stream.writer.close()
        finish(stream.pieces(), path, node, chunk_size=chunk_size, compression=compression)
    except Exception as exc:       # e.g. the disk full: the stream file is kept
        print(f"[{node}] recorder: could not finish {path} ({type(exc).__name__}: {exc}); "
              f"its stream file is kept, and `cloudwing recover {path}` finishes it up to "
              "its last complete chunk", file=sys.stderr, flush=True)
        return 1
    return 0


# ---------------------------------------------------------------------- reading
class RecordingError(CloudwingError):
    pass


def _summary(fh: Any) -> Any:
    """An open file's MCAP summary, None for one cut short (no footer or summary)."""
    try:
        fh.seek(0)
        return make_reader(fh).get_summary()
    except Exception:
        return None


def _whole(summary: Any) -> bool:
    """A finished recording's summary: written, and of its channels, not its stream."""
    return summary is not None and all(c.topic != STREAM_TOPIC
                                       for c in summary.channels.values())


def finished(path: str | Path) -> bool:
    with Path(path).open("rb") as fh:
        return _whole(_summary(fh))


def _stream_pieces(p: Path) -> Iterator[bytes]:
    """The stream of a stream file in order, up to its last complete chunk."""
    with p.open("rb") as fh:
        yield from _pieces_of(fh)


def _pieces_of(fh: Any, strict: bool = False) -> Iterator[bytes]:
    """The stream of an open stream file, from its start; ``strict``: a read error is
    raised, not taken for the file's end (the writer's own, closed, file)."""
    fh.seek(0)
    try:
        for _s, channel, msg in NonSeekingReader(fh).iter_messages(log_time_order=False):
            if channel.topic == STREAM_TOPIC:
                yield msg.data
    except Exception:     # cut short: what came before is the stream's readable part
        if strict:
            raise


def _check(p: Path) -> None:
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise RecordingError(f"{p}: {exc.strerror}") from None
    if size == 0:
        raise RecordingError(f"{p}: empty file, not an MCAP recording")
    with p.open("rb") as fh:
        head = fh.read(8)
    if head[:5] != b"\x89MCAP":
        raise RecordingError(f"{p}: not an MCAP file")


def iter_file(path: str | Path) -> Iterator[tuple[str, str, int, bytes, dict[str, str]]]:
    """(topic, encoding, log_time_ns, data, channel metadata) of every message in a file.

    A finished file is read with its index.  A stream file (its writer was killed, or the
    machine went down, before it finished the file) gives its node's messages and JSON
    signals up to its last complete chunk, made here (not the packets' ``/fields``); any
    other file cut short, its messages record by record up to its last complete chunk.
    """
    p = Path(path)
    _check(p)
    if finished(p):
        with p.open("rb") as fh:
            for _s, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
                if channel.topic != PACKED_TOPIC:
                    yield channel.topic, channel.message_encoding, msg.log_time, msg.data, \
                        dict(channel.metadata)
        return
    # a file of 41f5ecd-32f8d38 whose writer was killed: its frames (PACKED_TOPIC) give the
    # signals whole, the JSON it made of some of them before it died are left out
    stream, yielded, frames_seen = _StreamReader(), 0, False
    with p.open("rb") as fh:
        try:
            for _s, channel, msg in NonSeekingReader(fh).iter_messages(log_time_order=False):
                if channel.topic == STREAM_TOPIC:
                    for item in stream.feed(msg.data):
                        yielded += 1
                        yield item
                elif channel.topic == PACKED_TOPIC:
                    frames_seen = True
                    for item in (stream.packed(msg.data[0], msg.log_time, msg.data[1:])
                                 if msg.data else ()):
                        yielded += 1
                        yield item
                elif not (frames_seen and channel.topic in PACKED_TOPICS):
                    yielded += 1
                    yield channel.topic, channel.message_encoding, msg.log_time, msg.data, \
                        dict(channel.metadata)
        except Exception:
            if yielded == 0:
                raise RecordingError(f"{p}: truncated before its first complete chunk") from None


class _StreamReader:
    """What :func:`iter_file` gives of a stream, fed its pieces in order: its messages and
    its frames' signals (a frame it cannot read is left out, as the writer would)."""

    def __init__(self) -> None:
        self.frames = Frames()
        self.chans: dict[int, tuple[str, str, dict[str, str]]] = {}
        self.encodings: dict[str, str] = {}      # typed topic -> its message encoding
        self.view: Any = None

    def feed(self, piece: bytes) -> Iterator[tuple[str, str, int, bytes, dict[str, str]]]:
        chans = self.chans
        for kind, cid, t_ns, data in self.frames.feed(piece):
            if kind == K_MSG:
                topic, enc, meta = chans[cid]
                yield topic, enc, t_ns, data, meta
            elif kind == K_PACKED:
                yield from self.packed(cid, t_ns, data)
            elif kind == K_RAW:
                chans[data["id"]] = (data["topic"], "msgpack", {"zenoh_key": data["key"]})
            elif kind == K_JSON:
                chans[data["id"]] = (data["topic"], "json", {})
            elif kind == K_TYPED:
                chans[data["id"]] = (data["topic"], data["encoding"], {})
                self.encodings[data["topic"]] = data["encoding"]
            elif kind == K_META and data["name"] == VIEW_META:
                self.view = view_of(data["data"], self.encodings)

    def packed(self, kind: int, t_ns: int, payload: bytes) -> Iterator[
            tuple[str, str, int, bytes, dict[str, str]]]:
        try:
            msgs = signal_messages(kind, payload, t_ns, self.view)
        except PackedError:
            return
        for topic, m in msgs:
            yield topic, self.encodings.get(topic, "json"), t_ns, m, {}


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """Metadata records (the scenario and profile a run used), also from a file cut short,
    and a stream file's from its stream."""
    p = Path(path)
    out: dict[str, dict[str, str]] = {}
    for reader_cls in (make_reader, NonSeekingReader):
        try:
            with p.open("rb") as fh:
                for m in reader_cls(fh).iter_metadata():
                    out[m.name] = dict(m.metadata)
            break
        except Exception:
            continue
    if "stream" in out.get("recorder", {}):
        frames = Frames()
        for piece in _stream_pieces(p):
            for kind, _c, _t, data in frames.feed(piece):
                if kind == K_META:
                    out[data["name"]] = dict(data["data"])
    return out


def recover(path: str | Path, out: str | Path) -> int:
    """The finished recording ``out`` of a stream file ``path`` (a writer that did not
    finish it); the bytes of stream it read.  A stream file still being written (its
    writer holds a lock on it) is refused; the file is read through the descriptor this
    locks, so a writer that finishes meanwhile cannot change what it reads."""
    p = Path(path)
    _check(p)
    with p.open("rb") as held:
        try:
            fcntl.flock(held.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RecordingError(f"{p}: still being written by its node's writer (its "
                                 "flight is on, or finishing): nothing to recover") from None
        if os.fstat(held.fileno()).st_ino != p.stat().st_ino:   # finished meanwhile
            raise RecordingError(f"{p}: already a finished recording, nothing to recover")
        summary = _summary(held)
        if _whole(summary):
            raise RecordingError(f"{p}: already a finished recording, nothing to recover")
        node = None
        held.seek(0)
        try:
            for m in NonSeekingReader(held).iter_metadata():
                if m.name == "recorder" and "stream" in m.metadata:
                    node = m.metadata.get("node", "")
                    break
        except Exception:
            pass
        if node is None:
            raise RecordingError(f"{p}: cut short, but not a stream file (recorded before "
                                 "2026-12-24, or not by cloudwing): nothing to recover; "
                                 "`cloudwing report` reads it as it is")
        writable(Path(out), "the recovered recording")
        pieces = _pieces_of(held)
        first = next(pieces, None)
        if first is None:
            raise RecordingError(f"{p}: its stream holds nothing readable yet (cut short "
                                 "before its first complete chunk)")
        n = 0

        def counted() -> Iterator[bytes]:
            nonlocal n
            for piece in itertools.chain((first,), pieces):
                n += len(piece)
                yield piece
        # a stream file with its summary was closed by its writer, which saw the node's
        # pipe close: whole, whatever became of the finish; one without was cut short
        try:
            finish(counted(), out, node, cut_short=summary is None)
        except (ValueError, KeyError, struct.error) as exc:     # not frames a node sends
            raise RecordingError(f"{p}: its stream is damaged after {n} bytes "
                                 f"({type(exc).__name__}: {exc}); `cloudwing report` reads "
                                 "it up to there") from None
    return n


def channel_schemas(path: str | Path) -> dict[str, dict[str, Any]]:
    """topic -> JSON Schema of every json channel of a finished file."""
    with Path(path).open("rb") as fh:
        summary = _summary(fh)
    if summary is None:
        raise RecordingError(f"{path}: no summary (truncated file)")
    out = {}
    for ch in summary.channels.values():
        if ch.message_encoding == "json":
            out[ch.topic] = json.loads(summary.schemas[ch.schema_id].data)
    return out


if __name__ == "__main__":
    sys.exit(_writer_main(sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4]),
                          sys.argv[5], *(int(a) for a in sys.argv[6:7])))
