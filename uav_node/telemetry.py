"""What the UAV records each tick: its row of the :class:`TickRecord` and its MCAP channels
(``common/channels.py``).  The in-process loop and the UAV node both call these."""

from __future__ import annotations

import math
from typing import Any

from cloudwing.common import wellknown
from cloudwing.common.channels import INPUTS, MEAS, STATE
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


def truth(k: int, Ts: float, uav: UavFrontEnd, h_ref: float) -> dict[str, Any]:
    x = uav.x.tolist()
    return {"tick": k, "t_s": k * Ts, "state": dict(zip(STATE, x, strict=True)),
            "h_m": -x[D], "h_ref_m": h_ref, "airspeed_m_s": float(uav.y[Y_VA])}


def sensors(k: int, y: Any) -> dict[str, Any]:
    return {"tick": k, "y": dict(zip(MEAS, y.tolist(), strict=True))}


def actuators(k: int, uav: UavFrontEnd, acked: int, on_time: bool,
              latency_us: float) -> dict[str, Any]:
    out = {"tick": k, "u_a": dict(zip(INPUTS, uav.u_a.tolist(), strict=True)),
           "ba_tick": int(uav.ba.tick), "ba_index": int(uav.ba.index), "acked_tick": acked,
           "ack": int(acked == k), "on_time": int(on_time), "safe_mode": bool(uav.safe_mode)}
    if math.isfinite(latency_us):       # absent, not null (common/channels.py)
        out["latency_us"] = latency_us
    return out


def write_tick(rec: Recorder, t_ns: int, k: int, Ts: float, uav: UavFrontEnd, ack_raw: bytes,
               acked: int, h_ref: float, on_time: bool, latency_us: float,
               view: ViewSettings | None = None) -> None:
    """The ACK as sent and the UAV's signals of tick k (after ``act``); every
    ``view.every_ticks`` ticks the aircraft on the map and in 3D (well-known schemas)."""
    rec.write("/uav/tx/ack", t_ns, ack_raw)
    rec.write("/uav/truth", t_ns, truth(k, Ts, uav, h_ref))
    rec.write("/uav/sensors", t_ns, sensors(k, uav.y))
    rec.write("/uav/actuators", t_ns, actuators(k, uav, acked, on_time, latency_us))
    if view is not None and k % view.every_ticks == 0:
        t_abs = t_ns + getattr(rec, "time_origin_ns", 0)
        origin = (view.origin_lat_deg, view.origin_lon_deg, view.origin_alt_m)
        rec.write("/uav/location", t_ns, wellknown.location_fix(t_abs, uav.x, origin))
        rec.write("/uav/pose", t_ns, wellknown.frame_transform(t_abs, uav.x))
