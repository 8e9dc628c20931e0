"""COESA 1976 / ISA troposphere: the standard's defining constants, not tunable parameters."""

from __future__ import annotations

from cloudwing.common.kernels import njit

T0_K = 288.15                 # sea-level temperature
P0_PA = 101325.0              # sea-level pressure
LAPSE_K_PER_M = 0.0065        # troposphere lapse rate
R_AIR_J_PER_KG_K = 287.05287  # specific gas constant of dry air (R* / M0)
G0_M_S2 = 9.80665             # standard gravity used by the standard's pressure law
EXPONENT = G0_M_S2 / (R_AIR_J_PER_KG_K * LAPSE_K_PER_M)


@njit(cache=True)
def density_kg_m3(altitude_m: float) -> float:
    """Air density at geometric altitude above mean sea level (valid below 11 km)."""
    t = T0_K - LAPSE_K_PER_M * altitude_m
    p = P0_PA * (t / T0_K) ** EXPONENT
    return p / (R_AIR_J_PER_KG_K * t)
