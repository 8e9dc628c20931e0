"""Issue #6: campaigns end to end, equal to single flights, resumable, same on Dask; their
text follows the variants and settings it is written from."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

from cloudwing.common.errors import CloudwingError
from cloudwing.common.scenario import load_scenario
from cloudwing.deploy.experiments.engine import (
    TRAJ_EVERY,
    FlightSpec,
    Runner,
    clopper_pearson,
    load_rows,
    monte_carlo_draws,
    parse_rates,
    threshold,
    trajectory_step_s,
)
from cloudwing.deploy.experiments.paper import (
    PAPER,
    VariantCampaign,
    beyond_campaign,
    sensitivity_campaign,
)
from cloudwing.deploy.experiments.results_text import results_markdown, stability_definition
from tests.distributed import cloudwing

METRICS = ("rmse_altitude_m", "max_abs_altitude_error_m", "stable", "sensor_drop_rate",
           "actuator_drop_rate", "max_consecutive_drops_sensor",
           "max_consecutive_drops_actuator", "ticks")
ARGS = ["--rates", "0.2,0.5", "--seeds", "2", "--duration-s", "12", "--controllers", "mpc",
        "lqg-hold", "--workers", "2"]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("camp")
    r = cloudwing("campaign", "fig2", *ARGS, "--out", str(out), timeout=600)
    assert r.returncode == 0, r.stderr
    assert "ETA" in r.stderr                       # progress is shown
    return out / "fig2"


@pytest.mark.slow
def test_reduced_campaign_writes_its_files(campaign):
    for name in ("flights.jsonl", "flights.csv", "summary.json", "summary.md", "fig2.png"):
        assert (campaign / name).stat().st_size > 100, name
    rows = list(load_rows(campaign / "flights.jsonl").values())
    assert len(rows) == 2 * 2 * 2
    summary = json.loads((campaign / "summary.json").read_text())
    assert set(summary["thresholds"]) == {"mpc", "lqg-hold"}
    csv_lines = (campaign / "flights.csv").read_text().strip().splitlines()
    assert len(csv_lines) == 1 + len(rows)


@pytest.mark.slow
def test_campaign_numbers_equal_single_sim_runs(campaign):
    rows = list(load_rows(campaign / "flights.jsonl").values())
    for row in rows[::3]:
        out = cloudwing("sim", "--json", "--controller", row["controller"], "--seed",
                        str(row["seed"]), "--sensor-loss-rate", str(row["sensor_loss"]),
                        "--actuator-loss-rate", str(row["actuator_loss"]), "--duration-s", "12")
        assert out.returncode == 0, out.stderr
        sim = json.loads(out.stdout)
        for k in METRICS:
            assert row[k] == sim[k], (row["key"], k, row[k], sim[k])


@pytest.mark.slow
def test_resume_recomputes_nothing(campaign, tmp_path):
    store = campaign / "flights.jsonl"
    before = store.read_bytes()
    again = cloudwing("campaign", "fig2", *ARGS, "--out", str(campaign.parent), timeout=600)
    assert again.returncode == 0, again.stderr
    assert store.read_bytes() == before, "a finished campaign must not fly anything again"
    # interrupted: half the lines and a torn last line
    out = tmp_path / "fig2"
    out.mkdir()
    lines = before.decode().splitlines()
    (out / "flights.jsonl").write_text("\n".join(lines[:4]) + "\n" + lines[4][:40])
    r = cloudwing("campaign", "fig2", *ARGS, "--out", str(tmp_path), timeout=600)
    assert r.returncode == 0, r.stderr
    new = (out / "flights.jsonl").read_text().splitlines()
    assert new[:4] == lines[:4], "rows already there are kept as they were"
    assert len(load_rows(out / "flights.jsonl")) == len(lines)
    assert len([x for x in new if x.strip()]) == len(lines) + 1   # 4 kept + torn + 4 new
    old = {json.loads(x)["key"]: json.loads(x) for x in lines}
    for k, row in load_rows(out / "flights.jsonl").items():
        assert all(row[m] == old[k][m] for m in METRICS)


@pytest.mark.slow
def test_dask_local_cluster_equals_the_local_executor(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    specs = [FlightSpec("t", c, c, r, r, s, duration_s=6.0)
             for c in ("mpc", "lqg-zero") for r in (0.3, 0.6) for s in (0, 1)]
    local = Runner(workers=1).execute("local", specs, tmp_path / "local.jsonl")
    # a LocalCluster sets PYTHONHASHSEED, OMP_/MKL_/OPENBLAS_NUM_THREADS and more in its
    # parent's environment: this worker's later node launches would no longer fit its fork
    # server (tests/test_zygote.py) and be exec'd; patch.dict puts it back as it was
    with mock.patch.dict(os.environ), distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True,
            dashboard_address=None) as cluster:
        remote = Runner(dask=cluster.scheduler_address).execute("dask", specs,
                                                                  tmp_path / "dask.jsonl")
    assert [r["key"] for r in local] == [r["key"] for r in remote]
    for a, b in zip(local, remote, strict=True):
        for k in METRICS:
            assert a[k] == b[k], (a["key"], k)


def test_a_store_of_other_code_is_flown_again_not_resumed(tmp_path, capsys):
    """A campaign directory resumes only the flights of the same sources (code_digest):
    after an edit of the flight code its numbers would be stale, so those are flown again,
    and the rows as they were are kept in flights.jsonl.old."""
    from cloudwing.deploy.experiments.engine import code_digest

    specs = [FlightSpec("t", "mpc", "mpc", 0.3, 0.3, s, duration_s=2.0) for s in (0, 1)]
    store = tmp_path / "flights.jsonl"
    first = Runner(workers=1).execute("t", specs, store)
    assert [r["code"] for r in first] == [code_digest()] * 2
    before = store.read_bytes()
    Runner(workers=1).execute("t", specs, store)
    assert store.read_bytes() == before                 # the same code: nothing flown
    rows = [json.loads(line) for line in before.decode().splitlines()]
    rows[0].update(code="0ther", rmse_altitude_m=-1.0)  # as if flown by other code
    stale = "".join(json.dumps(r) + "\n" for r in rows)
    store.write_text(stale)
    capsys.readouterr()
    again = Runner(workers=1).execute("t", specs, store)
    assert "1 flights of other code (sources 0ther" in capsys.readouterr().err
    assert [r["rmse_altitude_m"] for r in again] == [r["rmse_altitude_m"] for r in first]
    assert (tmp_path / "flights.jsonl.old").read_text() == stale
    assert load_rows(store) == {r["key"]: r for r in again}


def test_monte_carlo_draws_are_seeded_and_in_range():
    a, b = monte_carlo_draws(3, 100.0, 0.055), monte_carlo_draws(3, 100.0, 0.055)
    assert a == b and a != monte_carlo_draws(4, 100.0, 0.055)
    many = [monte_carlo_draws(s, 100.0, 0.055) for s in range(400)]
    for key, lim in (("flight.mass_scale", 0.15), ("flight.inertia_scale", 0.15)):
        v = np.array([m[key] for m in many])
        assert np.all(np.abs(v - 1.0) <= lim) and np.ptp(v) > 1.5 * lim
    h = np.array([m["flight.initial_altitude_offset_m"] for m in many])
    assert np.all(np.abs(h) <= 5.0) and np.ptp(h) > 8.0


def test_threshold_and_interval():
    table = [{"rate": r, "n": 20, "unstable_fraction": k / 20}
             for r, k in ((0.1, 0), (0.2, 1), (0.3, 4), (0.4, 12), (0.5, 20))]
    t = threshold(table)
    assert t["threshold"] == 0.3
    assert t["ci_low"] == 0.2 and t["ci_high"] == 0.4      # 1/20 resamples to >= 2 at times
    sure = threshold([{"rate": 0.1, "n": 20, "unstable_fraction": 0.0},
                      {"rate": 0.2, "n": 20, "unstable_fraction": 1.0}])
    assert sure["threshold"] == sure["ci_low"] == sure["ci_high"] == 0.2
    none = threshold([{"rate": 0.1, "n": 20, "unstable_fraction": 0.0}])
    assert none["threshold"] is None and none["ci_high"] is None
    lo, hi = clopper_pearson(0, 20)
    assert lo == 0.0 and 0.13 < hi < 0.18


def test_bad_campaign_input_is_one_line(tmp_path):
    never = tmp_path / "never"
    for args in (["fig2", "--rates", "0:1:0"], ["fig2", "--rates", "0.5,1.5"],
                 ["fig2", "--seeds", "0"], ["fig4", "--controllers", "pid"],
                 ["fig2", "--rates", "0.3:0.1:0.1"]):
        r = cloudwing("campaign", *args, "--out", str(never))
        assert r.returncode == 2 and "Traceback" not in r.stderr, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not never.exists(), args        # no empty OUT/fig2/ left behind
    assert parse_rates("0:0.8:0.05")[-1] == 0.8 and len(parse_rates("0:0.8:0.05")) == 17
    empty = cloudwing("campaign", "fig2", "--rates", "0.3:0.1:0.1", "--out", str(never))
    assert empty.returncode == 2 and "the range is empty" in empty.stderr, empty.stderr
    with pytest.raises(CloudwingError, match="the step must be > 0, got -0.1"):
        parse_rates("0:0.5:-0.1")


@pytest.mark.zenoh
@pytest.mark.slow
def test_over_zenoh_flights_equal_the_in_process_ones(tmp_path):
    specs = [FlightSpec("z", "mpc", "mpc", 0.4, 0.4, s, duration_s=8.0) for s in (0, 1)]
    specs.append(FlightSpec("z", "mc", "lqg-hold", 0.3, 0.3, 2, duration_s=8.0,
                            monte_carlo=True))
    local = Runner(workers=1).execute("local", specs, tmp_path / "local.jsonl")
    real = Runner(over_zenoh=True, work_dir=tmp_path / "w").execute("zenoh", specs,
                                                                   tmp_path / "z.jsonl")
    for a, b in zip(local, real, strict=True):
        for k in ("rmse_altitude_m", "max_abs_altitude_error_m", "stable", "sensor_drop_rate",
                  "actuator_drop_rate", "ticks"):
            assert a[k] == b[k], (a["key"], k, a[k], b[k])


# ------------------------------------------------------------------------ text from data
MACHINE = {"cpus": "1", "python": "3", "platform": "test", "date": "today"}


def _summary(camp: VariantCampaign, rates: list[float], unstable: dict[str, int],
             n: int = 10) -> dict:
    """A variants summary as paper.summarise makes it, with made-up counts per variant."""
    tables = {}
    for v in camp.variants:
        rs = sorted({max(p) for p in v.rate_pairs(tuple(rates))})
        tables[v.key] = [{"rate": r, "n": n, "unstable": unstable.get(v.key, 0),
                          "unstable_fraction": unstable.get(v.key, 0) / n, "ci_low": 0.0,
                          "ci_high": 1.0, "rmse_median_stable_m": 3.25,
                          "rmse_mean_stable_m": 3.25, "rmse_std_stable_m": 0.1} for r in rs]
    return {"rates": rates, "seeds": n, "duration_s": 60.0, "tables": tables,
            "thresholds": {k: threshold(t) for k, t in tables.items()}}


def _text(sc, results: dict, campaigns: dict) -> str:
    return results_markdown(Path("campaigns"), results, {}, 0.0, MACHINE, sc, campaigns)


def _renamed(camp: VariantCampaign) -> VariantCampaign:
    return dataclasses.replace(camp, variants=tuple(
        dataclasses.replace(v, key=f"variant #{i}", label=f"label #{i}", what=f"what #{i}")
        for i, v in enumerate(camp.variants)))


def _bullets(text: str) -> list[str]:
    """The bold heads of the discussion's statements."""
    return [line.split("**")[1] for line in text.splitlines() if line.startswith("- **")]


def test_renamed_variants_keep_their_rows_and_sentences():
    """Renaming every variant (its group key, label and sentence) renames it in
    docs/results.md and drops nothing: the text finds variants by what they are, not by
    their names (the bug this catches: a renamed group silently lost its sentence)."""
    sc = load_scenario("paper")
    rates = [0.0, 0.3, 0.65, 0.75]
    for camp in (sensitivity_campaign(sc), beyond_campaign(sc)):
        new = _renamed(camp)
        counts = {v.key: i % 10 for i, v in enumerate(new.variants)}
        before = _text(sc, {camp.name: _summary(camp, rates, {})}, {camp.name: camp})
        text = _text(sc, {camp.name: _summary(new, rates, counts)}, {camp.name: new})
        assert len(_bullets(before)) == 4 and _bullets(text) == _bullets(before), text
        for i, (old, v) in enumerate(zip(camp.variants, new.variants, strict=True)):
            assert f"| {v.key} | {v.controller} | what #{i} |" in text, v.key
            assert f"| {old.key} |" not in text, old.key
    beyond = _renamed(beyond_campaign(sc))
    counts = {v.key: i % 10 for i, v in enumerate(beyond.variants)}
    text = _text(sc, {"beyond": _summary(beyond, rates, counts)}, {"beyond": beyond})
    named = [(i, v) for i, v in enumerate(beyond.variants)
             if v.kind in ("ack_loss", "control_horizon")]
    assert len(named) == 8
    for i, v in named:
        assert f"{v.label}: {i % 10}/10" in text, (v.label, text)
    assert f"Unstable at {PAPER.mpc_stable_to * 100:g} %" in text


def test_results_text_takes_the_stability_definition_and_counts_from_the_settings():
    sc = load_scenario("paper")
    assert "|theta|, |phi| < 60 deg" in stability_definition(sc)
    other = sc.with_overrides(stability__max_attitude_deg=45.0, stability__settle_window_s=7.5,
                              stability__settle_error_m=2.5)
    text = _text(other, {}, {})
    assert "|theta|, |phi| < 45 deg" in text and "< 60 deg" not in text
    assert "< 2.5 m over the final 7.5 s" in text
    camp = beyond_campaign(sc)
    text = _text(sc, {"beyond": _summary(camp, [0.3, 0.65], {}, n=7)}, {"beyond": camp})
    assert "(Gilbert-Elliott, 7 seeds)" in text


def test_trajectory_step_comes_from_the_scenario():
    spec = FlightSpec("t", "mpc", "mpc", 0.0, 0.0, 0)
    assert trajectory_step_s([spec]) == pytest.approx(0.02 * TRAJ_EVERY)
    fast = dataclasses.replace(spec, overrides=(("flight.Ts_s", 0.01),))
    assert trajectory_step_s([fast]) == pytest.approx(0.01 * TRAJ_EVERY)
