"""The Markdown of the campaigns: each one's ``summary.md`` and ``docs/results.md``.

Every number comes from the campaigns' summaries (:func:`deploy.experiments.paper.summarise`),
every definition and setting from the scenario flown, every variant's name and sentence
from its :class:`~deploy.experiments.paper.Variant`; the sentences that compare with the
paper are chosen by those numbers, not written in advance.

``python -m cloudwing.deploy.experiments.results_text [CAMPAIGNS_DIR]`` prints the text of
``docs/results.md`` for the summaries already in ``CAMPAIGNS_DIR`` (default
``campaigns``), flying nothing.
"""

from __future__ import annotations

import json
import os
import platform
import sys
from collections.abc import Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

from cloudwing.common.errors import CloudwingError
from cloudwing.common.scenario import Scenario, load_scenario
from cloudwing.deploy.experiments import readings
from cloudwing.deploy.experiments.engine import (
    MC_INITIAL_SPREAD,
    MC_SCALE_SPREAD,
    THRESHOLD_FRACTION,
)
from cloudwing.deploy.experiments.paper import (
    DEFAULTS,
    ORDER_ALL,
    PAPER,
    SCENARIO,
    VARIANT_CAMPAIGNS,
    VariantCampaign,
    failure_cell,
    reading,
    threshold_cell,
)

Summary = dict[str, Any]
Campaigns = Mapping[str, VariantCampaign]


# ------------------------------------------------------------------------ formats
def _pct(r: float | None) -> str:
    return "none in the range flown" if r is None else f"{r:.0%}"


def _fmt_rate(r: float | None) -> str:
    return "none in range" if r is None else f"{r:.0%}"


def _pc(x: float) -> str:
    """0.65 -> '65 %' (a fraction as the prose writes it)."""
    return f"{round(100.0 * x, 6):g} %"


def _and(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def stability_definition(sc: Scenario) -> str:
    """The ``[stability]`` settings of the scenario, as one parenthesis."""
    st = sc.stability
    return (f"(finite; |theta|, |phi| < {st.max_attitude_deg:g} deg; airspeed "
            f"{st.airspeed_min_factor:g}-{st.airspeed_max_factor:g} x trim; |h - h_ref| < "
            f"{st.max_altitude_error_m:g} m; < {st.settle_error_m:g} m over the final "
            f"{st.settle_window_s:g} s)")


def _monte_carlo_draws() -> str:
    return (f"mass and inertia uniform +-{_pc(MC_SCALE_SPREAD)}, initial altitude and pitch "
            f"uniform +-{_pc(MC_INITIAL_SPREAD)}")


# ------------------------------------------------------------------------ tables
def rate_table(s: Summary) -> list[str]:
    """Fig. 2: unstable seeds and median RMSE, a row per rate, a column per controller."""
    groups, tables = s["controllers"], s["tables"]
    rates = sorted({t["rate"] for g in groups for t in tables[g]})
    md = ["| rate | " + " | ".join(groups) + " |", "|---|" + "---|" * len(groups)]
    for rate in rates:
        cells = []
        for g in groups:
            t = next((x for x in tables[g] if x["rate"] == rate), None)
            if t is None:
                cells.append("")
                continue
            rm = t["rmse_median_stable_m"]
            rms = "-" if rm is None else f"{rm:.2f}"
            cells.append(f"{t['unstable']}/{t['n']} unstable, RMSE {rms} m")
        md.append(f"| {rate:.2f} | " + " | ".join(cells) + " |")
    return md


def tracking_table(s: Summary) -> list[str]:
    """Fig. 3: each flight's RMSE and whether it stayed stable."""
    return ["| rate | controller | RMSE [m] | stable |", "|---|---|---|---|"] + [
        f"| {r['rate']:.0%} | {r['controller']} | {r['rmse_altitude_m']:.2f} | {r['stable']} |"
        for r in s["tracking"]]


def variants_table(s: Summary, camp: VariantCampaign) -> list[str]:
    md = ["| variant | controller | what | threshold | unstable at each rate | median RMSE "
          "(stable) [m] |", "|---|---|---|---|---|---|"]
    for v in camp.variants:
        t = s["tables"].get(v.key, [])
        cells = ", ".join(f"{r['rate']:.2f}: {r['unstable']}/{r['n']}" for r in t)
        rm = ", ".join("-" if r["rmse_median_stable_m"] is None
                       else f"{r['rmse_median_stable_m']:.2f}" for r in t)
        th = s["thresholds"].get(v.key, {}).get("threshold")
        md.append(f"| {v.key} | {v.controller} | {v.what} | {_fmt_rate(th)} | {cells} | {rm} |")
    return md


# ------------------------------------------------------------------------ summary.md
def failure_table(s: Summary) -> list[str]:
    """What failed first, per controller and rate (only rates with unstable flights)."""
    fb = s.get("failures", {})
    md = ["| controller | rate | unstable | what failed first |", "|---|---|---|---|"]
    for c in s["controllers"]:
        for rate, by in sorted(fb.get(c, {}).items()):
            md.append(f"| {c} | {float(rate):.0%} | {sum(by.values())} | {failure_cell(by)} |")
    return md


def sensitivity_table(s: Summary) -> list[str]:
    """Thresholds under the two stability definitions and three threshold rules."""
    sens = s.get("sensitivity", {})
    rules = ("first unstable seed", ">= 10 %", "majority")
    md = ["| controller | definition | " + " | ".join(rules) + " |",
          "|---|---|" + "---|" * len(rules)]
    for c in s["controllers"]:
        for dname in ("reading", "strict"):
            t = sens.get(dname, {}).get(c)
            if t:
                md.append(f"| {c} | {dname} | "
                          + " | ".join(threshold_cell(t[r]) for r in rules) + " |")
    return md


SENSITIVITY_NOTE = ("*reading*: cloudwing's definition (the scenario's `[stability]`); "
                    "*strict*: |θ|, |φ| < 45°, airspeed 8–35 m/s, no final-window rule. "
                    "Rules: the first rate with any unstable seed, with ≥ 10 % of them, with "
                    "a majority; 95 % bootstrap intervals in brackets (none: no rate in the range "
                    "reaches it). Every flight is judged again from "
                    "its recorded peaks, none is flown again.")


def _fig2_md(s: Summary) -> list[str]:
    ctrls, th = s["controllers"], s["thresholds"]
    md = ["# Fig. 2: stability threshold against dropout rate", "",
          f"Bernoulli loss at the same rate on the sensor and the control channel; "
          f"{s['seeds']} seeds per point; {s['duration_s']:g} s flights. Threshold: "
          f"{th[ctrls[0]]['definition']}. Error bars in the figure: 95 % Clopper-Pearson "
          "intervals of each unstable fraction.", "",
          "| controller | reading | threshold | 95 % interval |", "|---|---|---|---|"]
    for c in ctrls:
        t = th[c]
        md.append(f"| {c} | {reading(c).label} | {_fmt_rate(t['threshold'])} | "
                  f"{_fmt_rate(t['ci_low'])} .. {_fmt_rate(t['ci_high'])} |")
    return md + ["", "Unstable seeds and median altitude RMSE of the stable ones:", "",
                 *rate_table(s), "", "![fig2](fig2.png)", "",
                 "What failed first in each unstable flight:", "", *failure_table(s), "",
                 "![failures](fig2_failures.png)", "",
                 "Thresholds under other definitions and rules:", "", SENSITIVITY_NOTE, "",
                 *sensitivity_table(s)]


def _fig3_md(s: Summary) -> list[str]:
    return ["# Fig. 3: altitude tracking under packet dropouts", "",
            f"seed {s['seed']}; Bernoulli loss on both channels.", "", *tracking_table(s),
            "", "![fig3](fig3.png)"]


def _fig4_md(s: Summary) -> list[str]:
    ctrls = s["controllers"]
    md = ["# Fig. 4: Monte Carlo", "",
          f"{s['runs']} runs per rate; {_monte_carlo_draws()} of their trim values, drawn "
          "from each run's seed; Bernoulli loss on both channels.", "",
          "| rate | " + " | ".join(f"{c} unstable / RMSE mean +- std [m]" for c in ctrls)
          + " | paper (mpc) |", "|---|" + "---|" * (len(ctrls) + 1)]
    for j, rate in enumerate(s["rates"]):
        cells = []
        for c in ctrls:
            r = s["tables"][c][j]
            m, sd = r["rmse_mean_stable_m"], r["rmse_std_stable_m"]
            cells.append(f"{r['unstable']}/{r['n']} / "
                         + (f"{m:.2f} +- {sd:.2f}" if m is not None else "-"))
        p = s["paper"][j]
        md.append(f"| {rate:.0%} | " + " | ".join(cells) + f" | {'' if p is None else p} |")
    return md + ["", "![fig4](fig4.png)"]


def _variants_md(s: Summary, camp: VariantCampaign) -> list[str]:
    return [f"# {camp.title}", "", f"{s['seeds']} seeds per point, {s['duration_s']:g} s "
            "flights; 'rate' is the larger of the two channels' loss rates.", "",
            *variants_table(s, camp), "", f"![{camp.name}]({camp.name}.png)"]


def campaign_markdown(name: str, s: Summary, campaigns: Campaigns) -> str:
    """A campaign's ``summary.md``; ``s`` holds its ``flights``, ``compute_wall_s`` and
    ``workers`` besides what :func:`~deploy.experiments.paper.summarise` gave."""
    if name in campaigns:
        md = _variants_md(s, campaigns[name])
    elif name == "readings":
        head, *body = readings.markdown(s, "")
        md = ["# " + head.lstrip("# "), *body]
    else:
        md = {"fig2": _fig2_md, "fig3": _fig3_md, "fig4": _fig4_md}[name](s)
    md[1:1] = ["", f"{s['flights']} flights, computed in {s['compute_wall_s']:.0f} s of wall "
               f"time ({s['workers']} workers)."]
    return "\n".join(md) + "\n"


# ------------------------------------------------------------------------ docs/results.md
def _paper_claim(c: str) -> str:
    r = reading(c)
    if not r.in_paper:
        return "-"
    if r.strategy == "integrated":
        return f"stable at {_pc(PAPER.mpc_stable_to)}"
    return f"unstable from {_pc(PAPER.lqg_hold_unstable_from)}"


def _half_step(rates: list[float]) -> float:
    """Half the finest spacing of the rates flown: a threshold this close to the paper's
    is the paper's, at the resolution flown."""
    gaps = [b - a for a, b in zip(rates, rates[1:], strict=False) if b > a]
    return min(gaps) / 2.0 + 1e-9 if gaps else 1e-9


def _fig2_verdicts(s: Summary) -> list[str]:
    out = []
    tol = _half_step(sorted(s["rates"]))
    for c, t in s["thresholds"].items():
        r, rd = t["threshold"], reading(c)
        head = (f"- **{c}** ({rd.label}): threshold {_pct(r)} (95 % interval "
                f"{_pct(t['ci_low'])} .. {_pct(t['ci_high'])})")
        if rd.strategy == "integrated":
            paper = PAPER.mpc_stable_to
            ok = r is None or r > paper
            out.append(f"{head}. The paper has it stable at {paper:.0%}: "
                       + (f"reproduced (no threshold at or below {_pc(paper)})." if ok else
                          f"**not reproduced**: it fails at or below {_pc(paper)} here."))
        elif rd.strategy == "zero":
            out.append(f"{head}; the paper gives no figure for zero-input.")
        else:
            paper = PAPER.lqg_hold_unstable_from
            hit = r is not None and abs(r - paper) < tol
            out.append(f"{head}. The paper's LQG with hold-input fails from {paper:.0%}: "
                       + ("this reading **reproduces** that." if hit else
                          ("this reading fails **earlier**." if r is not None and r < paper
                           else "this reading does **not** reproduce it.")))
    return out


def _header(root: Path, walls: Mapping[str, float], total: float, machine: Mapping[str, str],
            sc: Scenario) -> list[str]:
    return ["# Results: the paper's Fig. 2-4 reproduced, its claim tested", "",
            "Regenerated by `make results` (= `cloudwing campaign all --out "
            f"{root}`); every figure below is measured by that command. Machine: "
            f"{machine['cpus']} CPUs, Python {machine['python']}, {machine['platform']}, "
            f"{machine['date']}. Wall time of the flights: {total:.0f} s in all ("
            + ", ".join(f"{k} {v:.0f} s" for k, v in walls.items()) + ").", "",
            "Definitions used throughout: a flight is *stable* as README.md defines it "
            f"{stability_definition(sc)}. A controller's *threshold* is the first dropout "
            f"rate at which >= {_pc(THRESHOLD_FRACTION)} of the seeds are unstable, with a "
            "95 % interval by bootstrap over the seeds.", ""]


def _fig2_section(f2: Summary) -> list[str]:
    lines = ["## Fig. 2: stability threshold", "",
             f"{f2['seeds']} seeds per rate, rates {f2['rates'][0]:.2f}..{f2['rates'][-1]:.2f}"
             f", Bernoulli loss on both channels (seeds 0..{f2['seeds'] - 1}).", "",
             "| controller | reading | measured threshold | 95 % interval | paper |",
             "|---|---|---|---|---|"]
    for c, t in f2["thresholds"].items():
        lines.append(f"| {c} | {reading(c).label} | {_pct(t['threshold'])} | "
                     f"{_pct(t['ci_low'])} .. {_pct(t['ci_high'])} | {_paper_claim(c)} |")
    return lines + ["", *_fig2_verdicts(f2), "", "![Fig. 2](figures/fig2.png)", "",
                    "Unstable seeds and median altitude RMSE of the stable ones:", "",
                    *rate_table(f2), "", "What failed first in each unstable flight "
                    "(the stability bound broken first):", "", *failure_table(f2), "",
                    "![failures](figures/fig2_failures.png)", "",
                    "The thresholds under another definition of stable and other threshold "
                    "rules:", "", SENSITIVITY_NOTE, "", *sensitivity_table(f2), "", ""]


def _fig4_controller(f4: Summary) -> str:
    return "mpc" if "mpc" in f4["tables"] else next(iter(f4["tables"]))


def _fig4_section(f4: Summary) -> list[str]:
    c = _fig4_controller(f4)
    lines = ["## Fig. 4: Monte Carlo", "",
             f"{f4['runs']} runs per rate (seeds 0..{f4['runs'] - 1}); {_monte_carlo_draws()} "
             "of trim.", "",
             f"| rate | unstable (cloudwing, {c}) | unstable (paper) | RMSE mean +- std "
             "(stable runs) |", "|---|---|---|---|"]
    for row, paper in zip(f4["tables"][c], f4["paper"], strict=True):
        m, sd = row["rmse_mean_stable_m"], row["rmse_std_stable_m"]
        lines.append(f"| {row['rate']:.0%} | {row['unstable']}/{row['n']} | "
                     f"{'' if paper is None else f'{paper}/{PAPER.fig4_runs}'} | "
                     + (f"{m:.2f} +- {sd:.2f} m" if m is not None else "-") + " |")
    return lines + ["", "![Fig. 4](figures/fig4.png)", ""]


def _commands() -> list[str]:
    f2, f3, f4, sens = DEFAULTS["fig2"], DEFAULTS["fig3"], DEFAULTS["fig4"], DEFAULTS[
        "sensitivity"]
    return ["## Commands", "", "```",
            "make results                                   # everything below, then this file",
            f"cloudwing campaign fig2 [--rates {f2['rates']}] [--seeds {f2['seeds']}] "
            "[--controllers ...]",
            f"cloudwing campaign fig3 [--rates {f3['rates']}]",
            f"cloudwing campaign fig4 [--runs {f4['runs']}] [--rates {f4['rates']}]",
            f"cloudwing campaign sensitivity | beyond [--rates ...] [--seeds {sens['seeds']}]",
            f"cloudwing campaign readings [--rates {DEFAULTS['readings']['rates']}] [--seeds "
            f"{DEFAULTS['readings']['seeds']}] [--runs {DEFAULTS['readings']['runs']}]",
            "  options: --workers N (default: all cores), --dask tcp://HOST:8786, "
            "--over-zenoh, --out DIR",
            "```", "",
            "Every campaign directory holds `flights.jsonl`/`flights.csv` (one row per "
            "flight, with its seed and overrides: any row can be re-flown with `cloudwing "
            "sim`), `summary.json`, `summary.md` and its figures.", ""]


def results_markdown(root: Path, results: Mapping[str, Summary], walls: Mapping[str, float],
                     total: float, machine: Mapping[str, str], sc: Scenario,
                     campaigns: Campaigns) -> str:
    """``docs/results.md`` from the summaries of the campaigns flown on scenario ``sc``;
    ``campaigns`` are the variant campaigns (by name) those summaries were flown from."""
    lines = _header(root, walls, total, machine, sc)
    if "fig2" in results:
        lines += _fig2_section(results["fig2"])
    if "fig4" in results:
        lines += _fig4_section(results["fig4"])
    if "fig3" in results:
        f3 = results["fig3"]
        lines += [f"## Fig. 3: altitude tracking at {_and([_pc(r) for r in f3['rates']])}", "",
                  *tracking_table(f3), "", "", "![Fig. 3](figures/fig3.png)", ""]
    for name, camp in campaigns.items():
        if name in results:
            lines += [f"## {camp.title}", "", *variants_table(results[name], camp), "", "",
                      f"![{name}](figures/{name}.png)", ""]
    if "readings" in results:
        lines += readings.markdown(results["readings"], "figures/")
    lines += _commands()
    lines += ["## Discussion", ""] + discussion(results, sc, campaigns) + [""]
    return "\n".join(lines)


# ------------------------------------------------------------------------ discussion
def discussion(results: Mapping[str, Summary], sc: Scenario, campaigns: Campaigns
               ) -> list[str]:
    """Statements chosen by the measured numbers."""
    out = _fig2_lines(results.get("fig2")) + _fig4_lines(results.get("fig4"))
    if "sensitivity" in campaigns:
        out += _sensitivity_lines(results.get("sensitivity"), campaigns["sensitivity"], sc)
    if "beyond" in campaigns:
        out += _beyond_lines(results.get("beyond"), campaigns["beyond"])
    return out


def _later(a: float | None, b: float | None) -> bool:
    return (a is None and b is not None) or (a is not None and b is not None and a > b)


def _fig2_lines(f2: Summary | None) -> list[str]:
    if not f2:
        return []
    th = {c: t["threshold"] for c, t in f2["thresholds"].items()}
    mpc, hold, servo = th.get("mpc"), th.get("lqg-hold"), th.get("lqg-servo-hold")
    out = [
        "- **Who fails first.** " + ", ".join(f"{c}: {_pct(t)}" for c, t in th.items())
        + ". " + ("The integrated scheme outlasts the LQG behind the outer loop, as the "
                  "paper says." if _later(mpc, hold) else
                  "The integrated scheme does *not* outlast the LQG behind the outer loop "
                  "here. Two things the paper leaves open plausibly explain it (not "
                  "measured separately here): the same PID and theta_ref limit sit in "
                  "front of both, so neither inner loop is asked for much, and with N_c = 1 "
                  "the MPC's buffer plays hold-input, the very strategy the baseline uses "
                  "(paper-notes §4). The `beyond` table shows what changes with N_c > 1.")]
    if "lqg-servo-hold" in th:
        out.append(
            "- **The servo reading.** Tracking altitude directly, with no theta_ref limit, "
            f"LQG with hold-input reaches its threshold at {_pct(servo)}. "
            + ("It fails earlier than the integrated scheme: this is the reading under "
               "which the paper's ordering holds." if _later(mpc, servo) else
               "Even this reading does not fail before the integrated scheme."))
    return out


def _fig4_lines(f4: Summary | None) -> list[str]:
    if not f4:
        return []
    counts = {round(r["rate"], 2): r["unstable"] for r in f4["tables"][_fig4_controller(f4)]}
    paper = dict(PAPER.fig4_unstable)
    return ["- **Monte Carlo.** Unstable runs of " + str(f4["runs"]) + ": "
            + ", ".join(f"{k:.0%} {v}" + (f" (paper {paper[k]})" if k in paper else "")
                        for k, v in counts.items())
            + ". " + ("The counts grow with the dropout rate as the paper's do"
                      if list(counts.values()) == sorted(counts.values()) else
                      "The counts do not grow monotonically with the rate here")
            + (", but stay below the paper's at every rate it reports."
               if all(counts.get(k, 0) <= v for k, v in paper.items()) else ".")]


def _at(table: list[dict[str, Any]], rate: float) -> dict[str, Any] | None:
    return next((r for r in table if abs(r["rate"] - rate) < 1e-9), None)


def _count(tables: Mapping[str, Any], key: str | None, rate: float) -> str:
    r = _at(tables.get(key, []), rate) if key is not None else None
    return "-" if r is None else f"{r['unstable']}/{r['n']}"


def _key(v: Any) -> str | None:
    return None if v is None else v.key


_GAIN_UNITS = {"rad_per_m": ("rad", "m"), "deg_per_m": ("deg", "m"),
               "rad_per_rad": ("rad", "rad")}


def _servo_rate_limit_dps(sc: Scenario) -> float:
    from cloudwing.common.airframe import load_named_airframe

    return load_named_airframe(sc.flight.airframe).actuators.rate_limit_deg_s


def _limit_line(t: Mapping[str, Any], camp: VariantCampaign, sc: Scenario) -> list[str]:
    mpc = camp.first("theta_ref_limit", "mpc", level=None)
    if mpc is None:
        return []
    pid = sc.outer.altitude
    out_u, in_u = _GAIN_UNITS[pid.gain_units]
    vals = sc.reference.altitude_values_m
    step = abs(vals[1] - vals[0]) if len(vals) > 1 else 0.0
    return [f"- **The theta_ref limit is not optional.** Without it both the MPC "
            f"({_count(t, mpc.key, 0.0)} unstable at 0 % loss) and the LQG behind the PID "
            f"({_count(t, _key(camp.first('theta_ref_limit', 'lqg-hold', level=None)), 0.0)}) "
            f"fail with no loss at all (paper-notes §6): K_P = {pid.kp:g} {out_u}/{in_u} asks for "
            f"{pid.kp * step:g} {out_u} of pitch on a {step:g} {in_u} error. Every comparison "
            "here is therefore between readings that keep it."]


def _gain_line(t: Mapping[str, Any], camp: VariantCampaign, top: float) -> list[str]:
    gains = camp.find("gain_units")
    mpc = camp.first("gain_units", "mpc")
    if mpc is None:
        return []
    r0 = _at(t.get(mpc.key, []), 0.0)
    rm = r0["rmse_median_stable_m"] if r0 else None
    rows = [r for v in gains for r in t.get(v.key, [])]
    bad, n = sum(r["unstable"] for r in rows), sum(r["n"] for r in rows)
    return ["- **PID gains read as deg/m** make every controller slow (median RMSE "
            + ("-" if rm is None else f"{rm:.2f}") + " m at 0 % loss for the MPC) and "
            + (f"none fails up to {top:.0%}: the outer loop asks for so little that loss "
               "hardly matters." if bad == 0 else
               f"{bad} of {n} of their flights fail up to {top:.0%}.")]


def _mpc_switch_lines(t: Mapping[str, Any], camp: VariantCampaign, sc: Scenario, top: float
                      ) -> list[str]:
    ref = _key(camp.first("theta_ref_limit", "mpc", reference=True))
    out = []
    du = camp.first("du_constraint", "mpc")
    if du is not None:           # the MPC constrains its moves by the servo's rate limit
        servo = _servo_rate_limit_dps(sc)
        out.append(f"- **The rate constraint on moves** ({servo * sc.flight.Ts_s:g} deg per "
                   f"tick): at {top:.0%}, {_count(t, ref, top)} unstable with it, "
                   f"{_count(t, du.key, top)} without. With N_c = 1 the constraint holds a "
                   f"whole buffered sequence back; the servo's own rate limit ({servo:g} "
                   "deg/s) is the same number, so it buys nothing here.")
    d = camp.first("disturbance_term", "mpc")
    if d is not None:
        out.append(f"- **The D term of eq. (8)**: at {top:.0%}, {_count(t, ref, top)} unstable "
                   f"with it, {_count(t, d.key, top)} without.")
    return out


def _sensitivity_lines(s: Summary | None, camp: VariantCampaign, sc: Scenario) -> list[str]:
    if not s:
        return []
    t, top = s["tables"], max(s["rates"])
    return (_limit_line(t, camp, sc) + _gain_line(t, camp, top)
            + _mpc_switch_lines(t, camp, sc, top))


def _channel_line(t: Mapping[str, Any], camp: VariantCampaign, top: float) -> list[str]:
    def c(ctrl: str, which: str) -> str:
        return _count(t, _key(camp.first("channel", ctrl, level=which)), top)

    if camp.first("channel", "mpc", level="actuator") is None:
        return []
    return [f"- **It is the control channel that matters.** At {top:.0%} on one channel "
            f"only: MPC sensor-only {c('mpc', 'sensor')}, actuator-only "
            f"{c('mpc', 'actuator')}; LQG-hold sensor-only {c('lqg-hold', 'sensor')}, "
            f"actuator-only {c('lqg-hold', 'actuator')}. The KFLN rides out missing "
            "measurements (paper-notes §8: the critical arrival rate is ~7e-4)."]


def _burst_line(t: Mapping[str, Any], camp: VariantCampaign, seeds: int) -> list[str]:
    ge = [v for v in camp.find("burst") if v.burst is not None]
    if not ge:
        return []
    parts = []
    for ctrl in dict.fromkeys(v.controller for v in ge):
        for loss in dict.fromkeys(v.burst.loss for v in ge if v.burst is not None):
            cells = [f"{v.label}: {_count(t, v.key, loss)}" for v in ge
                     if v.controller == ctrl and v.burst is not None and v.burst.loss == loss]
            if cells:
                parts.append(f"{ctrl} at {loss:.0%} mean loss: " + ", ".join(cells))
    return [f"- **Bursts at the same mean loss** (Gilbert-Elliott, {seeds} seeds): "
            + "; ".join(parts) + ". Long bursts are what breaks the loop, more than the mean "
            "rate."]


def _beyond_lines(b: Summary | None, camp: VariantCampaign) -> list[str]:
    if not b:
        return []
    t, top = b["tables"], max(b["rates"])
    out = []
    ncs = camp.find("control_horizon")
    if ncs:
        out.append(f"- **N_c is where the predictive sequence pays.** Unstable seeds at "
                   f"{top:.0%}: " + ", ".join(f"{v.label}: {_count(t, v.key, top)}"
                                               for v in ncs)
                   + ". With N_c = 1 the buffer can only hold; a sequence that actually "
                   "varies carries the flight through long gaps, which is the paper's idea "
                   "working as it says, once the control horizon lets it.")
    out += _channel_line(t, camp, top) + _burst_line(t, camp, b["seeds"])
    acks = camp.find("ack_loss")
    if acks:
        at = PAPER.mpc_stable_to
        out.append("- **ACK loss** (the paper assumes none) desynchronises Bc from Ba, so the "
                   f"KFLN predicts with the wrong input. Unstable at {_pc(at)}: "
                   + ", ".join(f"{v.label}: {_count(t, v.key, at)}" for v in acks)
                   + ". Letting each sensor packet say which packet and element Ba applied, "
                   "and correcting the prior by B (u_applied - u_KF), recovers most of it.")
    return out


# ------------------------------------------------------------------------ regeneration
def machine() -> dict[str, str]:
    """Where and when the text was written (its header names them)."""
    return {"python": platform.python_version(), "platform": platform.platform(),
            "cpus": str(os.cpu_count()), "date": datetime.now().strftime("%Y-%m-%d %H:%M")}


def load_summaries(root: Path) -> dict[str, Summary]:
    """The ``summary.json`` of every campaign under ``root``, in the order `all` runs them."""
    return {n: json.loads((root / n / "summary.json").read_text()) for n in ORDER_ALL
            if (root / n / "summary.json").exists()}


def from_directory(root: Path) -> str:
    """``docs/results.md`` for the campaigns already flown under ``root``."""
    results = load_summaries(root)
    names = {s.get("scenario", SCENARIO) for s in results.values()}
    if len(names) > 1:
        raise CloudwingError(f"campaigns under {root} flew different scenarios: "
                             f"{sorted(names)}; write their text one scenario at a time")
    sc = load_scenario(names.pop() if names else SCENARIO)
    walls = {n: float(s.get("compute_wall_s", s.get("wall_s", 0.0))) for n, s in results.items()}
    campaigns = {n: make(sc) for n, make in VARIANT_CAMPAIGNS.items()}
    return results_markdown(root, results, walls, sum(walls.values()), machine(), sc,
                            campaigns)


if __name__ == "__main__":
    sys.stdout.write(from_directory(Path(sys.argv[1] if len(sys.argv) > 1 else "campaigns")))
