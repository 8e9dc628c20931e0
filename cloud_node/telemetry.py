"""What the Cloud records each tick (channels in ``common/channels.py``), as plain dicts."""

from __future__ import annotations

from typing import Any

import numpy as np

from cloud_node.cloud import Cloud
from common.channels import INPUTS, LAT, LON


def estimate(k: int, c: Cloud) -> dict[str, Any]:
    t = c.telemetry
    return {"tick": k, "mu": int(t["mu"]), "x_lon": dict(zip(LON, c.s_lon_post.tolist(),
                                                             strict=True)),
            "x_lat": dict(zip(LAT, c.s_lat_post.tolist(), strict=True)),
            "P_lon_diag": c.P_lon_post_diag.tolist(), "P_lat_diag": c.P_lat_post_diag.tolist(),
            "h_hat_m": float(t["h_hat_m"]), "psi_hat_rad": float(c.psi_hat_post)}


def references(k: int, c: Cloud) -> dict[str, Any]:
    t = c.telemetry
    return {"tick": k, "h_ref_m": float(t["h_ref_m"]),
            "theta_ref_rad": float(t["theta_ref_rad"]), "phi_ref_rad": float(t["phi_ref_rad"])}


def mpc(k: int, c: Cloud, seq: np.ndarray, solve_us: float) -> dict[str, Any]:
    return {"tick": k, "controller": c.kind, "sequence": seq.tolist(),
            "status": str(c.telemetry["solver_status"]), "solve_us": solve_us}


def bc(k: int, c: Cloud, acked_tick: int) -> dict[str, Any]:
    return {"tick": k, "acked_tick": int(acked_tick), "ack": int(acked_tick == k),
            "bc_tick": int(c.bc.tick), "bc_index": int(c.bc.index),
            "u_kf": dict(zip(INPUTS, c.u_kf.tolist(), strict=True))}
