"""Loss profiles: what the network does to each channel (sensor, control, ack), from TOML.

A profile names, per channel, a loss model (none, Bernoulli, Gilbert-Elliott with netem's
p, r, 1-h, 1-k) and netem's other faults: fixed delay with jitter (jitter reorders),
reorder (a fraction of packets skips the delay), duplicate, corrupt (bytes flipped, so
the CRC fails and the receiver counts the packet as lost).  The ACK channel is
lossless unless the profile says otherwise, as the paper assumes.

:class:`ChannelFates` turns a channel's spec and the run seed into a per-tick
:class:`Fate`; the relay and the in-process link call the same code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cloudwing.common.errors import ConfigError
from cloudwing.common.scenario import Scenario
from cloudwing.common.settings import build, load_toml, packaged_or_path, setting, to_table
from cloudwing.netem.loss_models import (
    CHANNELS,
    S_CORRUPT,
    S_DELAY,
    S_DUP,
    S_REORDER,
    Bernoulli,
    GilbertElliott,
    LossModel,
    NoLoss,
    uniform,
)

CHANNEL_NAMES = tuple(CHANNELS)


@dataclass(frozen=True)
class LossSpec:
    model: str = setting("none", "loss model", choices=("none", "bernoulli", "gilbert_elliott"))
    p: float = setting(0.0, "Bernoulli: loss probability; Gilbert-Elliott: good -> bad",
                       min=0.0, max=1.0)
    r: float = setting(1.0, "Gilbert-Elliott: bad -> good (mean burst 1/r)", min=0.0, max=1.0)
    one_minus_h: float = setting(1.0, "Gilbert-Elliott: loss probability in the bad state",
                                 min=0.0, max=1.0)
    one_minus_k: float = setting(0.0, "Gilbert-Elliott: loss probability in the good state",
                                 min=0.0, max=1.0)

    def validate(self, source: str, prefix: str) -> None:
        if self.model == "gilbert_elliott" and self.p + self.r <= 0.0:
            raise ConfigError(source, f"{prefix}.r", "p + r must be > 0 for Gilbert-Elliott")


@dataclass(frozen=True)
class ChannelSpec:
    loss: LossSpec = field(default_factory=LossSpec)
    delay_ms: float = setting(0.0, "fixed one-way delay added", min=0.0, max=10000.0)
    jitter_ms: float = setting(0.0, "uniform jitter +- added to the delay (reorders)",
                               min=0.0, max=10000.0)
    reorder: float = setting(0.0, "fraction of packets sent without the delay", min=0.0,
                             max=1.0)
    duplicate: float = setting(0.0, "probability of a second copy", min=0.0, max=1.0)
    corrupt: float = setting(0.0, "probability of flipped bytes (CRC fails)", min=0.0, max=1.0)


@dataclass(frozen=True)
class Profile:
    name: str = setting("custom", "profile name")
    description: str = setting("", "free text")
    sensor: ChannelSpec = field(default_factory=ChannelSpec)
    control: ChannelSpec = field(default_factory=ChannelSpec)
    ack: ChannelSpec = field(default_factory=ChannelSpec)

    def channel(self, name: str) -> ChannelSpec:
        return getattr(self, name)

    def to_table(self) -> dict[str, Any]:
        return to_table(self)


@dataclass(slots=True)   # not frozen: one per jittered packet, and frozen costs 3x (relay_core)
class Fate:
    """What happens to one packet.  ``lost`` packets never arrive; ``corrupt`` ones arrive
    with a bad CRC; ``delay_s`` is added; ``duplicate`` sends a second copy."""
    lost: bool = False
    corrupt: bool = False
    delay_s: float = 0.0
    duplicate: bool = False

    @property
    def reason(self) -> str:
        if self is DELIVER:
            return "delivered"
        if self.lost:
            return "dropped"
        if self.corrupt:
            return "corrupted"
        parts = ["delivered"]
        if self.delay_s > 0.0:
            parts.append("delayed")
        if self.duplicate:
            parts.append("duplicated")
        return "+".join(parts)


DELIVER = Fate()
LOST = Fate(lost=True)


def make_loss_model(spec: LossSpec, seed: int, channel: int) -> LossModel:
    if spec.model == "bernoulli":
        return Bernoulli(spec.p, seed, channel)
    if spec.model == "gilbert_elliott":
        return GilbertElliott(spec.p, spec.r, spec.one_minus_h, spec.one_minus_k, seed, channel)
    return NoLoss()


class ChannelFates:
    """The fate of each tick's packet on one channel, reproducible from (seed, channel)."""

    def __init__(self, spec: ChannelSpec, seed: int, channel: str) -> None:
        if channel not in CHANNELS:
            raise ValueError(f"unknown channel {channel!r}; channels are {CHANNEL_NAMES}")
        self.spec, self.seed, self.name = spec, seed, channel
        self.cid = CHANNELS[channel]
        self.loss = make_loss_model(spec.loss, seed, self.cid)
        s = spec
        self._simple = (s.delay_ms == 0.0 and s.jitter_ms == 0.0 and s.duplicate == 0.0
                        and s.corrupt == 0.0)

    def decide(self, tick: int) -> Fate:
        if self.loss.lost(tick):
            return LOST
        if self._simple:
            return DELIVER
        s, seed, c = self.spec, self.seed, self.cid
        if s.corrupt > 0.0 and uniform(seed, c, tick, S_CORRUPT) < s.corrupt:
            return Fate(corrupt=True)
        delay = s.delay_ms
        if s.reorder > 0.0 and uniform(seed, c, tick, S_REORDER) < s.reorder:
            delay = 0.0
        elif s.jitter_ms > 0.0:
            delay += s.jitter_ms * (2.0 * uniform(seed, c, tick, S_DELAY) - 1.0)
        dup = s.duplicate > 0.0 and uniform(seed, c, tick, S_DUP) < s.duplicate
        return Fate(delay_s=max(0.0, delay) * 1e-3, duplicate=dup)


def profile_from_rates(sensor: float, control: float, ack: float = 0.0) -> Profile:
    """Bernoulli on each channel: what ``--loss-rate`` and friends mean."""
    def ch(p: float) -> ChannelSpec:
        return ChannelSpec(loss=LossSpec(model="bernoulli" if p > 0 else "none", p=p))
    name = f"bernoulli s{sensor:g} c{control:g}" + (f" a{ack:g}" if ack else "")
    return Profile(name=name, sensor=ch(sensor), control=ch(control), ack=ch(ack))


def profile_path(name_or_path: str) -> Path:
    """A packaged profile by name (``bernoulli30``) or any TOML path."""
    return packaged_or_path(name_or_path, "cloudwing.netem.profiles", "profile")


def load_profile(name_or_path: str) -> Profile:
    p = profile_path(name_or_path)
    return build(Profile, load_toml(p), str(p))


def profile_from_text(text: str, source: str = "<profile>") -> Profile:
    import tomllib

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "<file>", f"is not valid TOML ({exc})") from None
    return build(Profile, data, source)


def delay_ticks(delay_s: float, Ts: float) -> int:
    """Whole ticks a delay moves a packet in lockstep and in-process runs."""
    return int(math.floor(delay_s / Ts + 1e-9))


def scenario_profile(sc: Scenario) -> Profile:
    """The network the scenario asks for: a named profile, or Bernoulli rates per channel."""
    n = sc.network
    if n.profile:
        return load_profile(n.profile)
    return profile_from_rates(n.sensor_loss_rate, n.actuator_loss_rate, n.ack_loss_rate)
