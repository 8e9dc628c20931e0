"""The in-process closed loop: plant -> sensors -> channel -> Cloud -> channel -> Ba -> plant.

``fly`` runs the tick order of NOTES §11 with an in-memory network (:class:`MemoryLink`)
that applies the same ``netem`` fates the relay applies; the distributed nodes run the
very same ``UavFrontEnd`` and ``Cloud`` calls in the same order with Zenoh in place of
the link, so one seed gives one flight either way.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import numpy as np

from cloud_node.cloud import Cloud
from common.airframe import Airframe, load_named_airframe
from common.flight_model import PHI, THETA, D
from common.measurement import Y_PSI, Y_VA
from common.metrics import flight_metrics, in_envelope
from common.packets import AckPacket, ControlPacket, SensorPacket, encode
from common.recorder import Recorder
from common.reference import AltitudeReference
from common.scenario import Scenario
from netem.profile import (
    CHANNEL_NAMES,
    DELIVER,
    LOST,
    ChannelFates,
    Profile,
    delay_ticks,
    load_profile,
    profile_from_rates,
)
from uav_node.frontend import UavFrontEnd
from uav_node.plant import SERVO0


def scenario_profile(sc: Scenario) -> Profile:
    """The network the scenario asks for: a named profile, or Bernoulli rates per channel."""
    n = sc.network
    if n.profile:
        return load_profile(n.profile)
    return profile_from_rates(n.sensor_loss_rate, n.actuator_loss_rate, n.ack_loss_rate)


class MemoryLink:
    """Three channels whose packets meet the netem fate of their tick; delays in whole ticks."""

    def __init__(self, profile: Profile, seed: int, Ts: float) -> None:
        self.Ts = Ts
        self.fates = {c: ChannelFates(profile.channel(c), seed, c) for c in CHANNEL_NAMES}
        self.pending: dict[str, dict[int, list[tuple[int, Any]]]] = {
            c: defaultdict(list) for c in CHANNEL_NAMES}
        self.counts: dict[str, dict[str, int]] = {
            c: defaultdict(int) for c in CHANNEL_NAMES}
        self.last_fate: dict[str, Any] = {}
        self.last_outcome: dict[str, str] = {}

    def send(self, channel: str, tick: int, payload: Any) -> None:
        fate = self.fates[channel].decide(tick)
        self.last_fate[channel] = fate
        if fate is DELIVER:                  # the common case, kept short
            self.pending[channel][tick].append((tick, payload))
            self.counts[channel]["delivered"] += 1
            self.last_outcome[channel] = "delivered"
            return
        if fate is LOST:
            self.counts[channel]["dropped"] += 1
            self.last_outcome[channel] = "dropped"
            return
        d = delay_ticks(fate.delay_s, self.Ts) if fate.delay_s else 0
        outcome = "delayed" if d else fate.reason.replace("+delayed", "")
        self.last_outcome[channel] = outcome
        self.counts[channel][outcome.split("+")[0]] += 1
        if fate.corrupt:                     # a corrupt packet fails its CRC: counted, unused
            return
        at = tick + d
        box = self.pending[channel][at]
        box.append((tick, payload))
        if fate.duplicate:
            box.append((tick, payload))

    def receive(self, channel: str, tick: int) -> list[tuple[int, Any]]:
        return self.pending[channel].pop(tick, [])


@dataclass
class FlightRecord:
    """Per-tick signals of one flight, preallocated (one row per tick)."""
    ticks: int
    Ts: float
    n: int = 0

    SCALARS = ("t_s", "h_m", "h_ref_m", "h_hat_m", "theta_rad", "theta_ref_rad", "phi_rad",
               "phi_ref_rad", "psi_rad", "airspeed_m_s", "mu", "ack", "ba_tick", "ba_index",
               "bc_index", "safe_mode", "elevator_cmd_rad", "aileron_cmd_rad",
               "rudder_cmd_rad", "elevator_rad")
    VECTORS = (("x_hat_lon", 4), ("x_hat_lat", 4), ("P_lon_diag", 4), ("state", SERVO0 + 3))

    def __post_init__(self) -> None:
        self.rows = np.full((self.ticks, len(self.SCALARS)), np.nan)
        self.vectors = {name: np.full((self.ticks, n), np.nan) for name, n in self.VECTORS}

    def add(self, k: int, uav: UavFrontEnd, cloud: Cloud, mu: int, ack: int) -> None:
        x, tel, u = uav.x, cloud.telemetry, uav.u_a
        self.rows[k] = (k * self.Ts, -x[D], tel["h_ref_m"], tel["h_hat_m"], x[THETA],
                        tel["theta_ref_rad"], x[PHI], tel["phi_ref_rad"], uav.y[Y_PSI],
                        uav.y[Y_VA], mu, ack, uav.ba.tick, uav.ba.index, cloud.bc.index,
                        uav.safe_mode, u[0], u[1], u[2], x[SERVO0])
        v = self.vectors
        v["x_hat_lon"][k] = cloud.s_lon.x
        v["x_hat_lat"][k] = cloud.s_lat.x
        v["P_lon_diag"][k] = cloud.s_lon.P.diagonal()
        v["state"][k] = x
        self.n = k + 1

    def trimmed(self) -> dict[str, np.ndarray]:
        out = {name: self.rows[: self.n, i] for i, name in enumerate(self.SCALARS)}
        out.update({name: arr[: self.n] for name, arr in self.vectors.items()})
        return out


class _Tap:
    """Writes what the three nodes would record, from inside the in-process loop."""

    def __init__(self, rec: Recorder, sc: Scenario, uav: UavFrontEnd, cloud: Cloud,
                 link: MemoryLink, uav_id: str = "uav1") -> None:
        from cloud_node import telemetry as ct
        from uav_node import telemetry as ut

        self.rec, self.uav, self.cloud, self.link, self.id = rec, uav, cloud, link, uav_id
        self.ut, self.ct = ut, ct
        self.Ts = sc.flight.Ts_s
        self.Ts_ns = int(round(self.Ts * 1e9))
        self.href = AltitudeReference(sc)
        self._sent: dict[str, int] = {}

    def _relay(self, channel: str, k: int, raw: bytes, rx_topic: str) -> None:
        """Relay in/out and decision, from the link's last fate for this channel."""
        t = k * self.Ts_ns
        counts = self.link.counts[channel]
        total = sum(counts.values())
        before = self._sent.get(channel, 0)
        self._sent[channel] = total
        fate = self.link.last_fate[channel]
        self.rec.write(f"/relay/in/{channel}", t, raw)
        self.rec.write("/relay/decisions", t, {"tick": k, "channel": channel,
                                               "outcome": self.link.last_outcome[channel],
                                               "delay_s": fate.delay_s, "release_tick": -1})
        if total > before and not fate.lost and not fate.corrupt and fate.delay_s == 0.0:
            for _ in range(2 if fate.duplicate else 1):
                self.rec.write(f"/relay/out/{channel}", t, raw)
                self.rec.write(rx_topic, t, raw)

    def sensor(self, k: int, y: np.ndarray) -> None:
        u = self.uav
        raw = encode(SensorPacket(self.id, k, k * self.Ts_ns, tuple(y.tolist()), u.ba.tick,
                                  u.ba.index, u.safe_mode))
        self._pending = ("sensor", k, raw)
        self.rec.write("/uav/tx/sensors", k * self.Ts_ns, raw)

    def control(self, k: int, seq: np.ndarray, solve_us: float) -> None:
        t = k * self.Ts_ns
        self._flush_pending()
        c = self.cloud
        self.rec.write("/cloud/estimate", t, self.ct.estimate(k, c))
        self.rec.write("/cloud/references", t, self.ct.references(k, c))
        self.rec.write("/cloud/mpc", t, self.ct.mpc(k, c, seq, solve_us))
        raw = encode(ControlPacket.from_array(self.id, k, t, self.Ts_ns, seq))
        self.rec.write("/cloud/tx/control", t, raw)
        self._pending = ("control", k, raw)

    def ack(self, k: int, y: np.ndarray, acked: int, arrived: list) -> None:
        self._flush_pending()
        t = k * self.Ts_ns
        u = self.uav
        raw = encode(AckPacket(self.id, k, t, acked, u.ba.tick, u.ba.index, u.safe_mode))
        self.rec.write("/uav/tx/ack", t, raw)
        self.rec.write("/uav/truth", t, self.ut.truth(k, self.Ts, u, self.href(k)))
        self.rec.write("/uav/sensors", t, self.ut.sensors(k, y))
        on_time = any(tick == k for tick, _ in arrived)
        self.rec.write("/uav/actuators", t, self.ut.actuators(k, u, acked, on_time,
                                                               float("nan")))
        self._pending = ("ack", k, raw)

    def bc(self, k: int, acked_tick: int) -> None:
        self._flush_pending()
        self.rec.write("/cloud/bc", k * self.Ts_ns, self.ct.bc(k, self.cloud, acked_tick))

    def _flush_pending(self) -> None:
        ch, k, raw = self._pending
        rx = {"sensor": "/cloud/rx/sensors", "control": "/uav/rx/control",
              "ack": "/cloud/rx/ack"}[ch]
        self._relay(ch, k, raw, rx)


@dataclass
class Flight:
    scenario: Scenario
    seed: int
    record: FlightRecord
    metrics: dict[str, Any]
    link_counts: dict[str, dict[str, int]]


def build_nodes(sc: Scenario, seed: int, af: Airframe | None = None
                ) -> tuple[UavFrontEnd, Cloud]:
    """The two halves of a flight, exactly as the distributed nodes build them."""
    af = af or load_named_airframe(sc.flight.airframe)
    cloud = Cloud(af, sc)
    uav = UavFrontEnd(af, sc, seed)
    return uav, cloud


def fly(sc: Scenario, seed: int | None = None, af: Airframe | None = None,
        profile: Profile | None = None, stop_when_diverged: bool = True,
        recorder: Recorder | None = None) -> Flight:
    """Fly the scenario in process; ``seed`` overrides ``network.seed``.

    With a ``recorder`` every channel of the three nodes is written, packets encoded as
    the nodes would send them (a lockstep run records the same bytes)."""
    seed = sc.network.seed if seed is None else seed
    uav, cloud = build_nodes(sc, seed, af)
    link = MemoryLink(profile or scenario_profile(sc), seed, sc.flight.Ts_s)
    tap = _Tap(recorder, sc, uav, cloud, link) if recorder is not None else None
    ticks = sc.ticks
    rec = FlightRecord(ticks, sc.flight.Ts_s)
    trim_va = sc.flight.airspeed_mps
    stab = sc.stability
    t0 = time.perf_counter()
    for k in range(ticks):
        y = uav.sample(k)
        if tap:
            tap.sensor(k, y)
        link.send("sensor", k, (y, uav.ba.report))
        y_k, report = None, None
        for t, payload in link.receive("sensor", k):
            if t == k:                       # a late measurement is a lost one (mu = 0)
                y_k, report = payload
        t_solve = time.perf_counter()
        seq = cloud.on_sensor(k, y_k, report)
        if tap:
            tap.control(k, seq, (time.perf_counter() - t_solve) * 1e6)
        link.send("control", k, seq)
        arrived = link.receive("control", k)
        acked = uav.actuate(k, arrived)
        if tap:
            tap.ack(k, y, acked, arrived)
        link.send("ack", k, acked)
        ack_k = -1
        for t, payload in link.receive("ack", k):
            if t == k:
                ack_k = payload
        cloud.on_ack(k, ack_k)
        if tap:
            tap.bc(k, ack_k)
        rec.add(k, uav, cloud, 0 if y_k is None else 1, int(ack_k == k))
        if stop_when_diverged and not in_envelope(
                -uav.x[D] - cloud.telemetry["h_ref_m"], uav.x[THETA], uav.x[PHI], y[Y_VA],
                trim_va, stab):
            break
        uav.advance()
    wall = time.perf_counter() - t0
    r = rec.trimmed()
    m = flight_metrics(r["h_m"], r["h_ref_m"], r["theta_rad"], r["phi_rad"], r["airspeed_m_s"],
                       r["mu"], r["ack"], trim_va, sc.flight.Ts_s, ticks, stab)
    m["wall_s"] = wall
    m["controller"] = sc.controller
    m["seed"] = seed
    return Flight(scenario=sc, seed=seed, record=rec, metrics=m,
                  link_counts={c: dict(v) for c, v in link.counts.items()})
