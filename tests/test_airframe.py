"""Issue #2: the airframe file is validated and refused with the key named."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from cloudwing.common.airframe import default_airframe_path, load_airframe
from cloudwing.common.errors import AirframeError


def edited(tmp_path: Path, pattern: str, repl: str) -> Path:
    text = default_airframe_path().read_text()
    new, n = re.subn(pattern, repl, text, count=1, flags=re.M)
    assert n == 1, pattern
    p = tmp_path / "af.toml"
    p.write_text(new)
    return p


def test_packaged_file_loads(airframe):
    assert airframe.mass.mass_kg == pytest.approx(1.959)
    assert airframe.actuators.position_max_deg == 25.0
    assert airframe.geometry.aspect_ratio == pytest.approx(5.208, rel=1e-3)


def test_negative_mass_is_refused_naming_the_key(tmp_path):
    p = edited(tmp_path, r"^mass_kg = 1\.959", "mass_kg = -1.959")
    with pytest.raises(AirframeError, match=r"mass_properties\.mass_kg"):
        load_airframe(p)


def test_missing_value_is_refused_naming_the_key(tmp_path):
    p = edited(tmp_path, r"^Cm_alpha_per_rad = .*$", "")
    with pytest.raises(AirframeError, match=r"Cm_alpha_per_rad.*missing"):
        load_airframe(p)


def test_non_positive_definite_inertia_is_refused(tmp_path):
    p = edited(tmp_path, r"^Ixz_kgm2 = 0\.014", "Ixz_kgm2 = 0.2")
    with pytest.raises(AirframeError, match=r"Ixz_kgm2.*positive definite"):
        load_airframe(p)


def test_wrong_type_is_refused(tmp_path):
    p = edited(tmp_path, r"^wing_area_m2 = 0\.3097", 'wing_area_m2 = "big"')
    with pytest.raises(AirframeError, match=r"geometry\.wing_area_m2.*number"):
        load_airframe(p)


def test_inverted_limits_are_refused(tmp_path):
    p = edited(tmp_path, r"^position_min_deg = -25\.0", "position_min_deg = 30.0")
    with pytest.raises(AirframeError, match=r"actuators\.position_"):
        load_airframe(p)


def test_scaled_airframe(airframe):
    s = airframe.scaled(1.15, 0.85)
    assert s.mass.mass_kg == pytest.approx(1.959 * 1.15)
    assert s.mass.Ixz_kgm2 == pytest.approx(0.014 * 0.85)
    assert airframe.mass.mass_kg == pytest.approx(1.959)
