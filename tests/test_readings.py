"""Issue #14: the readings of the paper as scenario switches, and their claims.

The lateral placement (Cloud or onboard), eq. (13)'s printed matrices and the density
column of A_KF, a scenario that extends another, and the claims table's verdicts.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloudwing.cloud_node.cloud import Cloud
from cloudwing.cloud_node.design import design, lon_mpc
from cloudwing.common.airframe import load_named_airframe
from cloudwing.common.errors import ConfigError
from cloudwing.common.flight_model import AIL, ELEV, PSI, THR
from cloudwing.common.scenario import load_scenario
from cloudwing.deploy.experiments import readings
from cloudwing.deploy.experiments.paper import PAPER
from cloudwing.deploy.inprocess import fly
from cloudwing.deploy.inprocess.loop import onboard_lateral
from cloudwing.uav_node.frontend import UavFrontEnd
from tests.distributed import explain, fly_distributed

AF = load_named_airframe("ultrastick25e")
PAPER_SC = load_scenario("paper")
ONBOARD = PAPER_SC.with_overrides(lateral__placement="onboard")


@pytest.mark.parametrize("controller,resync", [("mpc", False), ("mpc", True),
                                               ("lqg-hold", False), ("lqg-servo-zero", True)])
def test_the_lateral_switch_changes_nothing_longitudinal(controller, resync):
    """Same design; and two Clouds fed the same packets compute the same elevator, the
    same longitudinal estimate and the same prior at every tick, whichever placement
    (with the Ba-report resync of recommended.toml too)."""
    sc_c = PAPER_SC.with_overrides(controller=controller,
                                   network__bc_sync_from_sensor=resync)
    sc_o = sc_c.with_overrides(lateral__placement="onboard")
    dc, do = design(AF, sc_c), design(AF, sc_o)
    for a, b in ((dc.lon.A, do.lon.A), (dc.lon.B, do.lon.B), (dc.u0, do.u0)):
        assert np.array_equal(a, b)
    assert dc.rho_lon == do.rho_lon and dc.rho_servo == do.rho_servo
    if controller == "mpc":
        assert np.array_equal(lon_mpc(dc, sc_c.mpc).H, lon_mpc(do, sc_o.mpc).H)
    uav = UavFrontEnd(AF, sc_c, 0)
    cloud, aboard = Cloud(dc, sc_c), Cloud(do, sc_o)
    rng = np.random.default_rng(1)
    for k in range(600):                               # 12 s: the 10 s step included
        pkt = uav.sense(k, 0) if rng.random() > 0.3 else None
        ct, ot = cloud.on_sensor(k, pkt), aboard.on_sensor(k, pkt)
        assert np.array_equal(ct.seq[:, ELEV], ot.seq[:, ELEV]), k
        assert np.array_equal(ct.x_lon, ot.x_lon), k
        assert np.array_equal(ot.seq[:, AIL:THR], np.tile(do.u0[AIL:THR], (do.N_B, 1)))
        uav.act(k, [cloud.control_packet(ct, 0)] if rng.random() > 0.3 else [], 0)
        acked = k if rng.random() > 0.2 else -1
        bc, bo = cloud.on_ack(k, acked), aboard.on_ack(k, acked)
        assert np.array_equal(bc.x_lon_prior, bo.x_lon_prior), k
        uav.advance()
    assert not np.array_equal(ct.seq[:, AIL:THR], ot.seq[:, AIL:THR])   # the Cloud's does


@pytest.mark.parametrize("controller", ["mpc", "lqg-hold", "lqg-servo-hold"])
def test_the_onboard_loop_computes_exactly_the_clouds_lateral_law_when_nothing_is_lost(
        controller):
    """Lossless, the Cloud's lateral branch and the onboard loop (given the same y(k) and
    the input applied at k-1) give the same aileron and rudder, bit for bit: the onboard
    placement moves the loop, it does not change it."""
    sc = PAPER_SC.with_overrides(controller=controller, flight__duration_s=20.0,
                                 reference__heading_deg=math.degrees(
                                     design(AF, PAPER_SC).trim.psi_rad) + 15.0)
    d = design(AF, sc)
    uav, cloud = UavFrontEnd(AF, sc, 0), Cloud(d, sc)
    aboard = onboard_lateral(AF, sc.with_overrides(lateral__placement="onboard"))
    turned = 0.0
    for k in range(sc.ticks):
        pkt = uav.sense(k, 0)
        u_prev = uav.u_a.copy()
        ct = cloud.on_sensor(k, pkt)
        mine = aboard.command(uav.y, u_prev)
        assert np.array_equal(mine, ct.seq[0, AIL:THR]), k
        uav.act(k, [cloud.control_packet(ct, 0)], 0)
        cloud.on_ack(k, k)
        uav.advance()
        turned = max(turned, abs(float(mine[0] - d.u0[AIL])))
    assert turned > 1e-3                 # the heading step made the loop work


def _heading_flight(placement: str) -> np.ndarray:
    """20 s with no control packet ever arriving and the heading reference 10 deg off trim:
    only a loop the loss cannot reach can turn the aircraft."""
    trim_psi = math.degrees(design(AF, PAPER_SC).trim.psi_rad)
    sc = PAPER_SC.with_overrides(lateral__placement=placement, flight__duration_s=20.0,
                                 network__actuator_loss_rate=1.0,
                                 failsafe__link_loss_s=3600.0,
                                 reference__heading_deg=trim_psi + 10.0)
    return fly(sc, seed=0, stop_when_diverged=False).record.trimmed()["state"][:, PSI]


def test_the_onboard_lateral_loop_flies_without_a_single_packet():
    trim_psi = design(AF, PAPER_SC).trim.psi_rad
    onboard, cloud = _heading_flight("onboard"), _heading_flight("cloud")
    assert abs(math.degrees(onboard[-1] - trim_psi) - 10.0) < 1.0
    assert abs(math.degrees(cloud[-1] - trim_psi)) < 1.0       # nothing turned it


def test_a_uav_asked_to_fly_its_lateral_loop_onboard_must_be_given_one():
    with pytest.raises(ConfigError, match="lateral.placement"):
        UavFrontEnd(AF, ONBOARD, 0)
    uav = UavFrontEnd(AF, ONBOARD, 0, lateral=onboard_lateral)
    assert uav.lateral is not None
    assert UavFrontEnd(AF, PAPER_SC, 0, lateral=onboard_lateral).lateral is None


def test_eq13_is_refused_away_from_the_condition_it_was_printed_for():
    for over in ({"flight__airspeed_mps": 22.0}, {"flight__Ts_s": 0.01},
                 {"flight__trim_altitude_m": 200.0}):
        with pytest.raises(ConfigError, match="eq13 is printed for"):
            design(AF, PAPER_SC.with_overrides(design__lon_model="eq13", **over))


def test_eq13_designs_from_the_printed_matrices_and_the_paper_trim():
    d = design(AF, PAPER_SC.with_overrides(design__lon_model="eq13"))
    assert np.array_equal(d.lon.A, np.array(AF.paper_A_KF))
    assert np.array_equal(d.lon.B.ravel(), np.array(AF.paper_B_KF))
    assert d.trim.theta_rad == AF.trim_paper["theta_rad"] == 0.054
    assert d.u0[ELEV] == AF.trim_paper["elevator_rad"]
    assert d.u0[THR] == AF.trim_paper["throttle_nd"]
    own = design(AF, PAPER_SC)
    assert np.array_equal(d.lat.A, own.lat.A) and d.u0[AIL] == own.u0[AIL]
    from scipy.linalg import expm  # the ZOH of its Ac, Bc is A, B
    blk = np.zeros((5, 5))
    blk[:4, :4], blk[:4, 4:] = d.lon.Ac, d.lon.Bc
    assert np.allclose(expm(blk * 0.02)[:4, :4], d.lon.A, atol=1e-12)


def test_dropping_the_density_column_zeroes_exactly_it():
    own = design(AF, PAPER_SC)
    d = design(AF, PAPER_SC.with_overrides(design__density_column=False))
    assert np.all(own.lon.A[:3, 3] != 0.0) and np.all(d.lon.A[:3, 3] == 0.0)
    mask = np.ones_like(d.lon.A, bool)
    mask[:3, 3] = False
    assert np.array_equal(d.lon.A[mask], own.lon.A[mask])
    assert np.array_equal(d.lon.B, own.lon.B)


def test_recommended_extends_the_paper_and_a_circle_is_refused(tmp_path):
    rec = load_scenario("recommended")
    assert (rec.mpc.Nc, rec.network.bc_sync_from_sensor, rec.lateral.placement) == (
        5, True, "onboard")
    assert rec.mpc.qy_theta == PAPER_SC.mpc.qy_theta          # the rest is paper.toml's
    assert rec.reference == PAPER_SC.reference and rec.kfln == PAPER_SC.kfln
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(f'extends = "{b}"\n')
    b.write_text(f'extends = "{a}"\n')
    with pytest.raises(ConfigError, match="circle"):
        load_scenario(str(a))
    sub = tmp_path / "sub"                      # a path is read beside the file naming it
    sub.mkdir()
    (sub / "base.toml").write_text('extends = "paper"\n[mpc]\nNc = 3\n')
    (sub / "child.toml").write_text('extends = "base.toml"\n[mpc]\nNp = 12\n')
    child = load_scenario(str(sub / "child.toml"))
    assert (child.mpc.Nc, child.mpc.Np, child.mpc.qy_theta) == (3, 12, PAPER_SC.mpc.qy_theta)
    (sub / "lost.toml").write_text('extends = "nowhere.toml"\n')
    with pytest.raises(ConfigError, match="'extends' = 'nowhere.toml'"):
        load_scenario(str(sub / "lost.toml"))


RATES = [0.2, 0.25, 0.3, 0.35, 0.65, 0.7]


def _sens(mpc: float | None, hold: float | None, mc: dict[float, int],
          rates: list[float] = RATES) -> dict:
    r = readings.PaperReading("x", "x", "x")
    rule = readings.CLAIM_RULE
    g = {r.group("mpc"): {rule: {"threshold": mpc}}, r.group("lqg-hold"): {rule: {
        "threshold": hold}}, r.group("mc"): {"unstable": list(mc.values()),
                                             "rates": list(mc)}}
    return {k: v["reproduces"] for k, v in
            readings.claims({"reading": g}, rates, r, 100)["reading"].items()}


PAPER_MC = dict(PAPER.fig4_unstable)


def test_the_claims_are_judged_by_the_numbers():
    assert _sens(None, 0.30, PAPER_MC) == dict.fromkeys(readings.CLAIMS, True)
    assert _sens(0.65, 0.70, {0.45: 0, 0.5: 0, 0.55: 0, 0.6: 2}) == dict.fromkeys(
        readings.CLAIMS, False)
    assert _sens(0.70, 0.65, PAPER_MC)["ordering"]
    assert _sens(0.70, 0.25, PAPER_MC)["lqg_hold_from"] is False          # earlier
    assert _sens(None, None, PAPER_MC)["ordering"] is None                # undecided
    near = {0.45: 1, 0.5: 4, 0.55: 10, 0.6: 30}     # a sample of the same rates: consistent
    assert _sens(0.7, 0.3, near)["monte_carlo"]


def test_a_claim_is_not_judged_where_its_rates_were_not_flown():
    assert _sens(None, 0.30, PAPER_MC, rates=[0.2, 0.3, 0.5])["mpc_stable_at"] is None
    assert _sens(None, 0.30, PAPER_MC, rates=[0.3, 0.7])["lqg_hold_from"] is None
    assert _sens(None, 0.35, PAPER_MC, rates=[0.25, 0.35, 0.7])["lqg_hold_from"]
    missing = {0.45: 0, 0.5: 2, 0.55: 15}
    assert _sens(0.7, 0.3, missing)["monte_carlo"] is None


@pytest.mark.slow
def test_an_onboard_campaign_row_re_flown_with_sim_keeps_its_class(tmp_path):
    import json

    from cloudwing.deploy.experiments.engine import run_spec
    from cloudwing.deploy.experiments.paper import CampaignSettings
    from tests.distributed import cloudwing

    cs = CampaignSettings("readings", (0.8,), seeds=1, runs=1, duration_s=30.0)
    spec = next(s for s in readings.specs(cs, PAPER_SC)
                if s.group == "onboard/lqg-hold")
    row = run_spec(spec)
    out = cloudwing("sim", "--controller", spec.controller, "--loss-rate", "0.8", "--seed",
                    str(spec.seed), "--duration-s", "30", "--set", "lateral.placement=onboard",
                    "--json")
    assert out.returncode == 0, out.stderr
    m = json.loads(out.stdout)
    assert (m["stable"], m["failure_class"], m["rmse_altitude_m"]) == (
        row["stable"], row["failure_class"], row["rmse_altitude_m"])


@pytest.mark.zenoh
@pytest.mark.slow
def test_onboard_lateral_over_zenoh_is_identical_to_the_in_process_flight(tmp_path):
    """The UAV node flies the same onboard loop as the in-process front-end."""
    argv = ["--profile", "bernoulli30", "--seed", "2", "--duration-s", "12", "--controller",
            "lqg-hold", "--set", "lateral.placement=onboard"]
    res = fly_distributed(argv, "lockstep", tmp_path)
    assert res["rc"] == 0, explain(res)
    sc = ONBOARD.with_overrides(controller="lqg-hold", flight__duration_s=12.0,
                                network__profile="bernoulli30")
    ref = fly(sc, seed=2, stop_when_diverged=False).record.trimmed()["state"]
    assert res["traj"]["state"].shape == ref.shape
    assert float(np.max(np.abs(res["traj"]["state"] - ref))) == 0.0
