"""Control-surface servos: first-order lag w/(s+w) with rate limit and saturating integrator.

UMN ``Actuator_Lib``: the same 8 Hz servo for every surface, rate limit on the servo rate,
position limit on the integrator.  Throttle has no dynamics, only its range.
"""

from __future__ import annotations

import numpy as np

from cloudwing.common.airframe import Actuators
from cloudwing.common.kernels import njit

# packed actuator parameters: bandwidth [rad/s], rate limit [rad/s], min, max [rad], thr min, max
A_W, A_RATE, A_MIN, A_MAX, A_TMIN, A_TMAX = range(6)


def pack_actuators(act: Actuators) -> np.ndarray:
    return np.array([act.bandwidth_rad_s, act.rate_limit_rad_s, act.position_min_rad,
                     act.position_max_rad, act.throttle_min_nd, act.throttle_max_nd])


@njit(cache=True)
def servo_rate(pos: float, cmd: float, a: np.ndarray) -> float:
    """Deflection rate of one servo: lag, clipped to the rate limit, stopped at the stops."""
    rate = a[A_W] * (cmd - pos)
    lim = a[A_RATE]
    if rate > lim:
        rate = lim
    elif rate < -lim:
        rate = -lim
    if (pos >= a[A_MAX] and rate > 0.0) or (pos <= a[A_MIN] and rate < 0.0):
        rate = 0.0
    return rate


@njit(cache=True)
def clamp_position(pos: float, a: np.ndarray) -> float:
    return a[A_MIN] if pos < a[A_MIN] else (a[A_MAX] if pos > a[A_MAX] else pos)


@njit(cache=True)
def clamp_throttle(t: float, a: np.ndarray) -> float:
    return a[A_TMIN] if t < a[A_TMIN] else (a[A_TMAX] if t > a[A_TMAX] else t)
