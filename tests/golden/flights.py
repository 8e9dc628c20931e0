"""The golden flights of issue #7: a fixed set of in-process flights hashed on what they do.

A refactor must not change a flight; these hashes were computed on the code before the
redesign and are data in the repo (``hashes.json``).  Recompute them (only for a change
that is *meant* to alter flights, and say which and by how much in its commit) with::

    .venv/bin/python -m tests.golden.flights --write

Each flight is 15 s (the doublet's first step at 10 s included).  The set: every
controller x N_c in {1, 5} x (every packaged netem profile, ACK loss 30 % without and
with the Ba-report resync, and one Monte Carlo perturbation).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

HASHES = Path(__file__).with_name("hashes.json")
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
    return out


def flight_arrays(over: dict[str, Any]) -> dict[str, np.ndarray]:
    """Fly one golden case in process; the named per-tick arrays."""
    from common.scenario import load_scenario
    from deploy.inprocess import fly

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


def compute(names: list[str] | None = None) -> dict[str, str]:
    out = {}
    for name, over in cases():
        if names is None or name in names:
            out[name] = digest(flight_arrays(over))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.golden.flights", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help=f"write {HASHES.name}")
    args = ap.parse_args(argv)
    got = {}
    all_cases = cases()
    for i, (name, over) in enumerate(all_cases):
        got[name] = digest(flight_arrays(over))
        print(f"[{i + 1}/{len(all_cases)}] {name} {got[name][:16]}", file=sys.stderr)
    if args.write:
        HASHES.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        print(f"wrote {len(got)} hashes to {HASHES}")
        return 0
    want = json.loads(HASHES.read_text())
    bad = [n for n in want if got.get(n) != want[n]]
    print(f"{len(want) - len(bad)} of {len(want)} golden flights identical")
    for n in bad:
        print(f"  differs: {n}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
