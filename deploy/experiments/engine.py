"""The campaign engine: many flights, in parallel, resumable, with CSV/JSON and statistics.

A campaign is a list of :class:`FlightSpec`; each is flown by :func:`run_spec` (the
in-process loop, identical to a distributed lockstep flight by issue #4's test) on local
processes (default), on a Dask cluster (``--dask tcp://HOST:8786``), or as real
distributed lockstep flights over Zenoh (``--over-zenoh``).  Every finished flight is
appended to ``flights.jsonl`` at once, so an interrupted campaign resumes where it
stopped and recomputes nothing.  Each row carries the digest of the sources a flight
depends on (:func:`code_digest`): a campaign directory flown by other code is flown
again, not resumed, its old rows kept beside it.  Nothing here knows the paper's
campaigns (:mod:`deploy.experiments.paper`).
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cloudwing.common.errors import CloudwingError

# what a flight's numbers depend on, under the package's root: the flight code, the
# in-process loop, the campaigns' specs, and the scenarios, airframes and profiles (TOML)
FLIGHT_SOURCES = ("common", "cloud_node", "uav_node", "netem", "deploy/inprocess",
                  "deploy/experiments", "scenarios")
TRAJ_EVERY = 5          # ticks between the samples of a kept altitude trajectory
MC_SCALE_SPREAD = 0.15  # Fig. 4: mass and inertia uniform within +- this fraction of nominal
MC_INITIAL_SPREAD = 0.05  # Fig. 4: initial altitude and pitch within +- this fraction of trim


@dataclass(frozen=True)
class FlightSpec:
    campaign: str
    group: str                       # what a figure line / table row is (e.g. the controller)
    controller: str
    sensor_loss: float
    actuator_loss: float
    seed: int
    overrides: tuple[tuple[str, Any], ...] = ()   # ("mpc.Nc", 5), ...
    profile: str | None = None
    monte_carlo: bool = False
    keep_trajectory: bool = False
    duration_s: float | None = None
    scenario: str = "paper"

    @property
    def key(self) -> str:
        o = ",".join(f"{k}={v}" for k, v in self.overrides)
        return (f"{self.campaign}|{self.group}|{self.controller}|s{self.sensor_loss:.4f}"
                f"|a{self.actuator_loss:.4f}|{self.seed}|{o}|{self.profile}|"
                f"{int(self.monte_carlo)}|{self.duration_s}|{self.scenario}")


def monte_carlo_draws(seed: int, h0: float, theta0: float) -> dict[str, float]:
    """Fig. 4's perturbations, from the flight's seed: mass and inertia uniform
    +-``MC_SCALE_SPREAD``, initial altitude and pitch uniform +-``MC_INITIAL_SPREAD``
    (READING: of their trim values)."""
    rng = np.random.default_rng([seed, 0xF164])
    m, j, dh, dth = rng.uniform(-1.0, 1.0, 4)
    return {"flight.mass_scale": 1.0 + MC_SCALE_SPREAD * m,
            "flight.inertia_scale": 1.0 + MC_SCALE_SPREAD * j,
            "flight.initial_altitude_offset_m": MC_INITIAL_SPREAD * dh * h0,
            "flight.initial_pitch_offset_rad": MC_INITIAL_SPREAD * dth * theta0}


def _base_table(spec: FlightSpec) -> dict[str, Any]:
    """The spec's scenario table with its controller, network and length; no overrides."""
    from cloudwing.common.scenario import load_scenario, scenario_table

    base = scenario_table(load_scenario(spec.scenario))
    base["controller"] = spec.controller
    net = base["network"]
    net.update(sensor_loss_rate=spec.sensor_loss, actuator_loss_rate=spec.actuator_loss,
               seed=spec.seed, profile=spec.profile or "none")
    if spec.duration_s is not None:
        base["flight"]["duration_s"] = spec.duration_s
    return base


def _table(spec: FlightSpec) -> dict[str, Any]:
    from cloudwing.common.settings import set_dotted

    base = _base_table(spec)
    extra = dict(spec.overrides)
    if spec.monte_carlo:
        from cloudwing.common.airframe import load_named_airframe
        from cloudwing.common.trim import solve_trim

        f = base["flight"]
        trim = solve_trim(load_named_airframe(f["airframe"]), f["airspeed_mps"],
                          f["trim_altitude_m"], f["gamma_rad"])
        extra.update(monte_carlo_draws(spec.seed, trim.altitude_m, trim.theta_rad))
    for dotted, v in extra.items():
        set_dotted(base, dotted, v)
    return base


def run_spec(spec: FlightSpec) -> dict[str, Any]:
    """Fly one spec in this process; a row of the campaign's table."""
    from cloudwing.common.scenario import Scenario
    from cloudwing.common.settings import build
    from cloudwing.deploy.inprocess import fly

    table = _table(spec)
    sc = build(Scenario, table, spec.key)
    t0 = time.perf_counter()
    f = fly(sc)
    row = _row(spec, table, f.metrics, time.perf_counter() - t0)
    if spec.keep_trajectory:
        r = f.record.trimmed()
        row["h_m"] = r["h_m"][::TRAJ_EVERY].tolist()
        row["h_ref_m"] = r["h_ref_m"][::TRAJ_EVERY].tolist()
    return row


def _row(spec: FlightSpec, table: dict[str, Any], m: dict[str, Any], wall: float
         ) -> dict[str, Any]:
    row: dict[str, Any] = {"key": spec.key, **{k: v for k, v in asdict(spec).items()
                                                if k != "overrides"}}
    row["overrides"] = json.dumps(dict(spec.overrides))
    f = table["flight"]
    for k in ("mass_scale", "inertia_scale", "initial_altitude_offset_m",
              "initial_pitch_offset_rad"):
        row[k] = f[k]
    for k in ("rmse_altitude_m", "max_abs_altitude_error_m", "stable", "unstable_reason",
              "failure_class", "failure_tick", "rmse_ticks", "peak_abs_theta_deg",
              "peak_abs_phi_deg", "min_airspeed_m_s", "max_airspeed_m_s",
              "final_window_error_m", "sensor_drop_rate",
              "actuator_drop_rate", "max_consecutive_drops_sensor",
              "max_consecutive_drops_actuator", "ticks", "planned_ticks"):
        row[k] = m.get(k)
    row["wall_s"] = wall
    return row


def over_zenoh_argv(spec: FlightSpec, table: dict[str, Any]) -> list[str]:
    """The node flags of a spec's flight: a profile decides every fate, so it goes alone
    (the nodes refuse it beside a rate); else the two rates."""
    argv = ["--scenario", spec.scenario, "--controller", spec.controller, "--seed",
            str(spec.seed)]
    if spec.profile:
        argv += ["--profile", spec.profile]
    else:
        argv += ["--sensor-loss-rate", str(spec.sensor_loss),
                 "--actuator-loss-rate", str(spec.actuator_loss)]
    if spec.duration_s is not None:
        argv += ["--duration-s", str(spec.duration_s)]
    extra = dict(spec.overrides)
    if spec.monte_carlo:
        extra.update({k: table["flight"][k.split(".")[1]] for k in (
            "flight.mass_scale", "flight.inertia_scale", "flight.initial_altitude_offset_m",
            "flight.initial_pitch_offset_rad")})
    for k, v in extra.items():
        argv += ["--set", f"{k}={json.dumps(v)}"]      # TOML: "s", true/false, numbers
    return argv


def run_spec_over_zenoh(spec: FlightSpec, work: Path) -> dict[str, Any]:
    """The same flight as three real processes in lockstep (``--over-zenoh``)."""
    from cloudwing.deploy.launch.stack import fly_stack

    table = _table(spec)
    argv = over_zenoh_argv(spec, table)
    run_dir = work / f"zenoh-{hashlib.sha1(spec.key.encode()).hexdigest()[:12]}"
    t0 = time.perf_counter()
    quiet = ["--quiet", "--no-record"]
    st, _ = fly_stack(argv, "lockstep", run_dir, uav_extra=quiet, cloud_extra=quiet,
                      relay_extra=quiet)
    uav, cloud = st.the_uav().result(), st.cloud.result() if st.cloud else None
    if uav is None:
        raise CloudwingError(f"over-zenoh flight {spec.key} failed; see {run_dir}")
    m = dict(uav)
    if cloud:
        m["sensor_drop_rate"] = cloud.get("sensor_drop_rate")
        m["max_consecutive_drops_sensor"] = cloud.get("max_consecutive_drops_sensor")
    return _row(spec, table, m, time.perf_counter() - t0)


@functools.cache
def code_digest(root: Path | None = None) -> str:
    """Hash of every source and TOML file under FLIGHT_SOURCES (paths and contents): a
    row of a campaign store is reused only by the same code (an edit of the recorder
    counts too: a flight flown again costs minutes, stale numbers cost a wrong figure)."""
    root = root or Path(__file__).resolve().parents[2]
    h = hashlib.sha1()
    for d in FLIGHT_SOURCES:
        for f in sorted((root / d).rglob("*")):
            if f.suffix in (".py", ".toml") and "__pycache__" not in f.parts:
                h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:12]


@functools.lru_cache(maxsize=256)
def _sample_time_s(scenario: str, duration_s: float | None,
                   overrides: tuple[tuple[str, Any], ...]) -> float:
    from cloudwing.common.scenario import Scenario
    from cloudwing.common.settings import build, set_dotted

    spec = FlightSpec("", "", "mpc", 0.0, 0.0, 0, overrides, duration_s=duration_s,
                      scenario=scenario)
    table = _base_table(spec)
    for dotted, v in overrides:
        set_dotted(table, dotted, v)
    return build(Scenario, table, spec.key).flight.Ts_s


def trajectory_step_s(specs: Iterable[FlightSpec]) -> float:
    """Seconds between two samples of the kept trajectories of these flights (the
    ``flight.Ts_s`` of their scenario, times ``TRAJ_EVERY``); they must share one."""
    steps = {_sample_time_s(s.scenario, s.duration_s, s.overrides) for s in specs}
    if len(steps) != 1:
        raise CloudwingError(f"flights of one figure must share one sample time, got "
                             f"{sorted(steps) or 'no flights'}")
    return steps.pop() * TRAJ_EVERY


# ------------------------------------------------------------------------ execution
class Progress:
    def __init__(self, label: str, total: int, done: int) -> None:
        self.label, self.total, self.done, self.start_done = label, total, done, done
        self.t0 = time.monotonic()
        self.last = 0.0
        self.tty = sys.stderr.isatty()

    def tick(self, n: int = 1, force: bool = False) -> None:
        self.done += n
        now = time.monotonic()
        if not force and now - self.last < (0.5 if self.tty else 10.0):
            return
        self.last = now
        el = now - self.t0
        new = self.done - self.start_done
        rate = new / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        pct = 100.0 * self.done / max(self.total, 1)
        bar = "#" * int(pct / 5) + "." * (20 - int(pct / 5))
        msg = (f"[{self.label}] [{bar}] {self.done}/{self.total} flights ({pct:.0f} %), "
               f"{el:.0f} s elapsed, ETA {_dur(eta)}")
        print(("\r" + msg) if self.tty else msg, end="" if self.tty else "\n",
              file=sys.stderr, flush=True)

    def close(self) -> None:
        self.tick(0, force=True)
        if self.tty:
            print(file=sys.stderr)


def _dur(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    return f"{int(s // 60)}m{int(s % 60):02d}s" if s >= 60 else f"{s:.0f}s"


def _warm() -> None:
    """Worker start-up: load the compiled kernels once (not timed per flight)."""
    from cloudwing.common.scenario import load_scenario
    from cloudwing.deploy.inprocess import fly

    fly(load_scenario("paper").with_overrides(flight__duration_s=0.1))


@dataclass
class Runner:
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    dask: str | None = None
    over_zenoh: bool = False
    work_dir: Path = Path("campaigns")

    def execute(self, label: str, specs: list[FlightSpec], store: Path) -> list[dict[str, Any]]:
        """Flies what ``store`` (JSONL) does not hold yet from this code; returns every
        row of ``specs``."""
        code = code_digest()
        done = self._current(label, store, code)
        todo = [s for s in specs if s.key not in done]
        prog = Progress(label, len(specs), len(specs) - len(todo))
        t0 = time.perf_counter()
        if todo:
            store.parent.mkdir(parents=True, exist_ok=True)
            torn = store.exists() and store.stat().st_size > 0 and \
                store.read_bytes()[-1:] != b"\n"
            with store.open("a") as fh:
                if torn:                 # an interrupted write: start a fresh line
                    fh.write("\n")
                for row in self._map(todo):
                    row["code"] = code
                    fh.write(json.dumps(row) + "\n")
                    fh.flush()
                    done[row["key"]] = row
                    prog.tick()
        prog.close()
        if todo:      # what computing the flights cost, summed over interrupted runs
            meta = load_meta(store)
            meta["compute_wall_s"] = meta.get("compute_wall_s", 0.0) + time.perf_counter() - t0
            meta["flights_computed"] = meta.get("flights_computed", 0) + len(todo)
            meta["workers"] = "dask" if self.dask else ("zenoh" if self.over_zenoh
                                                        else self.workers)
            meta_path(store).write_text(json.dumps(meta) + "\n")
        return [done[s.key] for s in specs]

    @staticmethod
    def _current(label: str, store: Path, code: str) -> dict[str, dict[str, Any]]:
        """The rows of ``store`` flown by this code.  Rows of other code (or of a cloudwing
        before the digest) are said and flown again: the store as it was goes to
        ``<store>.old`` (replacing an older one), its meta (that code's cost) is dropped."""
        rows = load_rows(store)
        done = {k: r for k, r in rows.items() if r.get("code") == code}
        stale = len(rows) - len(done)
        if stale:
            old = store.with_name(store.name + ".old")
            print(f"[{label}] {store}: {stale} flights of other code (sources "
                  f"{_codes(rows, code)}, now {code}): flying them again; the old rows are "
                  f"in {old}", file=sys.stderr, flush=True)
            store.replace(old)
            meta_path(store).unlink(missing_ok=True)
            with store.open("w") as fh:
                for r in done.values():
                    fh.write(json.dumps(r) + "\n")
        return done

    def _map(self, specs: list[FlightSpec]) -> Iterable[dict[str, Any]]:
        if self.over_zenoh:
            for s in specs:
                yield run_spec_over_zenoh(s, self.work_dir)
            return
        if self.dask:
            from dask.distributed import Client
            from dask.distributed import as_completed as dask_completed

            with Client(self.dask) as client:
                futures = client.map(run_spec, specs, pure=False)
                for fut in dask_completed(futures):
                    yield fut.result()
            return
        if self.workers <= 1:
            _warm()
            for s in specs:
                yield run_spec(s)
            return
        with ProcessPoolExecutor(max_workers=self.workers, initializer=_warm) as ex:
            futures = [ex.submit(run_spec, s) for s in specs]
            try:
                for fut in as_completed(futures):
                    yield fut.result()
            except BaseException:
                for f in futures:
                    f.cancel()
                raise


def _codes(rows: dict[str, dict[str, Any]], current: str) -> str:
    codes = sorted({str(r.get("code") or "unknown") for r in rows.values()} - {current})
    return ", ".join(codes)


def meta_path(store: Path) -> Path:
    return store.with_suffix(".meta.json")


def load_meta(store: Path) -> dict[str, Any]:
    try:
        return json.loads(meta_path(store).read_text())
    except (OSError, ValueError):
        return {}


def load_rows(store: Path) -> dict[str, dict[str, Any]]:
    rows: dict[str, dict[str, Any]] = {}
    if store.exists():
        for line in store.read_text().splitlines():
            if line.strip():
                try:
                    r = json.loads(line)
                except ValueError:
                    continue          # a line cut short by an interruption: fly it again
                rows[r["key"]] = r
    return rows


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    cols = [k for k in rows[0] if k not in ("h_m", "h_ref_m")] if rows else []
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)


# ------------------------------------------------------------------------ statistics
def clopper_pearson(k: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    from scipy.stats import beta

    if n == 0:
        return 0.0, 1.0
    lo = 0.0 if k == 0 else float(beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - alpha / 2, k + 1, n - k))
    return lo, hi


def by_rate(rows: list[dict[str, Any]], group: str,
            rate_of: Callable[[dict[str, Any]], float]) -> list[dict[str, Any]]:
    out = []
    rates = sorted({rate_of(r) for r in rows if r["group"] == group})
    for rate in rates:
        rs = [r for r in rows if r["group"] == group and rate_of(r) == rate]
        n = len(rs)
        bad = sum(not r["stable"] for r in rs)
        stable_rmse = [r["rmse_altitude_m"] for r in rs if r["stable"]]
        lo, hi = clopper_pearson(bad, n)
        out.append({"rate": rate, "n": n, "unstable": bad, "unstable_fraction": bad / n,
                    "ci_low": lo, "ci_high": hi,
                    "rmse_median_stable_m": float(np.median(stable_rmse)) if stable_rmse
                    else None,
                    "rmse_mean_stable_m": float(np.mean(stable_rmse)) if stable_rmse else None,
                    "rmse_std_stable_m": float(np.std(stable_rmse)) if stable_rmse else None})
    return out


THRESHOLD_FRACTION = 0.10


def threshold(table: list[dict[str, Any]], frac: float = THRESHOLD_FRACTION,
              boot: int = 2000, seed: int = 0) -> dict[str, Any]:
    """First rate with >= frac of the seeds unstable, and a 95 % bootstrap interval.

    The interval resamples the seeds of every rate (binomially, which for stable/unstable
    outcomes is the same as resampling seeds with replacement) and takes the 2.5 and 97.5
    percentiles of the resampled thresholds; "none" (no rate reaches frac) sorts last.
    """
    rates = [row["rate"] for row in table]
    first = next((row["rate"] for row in table if row["unstable_fraction"] >= frac), None)
    if not table:
        return {"threshold": None, "ci_low": None, "ci_high": None, "definition": ""}
    rng = np.random.default_rng(seed)
    n = np.array([row["n"] for row in table])
    p = np.array([row["unstable_fraction"] for row in table])
    sims = rng.binomial(n[None, :], p[None, :], size=(boot, len(table))) / n[None, :]
    hit = sims >= frac
    idx = np.where(hit.any(axis=1), hit.argmax(axis=1), len(table))   # len = none in range
    lo, hi = np.percentile(idx, [2.5, 97.5], method="nearest").astype(int)

    def rate_at(i: int) -> float | None:
        return rates[i] if i < len(rates) else None
    return {"threshold": first, "ci_low": rate_at(lo), "ci_high": rate_at(hi),
            "definition": f"first dropout rate at which >= {frac:.0%} of the seeds are "
                          "unstable; 95 % interval by bootstrap over the seeds"}


def parse_rates(text: str) -> list[float]:
    """``0:0.8:0.05`` (inclusive range) or ``0.45,0.5,0.55``."""
    try:
        if ":" in text:
            a, b, st = (float(x) for x in text.split(":"))
            if not st > 0:
                raise CloudwingError(f"--rates {text}: the step must be > 0, got {st:g}")
            n = int(math.floor((b - a) / st + 1e-9)) + 1
            rates = [round(a + i * st, 10) for i in range(n)]
        else:
            rates = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CloudwingError(
            f"--rates: expected start:stop:step or a comma list, got {text!r}") from None
    if not rates:
        raise CloudwingError(f"--rates {text}: the range is empty (start:stop:step needs "
                             "start <= stop)" if ":" in text else f"--rates {text!r}: no rate")
    if any(not 0.0 <= r <= 1.0 for r in rates):
        raise CloudwingError(f"--rates: every rate must be in [0, 1], got {rates}")
    return rates
