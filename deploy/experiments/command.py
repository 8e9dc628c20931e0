"""``cloudwing campaign fig2|fig3|fig4|sensitivity|beyond|readings|all``: the paper's figures.

Each campaign builds its flight list (:mod:`~deploy.experiments.paper`), flies it with
:class:`~deploy.experiments.engine.Runner` (resumable), then writes into
``<out>/<campaign>/``: ``flights.jsonl`` and ``flights.csv`` (every flight),
``summary.json``, ``summary.md`` and PNG figures.  ``all`` runs the five and regenerates
``<results-dir>/results.md`` with its figures.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from cloudwing.common.errors import CloudwingError
from cloudwing.common.scenario import Scenario, load_scenario
from cloudwing.deploy.experiments import figures, paper, readings, results_text
from cloudwing.deploy.experiments.engine import Runner, load_meta, parse_rates, write_csv


def run(args: argparse.Namespace) -> int:
    """The handler of ``cloudwing campaign``."""
    _check(args)
    runner = Runner(workers=args.workers or os.cpu_count() or 1, dask=args.dask,
                    over_zenoh=args.over_zenoh, work_dir=Path(args.out) / "work")
    if args.name == "all":
        return run_all(args, runner)
    sc = load_scenario(paper.SCENARIO)
    fly(settings(args, args.name), sc, runner, Path(args.out))
    return 0


def _check(args: argparse.Namespace) -> None:
    for flag in ("seeds", "runs", "workers"):
        v = getattr(args, flag, None)
        if v is not None and v < 1:
            raise CloudwingError(f"--{flag} must be >= 1, got {v}")
    if args.name == "readings" and (args.controllers or args.seed is not None):
        raise CloudwingError("campaign readings flies mpc and lqg-hold (the paper's Fig. 2) "
                             "at seeds 0..--seeds-1; --controllers and --seed do not apply")
    if args.duration_s is not None and not args.duration_s > 0:
        raise CloudwingError(f"--duration-s must be > 0, got {args.duration_s}")


def settings(args: argparse.Namespace, name: str, forced: tuple[str, ...] = ()
             ) -> paper.CampaignSettings:
    """Campaign ``name``'s settings: the options given, else its DEFAULTS (for the keys
    in ``forced``, its DEFAULTS whatever was given)."""
    d = paper.DEFAULTS[name]

    def opt(k: str) -> Any:
        given = getattr(args, k, None)
        return d[k] if k in d and (given is None or k in forced) else given

    return paper.CampaignSettings(
        name, tuple(parse_rates(opt("rates"))), seeds=opt("seeds") or 1,
        runs=opt("runs") or 1, seed=opt("seed") or 0,
        controllers=tuple(opt("controllers") or ()), duration_s=args.duration_s)


def fly(cs: paper.CampaignSettings, sc: Scenario, runner: Runner, root: Path
        ) -> dict[str, Any]:
    """Fly one campaign (what is not in its store yet) and write its files; its summary."""
    out = root / cs.name
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    is_readings = cs.name == "readings"
    specs = readings.specs(cs, sc) if is_readings else paper.specs(cs, sc, out)
    rows = runner.execute(cs.name, specs, out / "flights.jsonl")
    summary = (readings.summarise(cs, sc, rows, paper.summary_base(cs, sc)) if is_readings
               else paper.summarise(cs, sc, specs, rows))
    summary["figures"] = [str(f) for f in figures.plot(cs.name, summary, rows, out)]
    wall = time.perf_counter() - t0
    write_csv(rows, out / "flights.csv")
    meta = load_meta(out / "flights.jsonl")
    summary.update(wall_s=wall, compute_wall_s=meta.get("compute_wall_s", wall),
                   workers=meta.get("workers"), flights=len(rows))
    campaigns = _variant_campaigns(sc)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(results_text.campaign_markdown(cs.name, summary,
                                                                   campaigns))
    print(f"[{cs.name}] {len(rows)} flights in {wall:.0f} s -> {out}/ (summary.md, "
          "flights.csv, figures)")
    return summary


def _variant_campaigns(sc: Scenario) -> dict[str, paper.VariantCampaign]:
    return {n: make(sc) for n, make in paper.VARIANT_CAMPAIGNS.items()}


def run_all(args: argparse.Namespace, runner: Runner) -> int:
    """Every campaign with its defaults; --seeds, --runs, --controllers and --duration-s
    given on the command line apply to each campaign that has them."""
    if args.rates is not None:
        raise CloudwingError("--rates is set per campaign; `campaign all` uses each one's "
                             "default rates")
    sc = load_scenario(paper.SCENARIO)
    css = [settings(args, name, forced=("rates",)) for name in paper.ORDER_ALL]
    results: dict[str, Any] = {}
    walls: dict[str, float] = {}      # the wall time computing each campaign's flights took
    for cs in css:
        results[cs.name] = fly(cs, sc, runner, Path(args.out))
        walls[cs.name] = results[cs.name]["compute_wall_s"]
    write_results_md(Path(args.out), Path(args.results_dir), results, walls, sc)
    return 0


def write_results_md(root: Path, docs: Path, results: dict[str, Any],
                     walls: dict[str, float], sc: Scenario) -> None:
    """``docs/results.md`` and a copy of every campaign's figures in ``docs/figures/``."""
    figdir = docs / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    for s in results.values():
        for f in s.get("figures", []):
            shutil.copy(f, figdir / Path(f).name)
    total = sum(walls.values())
    text = results_text.results_markdown(root, results, walls, total, results_text.machine(),
                                         sc, _variant_campaigns(sc))
    (docs / "results.md").write_text(text)
    print(f"wrote {docs / 'results.md'} and {figdir}/ ({total:.0f} s in all)")
