"""The fleet trunk: one Zenoh message per burst between the relay and the Cloud processes.

A fleet Cloud on per-UAV keys pays Zenoh's per-message cost (a callback on Zenoh's
thread, the GIL handed over, a queue put, a ``put`` through the Rust session) three times
per UAV and tick, and that was most of its CPU (``docs/scaling.md``).  With ``--trunk``
the relay -- the fleet's base station -- sends every packet it has for the Clouds at one
instant (a tick's sensor packets and ACKs, its notices) as one message (in real time, one
per CHUNK_ENTRIES packets) on
``cloudwing/_trunk/cloud/rx``, and each Cloud process sends the control packets of one
burst as one message on ``cloudwing/_trunk/cloud/tx/<process>``.  The UAV side is the
radio link, one UAV per host, on its own keys; a lab's emulator of many UAVs in one
process (``uav --fleet --trunk``, relay ``--trunk-uavs``) may trunk its side too, on
``cloudwing/_trunk/uav/{rx,tx/<process>}``.

What a trunk carries is the packets' exact wire bytes: each is still signed end to end
and checked by its receiver (a trunk's UAV id is only where to deliver it; a packet filed
under another UAV fails that UAV's check: ``bad_mac``, or ``other_uav`` with
``--insecure``).  Only the fleet's certificates may use the trunk keys
(``common/acl.py``).  Unpacking is bounded by the size whoever sent it (:func:`unpack`).

Layout: ``msgpack([version, [uav_id, ...], [channel, ...], [packet, ...]])``, channel
one of ``sensor``, ``ack``, ``control`` (a receiver takes only those of :data:`CARRIES`).
"""

from __future__ import annotations

from collections.abc import Container, Iterable
from typing import Any

import msgpack

from cloudwing.common.errors import CloudwingError
from cloudwing.common.transport import ROOT, Arrival

TRUNK_VERSION = 1
CHANNELS = ("sensor", "ack", "control")
# the channels a side's trunk carries: to it (rx, from the relay), from it (tx)
CARRIES = {"cloud": {"rx": ("sensor", "ack"), "tx": ("control",)},
           "uav": {"rx": ("control",), "tx": ("sensor", "ack")}}
MAX_ENTRIES = 8192                          # a tick of a fleet of 4096 UAVs, both halves
MAX_TRUNK_BYTES = 32 * 1024 * 1024
WRITE_BYTES = 8 * 1024 * 1024               # a writer puts out a trunk at this size
# real time: a writer puts out a trunk every CHUNK_ENTRIES packets, so the next process
# starts on a burst's first UAVs while this one goes on with the rest (a burst in one
# trunk reaches the Cloud, and its answer the UAVs, all at once: every UAV of a tick
# late, or none).  Not in lockstep, where only CPU counts: each trunk costs a message
CHUNK_ENTRIES = 32
_MAX_STR_BYTES = 256                        # a UAV id of 64 characters in UTF-8, or less


class TrunkError(CloudwingError, ValueError):
    """Bytes on a trunk key that are not a trunk; ``reason`` is counted."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


def trunk_rx_key(side: str) -> str:
    """The relay's trunk to every process of ``side`` (cloud, uav)."""
    return f"{ROOT}/_trunk/{side}/rx"


def trunk_tx_key(side: str, process: str = "*") -> str:
    """A process's trunk to the relay (``*``: all of them, the relay's subscription)."""
    return f"{ROOT}/_trunk/{side}/tx/{process}"


def pack(uav_ids: list[str], channels: list[str], packets: list[bytes]) -> bytes:
    return msgpack.packb([TRUNK_VERSION, uav_ids, channels, packets], use_bin_type=True)


class _Lists:
    """msgpack's list hook: a trunk is exactly four lists, so a fifth (nested junk,
    which msgpack's per-array limits do not bound) stops the decode at once."""
    __slots__ = ("n",)

    def __init__(self) -> None:
        self.n = 0

    def __call__(self, items: list[Any]) -> list[Any]:
        self.n += 1
        if self.n > 4:
            raise TrunkError("malformed")
        return items


def unpack(data: bytes) -> tuple[list[tuple[str, str, bytes]], int]:
    """The (uav_id, channel, packet) entries of a trunk, and how many entries were not
    one (skipped, so one bad entry costs no other UAV its packet); :class:`TrunkError`
    for bytes that are not a trunk.  Time and memory are bounded by the size: one pass,
    at most four lists, no maps.  A packet's own size is its receiver's to refuse."""
    if len(data) > MAX_TRUNK_BYTES:
        raise TrunkError("too_large")
    try:
        obj = msgpack.unpackb(data, raw=False, use_list=True, list_hook=_Lists(),
                              max_array_len=MAX_ENTRIES, max_bin_len=MAX_TRUNK_BYTES,
                              max_str_len=_MAX_STR_BYTES, max_map_len=0, max_ext_len=0)
    except Exception:                # msgpack's errors are many classes; all mean junk
        raise TrunkError("malformed") from None
    if not (isinstance(obj, list) and len(obj) == 4 and obj[0] == TRUNK_VERSION):
        raise TrunkError("malformed")
    _, ids, chs, pkts = obj
    if not (isinstance(ids, list) and isinstance(chs, list) and isinstance(pkts, list)
            and len(ids) == len(chs) == len(pkts)):
        raise TrunkError("malformed")
    out = [(u, c, p) for u, c, p in zip(ids, chs, pkts, strict=True)
           if type(u) is str and c in CHANNELS and type(p) is bytes]
    return out, len(ids) - len(out)


def arrivals(item: Arrival, carries: tuple[str, ...], served: Container[str],
             dropped: dict[str, int]) -> tuple[list[Arrival], int]:
    """A trunk that arrived as ``item``, as the arrivals its packets would have been on
    their UAVs' keys: only channels in ``carries`` (its receiver's side, :data:`CARRIES`)
    and UAVs in ``served``.  What is left out is counted in ``dropped`` by reason (the
    summary's ``trunk.dropped``).  Returns them and the trunk's number of entries."""
    try:
        entries, bad = unpack(item.data)
    except TrunkError as exc:
        dropped[exc.reason] = dropped.get(exc.reason, 0) + 1
        return [], 0
    if bad:
        dropped["bad_entry"] = dropped.get("bad_entry", 0) + bad
    out = []
    for uid, ch, data in entries:
        if uid in served and ch in carries:
            out.append(Arrival((uid, ch), item.t_mono_ns, item.t_wall_ns, data))
        else:
            why = "not_served" if uid not in served else "unexpected"
            dropped[why] = dropped.get(why, 0) + 1
    return out, len(entries)


def summary(writers: Iterable[TrunkWriter], dropped: dict[str, int]) -> dict[str, Any]:
    """A process's trunks for its summary: what its writers put out, what it dropped."""
    ws = list(writers)
    return {"sent": sum(w.sent for w in ws), "entries_sent": sum(w.entries for w in ws),
            "too_large_not_sent": sum(w.too_large for w in ws), "dropped": dict(dropped)}


class TrunkWriter:
    """The entries of one burst, put out as one trunk by :meth:`flush` (or in trunks of
    ``chunk`` entries: :data:`CHUNK_ENTRIES`)."""

    def __init__(self, pub: Any, chunk: int | None = None) -> None:
        if chunk is not None and not 1 <= chunk <= MAX_ENTRIES:
            raise ValueError(f"a trunk chunk must be 1 to {MAX_ENTRIES} entries, got {chunk}")
        self.pub = pub
        self.chunk = MAX_ENTRIES if chunk is None else chunk
        self.ids: list[str] = []
        self.channels: list[str] = []
        self.packets: list[bytes] = []
        self.bytes = 0                      # of the packets waiting
        self.sent = 0                       # trunks put
        self.entries = 0                    # packets in them
        self.too_large = 0                  # packets no trunk could carry, dropped

    def add(self, uav_id: str, channel: str, packet: bytes) -> None:
        if len(packet) > WRITE_BYTES:       # junk forwarded unread: no trunk carries it
            self.too_large += 1
            return
        if self.bytes + len(packet) > WRITE_BYTES:
            self.flush()                    # a receiver refuses a trunk past its limits
        self.ids.append(uav_id)
        self.channels.append(channel)
        self.packets.append(packet)
        self.bytes += len(packet)
        if len(self.ids) >= self.chunk:
            self.flush()

    def lane(self, uav_id: str, channel: str) -> TrunkLane:
        return TrunkLane(self, uav_id, channel)

    def flush(self) -> None:
        if self.ids:
            self.pub.put(pack(self.ids, self.channels, self.packets))
            self.sent += 1
            self.entries += len(self.ids)
            self.ids, self.channels, self.packets, self.bytes = [], [], [], 0


def writer(pub: Any, lockstep: bool) -> TrunkWriter:
    """A process's trunk writer: in chunks of CHUNK_ENTRIES in real time, one trunk per
    burst in lockstep."""
    return TrunkWriter(pub, None if lockstep else CHUNK_ENTRIES)


class TrunkLane:
    """One UAV's channel of a trunk, with a publisher's ``put``: the code that publishes
    a UAV's packets does not know whether they go out on its key or in a trunk."""
    __slots__ = ("writer", "uav_id", "channel")

    def __init__(self, writer: TrunkWriter, uav_id: str, channel: str) -> None:
        self.writer, self.uav_id, self.channel = writer, uav_id, channel

    def put(self, packet: bytes) -> None:
        self.writer.add(self.uav_id, self.channel, packet)
