"""``cloudwing campaign fig2|fig3|fig4|sensitivity|beyond|all``: the paper's figures and more.

Each campaign builds its flight list, runs it with :class:`deploy.campaign.Runner`
(resumable), then writes into ``<out>/<campaign>/``: ``flights.jsonl`` and
``flights.csv`` (every flight), ``summary.json``, ``summary.md`` and PNG figures.
``all`` runs the five and regenerates ``docs/results.md`` with its figures.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import CloudwingError
from common.scenario import CONTROLLERS
from deploy.campaign import (
    THRESHOLD_FRACTION,
    TRAJ_EVERY,
    FlightSpec,
    Runner,
    by_rate,
    parse_rates,
    threshold,
    write_csv,
)

PAPER = {"fig2_lqg_hold_unstable_from": 0.30, "fig2_mpc_stable_to": 0.65,
         "fig4_unstable_of_100": {0.45: 0, 0.50: 2, 0.55: 15, 0.60: 35}}
READINGS = {"lqg-hold": "LQG behind the outer loop, hold-input",
            "lqg-zero": "LQG behind the outer loop, zero-input",
            "lqg-servo-hold": "LQG servo on altitude, hold-input",
            "lqg-servo-zero": "LQG servo on altitude, zero-input",
            "mpc": "integrated scheme (KFLN + PID + MPC + buffers)"}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rate(r: dict[str, Any]) -> float:
    return max(r["sensor_loss"], r["actuator_loss"])


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def _finish(out: Path, name: str, rows: list[dict[str, Any]], summary: dict[str, Any],
            md: list[str], wall: float) -> dict[str, Any]:
    from deploy.campaign import load_meta

    write_csv(rows, out / "flights.csv")
    meta = load_meta(out / "flights.jsonl")
    summary["wall_s"] = wall
    summary["compute_wall_s"] = meta.get("compute_wall_s", wall)
    summary["workers"] = meta.get("workers")
    summary["flights"] = len(rows)
    md.insert(1, "")
    md.insert(2, f"{len(rows)} flights, computed in {summary['compute_wall_s']:.0f} s of wall "
              f"time ({summary['workers']} workers).")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text("\n".join(md) + "\n")
    print(f"[{name}] {len(rows)} flights in {wall:.0f} s -> {out}/ (summary.md, flights.csv, "
          f"figures)")
    return summary


def _rate_table(rows: list[dict[str, Any]], groups: list[str]) -> tuple[dict, list[str]]:
    tables = {g: by_rate(rows, g, _rate) for g in groups}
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
    return tables, md


# ------------------------------------------------------------------------ fig2
def fig2(args: argparse.Namespace, runner: Runner, out: Path) -> dict[str, Any]:
    rates = parse_rates(args.rates)
    ctrls = args.controllers
    specs = [FlightSpec("fig2", c, c, r, r, s, duration_s=args.duration_s)
             for c in ctrls for r in rates for s in range(args.seeds)]
    t0 = time.perf_counter()
    rows = runner.execute("fig2", specs, out / "flights.jsonl")
    tables, md_rates = _rate_table(rows, ctrls)
    th = {c: threshold(tables[c]) for c in ctrls}
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    for c in ctrls:
        t = tables[c]
        x = [r["rate"] for r in t]
        f = [r["unstable_fraction"] for r in t]
        err = [[fi - r["ci_low"] for fi, r in zip(f, t, strict=True)],
               [r["ci_high"] - fi for fi, r in zip(f, t, strict=True)]]
        ax[0].errorbar(x, f, yerr=err, marker="o", ms=3, capsize=2, label=c)
        ax[1].plot(x, [r["rmse_median_stable_m"] or np.nan for r in t], marker="o", ms=3,
                   label=c)
    ax[0].axhline(THRESHOLD_FRACTION, color="k", ls=":", lw=1)
    ax[0].set(xlabel="dropout rate (both channels)", ylabel="unstable fraction of seeds",
              title=f"Fig. 2: stability vs dropout ({args.seeds} seeds, 95 % CI)")
    ax[1].set(xlabel="dropout rate (both channels)", ylabel="altitude RMSE [m]",
              title="median RMSE of the stable flights")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    figs = [_save(fig, out / "fig2.png")]
    md = ["# Fig. 2: stability threshold against dropout rate", "",
          f"Bernoulli loss at the same rate on the sensor and the control channel; "
          f"{args.seeds} seeds per point; {args.duration_s or 60:g} s flights. Threshold: "
          f"{th[ctrls[0]]['definition']}. Error bars in the figure: 95 % Clopper-Pearson "
          "intervals of each unstable fraction.", "",
          "| controller | reading | threshold | 95 % interval |", "|---|---|---|---|"]
    for c in ctrls:
        t = th[c]
        md.append(f"| {c} | {READINGS.get(c, c)} | {_fmt_rate(t['threshold'])} | "
                  f"{_fmt_rate(t['ci_low'])} .. {_fmt_rate(t['ci_high'])} |")
    md += ["", "Unstable seeds and median altitude RMSE of the stable ones:", "", *md_rates,
           "", "![fig2](fig2.png)"]
    summary = {"rates": rates, "seeds": args.seeds, "controllers": ctrls, "thresholds": th,
               "tables": tables, "figures": [str(f) for f in figs]}
    return _finish(out, "fig2", rows, summary, md, time.perf_counter() - t0)


def _fmt_rate(r: float | None) -> str:
    return "none in range" if r is None else f"{r:.0%}"


# ------------------------------------------------------------------------ fig3
def fig3(args: argparse.Namespace, runner: Runner, out: Path) -> dict[str, Any]:
    rates = parse_rates(args.rates)
    ctrls = args.controllers
    specs = [FlightSpec("fig3", c, c, r, r, args.seed, keep_trajectory=True,
                        duration_s=args.duration_s) for r in rates for c in ctrls]
    t0 = time.perf_counter()
    rows = runner.execute("fig3", specs, out / "flights.jsonl")
    plt = _plt()
    fig, axes = plt.subplots(len(rates), 1, figsize=(10, 3.6 * len(rates)), squeeze=False)
    Ts = 0.02 * TRAJ_EVERY
    md = ["# Fig. 3: altitude tracking under packet dropouts", "",
          f"seed {args.seed}; Bernoulli loss on both channels.", "",
          "| rate | controller | RMSE [m] | stable |", "|---|---|---|---|"]
    for ax, rate in zip(axes[:, 0], rates, strict=True):
        ref = None
        for r in rows:
            if _rate(r) != rate:
                continue
            t = np.arange(len(r["h_m"])) * Ts
            ax.plot(t, r["h_m"], lw=1, label=f"{r['controller']} (RMSE "
                    f"{r['rmse_altitude_m']:.2f} m{'' if r['stable'] else ', unstable'})")
            ref = (t, r["h_ref_m"])
            md.append(f"| {rate:.0%} | {r['controller']} | {r['rmse_altitude_m']:.2f} | "
                      f"{r['stable']} |")
        if ref is not None:
            ax.plot(*ref, "k--", lw=1, label="reference")
        ax.set(xlabel="time [s]", ylabel="altitude [m]", title=f"{rate:.0%} dropout")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    figs = [_save(fig, out / "fig3.png")]
    md += ["", "![fig3](fig3.png)"]
    return _finish(out, "fig3", rows, {"rates": rates, "figures": [str(f) for f in figs]}, md,
                   time.perf_counter() - t0)


# ------------------------------------------------------------------------ fig4
def fig4(args: argparse.Namespace, runner: Runner, out: Path) -> dict[str, Any]:
    rates = parse_rates(args.rates)
    ctrls = args.controllers
    specs = [FlightSpec("fig4", c, c, r, r, s, monte_carlo=True, keep_trajectory=True,
                        duration_s=args.duration_s)
             for c in ctrls for r in rates for s in range(args.runs)]
    t0 = time.perf_counter()
    rows = runner.execute("fig4", specs, out / "flights.jsonl")
    tables = {c: by_rate(rows, c, _rate) for c in ctrls}
    plt = _plt()
    fig = plt.figure(figsize=(12, 8))
    top = fig.add_subplot(2, 1, 1)
    bl, br = fig.add_subplot(2, 2, 3), fig.add_subplot(2, 2, 4)
    Ts = 0.02 * TRAJ_EVERY
    c0 = ctrls[0]
    for rate in rates:
        hs = [r["h_m"] for r in rows if r["group"] == c0 and _rate(r) == rate and r["stable"]]
        n = min((len(h) for h in hs), default=0)
        if n:
            top.plot(np.arange(n) * Ts, np.mean([h[:n] for h in hs], axis=0), lw=1,
                     label=f"{rate:.0%} ({len(hs)} stable runs)")
            ref = next(r["h_ref_m"] for r in rows if r["group"] == c0 and _rate(r) == rate)
    if rows:
        top.plot(np.arange(len(ref)) * Ts, ref, "k--", lw=1, label="reference")
    top.set(xlabel="time [s]", ylabel="altitude [m]",
            title=f"Fig. 4: mean trajectory of the stable Monte Carlo runs ({c0})")
    top.legend(fontsize=8)
    top.grid(alpha=0.3)
    width = 0.8 / len(ctrls)
    for i, c in enumerate(ctrls):
        t = tables[c]
        x = np.arange(len(t)) + i * width
        bl.bar(x, [r["rmse_mean_stable_m"] or 0 for r in t], width,
               yerr=[r["rmse_std_stable_m"] or 0 for r in t], label=c, capsize=2)
        br.bar(x, [r["unstable"] for r in t], width, label=f"{c} (cloudwing)")
    paper = [PAPER["fig4_unstable_of_100"].get(round(r, 2)) for r in rates]
    if args.runs == 100:
        br.plot(np.arange(len(rates)), [p if p is not None else np.nan for p in paper], "r*",
                ms=12, label="paper")
    for a in (bl, br):
        a.set_xticks(np.arange(len(rates)) + width * (len(ctrls) - 1) / 2,
                     [f"{r:.0%}" for r in rates])
        a.legend(fontsize=8)
        a.grid(alpha=0.3, axis="y")
    bl.set(ylabel="altitude RMSE [m] (stable runs)", title="RMSE, mean +- std")
    br.set(ylabel=f"unstable runs of {args.runs}", title="instabilities")
    figs = [_save(fig, out / "fig4.png")]
    md = ["# Fig. 4: Monte Carlo", "",
          f"{args.runs} runs per rate; mass and inertia uniform +-15 %, initial altitude and "
          "pitch uniform +-5 % of their trim values, drawn from each run's seed; Bernoulli "
          "loss on both channels.", "",
          "| rate | " + " | ".join(f"{c} unstable / RMSE mean +- std [m]" for c in ctrls)
          + " | paper (mpc) |", "|---|" + "---|" * (len(ctrls) + 1)]
    for j, rate in enumerate(rates):
        cells = []
        for c in ctrls:
            r = tables[c][j]
            m, sd = r["rmse_mean_stable_m"], r["rmse_std_stable_m"]
            cells.append(f"{r['unstable']}/{r['n']} / "
                         + (f"{m:.2f} +- {sd:.2f}" if m is not None else "-"))
        p = paper[j]
        md.append(f"| {rate:.0%} | " + " | ".join(cells) + f" | {'' if p is None else p} |")
    md += ["", "![fig4](fig4.png)"]
    summary = {"rates": rates, "runs": args.runs, "tables": tables, "paper": paper,
               "figures": [str(f) for f in figs]}
    return _finish(out, "fig4", rows, summary, md, time.perf_counter() - t0)


# ------------------------------------------------------------------------ variants
def _variants_campaign(name: str, title: str, variants: list[tuple[str, str, dict, str | None,
                                                                    str]],
                       args: argparse.Namespace, runner: Runner, out: Path,
                       rate_pairs: dict[str, list[tuple[float, float]]] | None = None,
                       ) -> dict[str, Any]:
    """variants: (group, controller, overrides, profile, description)."""
    rates = parse_rates(args.rates)
    specs = []
    for group, ctrl, over, profile, _ in variants:
        pairs = (rate_pairs or {}).get(group) or [(r, r) for r in rates]
        for s_loss, a_loss in pairs:
            for seed in range(args.seeds):
                specs.append(FlightSpec(name, group, ctrl, s_loss, a_loss, seed,
                                        tuple(sorted(over.items())), profile,
                                        duration_s=args.duration_s))
    t0 = time.perf_counter()
    rows = runner.execute(name, specs, out / "flights.jsonl")
    groups = [v[0] for v in variants]
    tables = {g: by_rate(rows, g, _rate) for g in groups}
    th = {g: threshold(tables[g]) for g in groups}
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 5))
    for g in groups:
        t = tables[g]
        ax.plot([r["rate"] for r in t], [r["unstable_fraction"] for r in t], marker="o", ms=3,
                label=g)
    ax.set(xlabel="dropout rate", ylabel="unstable fraction of seeds", title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    figs = [_save(fig, out / f"{name}.png")]
    md = [f"# {title}", "", f"{args.seeds} seeds per point, {args.duration_s or 60:g} s "
          f"flights; 'rate' is the larger of the two channels' loss rates.", "",
          "| variant | controller | what | threshold | unstable at each rate | median RMSE "
          "(stable) [m] |", "|---|---|---|---|---|---|"]
    for group, ctrl, _, _, desc in variants:
        t = tables[group]
        cells = ", ".join(f"{r['rate']:.2f}: {r['unstable']}/{r['n']}" for r in t)
        rm = ", ".join("-" if r["rmse_median_stable_m"] is None
                       else f"{r['rmse_median_stable_m']:.2f}" for r in t)
        md.append(f"| {group} | {ctrl} | {desc} | {_fmt_rate(th[group]['threshold'])} | "
                  f"{cells} | {rm} |")
    md += ["", f"![{name}]({name}.png)"]
    summary = {"rates": rates, "seeds": args.seeds, "variants": groups, "tables": tables,
               "thresholds": th, "figures": [str(f) for f in figs]}
    return _finish(out, name, rows, summary, md, time.perf_counter() - t0)


def sensitivity(args: argparse.Namespace, runner: Runner, out: Path) -> dict[str, Any]:
    v: list[tuple[str, str, dict, str | None, str]] = []
    for ctrl in ("mpc", "lqg-hold"):
        for lim in (10.0, 15.0, 20.0, "none"):
            v.append((f"{ctrl} theta_ref +-{lim}" if lim != "none" else f"{ctrl} theta_ref "
                      "unlimited", ctrl, {"outer.altitude.output_limit_deg": lim}, None,
                      "theta_ref limit (paper reading: +-20 deg)"))
        v.append((f"{ctrl} gains deg/m", ctrl, {"outer.altitude.gain_units": "deg_per_m"}, None,
                  "K_P = 0.3, K_I = 0.001 read as deg/m"))
    v.append(("mpc no du constraint", "mpc", {"mpc.du_constraint": False}, None,
              "rate constraint on moves off"))
    v.append(("mpc no D term", "mpc", {"mpc.disturbance_term": False}, None,
              "disturbance term of eq. (7)-(8) off"))
    return _variants_campaign("sensitivity", "Sensitivity to the readings of the paper", v,
                              args, runner, out)


def _ge_profile(dir_: Path, loss: float, burst: float) -> str:
    """A Gilbert-Elliott profile with this mean loss and mean burst (1-h = 1, 1-k = 0)."""
    r = 1.0 / burst
    p = loss * r / (1.0 - loss)
    if p > 1.0:
        raise CloudwingError(f"no Gilbert-Elliott chain has loss {loss} with mean burst {burst}")
    dir_.mkdir(parents=True, exist_ok=True)
    path = dir_ / f"ge_loss{loss:.2f}_burst{burst:g}.toml"
    ch = (f'model = "gilbert_elliott"\np = {p!r}\nr = {r!r}\none_minus_h = 1.0\n'
          "one_minus_k = 0.0\n")
    path.write_text(f'name = "ge loss {loss:.2f} burst {burst:g}"\n\n[sensor.loss]\n{ch}\n'
                    f"[control.loss]\n{ch}")
    return str(path.resolve())


def beyond(args: argparse.Namespace, runner: Runner, out: Path) -> dict[str, Any]:
    rates = parse_rates(args.rates)
    v: list[tuple[str, str, dict, str | None, str]] = []
    for nc in (1, 3, 5, 10):
        v.append((f"mpc Nc={nc}", "mpc", {"mpc.Nc": nc}, None,
                  "control horizon (Nc = 1: the buffer plays hold-input)"))
    pairs: dict[str, list[tuple[float, float]]] = {}
    for ctrl in ("mpc", "lqg-hold"):
        for which in ("sensor", "actuator"):
            g = f"{ctrl} {which} loss only"
            v.append((g, ctrl, {}, None, f"loss on the {which} channel only"))
            pairs[g] = [(r, 0.0) if which == "sensor" else (0.0, r) for r in rates]
    prof_dir = out / "profiles"
    for ctrl in ("mpc", "lqg-hold"):
        for burst in (1.0, 3.0, 6.0):
            for loss in (0.3, 0.45):
                g = f"{ctrl} GE burst {burst:g} loss {loss:.2f}"
                v.append((g, ctrl, {}, _ge_profile(prof_dir, loss, burst),
                          f"Gilbert-Elliott, mean loss {loss:.0%}, mean burst {burst:g} ticks"))
                pairs[g] = [(loss, loss)]
    for ack in (0.1, 0.3):
        for sync in (False, True):
            g = f"mpc ack loss {ack:.1f}" + (" + Ba report" if sync else "")
            v.append((g, "mpc", {"network.ack_loss_rate": ack,
                                 "network.bc_sync_from_sensor": sync}, None,
                      f"{ack:.0%} ACK loss; Bc " + ("re-synchronised from the (packet, index) "
                                                    "Ba reports in each sensor packet"
                                                    if sync else "on ACKs alone")))
    return _variants_campaign("beyond", "Beyond the paper", v, args, runner, out, pairs)


# ------------------------------------------------------------------------ all
DEFAULTS = {
    "fig2": {"rates": "0:0.8:0.05", "seeds": 20, "controllers": list(CONTROLLERS)},
    "fig3": {"rates": "0.45,0.65", "controllers": ["mpc", "lqg-hold", "lqg-servo-hold"],
             "seed": 0},
    "fig4": {"rates": "0.45,0.5,0.55,0.6,0.65", "runs": 100, "controllers": ["mpc"]},
    "sensitivity": {"rates": "0,0.3,0.45,0.55,0.65,0.75", "seeds": 10},
    "beyond": {"rates": "0.3,0.45,0.55,0.65,0.75", "seeds": 10},
}
RUNNERS = {"fig2": fig2, "fig3": fig3, "fig4": fig4, "sensitivity": sensitivity,
           "beyond": beyond}


def run(args: argparse.Namespace) -> int:
    import os

    for flag in ("seeds", "runs", "workers"):
        v = getattr(args, flag, None)
        if v is not None and v < 1:
            raise CloudwingError(f"--{flag} must be >= 1, got {v}")
    if args.duration_s is not None and not args.duration_s > 0:
        raise CloudwingError(f"--duration-s must be > 0, got {args.duration_s}")
    runner = Runner(workers=args.workers or os.cpu_count() or 1, dask=args.dask,
                    over_zenoh=args.over_zenoh, work_dir=Path(args.out) / "work")
    if args.name == "all":
        return run_all(args, runner)
    d = DEFAULTS[args.name]
    for k, v in d.items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)
    bad = [c for c in (args.controllers or []) if c not in CONTROLLERS]
    if bad:
        raise CloudwingError(f"--controllers: unknown {bad}; known {list(CONTROLLERS)}")
    out = Path(args.out) / args.name
    out.mkdir(parents=True, exist_ok=True)
    RUNNERS[args.name](args, runner, out)
    return 0


def run_all(args: argparse.Namespace, runner: Runner) -> int:
    """Every campaign with its defaults; --seeds, --runs, --controllers and --duration-s
    given on the command line apply to each campaign that has them."""
    if args.rates is not None:
        raise CloudwingError("--rates is set per campaign; `campaign all` uses each one's "
                             "default rates")
    results: dict[str, Any] = {}
    walls: dict[str, float] = {}      # the wall time computing each campaign's flights took
    for name in ("fig2", "fig4", "fig3", "sensitivity", "beyond"):
        ns = argparse.Namespace(**vars(args))
        for k, v in DEFAULTS[name].items():
            if getattr(args, k, None) is None or k == "rates":
                setattr(ns, k, v)
        out = Path(args.out) / name
        out.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        results[name] = RUNNERS[name](ns, runner, out)
        walls[name] = results[name].get("compute_wall_s", time.perf_counter() - t)
    write_results_md(Path(args.out), results, walls, sum(walls.values()), args)
    return 0


def write_results_md(root: Path, results: dict[str, Any], walls: dict[str, float],
                     total: float, args: argparse.Namespace) -> None:
    docs = Path(args.results_dir)
    figdir = docs / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    for name in results:
        for f in results[name].get("figures", []):
            shutil.copy(f, figdir / Path(f).name)
    from deploy.results_text import results_markdown

    text = results_markdown(root, results, walls, total, machine(), args)
    (docs / "results.md").write_text(text)
    print(f"wrote {docs / 'results.md'} and {figdir}/ ({total:.0f} s in all)")


def machine() -> dict[str, str]:
    import os

    return {"python": platform.python_version(), "platform": platform.platform(),
            "cpus": str(os.cpu_count()), "date": datetime.now().strftime("%Y-%m-%d %H:%M")}
