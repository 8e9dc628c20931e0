"""Clock-driven sensors: one sample of every measured output per tick, noise optional.

The UMN file gives noise levels without saying whether they are variances or standard
deviations; the scenario's ``sensors.noise_values_are`` decides (default "variance",
which agrees with the paper's R_N of the same order).  Attitude noise is not in the file
and is a scenario setting.  Off by default, as in the paper's main results.
"""

from __future__ import annotations

import math

import numpy as np

from cloudwing.common.airframe import SensorNoise
from cloudwing.common.angles import wrap_angle
from cloudwing.common.flight_model import (
    PHI,
    PSI,
    THETA,
    D,
    P,
    Q,
    R,
    V,
    air_data,
)
from cloudwing.common.measurement import (
    N_MEASUREMENTS,
    Y_ALPHA,
    Y_BETA,
    Y_H,
    Y_P,
    Y_PHI,
    Y_PSI,
    Y_Q,
    Y_R,
    Y_THETA,
    Y_V,
    Y_VA,
)


def noise_std(noise: SensorNoise, attitude: float, values_are: str) -> np.ndarray:
    """Per-measurement standard deviations from the airframe's noise table."""
    raw = np.zeros(N_MEASUREMENTS)
    raw[Y_P], raw[Y_Q], raw[Y_R] = noise.gyro_p_rad_s, noise.gyro_q_rad_s, noise.gyro_r_rad_s
    raw[Y_PHI] = raw[Y_THETA] = raw[Y_PSI] = attitude
    raw[Y_H], raw[Y_VA] = noise.altitude_m, noise.airspeed_m_s
    raw[Y_ALPHA], raw[Y_BETA] = noise.alpha_rad, noise.beta_rad
    if values_are == "variance":
        return np.sqrt(raw)
    if values_are == "std":
        return raw
    raise ValueError(f"noise_values_are must be 'variance' or 'std', got {values_are!r}")


class Sensors:
    """Samples the truth state; the noise stream is seeded and advances once per sample."""

    def __init__(self, std: np.ndarray | None, seed: int) -> None:
        self.std = std
        self.rng = np.random.Generator(np.random.PCG64(seed)) if std is not None else None

    def sample(self, x: np.ndarray) -> np.ndarray:
        y = np.empty(N_MEASUREMENTS)
        va, alpha, beta = air_data(x)
        y[Y_P], y[Y_Q], y[Y_R] = x[P], x[Q], x[R]
        y[Y_PHI], y[Y_THETA], y[Y_PSI] = x[PHI], x[THETA], wrap_angle(float(x[PSI]))
        y[Y_H] = -x[D]
        y[Y_VA], y[Y_ALPHA], y[Y_BETA] = va, alpha, beta
        if self.rng is not None and self.std is not None:
            y += self.std * self.rng.standard_normal(N_MEASUREMENTS)
            y[Y_V] = y[Y_VA] * math.sin(y[Y_BETA])  # v is derived from the vane, not sensed
        else:
            y[Y_V] = x[V]
        return y
