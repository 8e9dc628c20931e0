"""Actuator buffer Ba (Sec. III-C): plays the newest predicted input sequence on packet loss.

Each control packet carries the input sequence u(j), ..., u(j+L-1) computed at tick j
with its timestamps.  Ba keeps only the packet with the newest timestamp (a late or
older packet never replaces a newer one), applies the element for the current tick,
and holds the last element once the sequence is exhausted.  With a sequence of length
1 this is the hold-input strategy, with (u, u_trim) it is zero-input.
"""

from __future__ import annotations

import numpy as np


class ActuatorBuffer:
    def __init__(self, initial_u: np.ndarray) -> None:
        self.tick = -1                                  # generation tick of the stored packet
        self.seq = np.asarray(initial_u, dtype=float).reshape(1, -1).copy()
        self.index = 0                                  # element applied at the last output()

    def offer(self, tick: int, seq: np.ndarray) -> bool:
        """Store the packet if it is newer than the stored one; True if it was taken."""
        if tick <= self.tick:
            return False
        self.tick = tick
        self.seq = seq
        return True

    def output(self, k: int) -> np.ndarray:
        """Input to apply at tick k: element k - tick, or the last one once exhausted."""
        if self.tick < 0:
            self.index = -1                             # nothing received yet: initial input
            return self.seq[0]
        i = k - self.tick
        last = self.seq.shape[0] - 1
        self.index = i if i < last else last
        return self.seq[self.index]

    @property
    def report(self) -> tuple[int, int]:
        """(packet tick, element) of the last output: what each sensor packet tells the Cloud."""
        return self.tick, self.index

    def exhausted(self, k: int) -> bool:
        """True once tick k is past the end of the stored sequence (Ba is only holding)."""
        return self.tick < 0 or k - self.tick >= self.seq.shape[0]
