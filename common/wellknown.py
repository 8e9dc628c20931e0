"""Foxglove's well-known schemas, so any viewer shows the flight without knowing cloudwing.

The aircraft on a map (``foxglove.LocationFix``: latitude and longitude from north/east
about a configurable origin, on the WGS-84 ellipsoid's local radii), its pose in 3D
(``foxglove.FrameTransform`` from ``world``, east-north-up at that origin, to ``uav``,
forward-left-up body axes) and the nodes' log lines (``foxglove.Log``).  Messages are
protobuf, encoded with the schemas the ``foxglove-sdk`` package ships, so a recording
and the live view carry the very bytes Foxglove's own SDK would write.
"""

from __future__ import annotations

import math
from typing import Any

from foxglove import messages as fm

# flight_model's state indices (tested): the writer process and readers of a stream file
# make the aircraft's messages too, and import neither numpy nor numba
PHI, THETA, PSI, N, E, D = 6, 7, 8, 9, 10, 11

WGS84_A = 6378137.0                  # semi-major axis [m]
WGS84_E2 = 6.69437999014e-3          # first eccentricity squared

SCHEMAS = {name: cls.get_schema() for name, cls in (
    ("foxglove.LocationFix", fm.LocationFix), ("foxglove.FrameTransform", fm.FrameTransform),
    ("foxglove.Log", fm.Log))}

LEVELS = {"debug": fm.LogLevel.Debug, "info": fm.LogLevel.Info,
          "warning": fm.LogLevel.Warning, "error": fm.LogLevel.Error}


def _stamp(t_ns: int) -> Any:
    return fm.Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def geodetic(north_m: float, east_m: float, down_m: float, lat0_deg: float, lon0_deg: float,
             alt0_m: float) -> tuple[float, float, float]:
    """(latitude deg, longitude deg, altitude m) of a local NED offset from the origin;
    the meridian and prime-vertical radii at the origin (flat earth: metres of error only
    kilometres away)."""
    lat0 = math.radians(lat0_deg)
    s2 = math.sin(lat0) ** 2
    r_n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * s2)
    r_m = r_n * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2)
    return (lat0_deg + math.degrees(north_m / r_m),
            lon0_deg + math.degrees(east_m / (r_n * math.cos(lat0))), alt0_m - down_m)


def location_fix(t_ns: int, x: Any, origin: tuple[float, float, float]) -> bytes:
    lat, lon, alt = geodetic(float(x[N]), float(x[E]), float(x[D]), *origin)
    return fm.LocationFix(timestamp=_stamp(t_ns), frame_id="uav", latitude=lat,
                          longitude=lon, altitude=alt).encode()


def enu_quaternion(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the body's forward-left-up axes in east-north-up, from the NED
    Euler angles (yaw psi, pitch theta, roll phi)."""
    # ENU <- FLU = (ENU <- NED)(NED <- FRD)(FRD <- FLU): a yaw of pi/2 - psi about up,
    # then the pitch -theta about the left axis and the roll phi about forward
    yaw, pitch, roll = math.pi / 2.0 - psi, -theta, phi
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def frame_transform(t_ns: int, x: Any) -> bytes:
    qx, qy, qz, qw = enu_quaternion(float(x[PHI]), float(x[THETA]), float(x[PSI]))
    return fm.FrameTransform(
        timestamp=_stamp(t_ns), parent_frame_id="world", child_frame_id="uav",
        translation=fm.Vector3(x=float(x[E]), y=float(x[N]), z=-float(x[D])),
        rotation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw)).encode()


def view_metadata(view: Any) -> dict[str, str]:
    """A recording's ``signals.VIEW_META`` from a scenario's ViewSettings: the UAV records
    its ticks' state (packed), and the writer makes /uav/location and /uav/pose from it
    (issue #13: two protobuf messages every few ticks were the heaviest of the UAV's
    records)."""
    return {"origin_lat_deg": repr(float(view.origin_lat_deg)),
            "origin_lon_deg": repr(float(view.origin_lon_deg)),
            "origin_alt_m": repr(float(view.origin_alt_m)),
            "every_ticks": str(int(view.every_ticks))}


class View:
    """The aircraft's messages of a UAV tick, as a recording's VIEW_META says (a bad value:
    ValueError)."""

    def __init__(self, meta: dict[str, str]) -> None:
        self.origin = (float(meta["origin_lat_deg"]), float(meta["origin_lon_deg"]),
                       float(meta["origin_alt_m"]))
        self.every = int(meta["every_ticks"])
        if self.every < 1:
            raise ValueError(f"every_ticks must be >= 1, got {self.every}")

    def messages(self, k: int, t_ns: int, x: Any) -> list[tuple[str, bytes]]:
        """(topic, protobuf) of tick k at log time ``t_ns`` (the recording's own, its time
        origin included), state ``x``; none between every ``every``-th tick."""
        if k % self.every:
            return []
        return [("/uav/location", location_fix(t_ns, x, self.origin)),   # signals.VIEW_TOPICS
                ("/uav/pose", frame_transform(t_ns, x))]


def log(t_ns: int, node: str, text: str, level: str = "info") -> bytes:
    return fm.Log(timestamp=_stamp(t_ns), level=LEVELS[level], message=text,
                  name=node).encode()


def write_log(rec: Any, t_ns: int, node: str, text: str, level: str = "info") -> None:
    """A node's log line as ``/log`` (``t_ns`` the node's log time; the message's own
    timestamp includes the recording's time origin, as Foxglove shows it)."""
    if rec is not None:
        rec.write("/log", t_ns, log(t_ns + getattr(rec, "time_origin_ns", 0), node, text,
                                    level))
