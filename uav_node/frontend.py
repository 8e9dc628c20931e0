"""The UAV front-end of one aircraft, transport-free: plant, sensors, Ba, actuators, safe mode.

Safe mode (:mod:`uav_node.failsafe`) is entered when Ba is played out and the scenario
asks for it, and always after ``failsafe.link_loss_s`` without a control packet taken:
only authenticated packets reach Ba, so no stranger can hold it off.

One tick: ``sense(k, t_ns)`` (clock-driven sensors: y(k) and the sensor packet) ->
``act(k, packets, t_ns)`` (Ba takes the newest packet, u_a(k) is chosen, the ACK says
which packet was taken) -> ``advance()`` (the plant moves over [k, k+1] with u_a(k)).
The in-process loop and the UAV node call exactly these; the clock and the wire are
theirs, so the time stamps come in as arguments.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Protocol

import numpy as np

from cloudwing.common.airframe import Airframe
from cloudwing.common.errors import ConfigError
from cloudwing.common.flight_model import AIL, THETA, THR, D
from cloudwing.common.packets import AckPacket, ControlPacket, SensorPacket
from cloudwing.common.scenario import Scenario
from cloudwing.common.trim import solve_trim
from cloudwing.uav_node.actuator_buffer import ActuatorBuffer
from cloudwing.uav_node.failsafe import Failsafe
from cloudwing.uav_node.plant import Plant
from cloudwing.uav_node.sensors import Sensors, noise_std

SENSOR_SEED_STREAM = 0x5E750  # sensor noise draws from its own stream of the run seed


class LateralLoop(Protocol):
    """An onboard lateral loop (``lateral.placement = "onboard"``): its (aileron, rudder)
    from y(k) and the input applied last tick.  ``cloud_node.lateral`` makes one."""

    def command(self, y: np.ndarray, u_applied: np.ndarray) -> np.ndarray: ...


# what builds a UAV's onboard lateral loop from (airframe, scenario); given by the composer
LateralFactory = Callable[[Airframe, Scenario], LateralLoop]


class UavFrontEnd:
    """One aircraft.  It starts at the trim of the *nominal* airframe (as the paper's
    simulation starts from its trim), offset by the scenario's initial perturbations; the
    plant itself may carry the Monte Carlo mass and inertia factors."""

    def __init__(self, af: Airframe, sc: Scenario, seed: int, uav_id: str = "uav1",
                 lateral: LateralFactory | None = None) -> None:
        f = sc.flight
        self.uav_id = uav_id
        self.lateral: LateralLoop | None = None
        if sc.lateral.placement == "onboard":
            if lateral is None:
                raise ConfigError("scenario", "lateral.placement",
                                  "= 'onboard' but this UAV was built without a lateral loop")
            self.lateral = lateral(af, sc)
        trim = solve_trim(af, airspeed_m_s=f.airspeed_mps, altitude_m=f.trim_altitude_m,
                          gamma_rad=f.gamma_rad)
        self.plant = Plant.build(af.scaled(f.mass_scale, f.inertia_scale), f.Ts_s,
                                 f.plant_substeps)
        x = self.plant.initial_state(trim)
        x[D] -= f.initial_altitude_offset_m
        x[THETA] += f.initial_pitch_offset_rad
        self.x = x
        std = None
        if sc.sensors.noise:
            std = noise_std(af.sensor_noise, sc.sensors.attitude_noise,
                            sc.sensors.noise_values_are)
        self.sensors = Sensors(std, seed=(seed << 20) ^ SENSOR_SEED_STREAM)
        self.ba = ActuatorBuffer(trim.surfaces)
        act = af.actuators
        self.failsafe = Failsafe(sc.failsafe, trim.surfaces, trim.theta_rad,
                                 act.position_min_rad, act.position_max_rad)
        self.fs = sc.failsafe
        # silence longer than this many ticks (no packet taken) means the link is gone
        self.link_loss_ticks = max(1, math.ceil(sc.failsafe.link_loss_s / f.Ts_s - 1e-9))
        self.safe_mode = False
        self.cloud_lost = False      # set by the node when the Cloud's liveliness is gone
        self.y = np.zeros(0)
        self.u_a = trim.surfaces.copy()
        self.last_taken_tick = -1

    def sense(self, k: int, t_ns: int) -> SensorPacket:
        """y(k) from the truth, and the packet that carries it with Ba's report of k-1."""
        y = self.y = self.sensors.sample(self.x)
        return SensorPacket(self.uav_id, k, t_ns, tuple(y.tolist()), self.ba.tick,
                            self.ba.index, self.safe_mode)

    def act(self, k: int, packets: Iterable[ControlPacket], t_ns: int) -> AckPacket:
        """Offer the control packets that arrived to Ba, apply u_a(k); the ACK of tick k."""
        acked = self.actuate(k, packets)
        return AckPacket(self.uav_id, k, t_ns, acked, self.ba.tick, self.ba.index,
                         self.safe_mode)

    def actuate(self, k: int, packets: Iterable[ControlPacket]) -> int:
        """Ba and the safe-mode rule of tick k; the newest packet tick taken (-1: none)."""
        acked = -1
        for p in packets:
            if self.ba.offer(p.tick, p.u):
                acked = p.tick if p.tick > acked else acked
        if acked >= 0:
            self.safe_mode = False
            self.last_taken_tick = acked
        u = self.ba.output(k)
        played_out = self.ba.exhausted(k - self.fs.grace_ticks)
        if played_out and ((self.fs.on_buffer_exhausted and self.ba.tick >= 0)
                           or (self.fs.on_cloud_lost and self.cloud_lost)):
            self.safe_mode = True
        if k - self.last_taken_tick >= self.link_loss_ticks:   # authenticated silence
            self.safe_mode = True
        if self.safe_mode:
            u = self.failsafe.command(self.y)
        elif self.lateral is not None:           # the onboard loop flies aileron and rudder
            u = u.copy()
            u[AIL:THR] = self.lateral.command(self.y, self.u_a)
        self.u_a = u
        return acked

    def advance(self) -> None:
        self.x = self.plant.step(self.x, self.u_a)
