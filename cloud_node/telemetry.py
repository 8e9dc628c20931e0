"""What the Cloud records each tick: its row of the :class:`TickRecord` and its MCAP
channels (``common/channels.py``), from the Cloud's typed outputs of the tick."""

from __future__ import annotations

import numpy as np

from cloudwing.cloud_node.cloud import BcTick, CloudTick
from cloudwing.cloud_node.tick_kernel import S_P_LAT, S_P_LON, S_X_LAT, S_X_LON
from cloudwing.common import signals
from cloudwing.common.recorder import Recorder
from cloudwing.common.tick_record import TickRecord

# x_lon, x_lat and the diagonals of P_lon and P_lat in the Cloud's state vector, in the
# order signals.pack_cloud_tick takes them
_EST = np.r_[S_X_LON:S_X_LON + 4, S_X_LAT:S_X_LAT + 4, S_P_LON:S_P_LON + 16:5,
             S_P_LAT:S_P_LAT + 16:5]


def record_tick(rec: TickRecord, ct: CloudTick, bt: BcTick, step_us: float) -> None:
    rec.add_cloud(ct.tick, (ct.h_hat_m, ct.theta_ref_rad, ct.phi_ref_rad, ct.mu, bt.ack,
                            bt.bc_index, step_us),
                  bt.x_lon_prior, bt.x_lat_prior, bt.P_lon_prior_diag)


def hold_control(rec: Recorder, t_ns: int, ct: CloudTick, controller: str, solve_us: float,
                 raw: bytes | None) -> None:
    """P(k) as sent (``raw``, None when it was not published) and the Cloud's signals
    (estimate, references, mpc, packed: :mod:`common.signals`), held for ``rec.hand()``."""
    if raw is not None:
        rec.held.append(("/cloud/tx/control", t_ns, raw))
    rec.held_packed.append((signals.CLOUD_TICK, t_ns, signals.pack_cloud_tick(
        ct.tick, ct.mu, ct.s[_EST], ct.seq, ct.h_ref_m, ct.h_hat_m, ct.theta_ref_rad,
        ct.phi_ref_rad, ct.psi_hat_rad, controller, ct.solver_status, solve_us),
        len(signals.CLOUD_TOPICS)))


def hold_bc(rec: Recorder, t_ns: int, bt: BcTick) -> None:
    """Bc's state after the ACK half of tick k (/cloud/bc, packed), held as above."""
    rec.held_packed.append((signals.BC, t_ns, signals.pack_bc(
        bt.tick, bt.acked_tick, bt.ack, bt.bc_tick, bt.bc_index, bt.u_kf), 1))
