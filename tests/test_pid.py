"""The outer-loop PID (cloud_node/pid.py): integral convention, derivative on the
measurement, and conditional-integration anti-windup compared with a PID that has no
limit (its output clipped outside, as a saturating servo would: the windup case)."""

from __future__ import annotations

import math

import pytest

from cloudwing.cloud_node.pid import Pid, PidState

TS = 0.02
KP, KI, LIMIT = 0.3, 0.5, math.radians(20.0)


def _naive_step(pid: Pid, s: PidState, error: float, measurement: float
                ) -> tuple[PidState, float]:
    """The same PID without a limit, its output clipped afterwards: it winds up."""
    s, out = pid.step(s, error, measurement)
    return s, max(-LIMIT, min(LIMIT, out))


def test_integral_is_ki_ts_sum_of_errors_and_kp_is_proportional():
    pid = Pid(KP, KI, 0.0, TS, None)
    s = PidState()
    errors = [1.0, -0.5, 2.0, 0.25]
    for e in errors:
        s, out = pid.step(s, e, 0.0)
    assert s.integral == pytest.approx(KI * TS * sum(errors), rel=1e-15)
    assert out == pytest.approx(KP * errors[-1] + KI * TS * sum(errors), rel=1e-15)


def test_derivative_acts_on_the_measurement_not_on_the_error():
    """A reference step (error jumps, measurement still) gives no derivative kick;
    a rising measurement gives -kd * rate."""
    kd = 0.2
    pid = Pid(0.0, 0.0, kd, TS, None)
    s, out = pid.step(PidState(), 0.0, 1.0)
    assert out == 0.0                                   # first tick: no previous measurement
    s, out = pid.step(s, 10.0, 1.0)                      # reference step of 10
    assert out == 0.0
    s, out = pid.step(s, 10.0, 1.0 + 0.5 * TS)           # measurement rising at 0.5 /s
    assert out == pytest.approx(-kd * 0.5, rel=1e-9)


def test_limit_must_be_positive():
    with pytest.raises(ValueError, match="limit must be > 0 or None, got 0"):
        Pid(KP, KI, 0.0, TS, 0.0)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_integrator_is_frozen_while_the_output_saturates(sign):
    """A large error held for 10 s: the output sits on the limit and the integral stops at
    the last value that kept kp*e + I within it; without a limit it grows linearly."""
    pid, free = Pid(KP, KI, 0.0, TS, LIMIT), Pid(KP, KI, 0.0, TS, None)
    e = sign * 0.5                                       # kp * e alone is within the limit
    s, s_free = PidState(), PidState()
    integrals = []
    for _ in range(500):
        s, out = pid.step(s, e, 0.0)
        s_free, _ = free.step(s_free, e, 0.0)
        integrals.append(s.integral)
        assert abs(out) <= LIMIT
    assert out == sign * LIMIT
    # the bound of conditional integration: |kp e + I| <= limit at every accepted step
    assert max(abs(i) for i in integrals) <= LIMIT - KP * abs(e) + 1e-15, max(integrals)
    n_sat = sum(1 for a, b in zip(integrals, integrals[1:], strict=False) if a == b)
    assert n_sat > 400, f"the integral should stay frozen once saturated ({n_sat} ticks)"
    assert s_free.integral == pytest.approx(500 * KI * TS * e, rel=1e-12)
    assert abs(s_free.integral) > 10 * abs(s.integral)


def _recovery_ticks(step, pid: Pid) -> int:
    """Saturate with e = +1 for 10 s, then e = -0.05: ticks until the output leaves +limit."""
    s = PidState()
    for _ in range(500):
        s, out = step(pid, s, 1.0, 0.0)
    assert out == LIMIT
    for k in range(10000):
        s, out = step(pid, s, -0.05, 0.0)
        if out < LIMIT:
            return k
    return 10000


def test_anti_windup_recovers_at_once_when_the_error_changes_sign():
    with_limit = _recovery_ticks(lambda p, s, e, m: p.step(s, e, m), Pid(KP, KI, 0.0, TS, LIMIT))
    windup = _recovery_ticks(_naive_step, Pid(KP, KI, 0.0, TS, None))
    assert with_limit == 0, f"anti-windup PID stayed saturated {with_limit} ticks"
    # the wound-up integral (KI*TS*500 = 5) must first unwind through -0.05 errors
    assert windup > 1000, f"the windup PID recovered in {windup} ticks"


def test_integral_may_unwind_while_saturated_in_the_other_direction():
    """Saturated high but the error is negative (e.g. a derivative push): integrate."""
    pid = Pid(KP, KI, 5.0, TS, LIMIT)
    s = PidState(integral=0.1, last_measurement=0.0)
    s2, out = pid.step(s, -0.01, -0.05)                  # measurement falling fast: D pushes up
    assert out == LIMIT
    assert s2.integral == pytest.approx(0.1 - KI * TS * 0.01, rel=1e-12)


def _overshoot(step, pid: Pid, steps: int = 3000) -> float:
    """Altitude-like integrating plant y' = u (u saturating), a unit setpoint step."""
    s, y, peak = PidState(), 0.0, 0.0
    for _ in range(steps):
        s, u = step(pid, s, 1.0 - y, y)
        y += TS * u
        peak = max(peak, y)
    return peak - 1.0


def test_anti_windup_limits_the_overshoot_of_a_saturating_loop():
    aw = _overshoot(lambda p, s, e, m: p.step(s, e, m), Pid(1.0, 0.5, 0.0, TS, 0.2))

    def naive(p: Pid, s: PidState, e: float, m: float) -> tuple[PidState, float]:
        s, out = p.step(s, e, m)
        return s, max(-0.2, min(0.2, out))
    wu = _overshoot(naive, Pid(1.0, 0.5, 0.0, TS, None))
    assert wu > 0.5, f"windup overshoot {wu:.3f} (should be large)"
    assert aw < 0.5 * wu, f"anti-windup overshoot {aw:.3f} vs windup {wu:.3f}"
