"""The relay's decisions, transport-free: one packet in, what to emit and when.

Each packet's fate comes from :class:`netem.profile.ChannelFates` for (seed, channel,
tick), exactly as in the in-process link.  Real time: delays are wall-clock (``due_ns``);
jitter reorders.  Lockstep: delays count in whole ticks, a delayed packet is released
just before the same channel's packet of its release tick, and every "not now"
(dropped, corrupted, delayed) is made explicit to the receiver with a RelayNotice, so
nobody waits on a packet that will never come.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from cloudwing.common.packets import (
    AckPacket,
    Codec,
    ControlPacket,
    DecodeError,
    RelayNotice,
    SensorPacket,
    peek,
)
from cloudwing.netem.loss_models import CHANNELS, S_CORRUPT_BYTE, uniform
from cloudwing.netem.profile import CHANNEL_NAMES, ChannelFates, Profile, delay_ticks


# slots, not frozen: two of these per packet, and a frozen dataclass's __init__ costs three
# times as much (1.4 against 0.4 us here); nothing writes them after construction (a
# duplicate's two Emits may be one object)
@dataclass(slots=True)
class Emit:
    channel: str
    data: bytes
    due_ns: int = 0          # real time: not before this monotonic time (0 = now)


@dataclass(slots=True)
class Decision:
    """One relay decision, for the log (/relay/decisions, common/signals.py): which packet,
    what happened, why."""
    channel: str
    tick: int
    outcome: str             # delivered, dropped, corrupted, delayed, duplicated, undecodable
    delay_s: float = 0.0
    release_tick: int = -1


MAX_HELD = 4096          # lockstep: delayed packets held at most (bounded memory) ...
# ... and their bytes: the relay reads only a packet's header, so a held packet may be up to
# MAX_PACKET_BYTES whatever its kind (a stranger's junk body, when insecure)
MAX_HELD_BYTES = 8 << 20
STALE_TICKS = 256        # packets older than this behind the newest of their channel
CHANNEL_KIND = {"sensor": SensorPacket, "control": ControlPacket, "ack": AckPacket}


@dataclass
class RelayCore:
    """``counts`` per channel: every packet taken in lands in exactly one of delivered,
    delayed, dropped, corrupted, undecodable (insecure: its frame or header unreadable),
    rejected_<reason> (secure: no valid hop tag, or its header unreadable), wrong_flight,
    wrong_channel, stale (a replay of the flight's past), held_full (lockstep: MAX_HELD
    packets or MAX_HELD_BYTES held); ``duplicated`` counts the extra copies of delivered
    ones and ``received`` all taken in."""
    profile: Profile
    seed: int
    Ts_s: float
    lockstep: bool
    uav_id: str
    codec: Codec
    last_request_ns: int = 0       # the operator's last request taken (no replays)
    fates: dict[str, ChannelFates] = field(init=False)
    held: dict[str, dict[int, list[bytes]]] = field(init=False)
    counts: dict[str, dict[str, int]] = field(init=False)

    def __post_init__(self) -> None:
        self.newest: dict[str, int] = {}
        self.set_profile(self.profile)
        self.held = {c: defaultdict(list) for c in CHANNEL_NAMES}
        self.held_bytes = dict.fromkeys(CHANNEL_NAMES, 0)
        self.counts = {c: defaultdict(int) for c in CHANNEL_NAMES}

    def set_profile(self, profile: Profile) -> None:
        """Swap the profile (while flying); Gilbert-Elliott chains restart from good."""
        self.profile = profile
        self.fates = {c: ChannelFates(profile.channel(c), self.seed, c) for c in CHANNEL_NAMES}

    def _notice(self, channel: str, tick: int, t_ns: int, reason: str) -> Emit:
        return Emit(channel, self.codec.encode(RelayNotice(self.uav_id, tick, t_ns, channel,
                                                           reason)))

    def _corrupt(self, data: bytes, channel: str, tick: int) -> bytes:
        b = bytearray(data)
        i = int(uniform(self.seed, CHANNELS[channel], tick, S_CORRUPT_BYTE) * len(b))
        b[i] ^= 0xFF                           # one flipped byte: CRC32 always catches it
        return bytes(b)

    def _admit(self, channel: str, data: bytes) -> Any:
        """(tick, t_ns) of a packet this relay should give a fate, or what to do instead."""
        try:
            head = self.codec.decode_hop(data) if self.codec.secure else peek(data)
            tick, t_ns, flight = head.tick, head.t_ns, head.flight
        except DecodeError as exc:
            if self.codec.secure:         # a stranger's: neither forwarded nor answered
                self.counts[channel][f"rejected_{exc.reason}"] += 1
                return [], [Decision(channel, -1, f"rejected_{exc.reason}")]
            self.counts[channel]["undecodable"] += 1
            return [Emit(channel, data)], [Decision(channel, -1, "undecodable")]
        if flight != self.codec.flight_id:
            self.counts[channel]["wrong_flight"] += 1
            return [], [Decision(channel, tick, "wrong_flight")]
        if head.kind is not CHANNEL_KIND[channel]:
            self.counts[channel]["wrong_channel"] += 1
            return [], [Decision(channel, tick, "wrong_channel")]
        newest = self.newest.get(channel, -1)
        if tick < newest - STALE_TICKS:    # a replay of the flight's past: no fate for it
            self.counts[channel]["stale"] += 1
            return [], [Decision(channel, tick, "stale")]
        self.newest[channel] = max(newest, tick)
        return tick, t_ns

    def process(self, channel: str, data: bytes, now_ns: int
                ) -> tuple[list[Emit], list[Decision]]:
        """What to emit for a packet that arrived on ``channel``'s tx key.  The relay holds
        no link key (the receiver checks the sender's tag); it checks the hop tag, so a
        stranger's packet is neither forwarded nor turned into a notice, and it keeps
        other flights' packets off this flight's receive keys.  Insecure: it forwards what
        it cannot read, for the receiver to count.  Only the header is read (kind, tick,
        flight): a body is the receiver's to check, so a packet with a readable header and
        a malformed body gets a fate like any other."""
        self.counts[channel]["received"] += 1
        admitted = self._admit(channel, data)
        if isinstance(admitted[0], list):          # refused, or forwarded unread
            return admitted
        tick, t_ns = admitted
        emits: list[Emit] = []
        decisions: list[Decision] = []
        held = self.held[channel]
        if self.lockstep and held:
            for t in sorted(t for t in held if t <= tick):
                for d in held.pop(t):
                    self.held_bytes[channel] -= len(d)
                    emits.append(Emit(channel, d))
                    decisions.append(Decision(channel, tick, "released", release_tick=t))
        fate = self.fates[channel].decide(tick)
        c = self.counts[channel]
        if fate.lost:
            c["dropped"] += 1
            decisions.append(Decision(channel, tick, "dropped"))
            if self.lockstep:
                emits.append(self._notice(channel, tick, t_ns, "dropped"))
            return emits, decisions
        if fate.corrupt:
            c["corrupted"] += 1
            decisions.append(Decision(channel, tick, "corrupted"))
            emits.append(Emit(channel, self._corrupt(data, channel, tick)))
            if self.lockstep:
                emits.append(self._notice(channel, tick, t_ns, "corrupted"))
            return emits, decisions
        copies = 2 if fate.duplicate else 1
        if self.lockstep:
            d_ticks = delay_ticks(fate.delay_s, self.Ts_s) if fate.delay_s else 0
            if d_ticks > 0 and (sum(map(len, self.held[channel].values())) >= MAX_HELD or
                                self.held_bytes[channel] + copies * len(data) > MAX_HELD_BYTES):
                c["held_full"] += 1
                decisions.append(Decision(channel, tick, "held_full"))
                emits.append(self._notice(channel, tick, t_ns, "dropped"))
                return emits, decisions
        if fate.duplicate:
            c["duplicated"] += 1
        if self.lockstep:
            if d_ticks > 0:
                c["delayed"] += 1
                self.held[channel][tick + d_ticks].extend([data] * copies)
                self.held_bytes[channel] += copies * len(data)
                emits.append(self._notice(channel, tick, t_ns, "delayed"))
                decisions.append(Decision(channel, tick, "delayed", fate.delay_s,
                                          tick + d_ticks))
                return emits, decisions
            c["delivered"] += 1
            emits += [Emit(channel, data)] * copies
            decisions.append(Decision(channel, tick, fate.reason, fate.delay_s))
            return emits, decisions
        due = now_ns + int(fate.delay_s * 1e9) if fate.delay_s else 0
        c["delayed" if fate.delay_s else "delivered"] += 1
        emits += [Emit(channel, data, due)] * copies
        decisions.append(Decision(channel, tick, fate.reason, fate.delay_s))
        return emits, decisions
