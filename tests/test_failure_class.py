"""Issue #12 (tracker 14): every unstable flight is classified by what failed first; the
RMSE of an unstable flight says how many ticks it is over."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cloudwing.common.metrics import FAILURE_CLASSES, failure_class, judge, tracking_metrics
from cloudwing.common.scenario import StabilitySettings
from tests.distributed import cloudwing

TS, N, VA = 0.02, 1500, 17.0
S = StabilitySettings()


def calm() -> dict[str, np.ndarray]:
    return {"h_err": np.zeros(N), "theta": np.full(N, 0.05), "phi": np.zeros(N),
            "airspeed": np.full(N, VA)}


def classify(tr: dict[str, np.ndarray], last_step: int = 0) -> tuple[str, int]:
    return failure_class(tr["h_err"], tr["theta"], tr["phi"], tr["airspeed"], VA, TS, S,
                         last_step)


@pytest.mark.parametrize("cls", FAILURE_CLASSES)
def test_one_constructed_trajectory_per_class(cls):
    tr = calm()
    big = math.radians(70)
    if cls == "pitch":
        tr["theta"][400:] = big
        tr["phi"][600:] = big                  # a later roll does not change the verdict
    elif cls == "roll":
        tr["phi"][300:] = -big
        tr["theta"][500:] = big
    elif cls == "airspeed":
        tr["airspeed"][200:] = 0.4 * VA
    elif cls == "altitude":
        tr["h_err"][700:] = -31.0
    elif cls == "final_window":
        tr["h_err"][-100:] = 6.0               # only in the last 10 s, never beyond 30 m
    elif cls == "non_finite":
        tr["theta"][250:] = np.nan
    got, tick = classify(tr)
    assert got == cls
    expect = {"pitch": 400, "roll": 300, "airspeed": 200, "altitude": 700,
              "final_window": N - 100, "non_finite": 250}[cls]
    assert tick == expect


def test_a_calm_flight_has_no_class_and_a_step_moves_the_final_window():
    assert classify(calm()) == ("", -1)
    tr = calm()
    tr["h_err"][-100:] = 6.0
    # a reference step 5 s before the end: the final window starts 10 s after it, i.e.
    # after the flight ended, so there is nothing to judge
    assert classify(tr, last_step=N - 250) == ("", -1)


def test_an_early_stop_is_classified_and_its_rmse_says_over_how_many_ticks():
    n = 400
    h = np.full(n, 100.0)
    h[300:] = 100.0 + np.linspace(0, 200, 100)          # diverging in altitude
    theta = np.full(n, 0.05)
    m = tracking_metrics(h, np.full(n, 100.0), theta, np.zeros(n), np.full(n, VA), VA, TS,
                         N, S)
    assert not m["stable"] and m["unstable_reason"].startswith("stopped at tick 400")
    assert m["failure_class"] == "altitude" and m["rmse_ticks"] == n < m["planned_ticks"]
    calm_m = tracking_metrics(np.full(N, 100.0), np.full(N, 100.0), np.full(N, 0.05),
                              np.zeros(N), np.full(N, VA), VA, TS, N, S)
    assert calm_m["stable"] and calm_m["failure_class"] == "" and calm_m["rmse_ticks"] == N


@pytest.mark.slow
def test_sim_reports_the_class_of_a_real_failure():
    """A flight that diverges under heavy loss: `sim --json` names the first failure and
    the text output says over how many ticks the RMSE is."""
    out = cloudwing("sim", "--controller", "lqg-hold", "--loss-rate", "0.75", "--seed", "1",
                    "--json")
    assert out.returncode == 0, out.stderr
    m = json.loads(out.stdout)
    assert not m["stable"] and m["failure_class"] in FAILURE_CLASSES, m
    assert 0 <= m["failure_tick"] < m["ticks"] and m["rmse_ticks"] == m["ticks"]
    text = cloudwing("sim", "--controller", "lqg-hold", "--loss-rate", "0.75", "--seed", "1")
    assert f"first failure: {m['failure_class']}" in text.stdout, text.stdout
    assert f"(over {m['rmse_ticks']} of {m['planned_ticks']} ticks)" in text.stdout


@pytest.mark.slow
def test_campaign_rows_judged_again_match_and_keep_their_class_when_re_flown(tmp_path):
    """Rows of a small campaign: judged again from their peaks under the scenario's own
    definition, every verdict is the flown one; the strict definition is never more
    lenient on attitude; an unstable row re-flown with `cloudwing sim` has its class."""
    from cloudwing.common.scenario import load_scenario
    from cloudwing.deploy.experiments.engine import FlightSpec, Runner
    from cloudwing.deploy.experiments.paper import definitions, failure_breakdown, sensitivity

    specs = [FlightSpec("t", c, c, r, r, s) for c in ("mpc", "lqg-hold")
             for r in (0.3, 0.7) for s in range(4)]
    rows = Runner(workers=1).execute("t", specs, tmp_path / "t.jsonl")
    sc = load_scenario("paper")
    d = definitions(sc)
    for r in rows:
        assert judge(r, **d["reading"]) == r["stable"], r["key"]
        assert bool(r["failure_class"]) == (not r["stable"])
        if judge(r, **d["strict"]):
            assert r["peak_abs_theta_deg"] <= 45.0 and r["peak_abs_phi_deg"] <= 45.0
    bad = [r for r in rows if not r["stable"]]
    assert bad, "no unstable flight at 70 %: the test would prove nothing"
    fb = failure_breakdown(rows, ["mpc", "lqg-hold"])
    assert sum(n for g in fb.values() for by in g.values() for n in by.values()) == len(bad)
    sens = sensitivity(rows, ["mpc", "lqg-hold"], sc)
    for g in ("mpc", "lqg-hold"):       # a laxer rule never gives an earlier threshold
        ts = [sens["reading"][g][rule]["threshold"] or 2.0
              for rule in ("first unstable seed", ">= 10 %", "majority")]
        assert ts == sorted(ts), (g, ts)
    r = bad[0]
    out = cloudwing("sim", "--controller", r["controller"], "--sensor-loss-rate",
                    str(r["sensor_loss"]), "--actuator-loss-rate", str(r["actuator_loss"]),
                    "--seed", str(r["seed"]), "--json")
    m = json.loads(out.stdout)
    assert (m["failure_class"], m["failure_tick"]) == (r["failure_class"], r["failure_tick"])
