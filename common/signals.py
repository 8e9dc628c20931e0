"""A tick's JSON signals (``common/channels.py``) from plain numbers, and their packed form.

A node does not build its tick's signal dicts nor serialise them on its loop: it packs
the numbers they are made of (a struct and a few arrays' bytes) into one frame
(:meth:`common.recorder.Recorder.write_all`).  Its writer process makes the JSON
messages from it with the functions here when the recording ends: the same messages, byte
for byte, at the same log times (tests/test_signals.py).  Issue #13: building and
serialising some ten dicts a tick was most of what recording cost a lockstep flight, and
on two cores a writer that made them while the flight ran took the same time from it.

The writer, and the reader of a stream file whose writer was killed before it made them
(:func:`common.recorder.iter_file`), import this module: it imports neither numpy nor
numba (the packers take float64 arrays and only call their ``tobytes``).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from typing import Any

from cloudwing.common.channels import INPUTS, LAT, LON, MEAS, STATE

_D = STATE.index("down_m")          # flight_model.D (tested)
_VA = MEAS.index("airspeed_m_s")    # measurement.Y_VA (tested)
Message = tuple[str, dict[str, Any]]
VIEW_META = "cloudwing_view"  # a UAV recording's map origin: its writer makes /uav/location
VIEW_TOPICS = ("/uav/location", "/uav/pose")   # and /uav/pose (common/wellknown.py)

CHANNELS = ("sensor", "control", "ack")     # the relay's packet channels, by index


# --------------------------------------------------------------------- the UAV's tick
def truth(k: int, Ts: float, x: list[float], h_ref: float, airspeed: float) -> dict[str, Any]:
    return {"tick": k, "t_s": k * Ts, "state": dict(zip(STATE, x, strict=True)),
            "h_m": -x[_D], "h_ref_m": h_ref, "airspeed_m_s": airspeed}


def sensors(k: int, y: list[float]) -> dict[str, Any]:
    return {"tick": k, "y": dict(zip(MEAS, y, strict=True))}


def actuators(k: int, u_a: list[float], ba_tick: int, ba_index: int, acked: int,
              on_time: bool, safe_mode: bool, latency_us: float) -> dict[str, Any]:
    out = {"tick": k, "u_a": dict(zip(INPUTS, u_a, strict=True)),
           "ba_tick": ba_tick, "ba_index": ba_index, "acked_tick": acked,
           "ack": int(acked == k), "on_time": int(on_time), "safe_mode": safe_mode}
    if math.isfinite(latency_us):       # absent, not null (common/channels.py)
        out["latency_us"] = latency_us
    return out


# k, acked tick, Ba's tick and index, flags (on time, safe mode), Ts, h_ref, latency
_UAV = struct.Struct("<qqqqBddd")
_N_X, _N_Y, _N_U = len(STATE), len(MEAS), len(INPUTS)
UAV_TOPICS = ("/uav/truth", "/uav/sensors", "/uav/actuators")


def pack_uav_tick(k: int, Ts: float, x: Any, y: Any, u_a: Any, ba_tick: int, ba_index: int,
                  acked: int, on_time: bool, safe_mode: bool, h_ref: float,
                  latency_us: float) -> bytes:
    """The UAV's tick (:func:`expand_uav_tick`): /uav/truth, sensors, actuators."""
    return b"".join((_UAV.pack(k, acked, ba_tick, ba_index, bool(on_time) | bool(safe_mode) << 1,
                               Ts, h_ref, latency_us),
                     _f64(x, _N_X), _f64(y, _N_Y), _f64(u_a, _N_U)))


def uav_tick_state(b: bytes) -> tuple[int, list[float]]:
    """(k, x) of a UAV tick's frame: what the aircraft's well-known messages are made of."""
    return _UAV.unpack_from(b)[0], _floats(b, _UAV.size, _N_X)[0]


def expand_uav_tick(b: bytes) -> Iterator[Message]:
    k, acked, ba_tick, ba_index, flags, Ts, h_ref, latency_us = _UAV.unpack_from(b)
    at = _UAV.size
    x, at = _floats(b, at, _N_X)
    y, at = _floats(b, at, _N_Y)
    u_a, at = _floats(b, at, _N_U)
    _end(b, at)
    yield "/uav/truth", truth(k, Ts, x, h_ref, y[_VA])
    yield "/uav/sensors", sensors(k, y)
    yield "/uav/actuators", actuators(k, u_a, ba_tick, ba_index, acked, bool(flags & 1),
                                      bool(flags & 2), latency_us)


# ------------------------------------------------------------------- the Cloud's tick
def estimate(tick: int, mu: int, x_lon: list[float], x_lat: list[float],
             P_lon_diag: list[float], P_lat_diag: list[float], h_hat: float,
             psi_hat: float) -> dict[str, Any]:
    return {"tick": tick, "mu": mu,
            "x_lon": dict(zip(LON, x_lon, strict=True)),
            "x_lat": dict(zip(LAT, x_lat, strict=True)),
            "P_lon_diag": P_lon_diag, "P_lat_diag": P_lat_diag,
            "h_hat_m": h_hat, "psi_hat_rad": psi_hat}


def references(tick: int, h_ref: float, theta_ref: float, phi_ref: float) -> dict[str, Any]:
    return {"tick": tick, "h_ref_m": h_ref, "theta_ref_rad": theta_ref,
            "phi_ref_rad": phi_ref}


def mpc(tick: int, controller: str, seq_columns: list[list[float]], status: str,
        solve_us: float) -> dict[str, Any]:
    return {"tick": tick, "controller": controller,
            "sequence": dict(zip(INPUTS, seq_columns, strict=True)),
            "status": status, "solve_us": solve_us}


def bc(tick: int, acked_tick: int, ack: int, bc_tick: int, bc_index: int,
       u_kf: list[float]) -> dict[str, Any]:
    return {"tick": tick, "acked_tick": acked_tick, "ack": ack, "bc_tick": bc_tick,
            "bc_index": bc_index, "u_kf": dict(zip(INPUTS, u_kf, strict=True))}


# tick, mu, rows of P(k), h_ref, h_hat, theta_ref, phi_ref, psi_hat, solve_us, then the
# controller's and the status's lengths
_CLOUD = struct.Struct("<qqHddddddHH")
_NL, _NA = len(LON), len(LAT)
N_EST = 2 * (_NL + _NA)      # x_lon, x_lat, then P_lon's diagonal and P_lat's
CLOUD_TOPICS = ("/cloud/estimate", "/cloud/references", "/cloud/mpc")


def pack_cloud_tick(tick: int, mu: int, est: Any, seq: Any, h_ref: float, h_hat: float,
                    theta_ref: float, phi_ref: float, psi_hat: float, controller: str,
                    status: str, solve_us: float) -> bytes:
    """The Cloud's sensor half (:func:`expand_cloud_tick`): /cloud/estimate, references,
    mpc.  ``est``: x_lon, x_lat and both covariances' diagonals (N_EST numbers); ``seq``:
    P(k), (rows, 4)."""
    c, s = controller.encode(), status.encode()
    return b"".join((_CLOUD.pack(tick, mu, len(seq), h_ref, h_hat, theta_ref, phi_ref,
                                 psi_hat, solve_us, len(c), len(s)), c, s,
                     _f64(est, N_EST), _f64(seq, len(seq) * _N_U)))


def expand_cloud_tick(b: bytes) -> Iterator[Message]:
    (tick, mu, rows, h_ref, h_hat, theta_ref, phi_ref, psi_hat, solve_us, nc,
     ns) = _CLOUD.unpack_from(b)
    at = _CLOUD.size
    controller, at = _take(b, at, nc)
    status, at = _take(b, at, ns)
    est, at = _floats(b, at, N_EST)
    flat, at = _floats(b, at, rows * _N_U)
    _end(b, at)
    x_lon, x_lat = est[:_NL], est[_NL:_NL + _NA]
    yield "/cloud/estimate", estimate(tick, mu, x_lon, x_lat, est[_NL + _NA:2 * _NL + _NA],
                                      est[2 * _NL + _NA:], h_hat, psi_hat)
    yield "/cloud/references", references(tick, h_ref, theta_ref, phi_ref)
    yield "/cloud/mpc", mpc(tick, controller, [flat[i::_N_U] for i in range(_N_U)], status,
                            solve_us)


_BC = struct.Struct("<qqqqq")
BC_TOPICS = ("/cloud/bc",)


def pack_bc(tick: int, acked_tick: int, ack: int, bc_tick: int, bc_index: int,
            u_kf: Any) -> bytes:
    return _BC.pack(tick, acked_tick, ack, bc_tick, bc_index) + _f64(u_kf, _N_U)


def expand_bc(b: bytes) -> Iterator[Message]:
    tick, acked_tick, ack, bc_tick, bc_index = _BC.unpack_from(b)
    u_kf, at = _floats(b, _BC.size, _N_U)
    _end(b, at)
    yield "/cloud/bc", bc(tick, acked_tick, ack, bc_tick, bc_index, u_kf)


# ------------------------------------------------------------------ the relay's packet
def decision(tick: int, channel: str, outcome: str, delay_s: float,
             release_tick: int) -> dict[str, Any]:
    return {"tick": tick, "channel": channel, "outcome": outcome, "delay_s": delay_s,
            "release_tick": release_tick}


_DECISION = struct.Struct("<BqqdH")     # channel, tick, release tick, delay, outcome's length
RELAY_TOPICS = ("/relay/decisions",)


def pack_decisions(decisions: list[Any]) -> bytes:
    """A packet's decisions (objects with channel, tick, outcome, delay_s, release_tick:
    netem.relay_core.Decision), :func:`expand_decisions`."""
    parts = []
    for d in decisions:
        o = d.outcome.encode()
        parts += (_DECISION.pack(CHANNELS.index(d.channel), d.tick, d.release_tick,
                                 d.delay_s, len(o)), o)
    return b"".join(parts)


def expand_decisions(b: bytes) -> Iterator[Message]:
    at = 0
    while at < len(b):
        c, tick, release, delay_s, n = _DECISION.unpack_from(b, at)
        outcome, at = _take(b, at + _DECISION.size, n)
        yield "/relay/decisions", decision(tick, CHANNELS[c], outcome, delay_s, release)


# ---------------------------------------------------------------------------- shared
# a packed frame's kind is its index here (the node and its writer are one install)
EXPANDERS = (expand_uav_tick, expand_cloud_tick, expand_bc, expand_decisions)
TOPICS = (UAV_TOPICS, CLOUD_TOPICS, BC_TOPICS, RELAY_TOPICS)   # what each may write
UAV_TICK, CLOUD_TICK, BC, DECISIONS = range(len(EXPANDERS))
PACKED_TOPICS = frozenset(t for ts in TOPICS for t in ts)


class PackedError(ValueError):
    """A packed frame its expander cannot read (a node's bug, or a damaged file)."""


def expand(kind: int, payload: bytes) -> list[Message]:
    """The JSON signals (topic, dict) of one packed frame, all of them or a PackedError: a
    frame is recorded whole or not at all."""
    if not 0 <= kind < len(EXPANDERS):
        raise PackedError(f"unknown packed kind {kind}")
    try:
        return list(EXPANDERS[kind](payload))
    except (struct.error, IndexError, UnicodeDecodeError, ValueError) as exc:
        raise PackedError(f"packed kind {kind}: {type(exc).__name__}: {exc}") from None


def _f64(a: Any, n: int) -> bytes:
    """``n`` float64 numbers of array ``a`` as bytes (a wrong type or size is the caller's
    bug)."""
    if getattr(getattr(a, "dtype", None), "char", None) != "d" or a.size != n:
        raise ValueError(f"a packed signal needs {n} float64 numbers, got "
                         f"{getattr(a, 'size', '?')} of {getattr(a, 'dtype', type(a))}")
    return a.tobytes()


def _floats(b: bytes, at: int, n: int) -> tuple[list[float], int]:
    return list(struct.unpack_from(f"<{n}d", b, at)), at + 8 * n


def _take(b: bytes, at: int, n: int) -> tuple[str, int]:
    """``n`` bytes of UTF-8 text; a frame cut short is refused, not read short."""
    if at + n > len(b):
        raise ValueError(f"{n} bytes of text announced, {len(b) - at} left")
    return b[at:at + n].decode(), at + n


def _end(b: bytes, at: int) -> None:
    if at != len(b):
        raise ValueError(f"{len(b) - at} bytes after the frame's end")
