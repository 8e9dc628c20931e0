"""The simulated aircraft: 6-DOF rigid body + propeller + three servos, fixed-step RK4.

State (16): the 13 of :mod:`common.flight_model` followed by elevator, aileron and rudder
deflections.  Command (4): elevator, aileron, rudder [rad] and throttle, held over one
sample period Ts and integrated in ``substeps`` RK4 steps (so the internal step divides Ts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudwing.common.airframe import Airframe
from cloudwing.common.flight_model import N_STATES, derivatives, pack_params
from cloudwing.common.kernels import njit
from cloudwing.common.trim import Trim
from cloudwing.uav_node.actuators import clamp_position, clamp_throttle, pack_actuators, servo_rate

N_PLANT = N_STATES + 3
SERVO0 = N_STATES  # index of the elevator deflection; aileron, rudder follow


@njit(cache=True)
def _plant_derivatives(x: np.ndarray, cmd: np.ndarray, p: np.ndarray, a: np.ndarray,
                       surf: np.ndarray, out: np.ndarray) -> None:
    surf[0] = x[SERVO0]
    surf[1] = x[SERVO0 + 1]
    surf[2] = x[SERVO0 + 2]
    surf[3] = clamp_throttle(cmd[3], a)
    derivatives(x[:N_STATES], surf, p, out[:N_STATES])
    for i in range(3):
        out[SERVO0 + i] = servo_rate(x[SERVO0 + i], cmd[i], a)


@njit(cache=True)
def plant_step(x: np.ndarray, cmd: np.ndarray, p: np.ndarray, a: np.ndarray,
               Ts: float, substeps: int) -> np.ndarray:
    """Advance the plant by Ts with ``cmd`` held (zero-order hold), RK4 at Ts/substeps."""
    n = x.shape[0]
    h = Ts / substeps
    y = x.copy()
    k1, k2, k3, k4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    tmp = np.empty(n)
    surf = np.empty(4)
    for _ in range(substeps):
        _plant_derivatives(y, cmd, p, a, surf, k1)
        for i in range(n):
            tmp[i] = y[i] + 0.5 * h * k1[i]
        _plant_derivatives(tmp, cmd, p, a, surf, k2)
        for i in range(n):
            tmp[i] = y[i] + 0.5 * h * k2[i]
        _plant_derivatives(tmp, cmd, p, a, surf, k3)
        for i in range(n):
            tmp[i] = y[i] + h * k3[i]
        _plant_derivatives(tmp, cmd, p, a, surf, k4)
        for i in range(n):
            y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        for i in range(3):
            y[SERVO0 + i] = clamp_position(y[SERVO0 + i], a)
    return y


@dataclass(frozen=True)
class Plant:
    """Parameters of one simulated aircraft; the state travels outside (see ``step``)."""
    params: np.ndarray
    actuators: np.ndarray
    Ts_s: float
    substeps: int

    @classmethod
    def build(cls, af: Airframe, Ts_s: float, substeps: int) -> Plant:
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        return cls(params=pack_params(af), actuators=pack_actuators(af.actuators),
                   Ts_s=Ts_s, substeps=substeps)

    def initial_state(self, trim: Trim) -> np.ndarray:
        x = np.empty(N_PLANT)
        x[:N_STATES] = trim.state
        x[SERVO0:SERVO0 + 3] = trim.surfaces[:3]
        return x

    def step(self, x: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        return plant_step(x, cmd, self.params, self.actuators, self.Ts_s, self.substeps)
