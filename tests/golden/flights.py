"""The golden flights of issue #7: a fixed set of in-process flights hashed on what they do.

A refactor must not change a flight; these hashes were computed on the code before the
redesign and are data in the repo (``hashes.json``).  Recompute them (only for a change
that is *meant* to alter flights, and say which and by how much in its commit) with::

    .venv/bin/python -m tests.golden.flights --write

Each flight is 15 s (the doublet's first step at 10 s included).  The set: every
controller x N_c in {1, 5} x (every packaged netem profile, ACK loss 30 % without and
with the Ba-report resync, and one Monte Carlo perturbation).

The hashes are exact, and exact floating point differs between CPUs (the BLAS kernels and
SIMD paths numpy and scipy pick for the design's matrix algebra): on a machine whose
hash differs, a flight must match its *fingerprint* instead (``fingerprints.json.gz``:
19 evenly spaced ticks, the mean and the largest magnitude of every hashed column) to
``RTOL``.  Both are written by ``--write``; the fingerprints of a CPU other than the
hashes' were computed on the same code (see the commit that added them), except the
eight ``onboard-turn`` and ``no-d-turn-vary`` cases, whose hashes and fingerprints both
come from the hashes' CPU, on the code before the fused Cloud kernels (644e121).
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

HASHES = Path(__file__).with_name("hashes.json")
FINGERPRINTS = Path(__file__).with_name("fingerprints.json.gz")
RTOL = 1e-6         # fingerprint tolerance, relative to each column's largest magnitude
SAMPLES = 19
CONTROLLERS = ("mpc", "lqg-hold", "lqg-zero", "lqg-servo-hold", "lqg-servo-zero")
PROFILES = ("lossless", "bernoulli30", "ge_bursty", "late_control", "wifi_jitter")
DURATION_S = 15.0
# what is hashed: the plant state, the Cloud's estimates, Bc and Ba, the applied inputs
HASHED = ("state", "x_hat_lon", "x_hat_lat", "P_lon_diag", "bc_index", "ba_tick", "ba_index",
          "mu", "ack", "elevator_cmd_rad", "aileron_cmd_rad", "rudder_cmd_rad")


def cases() -> list[tuple[str, dict[str, Any]]]:
    """(name, scenario overrides) of every golden flight."""
    out: list[tuple[str, dict[str, Any]]] = []
    for c in CONTROLLERS:
        for nc in (1, 5):
            base: dict[str, Any] = {"controller": c, "mpc": {"Nc": nc},
                                    "flight": {"duration_s": DURATION_S}}
            for p in PROFILES:
                out.append((f"{c}/Nc{nc}/{p}", {**base, "network": {"profile": p, "seed": 3}}))
            for resync in (False, True):
                net = {"sensor_loss_rate": 0.2, "actuator_loss_rate": 0.3,
                       "ack_loss_rate": 0.3, "bc_sync_from_sensor": resync, "seed": 1}
                out.append((f"{c}/Nc{nc}/ack30{'-resync' if resync else ''}",
                            {**base, "network": net}))
            mc = {"duration_s": DURATION_S, "mass_scale": 1.1, "inertia_scale": 0.9,
                  "initial_altitude_offset_m": 2.0, "initial_pitch_offset_rad": 0.02}
            out.append((f"{c}/Nc{nc}/montecarlo",
                        {**base, "flight": mc, "network": {"sensor_loss_rate": 0.3,
                                                           "actuator_loss_rate": 0.3,
                                                           "seed": 7}}))
    # added after the fused Cloud kernels (hashes computed on the code before them,
    # 644e121): the lateral loop onboard, a heading to turn to, eq. (8)'s d term off, and
    # per-seed reference steps
    lossy = {"sensor_loss_rate": 0.3, "actuator_loss_rate": 0.3, "seed": 5}
    for c in ("mpc", "lqg-hold"):
        for nc in (1, 5):
            base = {"controller": c, "mpc": {"Nc": nc}, "flight": {"duration_s": DURATION_S}}
            out.append((f"{c}/Nc{nc}/onboard-turn",
                        {**base, "lateral": {"placement": "onboard"},
                         "reference": {"heading_deg": 30.0},
                         "network": {"profile": "bernoulli30", "seed": 3}}))
            out.append((f"{c}/Nc{nc}/no-d-turn-vary",
                        {**base, "mpc": {"Nc": nc, "disturbance_term": False},
                         "reference": {"heading_deg": -20.0, "vary_m": 3.0, "vary_s": 2.0},
                         "network": lossy}))
    return out


def flight_arrays(over: dict[str, Any]) -> dict[str, np.ndarray]:
    """Fly one golden case in process; the named per-tick arrays."""
    from cloudwing.common.scenario import load_scenario
    from cloudwing.deploy.inprocess import fly

    sc = load_scenario("paper", over)
    r = fly(sc).record.trimmed()
    return {k: np.ascontiguousarray(r[k], dtype=np.float64) for k in HASHED}


def digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in HASHED:
        a = arrays[k]
        h.update(k.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def fingerprint(arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """What a flight is compared on where its exact hash differs (another CPU)."""
    out: dict[str, Any] = {}
    for k in HASHED:
        a = arrays[k].reshape(arrays[k].shape[0], -1)
        idx = np.unique(np.linspace(0, a.shape[0] - 1, SAMPLES).round().astype(int))
        out[k] = {"ticks": a.shape[0], "rows": a[idx].tolist(), "mean": a.mean(0).tolist(),
                  "absmax": np.abs(a).max(0).tolist()}
    return out


def fingerprint_mismatch(got: dict[str, Any], want: dict[str, Any]) -> str:
    """'' if ``got`` matches ``want`` to RTOL, else what differs first."""
    for k in HASHED:
        g, w = got[k], want[k]
        if g["ticks"] != w["ticks"]:
            return f"{k}: {g['ticks']} ticks, want {w['ticks']}"
        scale = np.maximum(np.asarray(w["absmax"], float), 1e-12)
        for part in ("rows", "mean", "absmax"):
            d = np.abs(np.asarray(g[part], float) - np.asarray(w[part], float)) / scale
            if not np.all(d <= RTOL):        # NaN-safe: a NaN difference fails
                return f"{k}.{part}: relative difference {np.nanmax(d):.3g} > {RTOL:g}"
    return ""


def load_fingerprints() -> dict[str, Any]:
    with gzip.open(FINGERPRINTS, "rt") as fh:
        return json.load(fh)


def compute(names: list[str] | None = None) -> dict[str, str]:
    out = {}
    for name, over in cases():
        if names is None or name in names:
            out[name] = digest(flight_arrays(over))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.golden.flights", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true",
                    help=f"write {HASHES.name} and {FINGERPRINTS.name}")
    ap.add_argument("--fingerprints-only", action="store_true",
                    help=f"with --write: write only {FINGERPRINTS.name} (keep the hashes)")
    args = ap.parse_args(argv)
    got, prints = {}, {}
    all_cases = cases()
    for i, (name, over) in enumerate(all_cases):
        arrays = flight_arrays(over)
        got[name], prints[name] = digest(arrays), fingerprint(arrays)
        print(f"[{i + 1}/{len(all_cases)}] {name} {got[name][:16]}", file=sys.stderr)
    if args.write:
        if not args.fingerprints_only:
            HASHES.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        with gzip.open(FINGERPRINTS, "wt") as fh:
            json.dump(prints, fh, sort_keys=True)
        print(f"wrote {len(got)} fingerprints" + ("" if args.fingerprints_only else
                                                  " and hashes"))
        return 0
    want, want_prints = json.loads(HASHES.read_text()), load_fingerprints()
    exact = [n for n in want if got.get(n) == want[n]]
    bad = [n for n in want if n not in exact
           and fingerprint_mismatch(prints[n], want_prints[n])]
    print(f"{len(exact)} of {len(want)} golden flights bit-identical, "
          f"{len(want) - len(exact) - len(bad)} within the fingerprint tolerance")
    for n in bad:
        print(f"  differs: {n}: {fingerprint_mismatch(prints[n], want_prints[n])}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
