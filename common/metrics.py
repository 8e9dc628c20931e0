"""Flight metrics and the written definition of ``stable`` (README, "What stable means").

A flight is stable when, for its whole length, every state is finite, |theta| and |phi|
stay under ``max_attitude_deg``, the airspeed stays within [min, max] x trim, the
altitude error stays under ``max_altitude_error_m``, and over the final
``settle_window_s`` the altitude error stays under ``settle_error_m`` (the oscillation
has not grown).  A flight stopped early because it left those bounds is unstable.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cloudwing.common.scenario import StabilitySettings


def longest_run(flags: np.ndarray) -> int:
    """Length of the longest run of True in a boolean array."""
    best = cur = 0
    for f in flags.tolist():
        cur = cur + 1 if f else 0
        best = cur if cur > best else best
    return best


def run_lengths(flags: np.ndarray) -> list[int]:
    """Lengths of every run of True (for the N_cpd distribution of eq. (10))."""
    out: list[int] = []
    cur = 0
    for f in flags.tolist():
        if f:
            cur += 1
        elif cur:
            out.append(cur)
            cur = 0
    if cur:
        out.append(cur)
    return out


def final_window(n: int, Ts: float, s: StabilitySettings, last_step_tick: int) -> slice | None:
    """The ticks the final-window rule judges: the last ``settle_window_s`` of a flight of
    ``n`` ticks, starting no earlier than ``settle_window_s`` after the reference's last
    step; None when there is nothing to judge."""
    w = int(round(s.settle_window_s / Ts))
    start = max(n - w, last_step_tick + w)
    return slice(start, n) if w > 0 and start < n else None


def stability_violation(h_err: np.ndarray, theta: np.ndarray, phi: np.ndarray,
                        airspeed: np.ndarray, trim_airspeed: float, Ts: float,
                        planned_ticks: int, s: StabilitySettings, last_step_tick: int = 0,
                        short: str = "left the flight envelope") -> str:
    """Empty string when stable, else the first rule broken.  The final window starts no
    earlier than ``settle_window_s`` after the reference's last step (``last_step_tick``),
    so a flight that ends soon after a step is not judged on its transient; ``short``
    says why a flight with fewer ticks than planned ended."""
    n = len(h_err)
    if n < planned_ticks:
        return f"stopped at tick {n} of {planned_ticks} ({short})"
    for name, arr in (("altitude", h_err), ("theta", theta), ("phi", phi),
                      ("airspeed", airspeed)):
        if not np.all(np.isfinite(arr)):
            return f"non-finite {name}"
    att = math.radians(s.max_attitude_deg)
    if np.max(np.abs(theta)) > att:
        return f"|theta| reached {math.degrees(np.max(np.abs(theta))):.1f} deg"
    if np.max(np.abs(phi)) > att:
        return f"|phi| reached {math.degrees(np.max(np.abs(phi))):.1f} deg"
    lo, hi = s.airspeed_min_factor * trim_airspeed, s.airspeed_max_factor * trim_airspeed
    if np.min(airspeed) < lo or np.max(airspeed) > hi:
        return f"airspeed left [{lo:.1f}, {hi:.1f}] m/s"
    err = np.abs(h_err)
    if np.max(err) > s.max_altitude_error_m:
        return f"altitude error reached {np.max(err):.1f} m"
    win = final_window(n, Ts, s, last_step_tick)
    if win is not None and np.max(err[win]) > s.settle_error_m:
        return f"altitude error {np.max(err[win]):.1f} m in the final {s.settle_window_s:g} s"
    return ""


FAILURE_CLASSES = ("pitch", "roll", "airspeed", "altitude", "final_window", "non_finite")


def _first(flags: np.ndarray) -> int:
    idx = np.flatnonzero(flags)
    return int(idx[0]) if len(idx) else -1


def failure_class(h_err: np.ndarray, theta: np.ndarray, phi: np.ndarray,
                  airspeed: np.ndarray, trim_airspeed: float, Ts: float,
                  s: StabilitySettings, last_step_tick: int = 0) -> tuple[str, int]:
    """What failed first, and at which tick: ("", -1) for a flight that broke no bound.

    The bounds of the stability definition, each at the first tick it is broken; the
    earliest decides (a tie goes to the first of ``FAILURE_CLASSES``).  The final-window
    rule counts only when no bound of the whole flight was broken.  A flight stopped
    early broke one of them at or before its last tick (the stop envelope contains
    them), so it is classified by the same rule."""
    arrays = (h_err, theta, phi, airspeed)
    bad = ~np.isfinite(h_err) | ~np.isfinite(theta) | ~np.isfinite(phi) | ~np.isfinite(airspeed)
    with np.errstate(invalid="ignore"):
        att = math.radians(s.max_attitude_deg)
        lo, hi = s.airspeed_min_factor * trim_airspeed, s.airspeed_max_factor * trim_airspeed
        firsts = {"pitch": _first(np.abs(theta) > att), "roll": _first(np.abs(phi) > att),
                  "airspeed": _first((airspeed < lo) | (airspeed > hi)),
                  "altitude": _first(np.abs(h_err) > s.max_altitude_error_m),
                  "non_finite": _first(bad)}
    broken = [(t, FAILURE_CLASSES.index(c), c) for c, t in firsts.items() if t >= 0]
    if broken:
        t, _, c = min(broken)
        return c, t
    win = final_window(min(len(a) for a in arrays), Ts, s, last_step_tick)
    if win is not None:
        over = np.abs(h_err[win]) > s.settle_error_m
        if over.any():
            return "final_window", win.start + _first(over)
    return "", -1


def _peak(x: np.ndarray, fn: Any) -> float:
    return float(fn(x)) if len(x) and np.all(np.isfinite(x)) else float("nan")


def peaks(h_err: np.ndarray, theta: np.ndarray, phi: np.ndarray, airspeed: np.ndarray,
          Ts: float, s: StabilitySettings, last_step_tick: int = 0) -> dict[str, float]:
    """The extremes every bound of a stability definition is judged on, so a campaign's
    rows can be judged again under another definition (:func:`judge`) without flying
    again; NaN when a value went non-finite; ``final_window_error_m`` None when the
    final-window rule was skipped (the flight ended too soon after a reference step)."""
    win = final_window(len(h_err), Ts, s, last_step_tick)
    tail = h_err[win] if win is not None else h_err[:0]
    return {"peak_abs_theta_deg": math.degrees(_peak(np.abs(theta), np.max)),
            "peak_abs_phi_deg": math.degrees(_peak(np.abs(phi), np.max)),
            "min_airspeed_m_s": _peak(airspeed, np.min),
            "max_airspeed_m_s": _peak(airspeed, np.max),
            "final_window_error_m": _peak(np.abs(tail), np.max) if len(tail) else None}


def judge(row: dict[str, Any], max_attitude_deg: float, airspeed_m_s: tuple[float, float],
          max_altitude_error_m: float, settle_error_m: float | None) -> bool:
    """Stable under another definition, from a flight's :func:`peaks` (``settle_error_m``
    None: no final-window rule; a row's None: the rule was skipped in its flight).  A
    flight stopped early is unstable under any definition inside the stop envelope."""
    vals = [row.get(k) for k in ("peak_abs_theta_deg", "peak_abs_phi_deg", "min_airspeed_m_s",
                                 "max_airspeed_m_s", "max_abs_altitude_error_m")]
    tail = row.get("final_window_error_m")
    if row.get("ticks", 0) < row.get("planned_ticks", 0) or any(
            v is None or not math.isfinite(v) for v in vals) or (
            tail is not None and not math.isfinite(tail)):
        return False
    th, ph, va_lo, va_hi, h_err = vals
    return bool(th <= max_attitude_deg and ph <= max_attitude_deg
                and airspeed_m_s[0] <= va_lo and va_hi <= airspeed_m_s[1]
                and h_err <= max_altitude_error_m
                and (settle_error_m is None or tail is None or tail <= settle_error_m))


def last_step(h_ref: np.ndarray) -> int:
    """The tick of the reference's last change (0 if it never changes)."""
    steps = np.flatnonzero(np.diff(h_ref) != 0)
    return int(steps[-1]) + 1 if len(steps) else 0


class StopEnvelope:
    """The per-tick check that stops a diverged flight early: the ``stop_*`` envelope of
    ``[stability]``, which contains the stability bounds (validated there).  Its bounds
    are worked out once, since it runs every tick."""

    def __init__(self, s: StabilitySettings, trim_airspeed: float) -> None:
        self.h_err = s.stop_altitude_error_factor * s.max_altitude_error_m
        self.att = math.radians(s.stop_attitude_deg)
        self.va_lo = s.stop_airspeed_min_factor * trim_airspeed
        self.va_hi = s.stop_airspeed_max_factor * trim_airspeed

    def contains(self, h_err: float, theta: float, phi: float, airspeed: float) -> bool:
        if not (math.isfinite(h_err) and math.isfinite(theta) and math.isfinite(airspeed)):
            return False
        return (abs(h_err) < self.h_err and abs(theta) < self.att and abs(phi) < self.att
                and self.va_lo < airspeed < self.va_hi)


RMSE_NOTE_M = 0.005       # an RMSE that the summaries print as 0.00 m


def rmse_note(m: dict[str, Any]) -> str:
    """What a reader needs beside an RMSE of about 0 from a flight whose reference never
    moved (a short flight: the paper's first step comes at 10 s), else ''.  Not for a
    flight that had an error to regulate (a start offset) or that stopped early."""
    rmse = m.get("rmse_altitude_m")
    if m.get("reference_steps") != 0 or not m.get("stable") or rmse is None \
            or not rmse < RMSE_NOTE_M:
        return ""
    return " (the altitude reference did not change in this flight: nothing to track yet)"


def drop_metrics(prefix: str, arrived: np.ndarray) -> dict[str, Any]:
    """Drop rate and longest run of drops of one channel (``arrived``: 1 or 0 per tick)."""
    lost = np.asarray(arrived) == 0
    return {f"{prefix}_drop_rate": float(np.mean(lost)) if len(lost) else 0.0,
            f"max_consecutive_drops_{prefix}": longest_run(lost)}


def tracking_metrics(h: np.ndarray, h_ref: np.ndarray, theta: np.ndarray, phi: np.ndarray,
                     airspeed: np.ndarray, trim_airspeed: float, Ts: float, planned_ticks: int,
                     s: StabilitySettings, short: str = "left the flight envelope"
                     ) -> dict[str, Any]:
    """Altitude RMSE, the largest error and the stability verdict of one flight."""
    err = h - h_ref
    finite = np.isfinite(err)
    step = last_step(h_ref)
    why = stability_violation(err, theta, phi, airspeed, trim_airspeed, Ts, planned_ticks, s,
                              step, short)
    cls, at = failure_class(err, theta, phi, airspeed, trim_airspeed, Ts, s, step) if why \
        else ("", -1)
    if why and not cls:      # stopped early inside every bound (only a foreign stop can)
        cls = "stopped"
    return {**peaks(err, theta, phi, airspeed, Ts, s, step),
        "rmse_altitude_m": float(np.sqrt(np.mean(err[finite] ** 2))) if finite.any()
        else float("nan"),
        "max_abs_altitude_error_m": float(np.max(np.abs(err[finite]))) if finite.any()
        else float("nan"),
        "stable": not why,
        "unstable_reason": why,
        "failure_class": cls,             # what failed first (FAILURE_CLASSES), "" if stable
        "failure_tick": at,
        "rmse_ticks": int(finite.sum()),  # the ticks the RMSE is over (fewer if stopped)
        # changes of the altitude reference within the ticks flown: 0 means there was
        # nothing to track, and a lossless flight from trim then reads an RMSE of 0
        "reference_steps": int(np.count_nonzero(np.diff(h_ref[np.isfinite(h_ref)]))),
        "ticks": len(h),
        "planned_ticks": planned_ticks,
    }


def flight_metrics(h: np.ndarray, h_ref: np.ndarray, theta: np.ndarray, phi: np.ndarray,
                   airspeed: np.ndarray, mu: np.ndarray, ack: np.ndarray, trim_airspeed: float,
                   Ts: float, planned_ticks: int, s: StabilitySettings,
                   short: str = "left the flight envelope") -> dict[str, Any]:
    """The metrics ``cloudwing sim --json`` and ``cloudwing report --json`` print."""
    m = tracking_metrics(h, h_ref, theta, phi, airspeed, trim_airspeed, Ts, planned_ticks, s,
                         short)
    m.update(drop_metrics("sensor", mu))
    m.update(drop_metrics("actuator", ack))
    return m
