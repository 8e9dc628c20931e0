"""UltraStick-25e airframe parameters, loaded once from TOML into frozen, validated dataclasses.

Every number comes from ``common/airframes/ultrastick25e.toml`` (a copy of the project's
reference file, with a source for each value).  Loading checks presence, type and
physical sense (positive mass, positive-definite inertia, ordered limits) and names the
key on failure.  ``Airframe.scaled`` gives the mass/inertia variations of the Monte Carlo.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cloudwing.common.errors import AirframeError, ConfigError
from cloudwing.common.settings import build, load_toml, packaged_or_path, setting

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class MassProperties:
    mass_kg: float = setting(None, "aircraft mass", min=0.0, min_exclusive=True)
    r_cg_m: Vec3 = setting(None, "CG position vector, body axes")
    Ixx_kgm2: float = setting(None, "roll inertia", min=0.0, min_exclusive=True)
    Iyy_kgm2: float = setting(None, "pitch inertia", min=0.0, min_exclusive=True)
    Izz_kgm2: float = setting(None, "yaw inertia", min=0.0, min_exclusive=True)
    Ixz_kgm2: float = setting(None, "product of inertia, J = [[Ixx,0,-Ixz],[0,Iyy,0],[-Ixz,0,Izz]]")
    Ixy_kgm2: float = setting(None, "product of inertia")
    Iyz_kgm2: float = setting(None, "product of inertia")

    @property
    def inertia(self) -> np.ndarray:
        return np.array([[self.Ixx_kgm2, -self.Ixy_kgm2, -self.Ixz_kgm2],
                         [-self.Ixy_kgm2, self.Iyy_kgm2, -self.Iyz_kgm2],
                         [-self.Ixz_kgm2, -self.Iyz_kgm2, self.Izz_kgm2]])

    def validate(self, source: str, prefix: str) -> None:
        eig = np.linalg.eigvalsh(self.inertia)
        if eig.min() <= 0.0:
            raise AirframeError(source, f"{prefix}.Ixz_kgm2",
                                f"makes the inertia matrix not positive definite "
                                f"(eigenvalues {np.round(eig, 6).tolist()})")
        if self.Ixy_kgm2 != 0.0 or self.Iyz_kgm2 != 0.0:
            raise AirframeError(source, f"{prefix}.Ixy_kgm2",
                                "must be 0: the model assumes a symmetric airframe (Ixy = Iyz = 0)")


@dataclass(frozen=True)
class Geometry:
    wing_area_m2: float = setting(None, "wing area S", min=0.0, min_exclusive=True)
    wing_span_m: float = setting(None, "span b", min=0.0, min_exclusive=True)
    mean_chord_m: float = setting(None, "mean chord c", min=0.0, min_exclusive=True)
    r_aero_m: Vec3 = setting(None, "aerodynamic force application point, body axes")

    @property
    def aspect_ratio(self) -> float:
        return self.wing_span_m**2 / self.wing_area_m2


def _coef(doc: str) -> Any:
    return setting(None, doc)


@dataclass(frozen=True)
class Aero:
    """Linear derivative model (per rad); structure in the TOML comments."""
    CL0_nd: float = _coef("lift at zero alpha")
    CL_alpha_per_rad: float = _coef("")
    CL_q_per_rad: float = _coef("")
    CL_delev_per_rad: float = _coef("")
    CD_min_nd: float = setting(None, "minimum drag", min=0.0)
    CL_minD_nd: float = _coef("lift coefficient at minimum drag")
    oswald_e_nd: float = setting(None, "Oswald factor", min=0.0, min_exclusive=True, max=1.0)
    CD_delev_per_rad: float = _coef("")
    CD_dail_per_rad: float = _coef("")
    CD_drud_per_rad: float = _coef("")
    CY_beta_per_rad: float = _coef("")
    CY_p_per_rad: float = _coef("")
    CY_r_per_rad: float = _coef("")
    CY_drud_per_rad: float = _coef("")
    CY_dail_per_rad: float = _coef("")
    Cl_beta_per_rad: float = _coef("")
    Cl_p_per_rad: float = _coef("")
    Cl_r_per_rad: float = _coef("")
    Cl_dail_per_rad: float = _coef("")
    Cl_drud_per_rad: float = _coef("")
    Cm0_nd: float = _coef("")
    Cm_alpha_per_rad: float = _coef("")
    Cm_q_per_rad: float = _coef("")
    Cm_delev_per_rad: float = _coef("")
    Cn_beta_per_rad: float = _coef("")
    Cn_p_per_rad: float = _coef("")
    Cn_r_per_rad: float = _coef("")
    Cn_dail_per_rad: float = _coef("")
    Cn_drud_per_rad: float = _coef("")


@dataclass(frozen=True)
class Propulsion:
    prop_radius_m: float = setting(None, "propeller radius", min=0.0, min_exclusive=True)
    CT_poly: tuple[float, ...] = setting(None, "CT(J), highest power first")
    CP_poly: tuple[float, ...] = setting(None, "CP(J), highest power first")
    advance_ratio_max_nd: float = setting(None, "J saturation", min=0.0, min_exclusive=True)
    motor_power_poly_w: tuple[float, ...] = setting(None, "P(throttle) [W]")
    motor_power_max_w: float = setting(None, "", min=0.0, min_exclusive=True)
    motor_power_min_w: float = setting(None, "", min=0.0)
    omega_max_rad_s: float = setting(None, "", min=0.0, min_exclusive=True)
    omega_min_rad_s: float = setting(None, "", min=0.0, min_exclusive=True)
    J_motor_prop_kgm2: float = setting(None, "motor + prop inertia", min=0.0, min_exclusive=True)
    r_prop_m: Vec3 = setting(None, "thrust application point, body axes")
    throttle_min_nd: float = setting(None, "", min=0.0, max=1.0)
    throttle_max_nd: float = setting(None, "", min=0.0, max=1.0)

    def validate(self, source: str, prefix: str) -> None:
        for key in ("CT_poly", "CP_poly", "motor_power_poly_w"):
            if len(getattr(self, key)) < 1:
                raise AirframeError(source, f"{prefix}.{key}", "must not be empty")
        if self.omega_min_rad_s >= self.omega_max_rad_s:
            raise AirframeError(source, f"{prefix}.omega_min_rad_s", "must be < omega_max_rad_s")
        if self.throttle_min_nd >= self.throttle_max_nd:
            raise AirframeError(source, f"{prefix}.throttle_min_nd", "must be < throttle_max_nd")


@dataclass(frozen=True)
class Actuators:
    bandwidth_hz: float = setting(None, "first-order servo bandwidth", min=0.0, min_exclusive=True)
    rate_limit_deg_s: float = setting(None, "servo rate limit", min=0.0, min_exclusive=True)
    position_max_deg: float = setting(None, "deflection limit", max=90.0)
    position_min_deg: float = setting(None, "deflection limit", min=-90.0)
    throttle_min_nd: float = setting(None, "", min=0.0, max=1.0)
    throttle_max_nd: float = setting(None, "", min=0.0, max=1.0)

    def validate(self, source: str, prefix: str) -> None:
        if self.position_min_deg >= self.position_max_deg:
            raise AirframeError(source, f"{prefix}.position_min_deg", "must be < position_max_deg")

    @property
    def bandwidth_rad_s(self) -> float:
        return 2.0 * math.pi * self.bandwidth_hz

    @property
    def rate_limit_rad_s(self) -> float:
        return math.radians(self.rate_limit_deg_s)

    @property
    def position_max_rad(self) -> float:
        return math.radians(self.position_max_deg)

    @property
    def position_min_rad(self) -> float:
        return math.radians(self.position_min_deg)


@dataclass(frozen=True)
class SensorNoise:
    """Noise levels S1 reports; their statistical meaning is a scenario reading."""
    gyro_p_rad_s: float = setting(None, "", min=0.0)
    gyro_q_rad_s: float = setting(None, "", min=0.0)
    gyro_r_rad_s: float = setting(None, "", min=0.0)
    airspeed_m_s: float = setting(None, "", min=0.0)
    altitude_m: float = setting(None, "", min=0.0)
    alpha_rad: float = setting(None, "", min=0.0)
    beta_rad: float = setting(None, "", min=0.0)


@dataclass(frozen=True)
class Airframe:
    name: str
    mass: MassProperties
    geometry: Geometry
    aero: Aero
    propulsion: Propulsion
    actuators: Actuators
    sensor_noise: SensorNoise
    gravity_m_s2: float
    trim_umn: dict[str, float]
    trim_paper: dict[str, float]
    paper_A_KF: tuple[tuple[float, ...], ...]
    paper_B_KF: tuple[float, ...]
    paper_C_KF: tuple[tuple[float, ...], ...]
    trim_target: dict[str, float] = dataclasses.field(default_factory=dict)  # eq. (13)'s
    paper_Ts_s: float = 0.0                                 # eq. (13)'s sample time
    source: str = ""

    def content_key(self) -> str:
        """A digest of every number of the airframe (not of the file it came from), so a
        design cached on it is rebuilt whenever a number changes; repr of a float is exact."""
        return hashlib.sha256(repr(dataclasses.replace(self, source="")).encode()).hexdigest()

    def scaled(self, mass_scale: float = 1.0, inertia_scale: float = 1.0) -> Airframe:
        """The same airframe with mass and the whole inertia matrix scaled (Monte Carlo, Fig. 4)."""
        if not (mass_scale > 0.0 and inertia_scale > 0.0):
            raise ConfigError(self.source, "mass_scale/inertia_scale",
                              f"must be > 0, got {mass_scale}, {inertia_scale}")
        m = self.mass
        mass = dataclasses.replace(
            m, mass_kg=m.mass_kg * mass_scale, Ixx_kgm2=m.Ixx_kgm2 * inertia_scale,
            Iyy_kgm2=m.Iyy_kgm2 * inertia_scale, Izz_kgm2=m.Izz_kgm2 * inertia_scale,
            Ixz_kgm2=m.Ixz_kgm2 * inertia_scale)
        return dataclasses.replace(self, mass=mass)


def _section(cls: type, table: dict[str, Any], source: str, prefix: str) -> Any:
    """Build ``cls`` from the keys it needs; other keys in the table are documented extras."""
    names = [f.name for f in dataclasses.fields(cls)]
    missing = [n for n in names if n not in table]
    if missing:
        raise AirframeError(source, f"{prefix}.{missing[0]}", "is missing")
    try:
        return build(cls, {n: table[n] for n in names}, source, prefix)
    except AirframeError:
        raise
    except ConfigError as exc:
        raise AirframeError(exc.source, exc.key, str(exc).split(f"'{exc.key}' ", 1)[-1]) from None


def _table(data: dict[str, Any], dotted: str, source: str) -> dict[str, Any]:
    node: Any = data
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise AirframeError(source, dotted, "is missing")
        node = node[part]
    if not isinstance(node, dict):
        raise AirframeError(source, dotted, "must be a table")
    return node


def _matrix(value: Any, source: str, key: str) -> tuple[tuple[float, ...], ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise AirframeError(source, key, "must be a numeric matrix") from None
    if arr.ndim == 1:
        arr = arr[:, None]
    return tuple(tuple(float(x) for x in row) for row in arr)


def default_airframe_path() -> Path:
    return Path(str(resources.files("cloudwing.common.airframes").joinpath("ultrastick25e.toml")))


def airframe_path(name_or_path: str) -> Path:
    """A packaged airframe by name (``ultrastick25e``) or a TOML path."""
    try:
        return packaged_or_path(name_or_path, "cloudwing.common.airframes", "airframe")
    except ConfigError as exc:
        raise AirframeError("scenario", "flight.airframe",
                            f"= {name_or_path!r} {exc.detail}") from None


_LOADED: dict[str, Airframe] = {}


def load_named_airframe(name_or_path: str) -> Airframe:
    """Load once per process (campaigns fly thousands of flights on the same file)."""
    p = str(airframe_path(name_or_path).resolve())
    if p not in _LOADED:
        _LOADED[p] = load_airframe(p)
    return _LOADED[p]


def load_airframe(path: Path | str | None = None) -> Airframe:
    """Load and validate an airframe file (the packaged UltraStick-25e by default)."""
    p = Path(path) if path is not None else default_airframe_path()
    source = str(p)
    data = load_toml(p)
    aero_tbl: dict[str, Any] = {}
    aero_root = _table(data, "aero", source)
    for sub in ("lift", "drag", "side_force", "roll_moment", "pitch_moment", "yaw_moment"):
        aero_tbl.update(_table(data, f"aero.{sub}", source))
    aero_names = {f.name for f in dataclasses.fields(Aero)}
    missing = sorted(aero_names - set(aero_tbl))
    if missing:
        sub = next((s for s in aero_root if isinstance(aero_root[s], dict)), "lift")
        raise AirframeError(source, f"aero.{sub}.{missing[0]}", "is missing")
    env = _table(data, "environment", source)
    gravity = env.get("gravity_m_s2")
    if not isinstance(gravity, int | float) or isinstance(gravity, bool) or not gravity > 0:
        raise AirframeError(source, "environment.gravity_m_s2",
                            f"must be a number > 0, got {gravity!r}")
    dl = _table(data, "trim_reference.discrete_longitudinal", source)
    trims: dict[str, dict[str, float]] = {}
    target = {k: float(v) for k, v in _table(data, "trim_reference", source).items()
              if isinstance(v, int | float) and not isinstance(v, bool)}
    for which in ("umn_saved", "paper"):
        tbl = _table(data, f"trim_reference.{which}", source)
        trims[which] = {k: float(v) for k, v in tbl.items() if isinstance(v, int | float)}
    return Airframe(
        name=str(data.get("aircraft", p.stem)),
        mass=_section(MassProperties, _table(data, "mass_properties", source), source,
                      "mass_properties"),
        geometry=_section(Geometry, _table(data, "geometry", source), source, "geometry"),
        aero=_section(Aero, aero_tbl, source, "aero"),
        propulsion=_section(Propulsion, _table(data, "propulsion", source), source, "propulsion"),
        actuators=_section(Actuators, _table(data, "actuators", source), source, "actuators"),
        sensor_noise=_section(SensorNoise, _table(data, "sensors.noise", source), source,
                              "sensors.noise"),
        gravity_m_s2=float(gravity),
        trim_umn=trims["umn_saved"],
        trim_paper=trims["paper"],
        paper_A_KF=_matrix(dl.get("A_KF"), source, "trim_reference.discrete_longitudinal.A_KF"),
        paper_B_KF=tuple(float(x) for x in np.ravel(np.asarray(dl.get("B_KF"), dtype=float))),
        paper_C_KF=_matrix(dl.get("C_KF"), source, "trim_reference.discrete_longitudinal.C_KF"),
        trim_target=target,
        paper_Ts_s=float(dl.get("Ts_s", 0.0)),
        source=source,
    )


__all__ = ["Airframe", "Aero", "Actuators", "Geometry", "MassProperties", "Propulsion",
           "SensorNoise", "load_airframe", "load_named_airframe", "default_airframe_path"]
