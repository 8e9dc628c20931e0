"""The paper's campaigns as data: Fig. 2, 3 and 4 of Gu et al., its readings, and beyond.

A campaign is its :class:`CampaignSettings` (the command-line options after the
defaults); :func:`specs` turns them into the flights to fly and :func:`summarise` turns
the flown rows into the summary every figure and text is drawn from.  The
``sensitivity`` and ``beyond`` campaigns are tuples of :class:`Variant`: the same objects
name the flights' groups, the figure lines, the table rows and the discussion of
``docs/results.md``, so nothing downstream re-parses a group name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from cloudwing.common.errors import CloudwingError
from cloudwing.common.metrics import judge
from cloudwing.common.scenario import CONTROLLERS, Scenario
from cloudwing.deploy.experiments.engine import (
    FlightSpec,
    by_rate,
    threshold,
    trajectory_step_s,
)

SCENARIO = "paper"                  # the scenario every campaign flies (its file's name)
NAMES = ("fig2", "fig3", "fig4", "sensitivity", "beyond", "readings")
# the order `all` runs them
ORDER_ALL = ("fig2", "fig4", "fig3", "sensitivity", "beyond", "readings")


# ------------------------------------------------------------------------ the paper
@dataclass(frozen=True)
class PaperClaims:
    """What Gu et al. report (Sec. IV), for the text and figures to compare with."""
    lqg_hold_unstable_from: float = 0.30          # Fig. 2: LQG, hold-input
    mpc_stable_to: float = 0.65                   # Fig. 2: the integrated scheme
    fig4_runs: int = 100                          # Fig. 4: Monte Carlo runs per rate
    fig4_unstable: tuple[tuple[float, int], ...] = ((0.45, 0), (0.50, 2), (0.55, 15),
                                                    (0.60, 35))

    def fig4_unstable_at(self, rate: float) -> int | None:
        return dict(self.fig4_unstable).get(round(rate, 2))


PAPER = PaperClaims()


@dataclass(frozen=True)
class Reading:
    """How a controller reads the paper's comparison: its row in Fig. 2's tables."""
    controller: str
    label: str
    strategy: str          # "integrated" | "hold" | "zero": what it does with lost packets
    in_paper: bool = False  # the paper's own Fig. 2 has this line


READINGS = {r.controller: r for r in (
    Reading("lqg-hold", "LQG behind the outer loop, hold-input", "hold", in_paper=True),
    Reading("lqg-zero", "LQG behind the outer loop, zero-input", "zero"),
    Reading("lqg-servo-hold", "LQG servo on altitude, hold-input", "hold"),
    Reading("lqg-servo-zero", "LQG servo on altitude, zero-input", "zero"),
    Reading("mpc", "integrated scheme (KFLN + PID + MPC + buffers)", "integrated",
            in_paper=True),
)}


def reading(controller: str) -> Reading:
    return READINGS.get(controller, Reading(controller, controller, "hold"))


# ------------------------------------------------------------------------ variants
KINDS = ("theta_ref_limit", "gain_units", "du_constraint", "disturbance_term",
         "control_horizon", "channel", "burst", "ack_loss")
CHANNELS = ("both", "sensor", "actuator")


@dataclass(frozen=True)
class Burst:
    """A Gilbert-Elliott loss on both channels with this mean loss and mean burst."""
    loss: float
    mean_ticks: float

    def write_profile(self, dir_: Path) -> str:
        """The netem profile file (1-h = 1, 1-k = 0); its absolute path."""
        r = 1.0 / self.mean_ticks
        p = self.loss * r / (1.0 - self.loss)
        if p > 1.0:
            raise CloudwingError(f"no Gilbert-Elliott chain has loss {self.loss} with mean "
                                 f"burst {self.mean_ticks}")
        dir_.mkdir(parents=True, exist_ok=True)
        path = dir_ / f"ge_loss{self.loss:.2f}_burst{self.mean_ticks:g}.toml"
        ch = (f'model = "gilbert_elliott"\np = {p!r}\nr = {r!r}\none_minus_h = 1.0\n'
              "one_minus_k = 0.0\n")
        path.write_text(f'name = "ge loss {self.loss:.2f} burst {self.mean_ticks:g}"\n\n'
                        f"[sensor.loss]\n{ch}\n[control.loss]\n{ch}")
        return str(path.resolve())


@dataclass(frozen=True)
class Variant:
    """One line of a variants figure, one row of its table, one name in its discussion."""
    key: str               # its flights' group (part of every flight key: renaming re-flies)
    controller: str
    what: str              # the sentence of its table row
    label: str             # how the discussion names it among the variants of its kind
    kind: str              # what it changes (one of KINDS): the discussion finds it by this
    level: Any = None      # the value it gives what it changes
    overrides: tuple[tuple[str, Any], ...] = ()   # dotted scenario keys, sorted
    channels: str = "both"  # which channels lose packets at the campaign's rates
    burst: Burst | None = None   # instead of those rates, this Gilbert-Elliott loss
    reference: bool = False  # flies the scenario as it is: the others compare with it

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise CloudwingError(f"variant {self.key!r}: kind {self.kind!r} is not one of "
                                 f"{KINDS}")
        if self.channels not in CHANNELS:
            raise CloudwingError(f"variant {self.key!r}: channels {self.channels!r} is not "
                                 f"one of {CHANNELS}")
        if self.controller not in CONTROLLERS:
            raise CloudwingError(f"variant {self.key!r}: controller {self.controller!r} is "
                                 f"not one of {CONTROLLERS}")

    def rate_pairs(self, rates: tuple[float, ...]) -> list[tuple[float, float]]:
        """(sensor, actuator) loss rates it is flown at."""
        if self.burst is not None:
            return [(self.burst.loss, self.burst.loss)]
        return [(0.0 if self.channels == "actuator" else r,
                 0.0 if self.channels == "sensor" else r) for r in rates]


@dataclass(frozen=True)
class VariantCampaign:
    name: str
    title: str
    variants: tuple[Variant, ...]

    def find(self, kind: str, controller: str | None = None, **match: Any) -> list[Variant]:
        """Its variants of this kind (and controller, and field values), in order."""
        return [v for v in self.variants if v.kind == kind
                and (controller is None or v.controller == controller)
                and all(getattr(v, k) == x for k, x in match.items())]

    def first(self, kind: str, controller: str | None = None, **match: Any
              ) -> Variant | None:
        found = self.find(kind, controller, **match)
        return found[0] if found else None


def _over(**dotted: Any) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted((k.replace("__", "."), v) for k, v in dotted.items()))


def sensitivity_campaign(sc: Scenario) -> VariantCampaign:
    """The readings of the paper, varied one at a time about the scenario's."""
    pid = sc.outer.altitude
    v: list[Variant] = []
    for ctrl in ("mpc", "lqg-hold"):
        for lim in (10.0, 15.0, 20.0, None):
            name = f"+-{lim}" if lim is not None else "unlimited"
            v.append(Variant(
                f"{ctrl} theta_ref {name}", ctrl,
                f"theta_ref limit (paper reading: +-{pid.output_limit_deg:g} deg)", name,
                "theta_ref_limit", lim,
                _over(outer__altitude__output_limit_deg="none" if lim is None else lim),
                reference=lim == pid.output_limit_deg))
        v.append(Variant(f"{ctrl} gains deg/m", ctrl,
                         f"K_P = {pid.kp:g}, K_I = {pid.ki:g} read as deg/m", "gains deg/m",
                         "gain_units", "deg_per_m", _over(outer__altitude__gain_units="deg_per_m")))
    v.append(Variant("mpc no du constraint", "mpc", "rate constraint on moves off",
                     "no du constraint", "du_constraint", False, _over(mpc__du_constraint=False)))
    v.append(Variant("mpc no D term", "mpc", "disturbance term of eq. (7)-(8) off", "no D term",
                     "disturbance_term", False, _over(mpc__disturbance_term=False)))
    return VariantCampaign("sensitivity", "Sensitivity to the readings of the paper", tuple(v))


def beyond_campaign(sc: Scenario) -> VariantCampaign:
    """What the paper does not try: longer control horizons, one lossy channel, bursts,
    lost ACKs."""
    v = [Variant(f"mpc Nc={nc}", "mpc", "control horizon (Nc = 1: the buffer plays "
                 "hold-input)", f"Nc={nc}", "control_horizon", nc, _over(mpc__Nc=nc))
         for nc in (1, 3, 5, 10)]
    for ctrl in ("mpc", "lqg-hold"):
        for which in ("sensor", "actuator"):
            v.append(Variant(f"{ctrl} {which} loss only", ctrl,
                             f"loss on the {which} channel only", f"{which}-only", "channel",
                             which, channels=which))
    for ctrl in ("mpc", "lqg-hold"):
        for mean in (1.0, 3.0, 6.0):
            for loss in (0.3, 0.45):
                v.append(Variant(f"{ctrl} GE burst {mean:g} loss {loss:.2f}", ctrl,
                                 f"Gilbert-Elliott, mean loss {loss:.0%}, mean burst {mean:g} "
                                 "ticks", f"burst {mean:g}", "burst", mean,
                                 burst=Burst(loss, mean)))
    for ack in (0.1, 0.3):
        for sync in (False, True):
            label = f"ack loss {ack:.1f}" + (" + Ba report" if sync else "")
            v.append(Variant(
                f"mpc {label}", "mpc",
                f"{ack:.0%} ACK loss; Bc " + ("re-synchronised from the (packet, index) Ba "
                                             "reports in each sensor packet" if sync
                                             else "on ACKs alone"),
                label, "ack_loss", (ack, sync),
                _over(network__ack_loss_rate=ack, network__bc_sync_from_sensor=sync)))
    return VariantCampaign("beyond", "Beyond the paper", tuple(v))


VARIANT_CAMPAIGNS: dict[str, Callable[[Scenario], VariantCampaign]] = {
    "sensitivity": sensitivity_campaign, "beyond": beyond_campaign}


# ------------------------------------------------------------------------ settings
DEFAULTS: dict[str, dict[str, Any]] = {
    "fig2": {"rates": "0:0.8:0.05", "seeds": 20, "controllers": list(CONTROLLERS)},
    "fig3": {"rates": "0.45,0.65", "controllers": ["mpc", "lqg-hold", "lqg-servo-hold"],
             "seed": 0},
    "fig4": {"rates": "0.45,0.5,0.55,0.6,0.65", "runs": 100, "controllers": ["mpc"]},
    "sensitivity": {"rates": "0,0.3,0.45,0.55,0.65,0.75", "seeds": 10},
    "beyond": {"rates": "0.3,0.45,0.55,0.65,0.75", "seeds": 10},
    # issue #14: per reading, Fig. 2's two controllers at these rates and Fig. 4's runs
    "readings": {"rates": "0.2:0.8:0.05", "seeds": 20, "runs": 100},
}


@dataclass(frozen=True)
class CampaignSettings:
    """What one campaign flies: its options after the defaults (DEFAULTS)."""
    name: str
    rates: tuple[float, ...]
    seeds: int = 1                    # fig2, sensitivity, beyond: seeds 0..seeds-1 per point
    runs: int = 1                     # fig4: Monte Carlo runs (seeds 0..runs-1) per rate
    seed: int = 0                     # fig3: the one seed flown
    controllers: tuple[str, ...] = ()  # fig2, fig3, fig4
    duration_s: float | None = None   # None: the scenario's
    scenario: str = SCENARIO

    def __post_init__(self) -> None:
        if self.name not in NAMES:
            raise CloudwingError(f"unknown campaign {self.name!r}; known {NAMES}")
        bad = [c for c in self.controllers if c not in CONTROLLERS]
        if bad:
            raise CloudwingError(f"--controllers: unknown {bad}; known {list(CONTROLLERS)}")


def rate_of(row: dict[str, Any]) -> float:
    """A flight's dropout rate: the larger of its two channels' loss rates."""
    return max(row["sensor_loss"], row["actuator_loss"])


# ------------------------------------------------------------------------ flights
def specs(cs: CampaignSettings, sc: Scenario, out: Path) -> list[FlightSpec]:
    """The flights of a campaign (``out`` receives the netem profiles it needs)."""
    d, c = cs.duration_s, cs.controllers
    if cs.name == "fig2":
        return [FlightSpec("fig2", k, k, r, r, s, duration_s=d, scenario=cs.scenario)
                for k in c for r in cs.rates for s in range(cs.seeds)]
    if cs.name == "fig3":
        return [FlightSpec("fig3", k, k, r, r, cs.seed, keep_trajectory=True, duration_s=d,
                           scenario=cs.scenario) for r in cs.rates for k in c]
    if cs.name == "fig4":
        return [FlightSpec("fig4", k, k, r, r, s, monte_carlo=True, keep_trajectory=True,
                           duration_s=d, scenario=cs.scenario)
                for k in c for r in cs.rates for s in range(cs.runs)]
    return variant_specs(VARIANT_CAMPAIGNS[cs.name](sc), cs, out / "profiles")


def variant_specs(camp: VariantCampaign, cs: CampaignSettings, profile_dir: Path
                  ) -> list[FlightSpec]:
    out = []
    for v in camp.variants:
        profile = v.burst.write_profile(profile_dir) if v.burst is not None else None
        for s_loss, a_loss in v.rate_pairs(cs.rates):
            out += [FlightSpec(camp.name, v.key, v.controller, s_loss, a_loss, seed,
                               v.overrides, profile, duration_s=cs.duration_s,
                               scenario=cs.scenario) for seed in range(cs.seeds)]
    return out


# ------------------------------------------------------------------------ definitions
# the rules that turn a rate's unstable seeds into "the threshold" (issue #12): the first
# rate with any unstable seed, with >= 10 % (cloudwing's reading), with a majority
THRESHOLD_RULES = {"first unstable seed": 1e-9, ">= 10 %": 0.10, "majority": 0.5 + 1e-9}


def definitions(sc: Scenario) -> dict[str, dict[str, Any]]:
    """The stability definitions a campaign is judged under: cloudwing's reading (the
    scenario's ``[stability]``) and a stricter second one (|theta|, |phi| < 45 deg, no
    final-window rule, airspeed 8-35 m/s)."""
    st, va = sc.stability, sc.flight.airspeed_mps
    return {
        "reading": {"max_attitude_deg": st.max_attitude_deg,
                    "airspeed_m_s": (st.airspeed_min_factor * va, st.airspeed_max_factor * va),
                    "max_altitude_error_m": st.max_altitude_error_m,
                    "settle_error_m": st.settle_error_m if st.settle_window_s > 0 else None},
        "strict": {"max_attitude_deg": 45.0, "airspeed_m_s": (8.0, 35.0),
                   "max_altitude_error_m": st.max_altitude_error_m, "settle_error_m": None}}


def sensitivity(rows: list[dict[str, Any]], groups: tuple[str, ...] | list[str],
                sc: Scenario) -> dict[str, Any]:
    """Thresholds of every group under every definition and threshold rule, judged again
    from each flight's peaks (no flight is flown again)."""
    out: dict[str, Any] = {}
    for dname, d in definitions(sc).items():
        judged = [{**r, "stable": judge(r, **d)} for r in rows]
        for g in groups:
            table = by_rate(judged, g, rate_of)
            for rule, frac in THRESHOLD_RULES.items():
                t = threshold(table, frac)
                out.setdefault(dname, {}).setdefault(g, {})[rule] = {
                    "threshold": t["threshold"], "ci_low": t["ci_low"],
                    "ci_high": t["ci_high"]}
            out[dname][g]["unstable"] = [row["unstable"] for row in table]
            out[dname][g]["rates"] = [row["rate"] for row in table]
    return out


def short_rate(r: float | None) -> str:
    """A threshold as the tables print it: '65%', or 'none' when no rate reaches it."""
    return "none" if r is None else f"{r:.0%}"


def threshold_cell(t: dict[str, Any]) -> str:
    """'65% [55%, 70%]': a threshold with its 95 % interval, as the tables print it."""
    return (f"{short_rate(t['threshold'])} [{short_rate(t['ci_low'])}, "
            f"{short_rate(t['ci_high'])}]")


def failure_cell(by: dict[str, int]) -> str:
    """'pitch 9, final_window 9': one rate's failure classes, most frequent first."""
    return ", ".join(f"{k} {n}" for k, n in sorted(by.items(), key=lambda x: -x[1]))


def failure_breakdown(rows: list[dict[str, Any]], groups: tuple[str, ...] | list[str]
                      ) -> dict[str, dict[str, dict[str, int]]]:
    """group -> rate -> failure class -> count of unstable flights."""
    out: dict[str, dict[str, dict[str, int]]] = {}
    for r in rows:
        if r["group"] in groups and not r["stable"]:
            cls = r.get("failure_class") or "unknown"
            by = out.setdefault(r["group"], {}).setdefault(f"{rate_of(r):.2f}", {})
            by[cls] = by.get(cls, 0) + 1
    return out


# ------------------------------------------------------------------------ summaries
def summary_base(cs: CampaignSettings, sc: Scenario) -> dict[str, Any]:
    """What every campaign's summary says of how it was flown."""
    return {"rates": list(cs.rates), "scenario": cs.scenario,
            "duration_s": cs.duration_s if cs.duration_s is not None else sc.flight.duration_s,
            "stability": asdict(sc.stability)}


def summarise(cs: CampaignSettings, sc: Scenario, specs_: list[FlightSpec],
              rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The numbers of a flown campaign: what its figure, summary.md and docs/results.md
    show, with the settings it was flown with."""
    base = summary_base(cs, sc)
    if cs.name == "fig2":
        tables = {c: by_rate(rows, c, rate_of) for c in cs.controllers}
        return {**base, "seeds": cs.seeds, "controllers": list(cs.controllers),
                "thresholds": {c: threshold(tables[c]) for c in cs.controllers},
                "tables": tables, "failures": failure_breakdown(rows, cs.controllers),
                "sensitivity": sensitivity(rows, cs.controllers, sc)}
    if cs.name == "fig3":
        tracking = [{"rate": rate, "controller": r["controller"],
                     "rmse_altitude_m": r["rmse_altitude_m"], "stable": r["stable"]}
                    for rate in cs.rates for r in rows if rate_of(r) == rate]
        return {**base, "seed": cs.seed, "controllers": list(cs.controllers),
                "trajectory_step_s": trajectory_step_s(specs_), "tracking": tracking}
    if cs.name == "fig4":
        return {**base, "runs": cs.runs, "controllers": list(cs.controllers),
                "tables": {c: by_rate(rows, c, rate_of) for c in cs.controllers},
                "paper": [PAPER.fig4_unstable_at(r) for r in cs.rates],
                "trajectory_step_s": trajectory_step_s(specs_)}
    camp = VARIANT_CAMPAIGNS[cs.name](sc)
    keys = [v.key for v in camp.variants]
    tables = {k: by_rate(rows, k, rate_of) for k in keys}
    return {**base, "seeds": cs.seeds, "title": camp.title, "variants": keys,
            "tables": tables, "thresholds": {k: threshold(tables[k]) for k in keys}}
