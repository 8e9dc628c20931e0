"""The in-process closed loop: plant -> sensors -> link -> Cloud -> link -> Ba -> plant.

``fly`` runs the tick order of paper-notes §11 with an in-memory network
(:class:`~deploy.inprocess.link.MemoryLink`) that applies the same ``netem`` fates the
relay applies; the distributed nodes make the very same ``UavFrontEnd`` and ``Cloud``
calls in the same order with Zenoh in place of the link, so one seed gives one flight
either way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from cloudwing.cloud_node import telemetry as cloud_telemetry
from cloudwing.cloud_node.cloud import Cloud
from cloudwing.cloud_node.design import DesignCache
from cloudwing.cloud_node.lateral import OnboardLateral
from cloudwing.common.airframe import Airframe, load_named_airframe
from cloudwing.common.flight_model import PHI, THETA, D
from cloudwing.common.measurement import Y_VA
from cloudwing.common.metrics import StopEnvelope, flight_metrics
from cloudwing.common.packets import Codec
from cloudwing.common.recorder import Recorder
from cloudwing.common.scenario import Scenario
from cloudwing.common.tick_record import TickRecord
from cloudwing.deploy.inprocess.link import MemoryLink
from cloudwing.deploy.inprocess.tap import RecorderTap
from cloudwing.netem.profile import Profile, scenario_profile
from cloudwing.uav_node import telemetry as uav_telemetry
from cloudwing.uav_node.frontend import UavFrontEnd
from cloudwing.uav_node.plant import N_PLANT

# the designs of this process's flights, by their contents (a campaign worker flies many)
DESIGNS = DesignCache()


@dataclass
class Flight:
    scenario: Scenario
    seed: int
    record: TickRecord
    metrics: dict[str, Any]
    link_counts: dict[str, dict[str, int]]


def onboard_lateral(af: Airframe, sc: Scenario) -> OnboardLateral:
    """The UAV's lateral loop when ``lateral.placement = "onboard"``: the Cloud's design's
    lateral law (every UAV builder, in process or a node, is given this)."""
    return OnboardLateral(DESIGNS.get(af, sc), sc)


def build_nodes(sc: Scenario, seed: int, af: Airframe | None = None,
                uav_id: str = "uav1") -> tuple[UavFrontEnd, Cloud]:
    """The two halves of a flight, exactly as the distributed nodes build them."""
    af = af or load_named_airframe(sc.flight.airframe)
    return (UavFrontEnd(af, sc, seed, uav_id, onboard_lateral),
            Cloud(DESIGNS.get(af, sc), sc, uav_id, seed))


def fly(sc: Scenario, seed: int | None = None, af: Airframe | None = None,
        profile: Profile | None = None, stop_when_diverged: bool = True,
        recorder: Recorder | None = None, codec: Codec | None = None) -> Flight:
    """Fly the scenario in process; ``seed`` overrides ``network.seed``.

    With a ``recorder`` every channel of the three nodes is written, packets encoded as
    the nodes would send them with ``codec`` (default: unsigned, flight 0)."""
    seed = sc.network.seed if seed is None else seed
    uav, cloud = build_nodes(sc, seed, af)
    Ts = sc.flight.Ts_s
    Ts_ns = int(round(Ts * 1e9))
    link = MemoryLink(profile or scenario_profile(sc), seed, Ts)
    tap = (RecorderTap(recorder, link, Ts, codec or Codec(0, None), sc.view)
           if recorder is not None
           else None)
    ticks = sc.ticks
    rec = TickRecord(ticks, Ts, N_PLANT)
    trim_va, stab = sc.flight.airspeed_mps, sc.stability
    envelope = StopEnvelope(stab, trim_va)
    pc = time.perf_counter
    t0 = pc()
    for k in range(ticks):
        t_ns = k * Ts_ns                        # virtual time, as in lockstep
        s_pkt = uav.sense(k, t_ns)
        link.send("sensor", k, s_pkt)
        if tap:
            tap.sensor(s_pkt)
        t1 = pc()
        ct = cloud.on_sensor(k, link.on_time("sensor", k))
        t2 = pc()
        c_pkt = cloud.control_packet(ct, t_ns)
        link.send("control", k, c_pkt)
        if tap:
            tap.control(ct, c_pkt, cloud.kind, (t2 - t1) * 1e6)
        arrived = link.receive("control", k)
        a_pkt = uav.act(k, arrived, t_ns)
        on_time = a_pkt.acked_tick == k          # Ba takes P(k) whenever it arrives at k
        link.send("ack", k, a_pkt)
        if tap:
            tap.ack(uav, a_pkt, ct.h_ref_m, on_time)
        ack = link.on_time("ack", k)
        t3 = pc()
        bt = cloud.on_ack(k, -1 if ack is None else ack.acked_tick)
        step_us = (t2 - t1 + pc() - t3) * 1e6
        if tap:
            tap.bc(bt)
        uav_telemetry.record_tick(rec, k, uav, ct.h_ref_m, on_time, float("nan"))
        cloud_telemetry.record_tick(rec, ct, bt, step_us)
        x = uav.x
        if stop_when_diverged and not envelope.contains(-x[D] - ct.h_ref_m, x[THETA], x[PHI],
                                                        uav.y[Y_VA]):
            break
        uav.advance()
    wall = pc() - t0
    r = rec.trimmed()
    m = flight_metrics(r["h_m"], r["h_ref_m"], r["theta_rad"], r["phi_rad"], r["airspeed_m_s"],
                       r["mu"], r["ack"], trim_va, Ts, ticks, stab)
    m.update(wall_s=wall, controller=sc.controller, seed=seed)
    return Flight(scenario=sc, seed=seed, record=rec, metrics=m,
                  link_counts={c: dict(v) for c, v in link.counts.items()})
