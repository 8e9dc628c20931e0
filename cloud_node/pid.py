"""Discrete PID of the outer loops (altitude -> theta_ref, heading -> phi_ref), Sec. III-A.

Integral in the MATLAB discrete-PID convention (forward Euler, ``K_I * Ts * sum e``), so
``K_I`` is per second; derivative on the measurement (no kick on reference steps);
output limited, with conditional integration as anti-windup (the integrator is frozen
while the output is saturated in the direction the error pushes).  NOTES §6 discusses
the units of the paper's gains; :mod:`common.scenario` documents the reading used.
"""

from __future__ import annotations

import math
from typing import NamedTuple


class PidState(NamedTuple):
    integral: float = 0.0
    last_measurement: float = math.nan


class Pid:
    def __init__(self, kp: float, ki: float, kd: float, Ts: float,
                 limit: float | None) -> None:
        if limit is not None and not limit > 0.0:
            raise ValueError(f"PID output limit must be > 0 or None, got {limit}")
        self.kp, self.ki, self.kd, self.Ts, self.limit = kp, ki, kd, Ts, limit

    def step(self, s: PidState, error: float, measurement: float) -> tuple[PidState, float]:
        """Output for this tick and the next state."""
        deriv = 0.0
        if self.kd != 0.0 and not math.isnan(s.last_measurement):
            deriv = -(measurement - s.last_measurement) / self.Ts
        integral = s.integral + self.ki * self.Ts * error
        out = self.kp * error + integral + self.kd * deriv
        if self.limit is not None:
            if out > self.limit:
                out = self.limit
                if error > 0.0:
                    integral = s.integral
            elif out < -self.limit:
                out = -self.limit
                if error < 0.0:
                    integral = s.integral
        return PidState(integral, measurement), out
