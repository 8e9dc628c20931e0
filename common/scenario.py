"""Scenario settings: everything a flight needs, from a TOML file, with every key checked.

``scenarios/paper.toml`` is the paper's set-up; any key left out takes the default
documented here, any unknown key or out-of-range value is an error naming it.  Readings
of the paper that had to be chosen are marked READING and discussed in the README.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from cloudwing.common.errors import ConfigError
from cloudwing.common.settings import (
    build,
    load_toml,
    merge,
    packaged_or_path,
    set_dotted,
    setting,
    to_table,
)

CONTROLLERS = ("mpc", "lqg-hold", "lqg-zero", "lqg-servo-hold", "lqg-servo-zero")


@dataclass(frozen=True)
class FlightSettings:
    duration_s: float = setting(60.0, "flight length", min=0.0, min_exclusive=True,
                                max=86400.0)
    Ts_s: float = setting(0.02, "sample time of sensors, Cloud and actuators", min=0.001,
                          max=1.0)
    plant_substeps: int = setting(2, "RK4 steps of the plant per Ts", min=1, max=100)
    airspeed_mps: float = setting(17.0, "trim airspeed (Table II)", min=5.0, max=40.0)
    trim_altitude_m: float = setting(100.0, "trim altitude (Table II)", min=0.0, max=5000.0)
    gamma_rad: float = setting(0.0, "trim flight-path angle", min=-0.3, max=0.3)
    initial_altitude_offset_m: float = setting(0.0, "plant starts this far above trim", min=-50.0,
                                               max=50.0)
    initial_pitch_offset_rad: float = setting(0.0, "plant starts pitched by this", min=-0.3,
                                              max=0.3)
    mass_scale: float = setting(1.0, "plant mass factor (the Cloud keeps the nominal model)",
                                min=0.5, max=1.5)
    inertia_scale: float = setting(1.0, "plant inertia factor", min=0.5, max=1.5)
    airframe: str = setting("ultrastick25e", "packaged airframe name or path to a TOML file")

    def validate(self, source: str, prefix: str) -> None:
        if round(self.duration_s / self.Ts_s) < 1:     # Scenario.ticks
            raise ConfigError(source, f"{prefix}.duration_s", f"must be at least one tick "
                              f"(Ts_s = {self.Ts_s:g} s), got {self.duration_s:g}")


@dataclass(frozen=True)
class ReferenceSettings:
    altitude_times_s: tuple[float, ...] = setting(
        [0.0, 10.0, 25.0, 40.0], "times at which the altitude reference steps")
    altitude_values_m: tuple[float, ...] = setting(
        [100.0, 110.0, 90.0, 100.0], "altitude reference from each time on (doublet of 10 m)")
    heading_deg: float | None = setting(None, "heading to hold; none = the trim heading",
                                        min=-360.0, max=360.0)
    # issue #10: a fleet whose UAVs do not all fly the same doublet (each UAV's variation
    # comes from its own seed, so `cloudwing sim --seed S` flies the fleet's UAV of seed S)
    vary_m: float = setting(0.0, "move every altitude step after the first by a uniform "
                            "draw in [-vary_m, vary_m] from the flight's seed", min=0.0,
                            max=1000.0)
    vary_s: float = setting(0.0, "move every step time after 0 by a uniform draw in "
                            "[-vary_s, vary_s] from the flight's seed (order kept)", min=0.0,
                            max=3600.0)

    def validate(self, source: str, prefix: str) -> None:
        t = self.altitude_times_s
        if len(t) != len(self.altitude_values_m) or not t:
            raise ConfigError(source, f"{prefix}.altitude_values_m",
                              f"must have one value per time ({len(t)} times, "
                              f"{len(self.altitude_values_m)} values)")
        if any(b <= a for a, b in zip(t, t[1:], strict=False)) or t[0] != 0.0:
            raise ConfigError(source, f"{prefix}.altitude_times_s",
                              f"must start at 0 and increase, got {list(t)}")


@dataclass(frozen=True)
class SensorSettings:
    noise: bool = setting(False, "add the airframe file's sensor noise (off in the paper)")
    noise_values_are: str = setting("variance", "READING: the file's noise numbers are",
                                    choices=("variance", "std"))
    attitude_noise: float = setting(5e-7, "attitude noise (not in the file), same meaning",
                                    min=0.0)


@dataclass(frozen=True)
class KflnSettings:
    process_noise_lon: tuple[float, ...] = setting(
        [5e-7, 5e-7, 5e-7, 1e-2], "diag of Q_N, 4x4 on (w, q, theta, z) (paper-notes §1)")
    measurement_noise_lon: tuple[float, ...] = setting(
        [5e-7, 5e-7, 1e-2], "diag of R_N, 3x3 on (q, theta, h) (paper-notes §1)")
    process_noise_lat: tuple[float, ...] = setting(
        [5e-7, 5e-7, 5e-7, 5e-7], "diag of the lateral Q_N on (v, p, r, phi); not in the paper")
    measurement_noise_lat: tuple[float, ...] = setting(
        [5e-7, 5e-7, 5e-7], "diag of the lateral R_N on (p, r, phi); not in the paper")

    def validate(self, source: str, prefix: str) -> None:
        for name, n in (("process_noise_lon", 4), ("measurement_noise_lon", 3),
                        ("process_noise_lat", 4), ("measurement_noise_lat", 3)):
            v = getattr(self, name)
            if len(v) != n or min(v) <= 0.0:
                raise ConfigError(source, f"{prefix}.{name}",
                                  f"must be {n} positive variances, got {list(v)}")


@dataclass(frozen=True)
class PidSettings:
    kp: float = setting(0.3, "proportional gain", min=0.0)
    ki: float = setting(0.001, "integral gain, per second (MATLAB discrete PID)", min=0.0)
    kd: float = setting(0.0, "derivative gain (on the measurement)", min=0.0)
    gain_units: str = setting("rad_per_m", "READING: units of the gains (paper-notes §6)",
                              choices=("rad_per_m", "deg_per_m", "rad_per_rad"))
    output_limit_deg: float | None = setting(20.0, "READING: limit on the reference it outputs; "
                                             "none = unlimited", min=0.0, min_exclusive=True,
                                             max=90.0)

    def gain_scale(self) -> float:
        return math.radians(1.0) if self.gain_units == "deg_per_m" else 1.0


@dataclass(frozen=True)
class OuterLoopSettings:
    altitude: PidSettings = field(default_factory=PidSettings)
    heading: PidSettings = field(default_factory=lambda: PidSettings(
        kp=1.0, ki=0.0, kd=0.0, gain_units="rad_per_rad", output_limit_deg=30.0))


@dataclass(frozen=True)
class MpcSettings:
    MOVED: ClassVar[dict[str, str]] = {
        "u_limit_deg": "the deflection limits are the airframe's "
                       "actuators.position_min_deg / position_max_deg",
        "du_limit_dps": "the rate limit is the airframe's actuators.rate_limit_deg_s"}
    Np: int = setting(10, "prediction horizon", min=1, max=200)
    Nc: int = setting(1, "control horizon (<= Np)", min=1, max=200)
    qy_theta: float = setting(0.08, "Q_y on theta", min=0.0, min_exclusive=True)
    r_du_elevator: float = setting(0.1, "R_du on elevator moves", min=0.0, min_exclusive=True)
    qy_phi: float = setting(0.08, "lateral Q_y on phi (the paper omits lateral settings)",
                            min=0.0, min_exclusive=True)
    qy_v: float = setting(0.001, "lateral Q_y on sideslip velocity v (reference 0)", min=0.0)
    r_du_aileron: float = setting(0.1, "R_du on aileron moves", min=0.0, min_exclusive=True)
    r_du_rudder: float = setting(0.1, "R_du on rudder moves", min=0.0, min_exclusive=True)
    du_constraint: bool = setting(True, "impose the servo rate limit on moves (the limits "
                                  "are the airframe's actuators section)")
    disturbance_term: bool = setting(True, "add D of eq. (7)-(8) to the prediction")
    solver: str = setting("auto", "auto = exact box-QP when Nc = 1, else OSQP",
                          choices=("auto", "osqp", "closed_form"))
    osqp_eps: float = setting(1e-6, "OSQP absolute and relative tolerance", min=1e-12,
                              max=1e-2)
    buffer_length: int | None = setting(None, "N_B: sequence length sent and buffered; "
                                        "none = Np (eq. (10))", min=1, max=200)

    @property
    def n_b(self) -> int:
        """N_B of the predictive strategy: buffer_length, or Np (eq. (10))."""
        return self.buffer_length or self.Np

    def validate(self, source: str, prefix: str) -> None:
        if self.Nc > self.Np:
            raise ConfigError(source, f"{prefix}.Nc",
                              f"= {self.Nc} exceeds the prediction horizon Np = {self.Np}; "
                              "the control horizon must satisfy Nc <= Np")
        if self.buffer_length is not None and self.buffer_length > self.Np:
            raise ConfigError(source, f"{prefix}.buffer_length",
                              f"= {self.buffer_length} exceeds Np = {self.Np} (eq. (10): "
                              "N_B <= Np)")


@dataclass(frozen=True)
class DesignSettings:
    """Which longitudinal model the Cloud designs from (issue #14's readings)."""
    lon_model: str = setting("linearised", "READING: the Cloud's own trim and linearisation "
                             "of the airframe, or eq. (13)'s printed A_KF, B_KF with Table "
                             "II's longitudinal trim (theta, elevator, throttle)",
                             choices=("linearised", "eq13"))
    density_column: bool = setting(True, "READING: keep the linearisation's z column in "
                                   "rows w, q, theta of A_KF (the density gradient; eq. (13) "
                                   "prints 0 there, so eq13 has none either way)")


@dataclass(frozen=True)
class LateralSettings:
    """Where the lateral loop (heading PID -> lateral MPC/LQ) runs; the paper is silent."""
    placement: str = setting("cloud", "READING: 'cloud' = in the Cloud, through the lossy "
                             "packets with the longitudinal inputs; 'onboard' = the same "
                             "loop on the UAV, every tick from its own sensors (lossless)",
                             choices=("cloud", "onboard"))


@dataclass(frozen=True)
class ViewSettings:
    """Where the flight is drawn on a map, and how often (issue #13's well-known channels)."""
    origin_lat_deg: float = setting(44.974, "latitude of the local frame's origin (north = "
                                    "0): the University of Minnesota, home of the "
                                    "UltraStick-25e model", min=-89.0, max=89.0)
    origin_lon_deg: float = setting(-93.2277, "longitude of the origin", min=-180.0,
                                    max=180.0)
    origin_alt_m: float = setting(256.0, "ground altitude at the origin (h is above "
                                  "ground, Table I)", min=-500.0, max=9000.0)
    every_ticks: int = setting(5, "ticks between two /uav/location and /uav/pose messages "
                               "(5: 10 Hz at Ts = 20 ms)", min=1, max=1000)


@dataclass(frozen=True)
class LqgSettings:
    match: str = setting("rise_time", "how rho is chosen: match the MPC's nominal rise time, "
                         "or the fixed values below", choices=("rise_time", "fixed"))
    rho_lon: float = setting(1.0, "R of the longitudinal LQ (match = fixed)", min=0.0,
                             min_exclusive=True)
    rho_lat: float = setting(1.0, "R of the lateral LQ (match = fixed)", min=0.0,
                             min_exclusive=True)
    q_theta: float = setting(1.0, "LQ weight on theta", min=0.0, min_exclusive=True)
    q_phi: float = setting(1.0, "LQ weight on phi", min=0.0, min_exclusive=True)
    q_v: float = setting(0.0125, "LQ weight on v (same ratio to phi as the MPC's)", min=0.0)
    servo_q_h: float = setting(1.0, "servo reading: weight on altitude error", min=0.0,
                               min_exclusive=True)
    servo_q_int: float = setting(0.01, "servo reading: weight on its integral", min=0.0)
    servo_match_step_m: float = setting(10.0, "servo reading: altitude step whose nominal rise "
                                        "time is matched to the MPC cascade's (the doublet's "
                                        "own 10 m step)", min=0.01, max=50.0)


@dataclass(frozen=True)
class NetworkSettings:
    sensor_loss_rate: float = setting(0.0, "Bernoulli loss, sensor -> Cloud", min=0.0, max=1.0)
    actuator_loss_rate: float = setting(0.0, "Bernoulli loss, Cloud -> actuators", min=0.0,
                                        max=1.0)
    ack_loss_rate: float = setting(0.0, "Bernoulli loss of ACKs (lossless in the paper)",
                                   min=0.0, max=1.0)
    seed: int = setting(0, "seed of every random decision of the run", min=0)
    profile: str | None = setting(None, "netem profile (name or TOML path); overrides the rates")
    keys_dir: str | None = setting(None, "the flight's key directory (cloudwing keys) when a "
                                   "node is given neither --keys nor $CLOUDWING_KEYS")
    bc_sync_late: bool = setting(False, "Bc follows ACKs that name a late packet")
    bc_sync_from_sensor: bool = setting(False, "Bc re-synchronises from the (packet, index) "
                                        "Ba reports in each sensor packet (survives ACK loss)")


@dataclass(frozen=True)
class StabilitySettings:
    """The written definition of ``stable`` (the paper gives none; paper-notes §7)."""
    max_altitude_error_m: float = setting(30.0, "|h - h_ref| bound over the whole flight",
                                          min=0.0, min_exclusive=True)
    settle_window_s: float = setting(10.0, "final window in which the error must be small",
                                     min=0.0)
    settle_error_m: float = setting(5.0, "|h - h_ref| bound in the final window", min=0.0,
                                    min_exclusive=True)
    max_attitude_deg: float = setting(60.0, "|theta| and |phi| bound", min=0.0,
                                      min_exclusive=True, max=90.0)
    airspeed_min_factor: float = setting(0.5, "airspeed must stay above this x trim", min=0.0)
    airspeed_max_factor: float = setting(1.6, "and below this x trim", min=1.0)
    # the early stop of a diverged flight (it is unstable either way; this only saves time)
    stop_altitude_error_factor: float = setting(
        5.0, "stop a flight once |h - h_ref| exceeds this x max_altitude_error_m", min=1.0)
    stop_attitude_deg: float = setting(
        math.degrees(1.5), "stop a flight once |theta| or |phi| exceeds this (1.5 rad); "
        ">= max_attitude_deg", min=0.0, min_exclusive=True, max=180.0)
    stop_airspeed_min_factor: float = setting(
        0.2, "stop a flight once the airspeed is below this x trim; <= airspeed_min_factor",
        min=0.0)
    stop_airspeed_max_factor: float = setting(
        3.0, "stop a flight once the airspeed is above this x trim; >= airspeed_max_factor",
        min=1.0)

    def validate(self, source: str, prefix: str) -> None:
        """The stop envelope must contain the stability envelope: a flight that is stopped
        early has broken a stability rule."""
        for key, ok in (("stop_attitude_deg", self.stop_attitude_deg >= self.max_attitude_deg),
                        ("stop_airspeed_min_factor",
                         self.stop_airspeed_min_factor <= self.airspeed_min_factor),
                        ("stop_airspeed_max_factor",
                         self.stop_airspeed_max_factor >= self.airspeed_max_factor)):
            if not ok:
                raise ConfigError(source, f"{prefix}.{key}", "must lie outside the stability "
                                  "bounds (a stopped flight must have broken one)")


@dataclass(frozen=True)
class FailsafeSettings:
    """Onboard safe mode: hold trim attitude and throttle, wings level (issue #4)."""
    on_buffer_exhausted: bool = setting(True, "enter safe mode when Ba has held its last "
                                        "element for grace_ticks (off in paper.toml)")
    on_cloud_lost: bool = setting(True, "enter safe mode once Ba is played out after the "
                                  "Cloud's liveliness token is gone (distributed runs)")
    grace_ticks: int = setting(2, "ticks past the end of the buffer before safe mode", min=0)
    link_loss_s: float = setting(1.0, "enter safe mode after this long without a control "
                                 "packet taken (authenticated silence; PX4's COM_OF_LOSS_T), "
                                 "in every scenario", min=0.0, min_exclusive=True, max=3600.0)
    kp_pitch: float = setting(1.0, "elevator per rad of pitch error (sign: nose-up = -)",
                              min=0.0)
    kd_pitch: float = setting(0.1, "elevator per rad/s of pitch rate", min=0.0)
    kp_roll: float = setting(0.5, "aileron per rad of roll error", min=0.0)
    kd_roll: float = setting(0.05, "aileron per rad/s of roll rate", min=0.0)


@dataclass(frozen=True)
class Scenario:
    name: str = setting("paper", "scenario name")
    description: str = setting("", "free text")
    controller: str = setting("mpc", "which Cloud controller flies", choices=CONTROLLERS)
    flight: FlightSettings = field(default_factory=FlightSettings)
    reference: ReferenceSettings = field(default_factory=ReferenceSettings)
    sensors: SensorSettings = field(default_factory=SensorSettings)
    kfln: KflnSettings = field(default_factory=KflnSettings)
    outer: OuterLoopSettings = field(default_factory=OuterLoopSettings)
    mpc: MpcSettings = field(default_factory=MpcSettings)
    design: DesignSettings = field(default_factory=DesignSettings)
    lateral: LateralSettings = field(default_factory=LateralSettings)
    view: ViewSettings = field(default_factory=ViewSettings)
    lqg: LqgSettings = field(default_factory=LqgSettings)
    network: NetworkSettings = field(default_factory=NetworkSettings)
    stability: StabilitySettings = field(default_factory=StabilitySettings)
    failsafe: FailsafeSettings = field(default_factory=FailsafeSettings)

    @property
    def ticks(self) -> int:
        return int(round(self.flight.duration_s / self.flight.Ts_s))

    def with_overrides(self, **dotted: Any) -> Scenario:
        """A copy with ``section__key=value`` overrides, validated like the file."""
        return self.with_changes(dotted, sep="__")

    def with_changes(self, changes: Mapping[str, Any], sep: str = ".") -> Scenario:
        """A copy with ``section.key`` -> value changes (``cloud set``), validated like
        the file."""
        table = to_table(self)
        for k, v in changes.items():
            set_dotted(table, k, v, sep=sep)
        return build(Scenario, table, f"scenario '{self.name}' (overrides)")


def scenario_path(name_or_path: str) -> Path:
    """A packaged scenario by name (``paper``) or any TOML path."""
    return packaged_or_path(name_or_path, "cloudwing.scenarios", "scenario")


def scenario_data(name_or_path: str, _seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """A scenario file's table, on top of the one its ``extends = "NAME"`` names (so a
    variant states only what it changes, and every other number keeps one source)."""
    p = scenario_path(name_or_path)
    data = load_toml(p)
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(str(p), "extends", f"must be a scenario name or path, got {base!r}")
    if str(p.resolve()) in _seen:
        raise ConfigError(str(p), "extends", f"= {base!r} makes a circle")
    beside = p.parent / base                 # a path is read beside the file that names it
    target = str(beside) if Path(base).suffix == ".toml" and beside.exists() else base
    try:
        return merge(scenario_data(target, (*_seen, str(p.resolve()))), data)
    except ConfigError as exc:
        if (exc.key == "<file>" and exc.source in (base, target)) or \
                (exc.source == "scenario" and exc.key in (base, target)):
            raise ConfigError(str(p), "extends", f"= {base!r}: {exc.detail}") from None
        raise


def load_scenario(name_or_path: str = "paper", overrides: dict[str, Any] | None = None
                  ) -> Scenario:
    p = scenario_path(name_or_path)
    data = scenario_data(name_or_path)
    if overrides:
        data = merge(data, overrides)
    return build(Scenario, data, str(p))


def scenario_table(s: Scenario) -> dict[str, Any]:
    return to_table(s)


__all__ = ["Scenario", "load_scenario", "scenario_path", "scenario_table", "CONTROLLERS"]
