"""``cloudwing uav``: the UAV front-end as its own process, over Zenoh.

Per tick, the order of NOTES §11 (the same calls as the in-process loop):
sample y(k) and publish it -> wait for the control outcome of tick k -> offer every
control packet that has arrived to Ba, apply u_a(k), publish the ACK -> advance the plant.

Real time: the clock drives; P(k) is applied as soon as it arrives (event-driven
actuators), or Ba plays at the actuation deadline.  Lockstep: virtual time; the outcome
of tick k is the packet or the relay's notice.  When the Cloud (or the relay) is gone the
UAV does not wait: Ba plays out, then the safe mode of :mod:`uav_node.failsafe`.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.airframe import load_named_airframe
from common.flight_model import PHI, THETA, D
from common.measurement import Y_VA
from common.metrics import drop_metrics, tracking_metrics
from common.packets import (
    AckPacket,
    ControlPacket,
    DecodeError,
    RelayNotice,
    SensorPacket,
    decode,
    encode,
)
from common.recorder import Recorder
from common.reference import AltitudeReference
from common.scenario import Scenario
from common.tick_inbox import TickInbox
from common.transport import StopFlag, ZenohNode, ZenohOptions, rx_key, tx_key
from uav_node import telemetry
from uav_node.frontend import UavFrontEnd
from uav_node.plant import N_PLANT


@dataclass(frozen=True)
class UavNodeSettings:
    uav_id: str = "uav1"
    timing: str = "realtime"              # realtime | lockstep
    actuation_deadline: float = 0.6       # fraction of Ts after the sample (real time)
    stall_timeout_s: float = 2.0          # lockstep: give up on a tick's outcome after this
    wait_for_peers_s: float = 30.0        # before the first tick: relay and Cloud tokens
    progress_every_s: float = 5.0
    trajectory: str | None = None         # .npz of every tick
    quiet: bool = False


class UavRecord:
    """Truth and buffer state per tick, for the summary and the determinism test."""

    def __init__(self, ticks: int) -> None:
        self.state = np.full((ticks, N_PLANT), np.nan)
        self.u_a = np.full((ticks, 4), np.nan)
        self.cols = {k: np.full(ticks, np.nan) for k in (
            "h_ref_m", "airspeed_m_s", "ack", "ba_tick", "ba_index", "safe_mode",
            "latency_us")}
        self.n = 0

    def add(self, k: int, uav: UavFrontEnd, h_ref: float, ack: int, latency_us: float) -> None:
        self.state[k] = uav.x
        self.u_a[k] = uav.u_a
        c = self.cols
        c["h_ref_m"][k], c["airspeed_m_s"][k], c["ack"][k] = h_ref, uav.y[Y_VA], ack
        c["ba_tick"][k], c["ba_index"][k] = uav.ba.tick, uav.ba.index
        c["safe_mode"][k], c["latency_us"][k] = uav.safe_mode, latency_us
        self.n = k + 1


def _say(quiet: bool, msg: str) -> None:
    if not quiet:
        print(f"[uav] {msg}", file=sys.stderr, flush=True)


def run(sc: Scenario, seed: int, zopts: ZenohOptions, s: UavNodeSettings,
        stop: StopFlag | None = None, rec: Recorder | None = None) -> dict[str, Any]:
    """Fly the scenario as the UAV process; returns the summary it also prints."""
    stop = stop or StopFlag()
    af = load_named_airframe(sc.flight.airframe)
    uav = UavFrontEnd(af, sc, seed)
    warm = UavFrontEnd(af, sc, seed)         # load every compiled kernel before tick 0
    warm.sample(0)
    warm.actuate(0, [])
    warm.advance()
    href = AltitudeReference(sc)
    Ts = sc.flight.Ts_s
    Ts_ns = int(round(Ts * 1e9))
    lockstep = s.timing == "lockstep"
    ticks = sc.ticks
    hist = UavRecord(ticks)
    control = TickInbox()
    errors: dict[str, int] = {}
    counts: dict[str, Any] = {"control_received": 0, "control_on_time": 0, "deadline_misses": 0,
              "stalls": 0, "overruns": 0, "safe_mode_ticks": 0, "notices": 0}
    node = ZenohNode("uav", s.uav_id, zopts).open()
    try:
        pub_s = node.publisher(tx_key(s.uav_id, "sensor"))
        pub_a = node.publisher(tx_key(s.uav_id, "ack"))
        node.subscribe(rx_key(s.uav_id, "control"), "control")
        node.watch_alive(("cloud", "relay"))
        node.declare_alive()
        _say(s.quiet, f"{s.uav_id}: {s.timing}, {ticks} ticks of {Ts * 1e3:.0f} ms, seed {seed}; "
             f"waiting for relay and Cloud")
        t_wait = time.monotonic() + s.wait_for_peers_s
        early: list[Any] = []   # arrivals before the flight: counted and recorded, not dropped
        while not (node.alive["cloud"] and node.alive["relay"]) and not stop.set:
            if time.monotonic() > t_wait:
                if lockstep:
                    raise TimeoutError(f"relay or Cloud not alive after {s.wait_for_peers_s} s")
                _say(s.quiet, "relay or Cloud not alive yet: flying on Ba and safe mode")
                break
            item = node.get(0.05)
            if item is not None and item.tag != "alive":
                early.append(item)
        time.sleep(0.3)   # let the routes of the peers' subscribers settle (NOTES §10)
        was_lost = False
        pacing = False
        t0 = time.monotonic_ns()
        send_mono: dict[int, int] = {}

        t_log = [0]        # log time of the tick being flown (virtual in lockstep)

        def pump(item: Any) -> None:
            if item.tag == "alive":
                return
            if rec is not None:
                rec.write("/uav/rx/control", t_log[0] if lockstep else item.t_wall_ns, item.data)
            try:
                msg = decode(item.data)
            except DecodeError as exc:
                errors[exc.reason] = errors.get(exc.reason, 0) + 1
                return
            if isinstance(msg, ControlPacket) and msg.uav_id == s.uav_id:
                counts["control_received"] += 1
                control.add_packet(msg.tick, (msg, item.t_mono_ns))
            elif isinstance(msg, RelayNotice) and msg.uav_id == s.uav_id \
                    and msg.channel == "control":
                counts["notices"] += 1
                control.add_notice(msg.tick, msg.reason)
            else:
                errors["unexpected"] = errors.get("unexpected", 0) + 1

        for item in early:
            pump(item)
        next_progress = s.progress_every_s
        t_start = time.perf_counter()
        for k in range(ticks):
            if stop.set:
                break
            peers_up = node.alive["cloud"] and node.alive["relay"]
            uav.cloud_lost = not node.alive["cloud"]
            if uav.cloud_lost != was_lost:
                _say(s.quiet, f"tick {k}: Cloud {'gone' if uav.cloud_lost else 'back'}")
                was_lost = uav.cloud_lost
            if lockstep and not peers_up and not pacing:
                t0 = time.monotonic_ns() - k * Ts_ns   # nobody to wait on: the clock drives
            pacing = lockstep and not peers_up
            t_k = t0 + k * Ts_ns
            if not lockstep or pacing:
                now = time.monotonic_ns()
                if now < t_k:
                    time.sleep((t_k - now) / 1e9)
                elif now - t_k > 2_000_000 and not lockstep:
                    counts["overruns"] += 1
            y = uav.sample(k)
            t_ns = t_log[0] = k * Ts_ns if lockstep else time.time_ns()
            raw = encode(SensorPacket(s.uav_id, k, t_ns, tuple(y.tolist()), *uav.ba.report,
                                      uav.safe_mode))
            pub_s.put(raw)
            if rec is not None:
                rec.write("/uav/tx/sensors", t_ns, raw)
            send_mono[k] = time.monotonic_ns()
            # the control outcome of tick k
            if lockstep:
                deadline = time.monotonic_ns() + int(s.stall_timeout_s * 1e9)
            else:
                deadline = t_k + int(s.actuation_deadline * Ts_ns)
            while not control.resolved(k) and not stop.set:
                if lockstep and not (node.alive["cloud"] and node.alive["relay"]):
                    break
                left = deadline - time.monotonic_ns()
                if left <= 0:
                    counts["stalls" if lockstep else "deadline_misses"] += 1
                    break
                item = node.get(left / 1e9)
                if item is not None:
                    pump(item)
            while True:                             # whatever else is already queued
                item = node.get(0.0) if not lockstep else None
                if item is None:
                    break
                pump(item)
            arrived = control.take_all(k)
            latency = float("nan")
            offers = []
            for pkt, t_arr in arrived:
                offers.append((pkt.tick, pkt.u_array))
                if pkt.tick == k:
                    counts["control_on_time"] += 1
                    latency = (t_arr - send_mono[k]) / 1e3
            acked = uav.actuate(k, offers)
            t_ns = k * Ts_ns if lockstep else time.time_ns()
            raw = encode(AckPacket(s.uav_id, k, t_ns, acked, uav.ba.tick, uav.ba.index,
                                   uav.safe_mode))
            pub_a.put(raw)
            if rec is not None:
                t_rec = k * Ts_ns if lockstep else t_ns
                rec.write("/uav/tx/ack", t_rec, raw)
                rec.write("/uav/truth", t_rec, telemetry.truth(k, Ts, uav, href(k)))
                rec.write("/uav/sensors", t_rec, telemetry.sensors(k, y))
                rec.write("/uav/actuators", t_rec, telemetry.actuators(
                    k, uav, acked, latency == latency, latency))
            counts["safe_mode_ticks"] += int(uav.safe_mode)
            hist.add(k, uav, href(k), int(acked == k), latency)
            send_mono.pop(k - 5, None)
            uav.advance()
            if not np.all(np.isfinite(uav.x)):
                _say(s.quiet, f"tick {k}: the plant state is no longer finite; stopping")
                break
            if (k + 1) * Ts >= next_progress:
                next_progress += s.progress_every_s
                n = hist.n
                _say(s.quiet, f"t = {n * Ts:5.1f} s  h = {-uav.x[D]:6.1f} m (ref {href(k):.0f})  "
                     f"control on time {counts['control_on_time'] / max(n, 1):.0%}"
                     + ("  SAFE MODE" if uav.safe_mode else ""))
        counts["wall_s"] = time.perf_counter() - t_start
    finally:
        node.close()
    summary = summarise(sc, hist, counts, errors, s)
    if s.trajectory:
        n = hist.n
        np.savez_compressed(s.trajectory, state=hist.state[:n], u_a=hist.u_a[:n],
                            **{k: v[:n] for k, v in hist.cols.items()})
    return summary


def summarise(sc: Scenario, rec: UavRecord, counts: dict[str, Any], errors: dict[str, int],
              s: UavNodeSettings) -> dict[str, Any]:
    n = rec.n
    x = rec.state[:n]
    m = tracking_metrics(-x[:, D], rec.cols["h_ref_m"][:n], x[:, THETA], x[:, PHI],
                         rec.cols["airspeed_m_s"][:n], sc.flight.airspeed_mps, sc.flight.Ts_s,
                         sc.ticks, sc.stability)
    m.update(drop_metrics("actuator", rec.cols["ack"][:n]))
    lat = rec.cols["latency_us"][:n]
    lat = lat[np.isfinite(lat)]
    m.update({
        "node": "uav", "uav_id": s.uav_id, "timing": s.timing, **counts,
        "deadline_miss_rate": counts["deadline_misses"] / max(n, 1),
        "decode_errors": errors,
        "latency_sensor_to_actuator_us_p50": float(np.percentile(lat, 50)) if len(lat) else None,
        "latency_sensor_to_actuator_us_p99": float(np.percentile(lat, 99)) if len(lat) else None,
    })
    return m


def print_summary(summary: dict[str, Any]) -> None:
    print(json.dumps(summary), flush=True)
