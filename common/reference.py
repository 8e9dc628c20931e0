"""The reference trajectory of a scenario: altitude steps (the paper's doublet), heading hold."""

from __future__ import annotations

import numpy as np

from common.scenario import Scenario


class AltitudeReference:
    """h_ref at tick k: a step table, expanded once into a per-tick list."""

    def __init__(self, sc: Scenario) -> None:
        self.Ts = sc.flight.Ts_s
        self._times = np.asarray(sc.reference.altitude_times_s, dtype=float)
        self._alts = np.asarray(sc.reference.altitude_values_m, dtype=float)
        self._table: list[float] = []
        self._grow(sc.ticks + 1)

    def _grow(self, n: int) -> None:
        t = np.arange(n) * self.Ts
        idx = np.searchsorted(self._times, t + 1e-9, side="right") - 1
        self._table = self._alts[np.maximum(idx, 0)].tolist()

    def __call__(self, k: int) -> float:
        if k >= len(self._table):
            self._grow(max(k + 1, 2 * len(self._table)))
        return self._table[k]
