"""Onboard safe mode: hold trim pitch and throttle, wings level, from onboard sensors only.

Entered when the actuator buffer has nothing left to play (its last element held for
``grace_ticks``) or once it is played out after the Cloud is declared gone; left as soon
as a new control packet is taken.  Positive elevator is nose-down, positive aileron
rolls left (TOML conventions), hence the signs.
"""

from __future__ import annotations

import numpy as np

from cloudwing.common.measurement import Y_P, Y_PHI, Y_Q, Y_THETA
from cloudwing.common.scenario import FailsafeSettings


class Failsafe:
    def __init__(self, s: FailsafeSettings, trim_u: np.ndarray, trim_theta: float,
                 u_min_rad: float, u_max_rad: float) -> None:
        self.s = s
        self.trim_u = np.asarray(trim_u, dtype=float).copy()
        self.trim_theta = trim_theta
        self.u_min, self.u_max = u_min_rad, u_max_rad      # the airframe's servo limits

    def command(self, y: np.ndarray) -> np.ndarray:
        s = self.s
        u = self.trim_u.copy()
        u[0] += s.kp_pitch * (y[Y_THETA] - self.trim_theta) + s.kd_pitch * y[Y_Q]
        u[1] += s.kp_roll * y[Y_PHI] + s.kd_roll * y[Y_P]
        np.clip(u[:3], self.u_min, self.u_max, out=u[:3])
        return u
