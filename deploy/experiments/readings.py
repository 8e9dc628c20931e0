"""The paper's claims under each reading (issue #14): ``cloudwing campaign readings``.

The paper leaves open where the lateral loop runs, which model the Cloud designs from,
and how far the altitude PID may ask the pitch loop to go.  Each :class:`PaperReading`
fixes one answer; every reading flies Fig. 2's two controllers over the dropout rates and
Fig. 4's Monte Carlo runs at the paper's rates.  Every flight is then judged under both
stability definitions (:func:`deploy.experiments.paper.definitions`) and the paper's three
claims are checked against each reading's numbers (:func:`claims`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from cloudwing.common.scenario import Scenario
from cloudwing.deploy.experiments.engine import FlightSpec, by_rate, threshold
from cloudwing.deploy.experiments.paper import (
    PAPER,
    SCENARIO,
    THRESHOLD_RULES,
    CampaignSettings,
    definitions,
    failure_breakdown,
    failure_cell,
    rate_of,
    sensitivity,
    short_rate,
)
from cloudwing.deploy.experiments.paper import threshold_cell as _ci

CONTROLLERS = ("mpc", "lqg-hold")     # the two lines of the paper's Fig. 2
MC_CONTROLLER = "mpc"                 # the paper's Fig. 4
CLAIM_RULE = ">= 10 %"                # cloudwing's threshold rule (the claims: under each)
RULES = tuple(THRESHOLD_RULES)          # the three threshold rules, in paper's order


@dataclass(frozen=True)
class PaperReading:
    key: str
    label: str                                    # its column in the claims table
    what: str                                     # the sentence of its row
    overrides: tuple[tuple[str, Any], ...] = ()   # dotted scenario keys, sorted
    scenario: str = SCENARIO

    def group(self, what: str) -> str:
        """Its flights' group for a controller, or ``mc`` for its Monte Carlo runs."""
        return f"{self.key}/{what}"


def _over(**dotted: Any) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted((k.replace("__", "."), v) for k, v in dotted.items()))


def paper_readings(sc: Scenario) -> tuple[PaperReading, ...]:
    """cloudwing's reading first, then each alternative, then the recommended scenario."""
    lim = sc.outer.altitude.output_limit_deg
    onboard = {"lateral__placement": "onboard"}
    return (
        PaperReading("as-read", "as read", "cloudwing's reading: lateral loop in the Cloud, "
                     f"the Cloud's own linearisation, theta_ref within +-{lim:g} deg"),
        PaperReading("onboard", "lateral onboard", "the lateral loop on the UAV, every tick "
                     "from its own sensors (lossless); the Cloud sends the elevator only",
                     _over(**onboard)),
        PaperReading("eq13", "eq. (13) printed", "the Cloud designs from eq. (13)'s printed "
                     "A_KF, B_KF and Table II's trim (theta 0.054, elevator, throttle)",
                     _over(design__lon_model="eq13")),
        PaperReading("no-density", "no density column", "the linearisation's z column "
                     "zeroed in rows w, q, theta of A_KF, as eq. (13) prints it",
                     _over(design__density_column=False)),
        PaperReading("theta15", "theta_ref +-15", "theta_ref within +-15 deg",
                     _over(outer__altitude__output_limit_deg=15.0)),
        PaperReading("onboard-theta15", "onboard, +-15", "the lateral loop onboard and "
                     "theta_ref within +-15 deg",
                     _over(**onboard, outer__altitude__output_limit_deg=15.0)),
        PaperReading("recommended", "recommended.toml", "scenarios/recommended.toml: N_c = 5, "
                     "the Ba-report resync, the lateral loop onboard", scenario="recommended"),
    )


def mc_rates() -> tuple[float, ...]:
    return tuple(r for r, _ in PAPER.fig4_unstable)


def specs(cs: CampaignSettings, sc: Scenario) -> list[FlightSpec]:
    """Fig. 2's controllers at every rate and seed, and Fig. 4's runs, per reading."""
    d, out = cs.duration_s, []
    for r in paper_readings(sc):
        out += [FlightSpec("readings", r.group(c), c, rate, rate, s, r.overrides,
                           duration_s=d, scenario=r.scenario)
                for c in CONTROLLERS for rate in cs.rates for s in range(cs.seeds)]
        out += [FlightSpec("readings", r.group("mc"), MC_CONTROLLER, rate, rate, s,
                           r.overrides, monte_carlo=True, duration_s=d, scenario=r.scenario)
                for rate in mc_rates() for s in range(cs.runs)]
    return out


# ------------------------------------------------------------------------ the claims
def _verdict(ok: bool | None, shown: str) -> dict[str, Any]:
    return {"reproduces": ok, "shown": shown}


def _mc_consistent(ours: int, runs: int, paper: int) -> bool:
    """Our unstable count of ``runs`` and the paper's of its runs could come from one
    rate: Fisher's exact test, p >= 0.05 (the paper's count is a sample too)."""
    from scipy.stats import fisher_exact

    n = PAPER.fig4_runs
    return bool(fisher_exact([[ours, runs - ours], [paper, n - paper]])[1] >= 0.05)


def claims(sens: dict[str, Any], rates: list[float], r: PaperReading, runs: int,
           rule: str = CLAIM_RULE) -> dict[str, dict[str, Any]]:
    """definition -> claim -> {reproduces (None: not flown or inconclusive), shown}: the
    paper's claims (and its ordering) against one reading's flights, judged under each
    definition with the threshold ``rule``."""
    out: dict[str, dict[str, Any]] = {}
    paper_from, paper_to, eps = PAPER.lqg_hold_unstable_from, PAPER.mpc_stable_to, 1e-9
    at_or_above = [x for x in sorted(rates) if x >= paper_from - eps]
    for dname, groups in sens.items():
        mpc = groups[r.group("mpc")][rule]["threshold"]
        hold = groups[r.group("lqg-hold")][rule]["threshold"]
        # "from 30 %": stable below it (a lower rate was flown) and unstable at the first
        # rate flown at or above it
        lqg_ok = (None if not at_or_above or min(rates) >= paper_from - eps
                  else hold is not None and abs(hold - at_or_above[0]) < eps)
        mpc_ok = (None if max(rates) < paper_to - eps
                  else mpc is None or mpc > paper_to + eps)
        order = (None if mpc is None and hold is None
                 else hold is not None and (mpc is None or mpc > hold + eps))
        mc = dict(zip(groups[r.group("mc")].get("rates", []),
                      groups[r.group("mc")]["unstable"], strict=True))
        counts = [mc.get(rate) for rate, _ in PAPER.fig4_unstable]
        mc_ok = (None if None in counts else all(
            _mc_consistent(n, runs, p) for n, (_, p) in zip(counts, PAPER.fig4_unstable,
                                                           strict=True)))
        out[dname] = {
            "lqg_hold_from": _verdict(lqg_ok, short_rate(hold)),
            "mpc_stable_at": _verdict(mpc_ok, short_rate(mpc)),
            "ordering": _verdict(order, f"{short_rate(mpc)} vs {short_rate(hold)}"),
            "monte_carlo": _verdict(mc_ok, "/".join("-" if n is None else str(n)
                                                    for n in counts)),
        }
    return out


CLAIMS = {   # claim key -> how the table names it
    "lqg_hold_from": f"LQG hold-input unstable from {PAPER.lqg_hold_unstable_from:.0%} "
                     "(lqg-hold's threshold is the first rate flown at or above it)",
    "mpc_stable_at": f"MPC stable at {PAPER.mpc_stable_to:.0%} (mpc threshold above it)",
    "ordering": "the integrated scheme outlasts LQG hold-input (mpc vs lqg-hold threshold)",
    "monte_carlo": "Monte Carlo " + "/".join(str(n) for _, n in PAPER.fig4_unstable)
                   + f" of {PAPER.fig4_runs} at "
                   + "/".join(f"{r:.0%}" for r, _ in PAPER.fig4_unstable)
                   + " (each consistent with ours: Fisher's exact test, p >= 0.05)",
}


def _separate(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Two thresholds' 95 % intervals do not overlap ("none" sorts above every rate)."""
    def key(x: float | None) -> float:
        return 2.0 if x is None else x
    return key(a["ci_high"]) < key(b["ci_low"]) or key(b["ci_high"]) < key(a["ci_low"])


def seeds_to_separate(rows: list[dict[str, Any]], r: PaperReading, seeds: int,
                      step: int = 5) -> int | None:
    """The fewest seeds (the first n, in steps of ``step``) with which the mpc and
    lqg-hold thresholds' intervals separate, and stay separate up to ``seeds``; None if
    they do not with all of them."""
    first = None
    for n in [*range(step, seeds, step), seeds]:
        t = [threshold(by_rate([x for x in rows if x["seed"] < n], r.group(c), rate_of))
             for c in CONTROLLERS]
        if _separate(*t):
            first = n if first is None else first
        else:
            first = None
    return first


def summarise(cs: CampaignSettings, sc: Scenario, rows: list[dict[str, Any]],
              base: dict[str, Any]) -> dict[str, Any]:
    rs = paper_readings(sc)
    fig2_groups = [r.group(c) for r in rs for c in CONTROLLERS]
    groups = fig2_groups + [r.group("mc") for r in rs]
    tables = {g: by_rate(rows, g, rate_of) for g in groups}
    sens = sensitivity(rows, groups, sc)
    rates = sorted(cs.rates)
    return {**base, "seeds": cs.seeds, "runs": cs.runs, "controllers": list(CONTROLLERS),
            "mc_rates": list(mc_rates()), "readings": [asdict(r) for r in rs],
            "definitions": list(definitions(sc)), "claim_rule": CLAIM_RULE,
            "tables": tables, "thresholds": {g: threshold(tables[g]) for g in fig2_groups},
            "failures": failure_breakdown(rows, fig2_groups), "sensitivity": sens,
            "claim_rules": list(RULES),
            "claims": {r.key: {rule: claims(sens, rates, r, cs.runs, rule) for rule in RULES}
                       for r in rs},
            "seeds_to_separate": {r.key: seeds_to_separate(rows, r, cs.seeds) for r in rs}}


# ------------------------------------------------------------------------ text
def _yes(v: dict[str, Any]) -> str:
    ok = v["reproduces"]
    word = "not flown" if ok is None else ("**yes**" if ok else "no")
    return f"{word} ({v['shown']})"


def claims_table(s: dict[str, Any]) -> list[str]:
    """The paper's claims (rows, under each definition) against every reading (columns)."""
    rs = s["readings"]
    md = ["| paper's claim | definition, threshold rule | " + " | ".join(r["label"] for r in rs)
          + " |",
          "|---|---|" + "---|" * len(rs)]
    for claim, text in CLAIMS.items():
        rules = [CLAIM_RULE] if claim == "monte_carlo" else s["claim_rules"]
        for dname in s["definitions"]:
            for rule in rules:
                label = dname if claim == "monte_carlo" else f"{dname}, {rule}"
                md.append(f"| {text} | {label} | " + " | ".join(
                    _yes(s["claims"][r["key"]][rule][dname][claim]) for r in rs) + " |")
    return md


def threshold_table(s: dict[str, Any]) -> list[str]:
    md = ["| reading | what | " + " | ".join(f"{c} threshold [95 %]" for c in s["controllers"])
          + " | Monte Carlo unstable at " + "/".join(f"{r:.0%}" for r in s["mc_rates"])
          + f" (paper {'/'.join(str(n) for _, n in PAPER.fig4_unstable)}) |",
          "|---|---|" + "---|" * (len(s["controllers"]) + 1)]
    for r in s["readings"]:
        mc = "/".join(str(row["unstable"]) for row in s["tables"][f"{r['key']}/mc"])
        md.append(f"| {r['label']} | {r['what']} | " + " | ".join(
            _ci(s["thresholds"][f"{r['key']}/{c}"]) for c in s["controllers"]) + f" | {mc} |")
    return md


def definitions_table(s: dict[str, Any]) -> list[str]:
    md = ["| reading | controller | definition | " + " | ".join(RULES) + " |",
          "|---|---|---|" + "---|" * len(RULES)]
    for r in s["readings"]:
        for c in s["controllers"]:
            for dname in s["definitions"]:
                t = s["sensitivity"][dname][f"{r['key']}/{c}"]
                md.append(f"| {r['label']} | {c} | {dname} | "
                          + " | ".join(_ci(t[rule]) for rule in RULES) + " |")
    return md


def failures_table(s: dict[str, Any]) -> list[str]:
    md = ["| reading | controller | rate | unstable | what failed first |", "|---|---|---|---|---|"]
    for r in s["readings"]:
        for c in s["controllers"]:
            for rate, by in sorted(s["failures"].get(f"{r['key']}/{c}", {}).items()):
                md.append(f"| {r['label']} | {c} | {float(rate):.0%} | {sum(by.values())} | "
                          f"{failure_cell(by)} |")
    return md


def _classes(s: dict[str, Any], group: str, cls: str) -> tuple[int, int]:
    """(unstable flights whose first failure is ``cls``, all unstable) over every rate."""
    by = s["failures"].get(group, {}).values()
    return sum(d.get(cls, 0) for d in by), sum(sum(d.values()) for d in by)


def discussion(s: dict[str, Any]) -> list[str]:
    """Statements chosen by the readings' numbers."""
    rs = {r["key"]: r for r in s["readings"]}
    th = s["thresholds"]
    out = []
    for k in ("as-read", "onboard"):
        if k not in rs:
            return out
    for c in s["controllers"]:
        roll_a, all_a = _classes(s, f"as-read/{c}", "roll")
        roll_o, all_o = _classes(s, f"onboard/{c}", "roll")
        out.append(f"- **Lateral placement, {c}.** Threshold {_ci(th[f'as-read/{c}'])} with "
                   f"the lateral loop in the Cloud, {_ci(th[f'onboard/{c}'])} onboard; of its "
                   f"unstable flights over all rates, {roll_a} of {all_a} failed first in "
                   f"roll in the Cloud, {roll_o} of {all_o} onboard.")
    order = {k: s["claims"][k][CLAIM_RULE]["reading"]["ordering"]["reproduces"] for k in rs}
    word = {True: "holds", False: "does not hold", None: "is undecided (neither fails)"}
    out.append("- **The paper's ordering** (the integrated scheme outlasts LQG hold-input) "
               f"{word[order['as-read']]} as read and {word[order['onboard']]} with the "
               "lateral loop onboard" + (": the placement changes it."
                                         if order["as-read"] != order["onboard"]
                                         else ": the placement does not change it."))
    score = {k: sum(bool(v["reproduces"]) for v in s["claims"][k][CLAIM_RULE]["reading"].values())
             for k in rs if k != "recommended"}
    best = max(score.values())
    top = [rs[k]["label"] for k, v in score.items() if v == best]
    out.append(f"- **Which reading the paper most plausibly used.** Claims reproduced (of "
               f"{len(CLAIMS)}, cloudwing's definition): "
               + ", ".join(f"{rs[k]['label']} {v}" for k, v in score.items())
               + f". The most: {', '.join(top)}"
               + (" (a tie: the claims do not single one out)." if len(top) > 1 else "."))
    here, there = score.get("onboard", 0), score.get("as-read", 0)
    roll, unstable = _classes(s, "as-read/lqg-hold", "roll")
    out.append("- **Which placement the paper's figures most plausibly used:** "
               + ("the lateral loop out of the loss (onboard)" if here > there else
                  "the lateral loop in the Cloud" if there > here else "neither more than the "
                  "other by the claims")
               + f". With it in the Cloud {roll} of the {unstable} unstable LQG hold-input "
               "flights fail first in roll, a failure the paper's altitude figures never show; "
               f"onboard it reproduces {here} of the claims, in the Cloud {there}.")
    for k in ("eq13", "no-density"):
        if k in rs:
            out.append(f"- **{rs[k]['label']}** ({rs[k]['what']}): "
                       + ", ".join(f"{c} {_ci(th[f'{k}/{c}'])} (as read "
                                   f"{_ci(th[f'as-read/{c}'])})" for c in s["controllers"])
                       + ".")
    took = s["seeds_to_separate"]
    sep = [f"{rs[k]['label']} (from {n} seeds on)" for k, n in took.items() if n is not None]
    out.append(f"- **Seeds.** The 95 % intervals of the mpc and lqg-hold thresholds, with "
               f"the first 5, 10, ... {s['seeds']} seeds: they separate under "
               + (", ".join(sep) if sep else "no reading")
               + ("; under " + ", ".join(rs[k]["label"] for k, n in took.items() if n is None)
                  + f" they still overlap with all {s['seeds']}." if None in took.values()
                  else "."))
    if "recommended" in rs:
        mc = "/".join(str(row["unstable"]) for row in s["tables"]["recommended/mc"])
        out.append(f"- **recommended.toml**: mpc {_ci(th['recommended/mpc'])}, lqg-hold "
                   f"{_ci(th['recommended/lqg-hold'])}; Monte Carlo {mc} of {s['runs']} "
                   "(as read: " + "/".join(str(row["unstable"])
                                           for row in s["tables"]["as-read/mc"]) + ").")
    return out


def markdown(s: dict[str, Any], figures: str) -> list[str]:
    """The section of ``docs/results.md`` (figures under ``figures``, e.g. 'figures/')."""
    rates = s["rates"]
    return [
        "## The paper's claims under each reading", "",
        f"Per reading: {', '.join(s['controllers'])} at rates {rates[0]:.2f}..{rates[-1]:.2f}, "
        f"{s['seeds']} seeds each, and {s['runs']} Monte Carlo runs ({MC_CONTROLLER}) at "
        + "/".join(f"{r:.0%}" for r in s["mc_rates"]) + ". Every claim is judged under both "
        "stability definitions (*reading*: cloudwing's `[stability]`; *strict*: |θ|, |φ| < "
        "45°, airspeed 8–35 m/s, no final-window rule) and, where it rests on a threshold, "
        "under the three threshold rules (the first rate with any unstable seed, with >= 10 % "
        f"of them (cloudwing's, {s['claim_rule']}), with a majority); "
        "the Monte Carlo claim holds if at every rate the paper's count and ours could come "
        "from one rate (Fisher's exact test, p >= 0.05).", "",
        *claims_table(s), "",
        "Thresholds (cloudwing's definition, 95 % bootstrap intervals) and Monte Carlo counts:",
        "", *threshold_table(s), "", f"![readings]({figures}readings.png)", "",
        "Thresholds under both definitions and the three threshold rules:", "",
        *definitions_table(s), "",
        "What failed first in each unstable flight:", "", *failures_table(s), "",
        f"![failures per reading]({figures}readings_failures.png)", "",
        *discussion(s), ""]
