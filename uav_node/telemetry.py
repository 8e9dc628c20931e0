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


def declare_view(rec: Recorder, view: ViewSettings) -> None:
    """The map's origin and how often the aircraft shows (metadata ``VIEW_META``): the
    writer makes /uav/location and /uav/pose from the ticks' state (hold_tick), the live
    view too, rather than the UAV on its loop."""
    rec.add_metadata(signals.VIEW_META, wellknown.view_metadata(view))


def hold_tick(rec: Recorder, t_ns: int, k: int, Ts: float, uav: UavFrontEnd, ack_raw: bytes,
              acked: int, h_ref: float, on_time: bool, latency_us: float,
              view: ViewSettings | None = None) -> None:
    """The ACK as sent and the UAV's signals of tick k (after ``act``: truth, sensors and
    actuators, packed, :mod:`common.signals`; with ``view``, declared, the aircraft on the
    map and in 3D every ``view.every_ticks`` ticks are made from them too), held with what
    the UAV held of the tick (its sensor packet, the control packets that came) for
    ``rec.hand()``, once every ACK of the step is out (a fleet's burst, #13)."""
    rec.held.append(("/uav/tx/ack", t_ns, ack_raw))
    ba = uav.ba
    n = len(signals.UAV_TOPICS)       # the messages the frame makes, as counted by rec
    if view is not None and k % view.every_ticks == 0:
        n += len(signals.VIEW_TOPICS)
    rec.held_packed.append((signals.UAV_TICK, t_ns, signals.pack_uav_tick(
        k, Ts, uav.x, uav.y, uav.u_a, int(ba.tick), int(ba.index), acked, on_time,
        bool(uav.safe_mode), h_ref, latency_us), n))
