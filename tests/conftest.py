"""Shared fixtures: the packaged airframe, its trim and linearisation (computed once)."""

from __future__ import annotations

import pytest

from cloudwing.common.airframe import Airframe, load_airframe
from cloudwing.common.linearisation import LinearModel, linearise
from cloudwing.common.trim import Trim, solve_trim


@pytest.fixture(scope="session")
def airframe() -> Airframe:
    return load_airframe()


@pytest.fixture(scope="session")
def trim(airframe: Airframe) -> Trim:
    return solve_trim(airframe, airspeed_m_s=17.0, altitude_m=100.0, gamma_rad=0.0)


@pytest.fixture(scope="session")
def models(airframe: Airframe, trim: Trim) -> tuple[LinearModel, LinearModel]:
    return linearise(airframe, trim, Ts_s=0.02, altitude_form="paper")
