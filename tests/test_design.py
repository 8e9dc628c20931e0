"""Issue #7: the Cloud's design is pure, cached on contents, and says its own N_B."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cloudwing.cloud_node.design import (
    CONTROLLER_LAWS,
    DesignCache,
    cascade_rise,
    design,
    design_key,
    loss_strategy,
    lq_rise,
    mpc_rise,
    servo_rise,
)
from cloudwing.common.airframe import load_named_airframe
from cloudwing.common.scenario import CONTROLLERS, load_scenario

AF = load_named_airframe("ultrastick25e")


def test_every_controller_has_one_law_and_strategy() -> None:
    assert set(CONTROLLER_LAWS) == set(CONTROLLERS)


@pytest.mark.parametrize("controller,n_b", [("mpc", 10), ("lqg-hold", 1), ("lqg-zero", 2),
                                            ("lqg-servo-hold", 1), ("lqg-servo-zero", 2)])
def test_buffer_length_is_the_strategy_s(controller: str, n_b: int) -> None:
    sc = load_scenario("paper", {"controller": controller})
    assert loss_strategy(sc).N_B == n_b
    assert loss_strategy(sc.with_overrides(mpc__Np=7)).N_B == (7 if controller == "mpc" else n_b)


@pytest.mark.parametrize("controller", ["mpc", "lqg-servo-hold", "lqg-zero"])
def test_the_report_states_the_buffer_the_cloud_used(controller: str, tmp_path) -> None:
    """Before #7 the report said 2 for lqg-servo-hold while the Cloud used 1."""
    from cloudwing.common.channels import register
    from cloudwing.common.recorder import Recorder
    from cloudwing.deploy.inprocess import build_nodes, fly
    from cloudwing.deploy.runs.flightlog import load
    from cloudwing.deploy.runs.report import compute
    from cloudwing.deploy.runs.rundir import run_metadata
    from cloudwing.netem.profile import scenario_profile

    sc = load_scenario("paper", {"controller": controller, "flight": {"duration_s": 1.0}})
    path = tmp_path / "flight.mcap"
    rec = Recorder(path, "sim", announce=False, metadata=run_metadata(
        sc, scenario_profile(sc), "sim", "inprocess", 0, "uav1"))
    register(rec, "all", "uav1")
    try:
        fly(sc, recorder=rec)
    finally:
        rec.close()
    assert compute(load(path))["buffer_length_in_use"] == build_nodes(sc, 0)[1].bc.N_B


@pytest.mark.parametrize("axis", ["lon", "lat"])
def test_matched_rho_gives_the_mpc_s_rise_time(axis: str) -> None:
    sc = load_scenario("paper", {"controller": "lqg-hold"})
    d = design(AF, sc)
    target = mpc_rise(d, axis, sc.mpc, sc.lqg)
    rho = d.rho_lon if axis == "lon" else d.rho_lat
    got = lq_rise(d, axis, sc.lqg, rho)
    assert abs(got - target) <= sc.flight.Ts_s + 1e-12, (axis, rho, got, target)
    # and the match is not trivial: a 100x cheaper or dearer input changes the rise time
    assert lq_rise(d, axis, sc.lqg, rho * 100) > target + sc.flight.Ts_s
    assert lq_rise(d, axis, sc.lqg, rho / 100) < target - sc.flight.Ts_s


def test_matched_servo_rho_gives_the_cascade_s_altitude_rise_time() -> None:
    sc = load_scenario("paper", {"controller": "lqg-servo-hold"})
    d = design(AF, sc)
    target = cascade_rise(d, sc.outer.altitude, sc.mpc, sc.lqg.servo_match_step_m)
    got = servo_rise(d, sc.lqg, d.rho_servo)
    assert abs(got - target) <= sc.flight.Ts_s + 1e-12, (d.rho_servo, got, target)


def test_servo_limits_come_from_the_airframe() -> None:
    sc = load_scenario("paper")
    act = dataclasses.replace(AF.actuators, position_max_deg=20.0, rate_limit_deg_s=100.0)
    d = design(dataclasses.replace(AF, actuators=act), sc)
    assert d.u_max_rad == pytest.approx(0.3490658503988659)
    assert d.du_max_rad == pytest.approx(100.0 * 3.141592653589793 / 180 * sc.flight.Ts_s)


def test_the_cache_is_keyed_on_the_airframe_s_numbers_not_its_file() -> None:
    sc = load_scenario("paper")
    cache = DesignCache()
    a = cache.get(AF, sc)
    assert cache.get(dataclasses.replace(AF, source="elsewhere.toml"), sc) is a
    heavier = AF.scaled(mass_scale=1.2)                 # same file, other numbers
    assert design_key(heavier, sc) != design_key(AF, sc)
    b = cache.get(heavier, sc)
    assert b is not a and b.trim.theta_rad != a.trim.theta_rad
    assert len(cache) == 2


def test_settings_the_design_does_not_read_share_it() -> None:
    sc = load_scenario("paper")
    other = sc.with_overrides(network__sensor_loss_rate=0.5, kfln__measurement_noise_lon=[
        1e-6, 1e-6, 1e-2], reference__altitude_values_m=[100.0, 120.0, 80.0, 100.0])
    assert design_key(AF, other) == design_key(AF, sc)
    assert design_key(AF, sc.with_overrides(controller="lqg-hold")) != design_key(AF, sc)


def test_removed_limit_settings_point_to_the_airframe() -> None:
    from cloudwing.common.errors import ConfigError

    with pytest.raises(ConfigError, match="actuators.position_min_deg"):
        load_scenario("paper", {"mpc": {"u_limit_deg": 20.0}})


def test_a_step_response_stops_once_risen_and_keeps_the_full_rise_time():
    """The early exit of step_rise is exact: 10-90 % takes the first crossings, so what
    follows the first 90 % (here a dip below it and a second rise) cannot move it."""
    from cloudwing.cloud_node.design import step_rise
    from cloudwing.cloud_node.lqg import rise_time

    ys = [0.0, 0.05, 0.2, 0.5, 0.95, 0.5, 0.3, 0.92, 1.0, 1.0]
    for sign in (1.0, -1.0):                          # a negative target too
        seq = iter(ys)
        calls = []

        def ctrl(x, u, r, seq=seq, calls=calls, sign=sign):
            calls.append(1)
            return np.array([sign * next(seq)])
        r = np.array([sign])
        got = step_rise(np.zeros((1, 1)), np.eye(1), np.eye(1), 0.02, ctrl, r, steps=len(ys))
        assert got == rise_time(sign * np.array(ys), sign, 0.02) == 2 * 0.02
        assert len(calls) == 5                        # stopped at the first 0.95
