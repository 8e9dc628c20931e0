"""Issue #3: the written definition of ``stable``, rule by rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cloudwing.common.metrics import longest_run, run_lengths, stability_violation
from cloudwing.common.scenario import StabilitySettings

S = StabilitySettings()
N = 3000


def flight(**edit):
    arrays = {"h_err": np.zeros(N), "theta": np.full(N, 0.05), "phi": np.zeros(N),
              "airspeed": np.full(N, 17.0)}
    for k, (i, v) in edit.items():
        arrays[k][i] = v
    return stability_violation(arrays["h_err"], arrays["theta"], arrays["phi"],
                               arrays["airspeed"], 17.0, 0.02, N, S)


@pytest.mark.parametrize("edit,word", [
    ({}, ""),
    ({"h_err": (100, float("nan"))}, "non-finite"),
    ({"theta": (50, math.radians(61))}, "theta"),
    ({"phi": (50, -math.radians(61))}, "phi"),
    ({"airspeed": (70, 8.0)}, "airspeed"),
    ({"airspeed": (70, 28.0)}, "airspeed"),
    ({"h_err": (900, 31.0)}, "altitude error reached"),
    ({"h_err": (N - 100, 5.5)}, "final 10 s"),
])
def test_each_rule(edit, word):
    why = flight(**edit)
    assert (why == "") if not word else (word in why), why


def test_a_20_m_reference_step_is_not_instability():
    assert flight(h_err=(1250, 20.0)) == ""


def test_a_short_flight_is_unstable():
    why = stability_violation(np.zeros(10), np.zeros(10), np.zeros(10), np.full(10, 17.0),
                              17.0, 0.02, N, S)
    assert "stopped at tick 10" in why


def test_run_lengths():
    f = np.array([1, 1, 0, 1, 0, 0, 1, 1, 1], dtype=bool)
    assert run_lengths(f) == [2, 1, 3] and longest_run(f) == 3


def test_a_flight_that_ends_soon_after_a_reference_step_is_not_judged_on_its_transient():
    """Issue #11: a lossless 20 s flight (the doublet's first step at 10 s) is stable."""
    from cloudwing.common.metrics import last_step

    h_ref = np.where(np.arange(1000) < 500, 100.0, 110.0)
    assert last_step(h_ref) == 500
    k = np.arange(1000)
    err = np.where(k < 500, 0.0, 10.0 * np.exp(-(k - 500) / 200))    # the step's transient
    z = np.zeros(1000)
    assert stability_violation(err, z, z, np.full(1000, 17.0), 17.0, 0.02, 1000, S) != ""
    assert stability_violation(err, z, z, np.full(1000, 17.0), 17.0, 0.02, 1000, S,
                               last_step(h_ref)) == ""
    late = err.copy()
    late[400] = 31.0                          # the other rules still hold everywhere
    assert "reached" in stability_violation(late, z, z, np.full(1000, 17.0), 17.0, 0.02,
                                            1000, S, last_step(h_ref))


@pytest.mark.parametrize("duration", [15.0, 20.0, 30.0])
def test_a_lossless_flight_of_any_length_is_stable(duration):
    from cloudwing.common.scenario import load_scenario
    from cloudwing.deploy.inprocess import fly

    m = fly(load_scenario("paper", {"flight": {"duration_s": duration}})).metrics
    assert m["stable"], m["unstable_reason"]


@pytest.mark.parametrize("duration,steps", [(5.0, 0), (15.0, 1)])
def test_a_flight_whose_reference_never_moved_says_its_rmse_has_nothing_to_track(duration,
                                                                                   steps):
    """A 5 s lossless flight holds trim exactly (RMSE 0): the summaries say the reference
    did not change, which a reader otherwise takes for a flight that did nothing."""
    from cloudwing.common.metrics import rmse_note
    from cloudwing.common.scenario import load_scenario
    from cloudwing.deploy.inprocess import fly

    m = fly(load_scenario("paper", {"flight": {"duration_s": duration},
                                    "network": {"sensor_loss_rate": 0.0}})).metrics
    assert m["reference_steps"] == steps
    assert ("nothing to track" in rmse_note(m)) == (steps == 0)
    if steps:
        assert m["rmse_altitude_m"] > 0.1


def _tracked(h_ref, h=None):
    from cloudwing.common.metrics import tracking_metrics

    n = len(h_ref)
    h = np.array(h_ref, dtype=float) if h is None else np.asarray(h, dtype=float)
    z = np.zeros(n)
    return tracking_metrics(h, np.asarray(h_ref, dtype=float), z, z, np.full(n, 17.0), 17.0,
                            0.02, n, S)


def test_reference_steps_count_changes_either_way_and_not_the_gaps_of_a_recording():
    doublet = np.repeat([100.0, 110.0, 90.0, 100.0], 600)
    assert _tracked(doublet)["reference_steps"] == 3
    gapped = np.full(2400, 100.0)
    gapped[500:510] = np.nan                 # ticks a cut recording lacks
    assert _tracked(gapped)["reference_steps"] == 0


def test_the_note_explains_only_an_rmse_of_zero():
    from cloudwing.common.metrics import rmse_note

    ref = np.full(2400, 100.0)
    assert "nothing to track" in rmse_note(_tracked(ref))
    offset = ref.copy()
    offset[:300] += np.linspace(10.0, 0.0, 300)     # a start offset: something to regulate
    m = _tracked(ref, offset)
    assert m["reference_steps"] == 0 and m["rmse_altitude_m"] > 0.5 and rmse_note(m) == ""
    assert rmse_note({"reference_steps": 0, "stable": False, "rmse_altitude_m": 0.0}) == ""
    assert rmse_note({"reference_steps": 0, "stable": True,
                      "rmse_altitude_m": float("nan")}) == ""


def test_a_skipped_final_window_reads_none_and_judges_as_skipped():
    """A flight that ends too soon after its last reference step has no final window:
    its final_window_error_m is None (not a measured 0 m), and judge() skips the rule
    rather than failing the flight on a value it never had."""
    from cloudwing.common.metrics import judge, peaks

    n = int(S.settle_window_s / 0.02)
    calm = np.zeros(n)
    p = peaks(calm, calm, calm, np.full(n, 17.0), 0.02, S, last_step_tick=n - 1)
    assert p["final_window_error_m"] is None
    row = {**p, "max_abs_altitude_error_m": 0.0, "ticks": n, "planned_ticks": n}
    assert judge(row, 60.0, (8.0, 30.0), 30.0, 5.0)
    assert not judge({**row, "final_window_error_m": 6.0}, 60.0, (8.0, 30.0), 30.0, 5.0)
    assert not judge({**row, "final_window_error_m": float("nan")}, 60.0, (8.0, 30.0), 30.0,
                     5.0)
