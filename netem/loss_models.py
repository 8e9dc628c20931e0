"""Packet-fate models as Linux netem defines them, seeded per (seed, channel, tick).

Every random draw is a pure function ``uniform(seed, channel, tick, stream)`` (a
SplitMix64 hash, no generator state), so the relay and the in-process loop make the very
same decision for the same packet whatever order packets arrive in.  Gilbert-Elliott is
the one model with memory: a per-channel two-state chain advanced tick by tick, its
transitions drawn from the same hash.  paper-notes §9 gives the parameter meanings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MASK64 = (1 << 64) - 1
CHANNELS = {"sensor": 1, "control": 2, "ack": 3}
# independent streams of draws for the same (seed, channel, tick)
S_LOSS, S_STATE, S_DELAY, S_DUP, S_CORRUPT, S_REORDER, S_CORRUPT_BYTE = range(7)


def splitmix64(z: int) -> int:
    z = (z + 0x9E3779B97F4A7C15) & MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return z ^ (z >> 31)


_KEYS: dict[tuple[int, int, int], int] = {}


def stream_key(seed: int, channel: int, stream: int) -> int:
    """The 64-bit key of one (seed, channel, stream); cached, it is the same every tick."""
    k = (seed, channel, stream)
    key = _KEYS.get(k)
    if key is None:
        key = _KEYS[k] = splitmix64((seed & MASK64) ^ splitmix64((channel << 56) ^ (stream << 48)))
    return key


def uniform(seed: int, channel: int, tick: int, stream: int = S_LOSS) -> float:
    """A uniform draw in [0, 1) that depends only on its arguments."""
    h = splitmix64(stream_key(seed, channel, stream) ^ splitmix64(tick & MASK64))
    return (h >> 11) * (1.0 / (1 << 53))


def _splitmix64_np(z: np.ndarray) -> np.ndarray:
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def uniform_block(seed: int, channel: int, start: int, n: int,
                  stream: int = S_LOSS) -> np.ndarray:
    """``uniform(seed, channel, t, stream)`` for t in [start, start + n), vectorised.

    uint64 arithmetic wraps modulo 2^64 exactly as the scalar version masks, and the
    final scaling is the same division, so every value is identical (tested).
    """
    key = np.uint64(stream_key(seed, channel, stream))
    with np.errstate(over="ignore"):
        t = np.arange(start, start + n, dtype=np.uint64)
        h = _splitmix64_np(key ^ _splitmix64_np(t))
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


BLOCK = 4096


class LossModel:
    """Decides whether the packet of ``tick`` on a channel is lost."""

    def lost(self, tick: int) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def expected_loss_rate(self) -> float:  # pragma: no cover - interface
        raise NotImplementedError

    def expected_mean_burst(self) -> float:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass
class NoLoss(LossModel):
    def lost(self, tick: int) -> bool:
        return False

    def expected_loss_rate(self) -> float:
        return 0.0

    def expected_mean_burst(self) -> float:
        return 0.0


@dataclass
class Bernoulli(LossModel):
    p: float
    seed: int
    channel: int

    def __post_init__(self) -> None:
        self._blocks: dict[int, list[bool]] = {}

    def lost(self, tick: int) -> bool:
        if self.p <= 0.0:
            return False
        b, i = divmod(tick, BLOCK)
        block = self._blocks.get(b)
        if block is None:         # decisions of BLOCK ticks at once; same values as uniform()
            block = self._blocks[b] = (uniform_block(self.seed, self.channel, b * BLOCK,
                                                     BLOCK) < self.p).tolist()
        return block[i]

    def expected_loss_rate(self) -> float:
        return self.p

    def expected_mean_burst(self) -> float:
        return 1.0 / (1.0 - self.p) if self.p < 1.0 else float("inf")


@dataclass
class GilbertElliott(LossModel):
    """netem ``loss gemodel p r 1-h 1-k``: p good->bad, r bad->good, loss 1-h in bad, 1-k in good.

    The chain starts in the good state before tick 0 and makes one transition per tick.
    """
    p: float
    r: float
    one_minus_h: float
    one_minus_k: float
    seed: int
    channel: int

    def __post_init__(self) -> None:
        self._tick = -1
        self._bad = False
        self._cache: dict[int, bool] = {}

    def _advance_to(self, tick: int) -> None:
        while self._tick < tick:
            self._tick += 1
            u = uniform(self.seed, self.channel, self._tick, S_STATE)
            self._bad = (u >= self.r) if self._bad else (u < self.p)
            lose = self.one_minus_h if self._bad else self.one_minus_k
            self._cache[self._tick] = uniform(self.seed, self.channel, self._tick, S_LOSS) < lose
            if len(self._cache) > 4096:
                for old in list(self._cache)[:2048]:
                    del self._cache[old]

    def lost(self, tick: int) -> bool:
        if tick < 0:
            raise ValueError(f"ticks start at 0, got {tick}")
        if tick > self._tick:
            self._advance_to(tick)
        if tick in self._cache:
            return self._cache[tick]
        # a tick far in the past: recompute the chain from the start (rare; deterministic)
        replay = GilbertElliott(self.p, self.r, self.one_minus_h, self.one_minus_k,
                                self.seed, self.channel)
        return replay.lost(tick)

    def expected_loss_rate(self) -> float:
        pi_bad = self.p / (self.p + self.r)
        return pi_bad * self.one_minus_h + (1.0 - pi_bad) * self.one_minus_k

    def expected_mean_burst(self) -> float:
        """Mean length of a run of consecutive losses (exact for 1-h = 1, 1-k = 0: 1/r)."""
        if self.one_minus_h == 1.0 and self.one_minus_k == 0.0:
            return 1.0 / self.r
        return float("nan")
