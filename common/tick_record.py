"""The one per-tick record of a flight: what ``sim --trajectory`` and ``uav --trajectory``
save (the same keys; a UAV alone leaves the Cloud's columns NaN).

UAV columns come from the front-end after Ba has chosen u_a(k); Cloud columns from the
Cloud's two outputs of tick k.  ``x_hat_lon``/``x_hat_lat``/``P_lon_diag`` are the
KFLN's prediction x_hat(k+1|k) made at the end of tick k.  Rows are appended as tuples
and the arrays built once when asked for (a tuple append is ~20x cheaper than writing a
numpy row, and this runs every tick of every campaign flight); the arrays appended must
not be modified afterwards, which holds for the plant state and the KFLN's, both made
new each tick.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

UAV_COLUMNS = ("t_s", "h_m", "h_ref_m", "theta_rad", "phi_rad", "psi_rad", "airspeed_m_s",
               "on_time", "ba_tick", "ba_index", "safe_mode", "elevator_cmd_rad",
               "aileron_cmd_rad", "rudder_cmd_rad", "throttle_cmd", "elevator_rad",
               "latency_us")
CLOUD_COLUMNS = ("h_hat_m", "theta_ref_rad", "phi_ref_rad", "mu", "ack", "bc_index",
                 "cloud_step_us")
CLOUD_VECTORS = ("x_hat_lon", "x_hat_lat", "P_lon_diag")


class TickRecord:
    def __init__(self, ticks: int, Ts: float, n_state: int) -> None:
        self.ticks, self.Ts, self.n_state = ticks, Ts, n_state
        self._uav: list[tuple] = []
        self._state: list[np.ndarray] = []
        self._cloud: dict[int, tuple] = {}
        self._arrays: dict[str, np.ndarray] | None = None

    @property
    def n(self) -> int:
        """Ticks flown (rows the UAV has added)."""
        return len(self._uav)

    def add_uav(self, k: int, x: np.ndarray, row: tuple) -> None:
        """``x``: the plant state; ``row``: the values of :data:`UAV_COLUMNS`, in order."""
        if k != len(self._uav):
            raise ValueError(f"UAV row of tick {k} added after {len(self._uav)} rows")
        self._uav.append(row)
        self._state.append(x)
        self._arrays = None

    def add_cloud(self, k: int, row: tuple, x_lon: np.ndarray, x_lat: np.ndarray,
                  P_lon_diag: np.ndarray) -> None:
        """``row``: the values of :data:`CLOUD_COLUMNS`, in order."""
        self._cloud[k] = (row, x_lon, x_lat, P_lon_diag)
        self._arrays = None

    def trimmed(self) -> dict[str, np.ndarray]:
        """Every column over the ticks flown, by name."""
        if self._arrays is None:
            self._arrays = self._build()
        return self._arrays

    def _build(self) -> dict[str, np.ndarray]:
        n = self.n
        uav = np.array(self._uav, dtype=float).reshape(n, len(UAV_COLUMNS))
        out = {name: uav[:, i] for i, name in enumerate(UAV_COLUMNS)}
        out["state"] = np.array(self._state, dtype=float).reshape(n, self.n_state)
        cloud = np.full((n, len(CLOUD_COLUMNS)), np.nan)
        vec = {name: np.full((n, 4), np.nan) for name in CLOUD_VECTORS}
        for k, (row, *vectors) in self._cloud.items():
            if k < n:
                cloud[k] = row
                for name, v in zip(CLOUD_VECTORS, vectors, strict=True):
                    vec[name][k] = v
        out.update({name: cloud[:, i] for i, name in enumerate(CLOUD_COLUMNS)})
        out.update(vec)
        return out

    def save_npz(self, path: str | Path) -> None:
        np.savez_compressed(path, **self.trimmed())
