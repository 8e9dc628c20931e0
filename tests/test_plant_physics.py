"""Issue #2: physics invariants of the plant (free fall, pitch kinematics, servo limits)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cloudwing.common.flight_model import (
    N_STATES,
    OMEGA,
    PHI,
    PSI,
    THETA,
    D,
    Q,
    W,
    derivatives_py,
    pack_params,
)
from cloudwing.uav_node.plant import SERVO0, Plant


def inert(af):
    """The airframe with every aerodynamic coefficient and the motor power zeroed."""
    zero = {f.name: 0.0 for f in dataclasses.fields(af.aero)}
    aero = dataclasses.replace(af.aero, **{**zero, "oswald_e_nd": 1.0})
    prop = dataclasses.replace(af.propulsion, motor_power_poly_w=(0.0,), CT_poly=(0.0,),
                               CP_poly=(0.0,))
    return dataclasses.replace(af, aero=aero, propulsion=prop)


def test_free_fall_with_no_aero_and_no_thrust(airframe):
    plant = Plant.build(inert(airframe), Ts_s=0.02, substeps=2)
    x = np.zeros(SERVO0 + 3)
    x[D] = -100.0
    cmd = np.zeros(4)
    for _ in range(50):  # 1 s
        x = plant.step(x, cmd)
    g = airframe.gravity_m_s2
    assert x[W] == pytest.approx(g * 1.0, rel=1e-12)
    assert x[D] == pytest.approx(-100.0 + 0.5 * g, rel=1e-12)
    assert x[THETA] == 0.0 and x[PHI] == 0.0


def test_pure_pitch_rate_integrates_to_theta(airframe):
    plant = Plant.build(inert(airframe), Ts_s=0.02, substeps=1)
    x = np.zeros(SERVO0 + 3)
    x[Q] = 0.1
    x[D] = -100.0
    for _ in range(50):
        x = plant.step(x, np.zeros(4))
    assert x[Q] == pytest.approx(0.1, abs=1e-15)
    assert x[THETA] == pytest.approx(0.1 * 1.0, rel=1e-12)
    assert x[PSI] == 0.0


def test_servo_step_respects_deflection_and_rate_limits(airframe, trim):
    plant = Plant.build(airframe, Ts_s=0.02, substeps=4)
    x = plant.initial_state(trim)
    act = airframe.actuators
    cmd = trim.surfaces.copy()
    cmd[:3] = [1.0, -1.0, 1.0]  # far beyond +-25 deg
    stop = np.array([act.position_max_rad, act.position_min_rad, act.position_max_rad])
    prev = x[SERVO0:SERVO0 + 3].copy()
    start = prev.copy()
    slew = act.rate_limit_rad_s * 0.02           # rad per tick at the rate limit
    # the lag alone would move 1 - exp(-w Ts) = 63 % of the way in one tick; the rate
    # limit must be what holds the servo back: at 150 deg/s it is a ramp of 3 deg/tick
    assert act.bandwidth_rad_s * (1.0 - np.max(np.abs(start))) > act.rate_limit_rad_s
    ramp_ticks = np.abs(stop - start) / slew    # 25 deg from -5.6 deg trim: 10.2 ticks
    reached_at = np.full(3, -1)
    for k in range(40):
        x = plant.step(x, cmd)
        pos = x[SERVO0:SERVO0 + 3]
        assert np.all(np.abs(pos) <= act.position_max_rad + 1e-15), pos
        step = np.abs(pos - prev)
        ramping = k + 1 <= np.floor(ramp_ticks)
        # rate-limited phase: every tick moves exactly the slew, in the commanded direction
        np.testing.assert_allclose(step[ramping], slew, rtol=1e-12,
                                   err_msg=f"tick {k}: not a {slew:.5f} rad/tick ramp")
        assert np.all(np.sign(pos - prev)[ramping] == np.sign(cmd[:3] - start)[ramping])
        assert np.all(step <= slew + 1e-12), step
        newly = (reached_at < 0) & np.isclose(pos, stop, rtol=0, atol=1e-15)
        reached_at[newly] = k + 1
        prev = pos.copy()
    np.testing.assert_array_equal(reached_at, np.ceil(ramp_ticks).astype(int),
                                  err_msg="ticks to reach the stop")
    assert reached_at[0] * 0.02 > 0.2, "25 deg from -5.6 deg trim takes > 0.2 s at 150 deg/s"


def test_servo_first_order_response_small_step(airframe, trim):
    """A 1 deg step stays out of the rate limit: 63 % after one time constant (19.9 ms)."""
    plant = Plant.build(airframe, Ts_s=0.02, substeps=20)
    x = plant.initial_state(trim)
    cmd = trim.surfaces.copy()
    e0 = x[SERVO0]
    cmd[0] = e0 + math.radians(1.0)
    tau = 1.0 / airframe.actuators.bandwidth_rad_s
    x = Plant.build(airframe, Ts_s=tau, substeps=50).step(x, cmd)
    frac = (x[SERVO0] - e0) / math.radians(1.0)
    assert frac == pytest.approx(1 - math.exp(-1), abs=1e-6)


def test_trim_holds_for_a_minute(airframe, trim):
    plant = Plant.build(airframe, Ts_s=0.02, substeps=2)
    x = plant.initial_state(trim)
    x0 = x.copy()
    for _ in range(3000):
        x = plant.step(x, trim.surfaces)
    assert abs(x[D] - x0[D]) < 1e-6
    assert abs(x[THETA] - x0[THETA]) < 1e-9
    assert abs(x[OMEGA] - x0[OMEGA]) < 1e-6


def test_derivative_is_finite_at_zero_airspeed(airframe):
    xd = derivatives_py(np.zeros(N_STATES), np.zeros(4), pack_params(airframe))
    assert np.all(np.isfinite(xd))


def test_sensor_noise_is_off_by_default_switchable_and_seeded(airframe, trim):
    from cloudwing.common.measurement import Y_H, Y_Q, Y_THETA
    from cloudwing.uav_node.sensors import Sensors, noise_std

    plant = Plant.build(airframe, Ts_s=0.02, substeps=1)
    x = plant.initial_state(trim)
    clean = Sensors(None, seed=1).sample(x)
    assert clean[Y_H] == pytest.approx(100.0) and clean[Y_THETA] == x[THETA]
    std = noise_std(airframe.sensor_noise, 5e-7, "variance")
    a = [Sensors(std, seed=7).sample(x) for _ in range(2)]
    b = Sensors(std, seed=8).sample(x)
    np.testing.assert_array_equal(a[0], a[1])
    assert not np.array_equal(a[0], b)
    s = Sensors(std, seed=3)
    draws = np.array([s.sample(x) for _ in range(4000)])
    assert np.std(draws[:, Y_H]) == pytest.approx(np.sqrt(0.02), rel=0.05)
    assert np.std(draws[:, Y_Q]) == pytest.approx(1e-3, rel=0.05)
