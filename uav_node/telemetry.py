"""What the UAV records each tick: its row of the :class:`TickRecord` and its MCAP channels
(``common/channels.py``).  The in-process loop and the UAV node both call these."""

from __future__ import annotations

from cloudwing.common import signals, wellknown
from cloudwing.common.flight_model import PHI, THETA, D
from cloudwing.common.measurement import Y_PSI, Y_VA
from cloudwing.common.recorder import Recorder
from cloudwing.common.scenario import ViewSettings
from cloudwing.common.tick_record import TickRecord
from cloudwing.uav_node.frontend import UavFrontEnd
from cloudwing.uav_node.plant import SERVO0


def record_tick(rec: TickRecord, k: int, uav: UavFrontEnd, h_ref: float, on_time: bool,
                latency_us: float) -> None:
    x, u, y = uav.x, uav.u_a, uav.y
    rec.add_uav(k, x, (k * rec.Ts, -x[D], h_ref, x[THETA], x[PHI], y[Y_PSI], y[Y_VA], on_time,
                       uav.ba.tick, uav.ba.index, uav.safe_mode, u[0], u[1], u[2], u[3],
                       x[SERVO0], latency_us))


def write_tick(rec: Recorder, t_ns: int, k: int, Ts: float, uav: UavFrontEnd, ack_raw: bytes,
               acked: int, h_ref: float, on_time: bool, latency_us: float,
               view: ViewSettings | None = None) -> None:
    """The ACK as sent and the UAV's signals of tick k (after ``act``: truth, sensors and
    actuators, packed, :mod:`common.signals`); every ``view.every_ticks`` ticks the
    aircraft on the map and in 3D (well-known schemas).  Handed to ``rec`` with what the
    UAV held of the tick (its sensor packet, the control packets that came)."""
    held = rec.held
    held.append(("/uav/tx/ack", t_ns, ack_raw))
    if view is not None and k % view.every_ticks == 0:
        t_abs = t_ns + getattr(rec, "time_origin_ns", 0)
        origin = (view.origin_lat_deg, view.origin_lon_deg, view.origin_alt_m)
        held += (("/uav/location", t_ns, wellknown.location_fix(t_abs, uav.x, origin)),
                 ("/uav/pose", t_ns, wellknown.frame_transform(t_abs, uav.x)))
    ba = uav.ba
    rec.held_packed.append((signals.UAV_TICK, t_ns, signals.pack_uav_tick(
        k, Ts, uav.x, uav.y, uav.u_a, int(ba.tick), int(ba.index), acked, on_time,
        bool(uav.safe_mode), h_ref, latency_us), len(signals.UAV_TOPICS)))
    rec.hand()
