"""Per-channel bookkeeping of which tick's packet has arrived, or will not.

A tick's outcome on a channel is *resolved* by its packet, by a relay notice (lockstep:
"dropped", "corrupted", "delayed"), or by any packet of a later tick on that channel.
The caller adds its own deadline (real time) or stall timeout (lockstep).  Pure; no
clock, no transport.
"""

from __future__ import annotations

from typing import Any


class TickInbox:
    def __init__(self) -> None:
        self.packets: dict[int, Any] = {}
        self.notices: dict[int, str] = {}
        self.newest = -1              # newest tick seen (packet or notice)
        self.stale: list[Any] = []    # packets that came after their tick was consumed
        self.duplicates = 0
        self.consumed = -1            # ticks <= this have been taken

    def add_packet(self, tick: int, pkt: Any) -> str:
        """Keep the packet; where it went: ``pending``, ``late`` (its tick was consumed:
        kept in ``stale``) or ``duplicate`` (a copy of a pending tick: dropped).  The
        caller has checked the tick against its own window (it bounds what is kept)."""
        if tick <= self.consumed:
            self.stale.append(pkt)
            return "late"
        if tick in self.packets:
            self.duplicates += 1
            return "duplicate"
        self.packets[tick] = pkt
        self.newest = max(self.newest, tick)
        return "pending"

    def add_notice(self, tick: int, reason: str) -> None:
        if tick > self.consumed:
            self.notices[tick] = reason
            self.newest = max(self.newest, tick)

    def resolved(self, k: int) -> bool:
        return k in self.packets or k in self.notices or self.newest > k

    def take(self, k: int) -> Any | None:
        """The packet of tick k (or None); forget everything up to k."""
        pkt = self.packets.pop(k, None)
        if self.packets:            # (almost every tick holds nothing: no scan then)
            for t in [t for t in self.packets if t < k]:
                self.stale.append(self.packets.pop(t))
        self._consume(k)
        return pkt

    def take_all(self, k: int) -> list[Any]:
        """Every packet of tick <= k that has arrived, late ones included (for Ba)."""
        out = self.stale
        self.stale = []
        if self.packets:
            for t in sorted(t for t in self.packets if t <= k):
                out.append(self.packets.pop(t))
        self._consume(k)
        return out

    def _consume(self, k: int) -> None:
        """Every tick up to k is taken: its notices go, nothing at or before it is new."""
        if self.notices:            # (almost every tick holds nothing: no scan then)
            for t in [t for t in self.notices if t <= k]:
                del self.notices[t]
        if k > self.consumed:
            self.consumed = k

    def skip_to(self, k: int) -> int:
        """Forget every tick before k (a Cloud handed a state to go on from at k); how
        many packets were forgotten."""
        n = self.take(k - 1) is not None
        n += len(self.stale)
        self.stale = []
        return n

    def discard(self, drop: Any) -> int:
        """Forget the held packets for which ``drop(packet)`` is true; how many."""
        gone = [t for t, p in self.packets.items() if drop(p)]
        for t in gone:
            del self.packets[t]
        n = len(self.stale)
        self.stale = [p for p in self.stale if not drop(p)]
        return len(gone) + n - len(self.stale)
