"""Material presets and validation."""

import math

import pytest

from granular_env import MATERIALS, Material
from granular_env.materials import as_material


def test_presets_are_physical():
    assert set(MATERIALS) >= {"fried_rice", "dry_sand", "stew"}
    for material in MATERIALS.values():
        assert 0 < material.angle_of_repose < math.pi / 2
        assert 0 < material.kinetic_friction <= material.static_friction
        assert 0 < material.collapse_speed <= 1
        assert material.bulk_density > 0
    rice = MATERIALS["fried_rice"]
    assert math.degrees(rice.angle_of_repose) == pytest.approx(35.0)
    assert MATERIALS["stew"].collapse_speed > rice.collapse_speed  # the paper's fast and slow materials
    assert MATERIALS["stew"].angle_of_repose < rice.angle_of_repose
    assert rice.friction_angle == pytest.approx(math.atan(rice.static_friction))


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("angle_of_repose", 0.0, "angle_of_repose must be in"),
        ("angle_of_repose", math.pi / 2, "angle_of_repose must be in"),
        ("collapse_speed", 0.0, "collapse_speed must be in"),
        ("collapse_speed", 1.5, "collapse_speed must be in"),
        ("static_friction", -0.1, "static_friction must be in"),
        ("bulk_density", float("nan"), "bulk_density must be in"),
        ("kinetic_friction", 0.9, "must not exceed static_friction"),
        ("rolling_speed", 0.0, r"rolling_speed must be in \(0.0, 10.0\], got 0.0"),
        ("rolling_speed", 11.0, r"rolling_speed must be in \(0.0, 10.0\], got 11.0"),
    ],
)
def test_bad_material_values_raise(field, value, message):
    with pytest.raises(ValueError, match=message):
        MATERIALS["fried_rice"].replace(**{field: value})


def test_non_numbers_raise_type_error():
    with pytest.raises(TypeError, match="collapse_speed must be a number"):
        Material("x", 0.5, 0.3, 0.2, "fast", 700.0)


def test_a_material_written_before_its_rolling_speed_rolls_as_fried_rice():
    """A material dict recorded before the field (a Minari dataset's env spec) loads with
    fried rice's rolling speed, the one every material had then."""
    old = {k: v for k, v in MATERIALS["stew"].to_dict().items() if k != "rolling_speed"}
    assert as_material(old).rolling_speed == MATERIALS["fried_rice"].rolling_speed == 0.14
    assert MATERIALS["stew"].rolling_speed == 0.6
    with pytest.raises(TypeError, match="rolling_speed must be a number, got str"):
        MATERIALS["stew"].replace(rolling_speed="fast")
