"""Discrete PID of the outer loops (altitude -> theta_ref, heading -> phi_ref), Sec. III-A.

Integral in the MATLAB discrete-PID convention (forward Euler, ``K_I * Ts * sum e``), so
``K_I`` is per second; derivative on the measurement (no kick on reference steps);
output limited, with conditional integration as anti-windup (the integrator is frozen
while the output is saturated in the direction the error pushes).  paper-notes §6 discusses
the units of the paper's gains; :mod:`common.scenario` documents the reading used.
"""

from __future__ import annotations

import math
from typing import NamedTuple


class PidState(NamedTuple):
    integral: float = 0.0
    last_measurement: float = math.nan


def pid_update(kp: float, ki: float, kd: float, Ts: float, limit: float, integral: float,
               last: float, error: float, measurement: float) -> tuple[float, float, float]:
    """One step on plain floats, (integral, measurement, output); ``limit`` inf for none.
    The one source of the PID's arithmetic: :class:`Pid` calls it, and the Cloud's
    compiled tick (:mod:`cloud_node.tick_kernel`) compiles it."""
    deriv = 0.0
    if kd != 0.0 and not math.isnan(last):
        deriv = -(measurement - last) / Ts
    new = integral + ki * Ts * error
    out = kp * error + new + kd * deriv
    if out > limit:
        out = limit
        if error > 0.0:
            new = integral
    elif out < -limit:
        out = -limit
        if error < 0.0:
            new = integral
    return new, measurement, out


class Pid:
    def __init__(self, kp: float, ki: float, kd: float, Ts: float,
                 limit: float | None) -> None:
        if limit is not None and not limit > 0.0:
            raise ValueError(f"PID output limit must be > 0 or None, got {limit}")
        self.kp, self.ki, self.kd, self.Ts, self.limit = kp, ki, kd, Ts, limit
        self.bound = math.inf if limit is None else limit     # pid_update's limit

    def step(self, s: PidState, error: float, measurement: float) -> tuple[PidState, float]:
        """Output for this tick and the next state."""
        integral, last, out = pid_update(self.kp, self.ki, self.kd, self.Ts, self.bound,
                                         s.integral, s.last_measurement, error, measurement)
        return PidState(integral, last), out
