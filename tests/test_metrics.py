"""Issue #3: the written definition of ``stable``, rule by rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.metrics import longest_run, run_lengths, stability_violation
from common.scenario import StabilitySettings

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
