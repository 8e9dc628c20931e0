"""What the Cloud records each tick: its row of the :class:`TickRecord` and its MCAP
channels (``common/channels.py``), from the Cloud's typed outputs of the tick."""

from __future__ import annotations

from typing import Any

from cloudwing.cloud_node.cloud import BcTick, CloudTick
from cloudwing.common.channels import INPUTS, LAT, LON
from cloudwing.common.recorder import Recorder
from cloudwing.common.tick_record import TickRecord


def record_tick(rec: TickRecord, ct: CloudTick, bt: BcTick, step_us: float) -> None:
    rec.add_cloud(ct.tick, (ct.h_hat_m, ct.theta_ref_rad, ct.phi_ref_rad, ct.mu, bt.ack,
                            bt.bc_index, step_us),
                  bt.x_lon_prior, bt.x_lat_prior, bt.P_lon_prior_diag)


def estimate(ct: CloudTick) -> dict[str, Any]:
    return {"tick": ct.tick, "mu": ct.mu,
            "x_lon": dict(zip(LON, ct.x_lon.tolist(), strict=True)),
            "x_lat": dict(zip(LAT, ct.x_lat.tolist(), strict=True)),
            "P_lon_diag": ct.P_lon_diag.tolist(), "P_lat_diag": ct.P_lat_diag.tolist(),
            "h_hat_m": ct.h_hat_m, "psi_hat_rad": ct.psi_hat_rad}


def references(ct: CloudTick) -> dict[str, Any]:
    return {"tick": ct.tick, "h_ref_m": ct.h_ref_m, "theta_ref_rad": ct.theta_ref_rad,
            "phi_ref_rad": ct.phi_ref_rad}


def mpc(ct: CloudTick, controller: str, solve_us: float) -> dict[str, Any]:
    return {"tick": ct.tick, "controller": controller,
            "sequence": dict(zip(INPUTS, ct.seq.T.tolist(), strict=True)),
            "status": ct.solver_status, "solve_us": solve_us}


def bc(bt: BcTick) -> dict[str, Any]:
    return {"tick": bt.tick, "acked_tick": bt.acked_tick, "ack": bt.ack,
            "bc_tick": bt.bc_tick, "bc_index": bt.bc_index,
            "u_kf": dict(zip(INPUTS, bt.u_kf.tolist(), strict=True))}


def write_control(rec: Recorder, t_ns: int, ct: CloudTick, controller: str, solve_us: float,
                  raw: bytes | None) -> None:
    """P(k) as sent (``raw``, None when it was not published) and the Cloud's signals."""
    if raw is not None:
        rec.write("/cloud/tx/control", t_ns, raw)
    rec.write("/cloud/estimate", t_ns, estimate(ct))
    rec.write("/cloud/references", t_ns, references(ct))
    rec.write("/cloud/mpc", t_ns, mpc(ct, controller, solve_us))
