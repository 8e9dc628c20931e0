"""MCAP flight recorder: every packet as bytes on the wire, every signal as JSON.

Writing happens on a background thread fed by a queue, so the control loop only
enqueues; the file is zstd-compressed per chunk and a chunk is closed (and the stream
flushed) at least every ``flush_every_s``, so a process killed with SIGKILL leaves a file
readable up to its last closed chunk.  Raw packet channels use message encoding
``msgpack`` (the bytes exactly as sent or received, CRC included); signal channels use
``json`` with a ``jsonschema`` schema, which Foxglove and other MCAP viewers plot.
Log times are integer nanoseconds (virtual time k*Ts in lockstep and in-process runs,
wall-clock time in real time); every JSON message carries its ``tick``.
"""

from __future__ import annotations

import json
import math
import queue
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from common.errors import CloudwingError

PROFILE_KEY = "cloudwing"


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean(o: Any) -> Any:
    """NaN/inf are not JSON: they become null."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    return o


class Recorder:
    """One MCAP file of one process.  ``raw``/``signal`` register, ``write`` enqueues."""

    def __init__(self, output: str | Path | IO[bytes], node: str, *,
                 metadata: dict[str, dict[str, str]] | None = None,
                 flush_every_s: float = 1.0, chunk_size: int = 256 * 1024,
                 announce: bool = True) -> None:
        self.node = node
        self.path = None if hasattr(output, "write") else Path(output)  # type: ignore[arg-type]
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh: IO[bytes] = self.path.open("wb")
        else:
            self._fh = output  # type: ignore[assignment]
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE_KEY, library=f"cloudwing {node}")
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, data)
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._channels: dict[str, int] = {}
        self._next = 0
        self._flush_every = flush_every_s
        self.written = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"mcap-{node}", daemon=True)
        self._thread.start()
        if announce and self.path is not None:
            print(f"[{node}] recording to {self.path}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ channels
    def raw(self, topic: str, zenoh_key: str = "") -> str:
        """A channel of packets as bytes on the wire (msgpack message encoding)."""
        self._q.put(("raw", topic, zenoh_key))
        self._channels[topic] = self._next
        self._next += 1
        return topic

    def signal(self, topic: str, schema: dict[str, Any]) -> str:
        """A JSON channel with its JSON Schema."""
        self._q.put(("json", topic, schema))
        self._channels[topic] = self._next
        self._next += 1
        return topic

    def has(self, topic: str) -> bool:
        return topic in self._channels

    # ------------------------------------------------------------------ messages
    def write(self, topic: str, log_time_ns: int, data: bytes | dict[str, Any]) -> None:
        """Enqueue one message; never blocks, never raises in the caller's loop."""
        self._q.put(("msg", topic, int(log_time_ns), data))

    def close(self) -> None:
        self._q.put(("stop",))
        self._thread.join(timeout=30)
        if self.path is not None:
            self._fh.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        w = self._writer
        ids: dict[str, int] = {}
        last_flush = time.monotonic()
        seq = 0
        try:
            while True:
                try:
                    item = self._q.get(timeout=self._flush_every)
                except queue.Empty:
                    item = None
                if item is not None:
                    kind = item[0]
                    if kind == "stop":
                        break
                    if kind == "raw":
                        ids[item[1]] = w.register_channel(item[1], "msgpack", 0,
                                                          {"zenoh_key": item[2]})
                    elif kind == "json":
                        sid = w.register_schema(item[1], "jsonschema",
                                                json.dumps(item[2]).encode())
                        ids[item[1]] = w.register_channel(item[1], "json", sid)
                    else:
                        _, topic, t_ns, data = item
                        if not isinstance(data, bytes | bytearray):
                            data = json.dumps(_clean(data), default=_default,
                                              allow_nan=False).encode()
                        seq += 1
                        w.add_message(ids[topic], log_time=t_ns, data=bytes(data),
                                      publish_time=time.time_ns(), sequence=seq)
                        self.written += 1
                now = time.monotonic()
                if now - last_flush >= self._flush_every:
                    w.flush()
                    last_flush = now
            w.finish()
        except BaseException as exc:   # keep the flight going; report at the end
            self.error = exc
            print(f"[{self.node}] recorder stopped: {exc}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------- reading
class RecordingError(CloudwingError):
    pass


def iter_file(path: str | Path) -> Iterator[tuple[str, str, int, bytes, dict[str, str]]]:
    """(topic, encoding, log_time_ns, data, channel metadata) of every message in a file.

    A complete file is read with its index; a truncated one (a killed process) is read
    record by record up to the last complete chunk.
    """
    p = Path(path)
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
    complete = False
    try:
        with p.open("rb") as fh:
            complete = make_reader(fh).get_summary() is not None
    except Exception:          # no footer or summary: a file whose writer was killed
        complete = False
    if complete:
        with p.open("rb") as fh:
            for _s, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
                yield channel.topic, channel.message_encoding, msg.log_time, msg.data, \
                    dict(channel.metadata)
        return
    yielded = 0
    with p.open("rb") as fh:
        reader = NonSeekingReader(fh)
        try:
            for _s, channel, msg in reader.iter_messages(log_time_order=False):
                yielded += 1
                yield channel.topic, channel.message_encoding, msg.log_time, msg.data, \
                    dict(channel.metadata)
        except Exception:
            if yielded == 0:
                raise RecordingError(f"{p}: truncated before its first complete chunk") from None


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """Metadata records (the scenario and profile a run used), also from a truncated file."""
    out: dict[str, dict[str, str]] = {}
    for reader_cls in (make_reader, NonSeekingReader):
        try:
            with Path(path).open("rb") as fh:
                for m in reader_cls(fh).iter_metadata():
                    out[m.name] = dict(m.metadata)
            return out
        except Exception:
            continue
    return out


def channel_schemas(path: str | Path) -> dict[str, dict[str, Any]]:
    """topic -> JSON Schema of every json channel of a complete file."""
    with Path(path).open("rb") as fh:
        summary = make_reader(fh).get_summary()
    if summary is None:
        raise RecordingError(f"{path}: no summary (truncated file)")
    out = {}
    for ch in summary.channels.values():
        if ch.message_encoding == "json":
            out[ch.topic] = json.loads(summary.schemas[ch.schema_id].data)
    return out
