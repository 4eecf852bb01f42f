"""SimParams: every simulator constant that is not a material property, in one place.

The numba kernels take constants as one float64 row per pan (`pack_params`), so a batch may
mix materials (domain randomisation) without a Python loop over pans.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ..checks import check_fields, check_int, is_bool, is_real
from ..materials import Material
from .packed import PARAM_ROW

GRAVITY = 9.81  # m/s^2, standard gravity


class DefaultStep(float):
    """SimParams.sim_dt's default (1/120 s), marked so a caller can tell it was not named:
    the envs then step at their own 1/30 s (env.py) whatever other field is given."""

    def __reduce__(self):
        return DefaultStep, (float(self),)

    def __repr__(self) -> str:
        return float.__repr__(self)


DEFAULT_SIM_DT = DefaultStep(1.0 / 120.0)


@dataclass(frozen=True)
class SimParams:
    """Simulator constants. Sources beside each; "tuned" ones were set for stable, believable
    behaviour of this model and are free to change."""

    sim_dt: float = DEFAULT_SIM_DT  # s, 1/120; the envs step at 1/30 s unless it is named (env.py)
    # A material's collapse_speed (and legacy_passes) is what one step of this length does;
    # at another sim_dt the per-step fraction is 1 - (1 - speed)^(sim_dt / collapse_reference_dt)
    # (and the passes scale), so a heap settles in the same time whatever the step.
    collapse_reference_dt: float = 1.0 / 120.0  # s
    gravity: float = GRAVITY
    # A home cook tilts a pan by up to about 40 deg and turns the wrist at up to a few rad/s
    # (tuned; human wrist pronation reaches about 10 rad/s in fast tasks).
    max_tilt: float = math.radians(40.0)
    max_tilt_rate: float = math.pi  # rad/s
    bulk_damping: float = 1.5  # 1/s, tuned: internal losses of the sliding body
    rest_speed: float = 1e-4  # m/s: at or below this the body is at rest and static friction applies
    # Proposed collapse: a region collapses when R = Ve / VP < 1 - collapse_tolerance.
    collapse_tolerance: float = 0.02  # tuned
    # A candidate apex must be this much steeper than the repose slope towards a neighbour:
    # slight over-steepening (a slowly tilting pan) is left to the cheap local relaxation.
    region_trigger: float = 1.0  # tuned
    bisection_steps: int = 20  # bracket / 1e6; the transfer is exact whatever the residual
    # At most this many surviving apexes are tested (and collapsed) in one step (of
    # collapse_reference_dt; a longer step tests proportionally more), highest
    # first; the rest wait a step (bounds a step's cost on fine grids, where small steep
    # bumps are many).
    max_regions_per_step: int = 2  # tuned
    # Slope-limited relaxation after the region collapses: cells steeper than
    # tan(repose) * (1 + talus_tolerance) pass rice downhill; talus_rate is the share of the
    # excess moved per pass at collapse_speed 1, scaled by the material's speed, and
    # talus_passes the passes per step of collapse_reference_dt (a longer step makes
    # proportionally more). A pass moves rice one cell, so a 1/30 s step relaxes a long slope
    # as fast as four 1/120 s steps (one compounded pass per step relaxed it 4x slower). At 2.0
    # (tuned, the top of its range) a cell over-steep towards one neighbour passes its whole
    # excess, which leaves the pair as far under repose as it was over: piles stop within
    # +-10% of repose (tests/test_sim_repose.py), and a rigid pour held at 20-40 deg spills
    # under 0.1% of V0 per s after 5 s (tests/test_sim_hold.py; at 0.5, with one pass per
    # step, 1000 mL pours still drained 0.1-0.8% of V0 per s then). Two passes (was one):
    # a rigid body jammed against its pile (sim/transport.py, JAM_SHARE) left 1000 mL pours
    # at 40 deg with a wedge at the tolerance that one pass drained at 0.13-0.18% of V0 per s.
    talus_tolerance: float = 0.03  # tuned
    talus_rate: float = 2.0  # tuned
    talus_passes: int = 2  # tuned
    # Legacy collapse: threshold T = tan(repose) * cell, and passes per step of
    # collapse_reference_dt (paper s.2).
    legacy_passes: int = 1
    min_height: float = 1e-12  # m: less rice than this counts as none
    # Toss (MODEL.md s.6; physics and choices in sim/toss.py). Ko & Hu, "The physics of
    # tossing fried rice", J. R. Soc. Interface 17 (2020) 20190622: a chef's toss has a
    # period of about 0.3 s and throws the rice as projectiles; a home toss lifts grains about
    # 10 cm, so a full flick gives v = sqrt(2 g 0.10) = 1.40 m/s and 2 v / g = 0.29 s aloft.
    toss_lift: float = 0.10  # m, apex height over the launch point at flick 1 (Ko & Hu 2020)
    toss_throw: float = 0.10  # m towards the handle at flick 1 on a level pan (tuned: rim to middle)
    toss_reach: float = 0.06  # m: the launch band's depth in from the far rim at flick 1 (tuned)
    toss_share: float = 0.9  # share of the rice at the rim itself launched at flick 1 (tuned)
    # The lip throws rice towards the handle only where it faces away from it: within this
    # angle of +y (tuned; a rim facing sideways would throw sideways, which is not modelled).
    toss_lip_angle: float = math.radians(60.0)
    # Grains leave with a spread of velocities, so the layer lands scattered: a Gaussian of
    # this standard deviation (m) at flick 1, scaling with s like the throw (tuned; Ko & Hu
    # 2020 follow grains as separate projectiles launched along the wok).
    toss_scatter: float = 0.015
    max_flight_time: float = 2.0  # s: a flight lands by then whatever the pan does (a guard)
    # Tracer model: the rice touching the bottom gains contact time (the seed of browning).
    # The touching layer is one grain thick: rice grains are about 2 mm thick (1.9-2.2 mm,
    # Ghasemi Varnamkhasti et al., J. Cereal Science 47 (2008) 496-501). 0 turns it off.
    contact_depth: float = 0.002  # m
    # Flow transport (docs/MODEL.md s.2.1): sub-steps keep the Courant number
    # (max over the cells of |u| + sqrt(k_pass g_n h), + v_r + g dts) dts / cell under flow_cfl (0.5:
    # the explicit scheme's usual margin), at most flow_max_substeps per step (a guard; the outflow
    # limiter keeps heights >= 0 beyond it).
    flow_cfl: float = 0.5
    flow_max_substeps: int = 64
    # Rice flows only out of a cell holding more than this: a residue under 1/200 of a grain
    # (grains are about 2 mm thick, see contact_depth) stays put until more rice joins it, so
    # the upwind scheme's thinning tail stops instead of creeping on (tuned).
    flow_film: float = 1e-5  # m
    # Rice standing above the angle of repose over rice that holds rolls down as a surface
    # layer (docs/MODEL.md s.2.1) at each material's `Material.rolling_speed`; a speed here
    # overrides it for every material (None: the material's; 0 turns the layer off).
    flow_roll_speed: float | None = None  # m/s
    # The rolling layer is at most this deep: rice above the repose surface up to this depth
    # rolls over the bed, while the bottom under it carries only the bed's pressure (tuned:
    # one grain, see contact_depth; BCRE's rolling grains).
    flow_roll_depth: float = 0.002  # m
    # Whether sim_dt was given (False: the default 1/120 s, which the envs replace by their 1/30
    # s). A field, not only sim_dt's type, so the dict form (`to_dict`, dataclasses.asdict, the
    # JSON env spec a Minari dataset keeps) tells a default 1/120 s from a named one.
    names_sim_dt: bool = field(init=False, default=False, repr=False)

    def __post_init__(self):
        for key, (lo, lo_closed, hi, hi_closed) in _RANGES.items():
            value = getattr(self, key)
            if value is None and key in _OPTIONAL:
                continue
            if not is_real(value):
                kind = "a number or None" if key in _OPTIONAL else "a number"
                raise TypeError(f"SimParams.{key} must be {kind}, got {type(value).__name__}")
            if type(value) is not DefaultStep:
                value = float(value)  # numpy scalars, Fractions: plain floats from here on
                object.__setattr__(self, key, value)
            above = value >= lo if lo_closed else value > lo
            below = value <= hi if hi_closed else value < hi
            if not (math.isfinite(value) and above and below):
                allowed = f"{'[' if lo_closed else '('}{lo:g}, {hi:g}{']' if hi_closed else ')'}"
                alone = " or None (each material's own)" if key in _OPTIONAL else ""
                raise ValueError(f"SimParams.{key} must be in {allowed}{_UNITS.get(key, '')}{alone}, got {value!r}")
        for key, high in _INT_RANGES.items():
            value = getattr(self, key)
            object.__setattr__(self, key, check_int(f"SimParams.{key}", value, 1, high))
        object.__setattr__(self, "names_sim_dt", type(self.sim_dt) is not DefaultStep)

    def __setstate__(self, state: dict) -> None:
        """Unpickling: names_sim_dt from sim_dt's type, which a pickle made before the field keeps."""
        for key, value in state.items():
            object.__setattr__(self, key, value)
        object.__setattr__(self, "names_sim_dt", type(self.sim_dt) is not DefaultStep)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, fields: dict) -> SimParams:
        """SimParams from `to_dict`'s form, the one a JSON env spec keeps (a Minari dataset's):
        `names_sim_dt` says whether its sim_dt was named (the envs step at their 1/30 s where it
        was not). A dict without it (recorded before that field) reads a sim_dt of 1/120 s as not
        named, as it was then read."""
        if not isinstance(fields, dict):
            raise TypeError(f"params must be a SimParams or a dict of its fields, got {type(fields).__name__}")
        keys = [key for key in fields if not isinstance(key, str)]
        if keys:
            raise TypeError(f"params: the field names must be str, got {keys!r}")
        check_fields("params", cls, fields)
        named = {k: v for k, v in fields.items() if k != "names_sim_dt"}
        marked = fields.get("names_sim_dt")
        if marked is not None and not is_bool(marked):
            raise TypeError(f"params: names_sim_dt must be a bool, got {type(marked).__name__}")
        step = named.get("sim_dt", DEFAULT_SIM_DT)
        if marked is None:  # a dict recorded before the field: 1/120 s was read as not named
            marked = step != DEFAULT_SIM_DT
        elif not marked and step != DEFAULT_SIM_DT:
            raise ValueError(f"params: names_sim_dt is False (the default step, 1/120 s), but sim_dt is {step!r}")
        # named: a plain float where it is the default's value (a DefaultStep is not named); any
        # other value goes to the constructor as given, which checks it
        named["sim_dt"] = (float(step) if type(step) is DefaultStep else step) if marked else DEFAULT_SIM_DT
        return cls(**named)


# Allowed ranges of the float fields: (low, low included, high, high included); physical
# bounds, wide around the defaults, so no accepted value overflows a step or hangs it.
def _above_zero(high):
    return (0.0, False, high, True)


def _from_zero(high):
    return (0.0, True, high, True)


_RANGES = {
    "sim_dt": _above_zero(0.1),
    "collapse_reference_dt": _above_zero(0.1),
    "gravity": _above_zero(100.0),  # m/s^2: up to ten g
    "max_tilt": (0.0, False, math.pi / 2, False),
    "max_tilt_rate": _above_zero(100.0),  # rad/s (a fast wrist turns at about 10)
    "bulk_damping": _from_zero(1000.0),
    "rest_speed": _from_zero(10.0),
    "collapse_tolerance": (0.0, True, 1.0, False),
    "region_trigger": _from_zero(100.0),
    "talus_tolerance": _from_zero(10.0),
    "talus_rate": (0.0, False, 2.0, True),
    "min_height": _from_zero(1e-3),
    "toss_lift": _above_zero(1.0),
    "toss_throw": _above_zero(1.0),
    "toss_reach": _above_zero(1.0),
    "toss_share": (0.0, False, 1.0, True),
    "toss_lip_angle": (0.0, False, math.pi / 2, True),
    "toss_scatter": _from_zero(1.0),
    "max_flight_time": _above_zero(10.0),
    "contact_depth": _from_zero(0.1),
    "flow_cfl": (0.0, False, 1.0, True),
    "flow_film": _from_zero(1e-3),
    "flow_roll_speed": _from_zero(10.0),
    "flow_roll_depth": _from_zero(1.0),
}
_OPTIONAL = {"flow_roll_speed"}  # None allowed: the material's own value

_UNITS = {
    "sim_dt": " s",
    "collapse_reference_dt": " s",
    "gravity": " m/s^2",
    "max_tilt": " rad",
    "max_tilt_rate": " rad/s",
    "bulk_damping": " 1/s",
    "rest_speed": " m/s",
    "min_height": " m",
    "toss_lift": " m",
    "toss_throw": " m",
    "toss_reach": " m",
    "toss_lip_angle": " rad",
    "toss_scatter": " m",
    "max_flight_time": " s",
    "contact_depth": " m",
    "flow_film": " m",
    "flow_roll_speed": " m/s",
    "flow_roll_depth": " m",
}
# The integer fields' upper bounds (each at least 1): more bisection steps than float64's
# precision, collapse passes or regions beyond these would only make a step hang.
_INT_RANGES = {
    "bisection_steps": 64,
    "legacy_passes": 100,
    "talus_passes": 100,
    "max_regions_per_step": 1000,
    "flow_max_substeps": 10000,
}


# The packed parameter row's columns (its layout: packed.PARAM_ROW), as the kernels read them.
P_DT, P_G, P_MAX_TILT, P_MAX_RATE = PARAM_ROW.dt, PARAM_ROW.gravity, PARAM_ROW.max_tilt, PARAM_ROW.max_rate
P_DAMP, P_REST = PARAM_ROW.damping, PARAM_ROW.rest_speed
P_MU_S, P_MU_K, P_TAN_REPOSE, P_SPEED = PARAM_ROW.mu_s, PARAM_ROW.mu_k, PARAM_ROW.tan_repose, PARAM_ROW.collapse_speed
P_COLLAPSE_TOL, P_TALUS_TOL, P_TALUS_RATE = PARAM_ROW.collapse_tol, PARAM_ROW.talus_tol, PARAM_ROW.talus_rate
P_MIN_H, P_BISECT, P_LEGACY_PASSES = PARAM_ROW.min_height, PARAM_ROW.bisection_steps, PARAM_ROW.legacy_passes
P_TALUS_PASSES = PARAM_ROW.talus_passes
P_CELL, P_WALL = PARAM_ROW.cell, PARAM_ROW.wall_height
P_TOSS_LIFT, P_TOSS_THROW, P_TOSS_REACH = PARAM_ROW.toss_lift, PARAM_ROW.toss_throw, PARAM_ROW.toss_reach
P_TOSS_SHARE, P_MAX_FLIGHT, P_CONTACT_DEPTH = PARAM_ROW.toss_share, PARAM_ROW.max_flight, PARAM_ROW.contact_depth
P_REGION_TRIGGER, P_TOSS_SCATTER = PARAM_ROW.region_trigger, PARAM_ROW.toss_scatter
P_MAX_REGIONS = PARAM_ROW.max_regions
P_K_ACT, P_K_PASS, P_CFL, P_MAX_SUBSTEPS = PARAM_ROW.k_act, PARAM_ROW.k_pass, PARAM_ROW.cfl, PARAM_ROW.max_substeps
P_FILM, P_ROLL, P_ROLL_DEPTH = PARAM_ROW.film, PARAM_ROW.roll_speed, PARAM_ROW.roll_depth
NUM_PARAMS = PARAM_ROW.size


# SimParams fields copied as they are into the packed row, by column.
_SIM_COLUMNS = (
    (P_DT, "sim_dt"),
    (P_G, "gravity"),
    (P_MAX_TILT, "max_tilt"),
    (P_MAX_RATE, "max_tilt_rate"),
    (P_DAMP, "bulk_damping"),
    (P_REST, "rest_speed"),
    (P_COLLAPSE_TOL, "collapse_tolerance"),
    (P_TALUS_TOL, "talus_tolerance"),
    (P_TALUS_RATE, "talus_rate"),
    (P_MIN_H, "min_height"),
    (P_BISECT, "bisection_steps"),
    (P_LEGACY_PASSES, "legacy_passes"),
    (P_REGION_TRIGGER, "region_trigger"),
    (P_TOSS_LIFT, "toss_lift"),
    (P_TOSS_THROW, "toss_throw"),
    (P_TOSS_REACH, "toss_reach"),
    (P_TOSS_SHARE, "toss_share"),
    (P_MAX_FLIGHT, "max_flight_time"),
    (P_CONTACT_DEPTH, "contact_depth"),
    (P_TOSS_SCATTER, "toss_scatter"),
    (P_MAX_REGIONS, "max_regions_per_step"),
    (P_CFL, "flow_cfl"),
    (P_MAX_SUBSTEPS, "flow_max_substeps"),
    (P_FILM, "flow_film"),
    (P_ROLL_DEPTH, "flow_roll_depth"),
)


def _compounded(share: float, steps: float) -> float:
    """The share of the way one step covers when `share` is what a step of 1/steps its length
    covers (exactly `share` at steps == 1)."""
    if steps == 1.0:
        return share
    return 1.0 - (1.0 - min(share, 1.0)) ** steps


def collapse_per_step(speed: float, params: SimParams) -> float:
    """The fraction of the way to the stable state one step of sim_dt covers, for a material
    whose `speed` is that fraction per step of collapse_reference_dt."""
    return _compounded(speed, params.sim_dt / params.collapse_reference_dt)


def earth_pressure_coefficients(tan_repose: float, mu_s: float, mu_k: float) -> tuple[float, float]:
    """(k_act, k_pass) for a material of repose slope tan(phi) on a bottom of friction mu_s.

    k_pass is Savage & Hutter's (1989, J. Fluid Mech. 199, eq. 3.6) passive coefficient with
    the internal friction angle phi taken as the angle of repose and the bed friction angle
    delta = atan(mu_s): 2 sec^2(phi) (1 + sqrt(1 - cos^2(phi) sec^2(delta))) - 1. k_act =
    mu_k / tan(phi) (capped at k_pass): the value at which moving rice stops spreading on a
    level pan exactly at its angle of repose (the balance k |grad h| = mu_k), while static
    friction holds a pile up to atan(mu_s / k_act). Savage & Hutter's active formula gives
    0.50, 0.70 and 0.78 for the fried rice, sand and stew presets, against 0.40, 0.59 and 0.47
    here (docs/MODEL.md s.2.1).
    """
    phi = math.atan(tan_repose)
    delta = math.atan(mu_s)
    root = math.sqrt(max(1.0 - math.cos(phi) ** 2 / math.cos(delta) ** 2, 0.0))
    k_pass = 2.0 / math.cos(phi) ** 2 * (1.0 + root) - 1.0
    k_act = min(mu_k / tan_repose, k_pass)
    return k_act, k_pass


def pack_params(params: SimParams, material: Material, cell: float, wall_height: float) -> np.ndarray:
    """One pan's packed row. The collapse's rates are per collapse_reference_dt; the row holds
    what one step of sim_dt does (the same per second): P_TALUS_PASSES relaxation passes, each
    moving the share P_TALUS_RATE (talus_rate x the material's speed, compounded over the
    pass's length)."""
    row = np.zeros(NUM_PARAMS)
    for column, name in _SIM_COLUMNS:
        row[column] = getattr(params, name)
    steps = params.sim_dt / params.collapse_reference_dt
    row[P_LEGACY_PASSES] = max(1, round(params.legacy_passes * steps))
    row[P_MAX_REGIONS] = max(1, round(params.max_regions_per_step * steps))
    row[P_MU_S] = material.static_friction
    row[P_MU_K] = material.kinetic_friction
    row[P_TAN_REPOSE] = math.tan(material.angle_of_repose)
    row[P_K_ACT], row[P_K_PASS] = earth_pressure_coefficients(
        row[P_TAN_REPOSE], material.static_friction, material.kinetic_friction
    )
    row[P_SPEED] = collapse_per_step(material.collapse_speed, params)
    passes = max(1, round(params.talus_passes * steps))
    row[P_TALUS_PASSES] = passes
    row[P_TALUS_RATE] = _compounded(params.talus_rate * material.collapse_speed, params.talus_passes * steps / passes)
    row[P_ROLL] = material.rolling_speed if params.flow_roll_speed is None else params.flow_roll_speed
    row[P_CELL] = cell
    row[P_WALL] = wall_height
    return row
