"""The reference trajectory of a scenario: altitude steps (the paper's doublet), heading hold."""

from __future__ import annotations

import numpy as np

from cloudwing.common.scenario import Scenario

VARY_STREAM = 0x5EF   # the reference's own random stream of a seed (not the loss model's)


class AltitudeReference:
    """h_ref at tick k: a step table, expanded once into a per-tick list.  With
    ``reference.vary_m``/``vary_s`` the steps move by draws from ``seed`` (default: the
    scenario's network seed), the same in the UAV, the Cloud and the in-process loop."""

    def __init__(self, sc: Scenario, seed: int | None = None) -> None:
        self.Ts = sc.flight.Ts_s
        r = sc.reference
        self._times = np.asarray(r.altitude_times_s, dtype=float)
        self._alts = np.asarray(r.altitude_values_m, dtype=float)
        if r.vary_m > 0.0 or r.vary_s > 0.0:
            rng = np.random.default_rng([sc.network.seed if seed is None else seed,
                                         VARY_STREAM])
            n = len(self._times) - 1
            da, dt = rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)
            self._alts = self._alts.copy()
            self._alts[1:] += r.vary_m * da
            t = self._times.copy()
            t[1:] = np.maximum(t[1:] + r.vary_s * dt, self.Ts)
            self._times = np.maximum.accumulate(t)     # still in order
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
