"""An in-memory network of three channels whose packets meet the netem fate of their tick.

The same :class:`netem.profile.ChannelFates` the relay applies decide each packet's fate,
so one seed gives one network either way; delays are in whole ticks.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

from cloudwing.netem.profile import CHANNEL_NAMES, DELIVER, LOST, ChannelFates, Profile, delay_ticks


class MemoryLink:
    def __init__(self, profile: Profile, seed: int, Ts: float) -> None:
        self.Ts = Ts
        self.fates = {c: ChannelFates(profile.channel(c), seed, c) for c in CHANNEL_NAMES}
        self.pending: dict[str, dict[int, list[Any]]] = {
            c: defaultdict(list) for c in CHANNEL_NAMES}
        self.counts: dict[str, dict[str, int]] = {
            c: defaultdict(int) for c in CHANNEL_NAMES}
        self.last_fate: dict[str, Any] = {}
        self.last_outcome: dict[str, str] = {}

    def send(self, channel: str, tick: int, packet: Any) -> None:
        fate = self.fates[channel].decide(tick)
        self.last_fate[channel] = fate
        if fate is DELIVER:                  # the common case, kept short
            self.pending[channel][tick].append(packet)
            self.counts[channel]["delivered"] += 1
            self.last_outcome[channel] = "delivered"
            return
        if fate is LOST:
            self.counts[channel]["dropped"] += 1
            self.last_outcome[channel] = "dropped"
            return
        d = delay_ticks(fate.delay_s, self.Ts) if fate.delay_s else 0
        outcome = "delayed" if d else fate.reason.replace("+delayed", "")
        self.last_outcome[channel] = outcome
        self.counts[channel][outcome.split("+")[0]] += 1
        if fate.corrupt:                     # a corrupt packet fails its CRC: counted, unused
            return
        box = self.pending[channel][tick + d]
        box.append(packet)
        if fate.duplicate:
            box.append(packet)

    def receive(self, channel: str, tick: int) -> list[Any]:
        """Every packet that arrives at ``tick`` (late ones of earlier ticks included)."""
        return self.pending[channel].pop(tick, [])

    def on_time(self, channel: str, tick: int) -> Any | None:
        """The packet of ``tick`` if it arrives at ``tick``; a late one is a lost one."""
        got = None
        for p in self.pending[channel].pop(tick, ()):
            if p.tick == tick:
                got = p
        return got
