"""Layout of the measured-output vector that sensor packets carry (SI units, radians)."""

from __future__ import annotations

MEASUREMENT_NAMES = ("p_rad_s", "q_rad_s", "r_rad_s", "phi_rad", "theta_rad", "psi_rad",
                     "h_m", "airspeed_m_s", "alpha_rad", "beta_rad", "v_m_s")
(Y_P, Y_Q, Y_R, Y_PHI, Y_THETA, Y_PSI, Y_H, Y_VA, Y_ALPHA, Y_BETA, Y_V) = range(
    len(MEASUREMENT_NAMES))
N_MEASUREMENTS = len(MEASUREMENT_NAMES)
