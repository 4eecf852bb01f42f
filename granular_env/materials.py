"""Materials: the granular body's physical constants, with a source for each preset value.

A value marked "tuned" was chosen for believable behaviour in this model (the paper sets its
parameters empirically too); every other value comes from the measurement cited beside it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

from .checks import check_fields, is_real


@dataclass(frozen=True)
class Material:
    """One granular material on a steel pan.

    angle_of_repose: radians, the steepest slope a pile keeps (MODEL.md s.4).
    static_friction, kinetic_friction: Coulomb coefficients of the body on the pan bottom;
        nothing slides below the friction angle atan(static_friction) (MODEL.md s.2).
    collapse_speed: in (0, 1], the fraction of the way from an unstable region to its
        stable cone covered in one simulator step of SimParams.collapse_reference_dt
        (1/120 s; MODEL.md s.4, item 5); coarser steps cover the compounded fraction.
    bulk_density: kg/m^3, mass per volume of the loose body (for masses in info).
    rolling_speed: m/s, the speed of the surface layer that rolls over resting rice where the
        surface stands steeper than the angle of repose (the flow's rolling layer, MODEL.md
        s.2.1): of the order of sqrt(g d) for grains d across. Defaults to fried rice's, so a
        material written before the field (a recorded env spec's) steps as it did.
    """

    name: str
    angle_of_repose: float
    static_friction: float
    kinetic_friction: float
    collapse_speed: float
    bulk_density: float
    rolling_speed: float = 0.14

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise TypeError(f"Material.name must be a str, got {type(self.name).__name__}")
        checks = {
            "angle_of_repose": (0.0, math.pi / 2, False),
            "static_friction": (0.0, math.inf, True),
            "kinetic_friction": (0.0, math.inf, True),
            "collapse_speed": (0.0, 1.0, False),
            "bulk_density": (0.0, math.inf, False),
            "rolling_speed": (0.0, 10.0, False),
        }
        for key, (lo, hi, lo_closed) in checks.items():
            value = getattr(self, key)
            if not is_real(value):
                raise TypeError(f"Material.{key} must be a number, got {type(value).__name__}")
            ok = math.isfinite(value) and (value >= lo if lo_closed else value > lo) and value <= hi
            if key == "angle_of_repose":
                ok = ok and value < hi
            if not ok:
                bracket = "[" if lo_closed else "("
                close = ")" if key == "angle_of_repose" else "]"
                raise ValueError(f"Material.{key} must be in {bracket}{lo}, {hi}{close}, got {value}")
        if self.kinetic_friction > self.static_friction:
            raise ValueError(
                f"Material.kinetic_friction ({self.kinetic_friction}) must not exceed "
                f"static_friction ({self.static_friction})"
            )

    @property
    def friction_angle(self) -> float:
        """atan(static_friction), radians: the tilt at which the body starts to slide."""
        return math.atan(self.static_friction)

    @property
    def repose_slope(self) -> float:
        return math.tan(self.angle_of_repose)

    def replace(self, **changes: Any) -> Material:
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return asdict(self)


MATERIALS: dict[str, Material] = {
    "fried_rice": Material(
        name="fried_rice",
        # Rice grain piles at about 30-37 deg (rough rice 35-38 deg over its moisture range:
        # Ghasemi Varnamkhasti et al., "Some physical properties of rough rice (Oryza sativa
        # L.) grain", J. Cereal Science 47 (2008) 496-501); 35 deg for oil-coated grains.
        angle_of_repose=math.radians(35.0),
        # Grain on steel sheet: static coefficients of about 0.35-0.5 are reported (same
        # source, galvanised iron); 0.35, the low end, for a seasoned and oiled pan (tuned).
        static_friction=0.35,
        kinetic_friction=0.28,  # tuned: 0.8 x static, the usual kinetic/static ratio
        collapse_speed=0.35,  # tuned: the paper's "slow" material
        # USDA FoodData Central, "Rice, white, long-grain, regular, cooked": 1 cup = 158 g,
        # 1 US cup = 236.6 mL -> 668 kg/m^3.
        bulk_density=668.0,
        # sqrt(g d) for grains d = 2 mm thick (1.9-2.2 mm: Ghasemi Varnamkhasti et al. 2008, as
        # above); BCRE's rolling grains move at a constant speed (tuned; MODEL.md s.2.1)
        rolling_speed=0.14,
    ),
    "dry_sand": Material(
        name="dry_sand",
        # Dry sand: 30-35 deg (Al-Hashemi & Al-Amoudi, "A review on the angle of repose of
        # granular materials", Powder Technology 330 (2018) 397-417); 34 deg.
        angle_of_repose=math.radians(34.0),
        # Dry sand on mild steel: 0.2 (polished) to 0.6 (rough); 0.45 for a used pan
        # (Uesugi & Kishida, Soils and Foundations 26(4) (1986) 139-149).
        static_friction=0.45,
        kinetic_friction=0.40,  # tuned: interface friction of sand drops little once sliding
        collapse_speed=0.7,  # tuned: dry sand avalanches quickly
        bulk_density=1600.0,  # loose dry sand 1500-1700 kg/m^3 (Al-Hashemi & Al-Amoudi 2018)
        rolling_speed=0.14,  # tuned: as fried rice (at 0.07 m/s a 6 mL/s pour sets its heap sliding)
    ),
    "stew": Material(
        name="stew",
        angle_of_repose=math.radians(12.0),  # tuned: chunks in a thick sauce barely heap
        static_friction=0.15,  # tuned: a sauce-lubricated bottom
        kinetic_friction=0.10,  # tuned
        collapse_speed=1.0,  # tuned: the paper's "fast" material
        bulk_density=1050.0,  # tuned: water-like, a little denser for the solids
        # tuned: at fried rice's 0.14 m/s an over-full pour held at 40 deg kept draining its
        # steep deposit over the rim at 0.14-0.25% of V0 per s 5-10 s into the hold (0.45 m/s:
        # up to 0.10%; MODEL.md s.2.1)
        rolling_speed=0.6,
    ),
}


def as_material(material: Any) -> Material:
    """`material` itself, the preset named so, or a Material from a dict of its fields (the JSON
    form a recorded env spec keeps): the one check of a material argument (the simulator's and
    the envs'). Raises ValueError for an unknown name or field, TypeError for anything else."""
    if isinstance(material, Material):
        return material
    if isinstance(material, dict):
        check_fields("material", Material, material)
        return Material(**material)
    if isinstance(material, str):
        if material not in MATERIALS:
            raise ValueError(f"material must be one of {sorted(MATERIALS)} or a Material, got {material!r}")
        return MATERIALS[material]
    raise TypeError(f"material must be a Material or one of {sorted(MATERIALS)}, got {type(material).__name__}")
