"""What the UAV records each tick (channels in ``common/channels.py``), as plain dicts."""

from __future__ import annotations

import math
from typing import Any

from common.channels import INPUTS, MEAS, STATE
from common.flight_model import D
from common.measurement import Y_VA
from uav_node.frontend import UavFrontEnd


def truth(k: int, Ts: float, uav: UavFrontEnd, h_ref: float) -> dict[str, Any]:
    x = uav.x.tolist()
    return {"tick": k, "t_s": k * Ts, "state": dict(zip(STATE, x, strict=True)),
            "h_m": -x[D], "h_ref_m": h_ref, "airspeed_m_s": float(uav.y[Y_VA])}


def sensors(k: int, y: Any) -> dict[str, Any]:
    return {"tick": k, "y": dict(zip(MEAS, y.tolist(), strict=True))}


def actuators(k: int, uav: UavFrontEnd, acked: int, on_time: bool,
              latency_us: float) -> dict[str, Any]:
    return {"tick": k, "u_a": dict(zip(INPUTS, uav.u_a.tolist(), strict=True)),
            "ba_tick": int(uav.ba.tick), "ba_index": int(uav.ba.index), "acked_tick": acked,
            "ack": int(acked == k), "on_time": int(on_time),
            "latency_us": latency_us if math.isfinite(latency_us) else None,
            "safe_mode": bool(uav.safe_mode)}
