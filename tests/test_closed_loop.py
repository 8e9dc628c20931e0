"""Issue #3: the in-process closed loop on the nonlinear plant."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cloudwing.common.scenario import load_scenario
from cloudwing.deploy.inprocess import fly
from tests.distributed import cloudwing

# Measured with `cloudwing sim --json` (seed 0, 0 % loss) on the day this bound was set:
# mpc 3.600 m.  The doublet's 20 m step from 110 to 90 m and the +-20 deg theta_ref limit
# (paper-notes §6) make most of it.  A change that moves it by more than 2 % is a regression.
RMSE_0_LOSS_MPC_M = 3.600


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper")


def test_doublet_is_tracked_without_loss(paper):
    f = fly(paper)
    m = f.metrics
    assert m["stable"], m["unstable_reason"]
    assert m["rmse_altitude_m"] == pytest.approx(RMSE_0_LOSS_MPC_M, rel=0.02)
    r = f.record.trimmed()
    last = slice(-500, None)                      # the final 10 s, back at 100 m
    assert np.max(np.abs(r["h_m"][last] - 100.0)) < 0.5
    assert m["sensor_drop_rate"] == 0.0 and m["actuator_drop_rate"] == 0.0


@pytest.mark.parametrize("seed", range(5))
def test_mpc_stable_at_45_percent_on_both_channels(paper, seed):
    sc = paper.with_overrides(network__sensor_loss_rate=0.45, network__actuator_loss_rate=0.45,
                              network__seed=seed)
    m = fly(sc).metrics
    assert m["stable"], m["unstable_reason"]
    assert 0.40 < m["sensor_drop_rate"] < 0.50 and 0.40 < m["actuator_drop_rate"] < 0.50


def test_bc_output_equals_what_ba_applied(paper):
    sc = paper.with_overrides(network__sensor_loss_rate=0.5, network__actuator_loss_rate=0.5,
                              flight__duration_s=20.0)
    r = fly(sc).record.trimmed()
    np.testing.assert_array_equal(r["bc_index"], r["ba_index"])


@pytest.mark.parametrize("controller", ["lqg-hold", "lqg-zero"])
def test_lqg_baselines_fly_the_doublet(paper, controller):
    m = fly(paper.with_overrides(controller=controller)).metrics
    assert m["stable"], m["unstable_reason"]
    assert m["rmse_altitude_m"] < 4.0


def test_lqg_zero_input_returns_to_trim_on_a_lost_packet(paper):
    sc = paper.with_overrides(controller="lqg-zero", network__actuator_loss_rate=0.5,
                              flight__duration_s=15.0)
    f = fly(sc)
    r = f.record.trimmed()
    lost = (r["on_time"] == 0) & (r["ba_tick"] >= 0) & (r["ba_index"] >= 1)
    assert lost.sum() > 50
    trim_e = r["elevator_cmd_rad"][0]          # Ba plays the trim input before any packet
    np.testing.assert_allclose(r["elevator_cmd_rad"][lost], trim_e, atol=1e-15)


def test_same_seed_same_flight_different_seed_different(paper):
    sc = paper.with_overrides(network__sensor_loss_rate=0.3, network__actuator_loss_rate=0.3,
                              flight__duration_s=10.0)
    a, b = fly(sc, seed=3).record.trimmed(), fly(sc, seed=3).record.trimmed()
    c = fly(sc, seed=4).record.trimmed()
    np.testing.assert_array_equal(a["state"], b["state"])
    assert not np.array_equal(a["mu"], c["mu"])


def test_cli_sim_json_keys():
    out = cloudwing("sim", "--json", "--loss-rate",
                    "0.3", "--duration-s", "10", timeout=120)
    assert out.returncode == 0, out.stderr
    m = json.loads(out.stdout)
    for k in ("rmse_altitude_m", "stable", "max_abs_altitude_error_m", "sensor_drop_rate",
              "actuator_drop_rate", "max_consecutive_drops_sensor",
              "max_consecutive_drops_actuator", "ticks", "wall_s"):
        assert k in m, k
    assert m["ticks"] == 500
