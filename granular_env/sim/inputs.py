"""PanSimulator's input checks.

Its options, the heights and poses a reset starts from, and a step's commands (the envs make
theirs valid and call PanSimulator.advance instead)."""

from __future__ import annotations

import math

import numpy as np

from ..checks import as_real_array, check_int, is_bool, is_real
from ..pan import MAX_FILL_WALL_HEIGHTS, Pan
from .collapse import SURFACES
from .params import SimParams
from .pour import DEFAULT_POUR_VOLUME
from .step import COLLAPSE_MODES, TRANSPORTS


def check_volume(name: str, volume, max_volume: float) -> None:
    """ValueError naming `name` unless `volume` is a real number in (0, max_volume] m^3 (the
    pan's `max_volume`)."""
    if not (is_real(volume) and math.isfinite(volume) and 0 < volume <= max_volume):
        raise ValueError(
            f"{name} must be a volume in (0, {max_volume:.8g}] m^3 (the pan filled {MAX_FILL_WALL_HEIGHTS:g} "
            f"wall heights deep), got {volume!r}"
        )


def _holds_bool(value) -> bool:
    if isinstance(value, np.ndarray):
        return value.dtype.kind == "b"
    if isinstance(value, (list, tuple)):
        return any(_holds_bool(item) for item in value)
    return is_bool(value)


def _is_seed(seed) -> bool:
    """Whether numpy's SeedSequence takes `seed` (an int >= 0 or a sequence of them), bools
    refused (numpy takes True as 1)."""
    if _holds_bool(seed):
        return False
    try:
        np.random.SeedSequence(seed)
    except (TypeError, ValueError):
        return False
    return True


def checked_options(pan, num_envs, transport, collapse, surface, params, pour_volume, track_tracer, seed=None):
    """PanSimulator's options checked; returns (collapse, params, pour_volume) with their defaults
    filled in (pour_volume: DEFAULT_POUR_VOLUME, or the pan's max_volume where that is less)."""
    if not isinstance(pan, Pan):
        raise TypeError(f"pan must be a Pan, got {type(pan).__name__}")
    check_int("num_envs", num_envs, 1)
    if seed is not None and not _is_seed(seed):
        raise ValueError(f"seed must be None, an int >= 0 or a sequence of them (numpy's SeedSequence), got {seed!r}")
    if not isinstance(transport, str) or transport not in TRANSPORTS:
        raise ValueError(f"transport must be one of {sorted(TRANSPORTS)}, got {transport!r}")
    if collapse is None:
        collapse = "none" if transport == "flow" else "proposed"
    if not isinstance(collapse, str) or collapse not in COLLAPSE_MODES:
        raise ValueError(f"collapse must be one of {sorted(COLLAPSE_MODES)}, got {collapse!r}")
    if not isinstance(surface, str) or surface not in SURFACES:
        raise ValueError(f"surface must be one of {sorted(SURFACES)}, got {surface!r}")
    if params is None:
        params = SimParams()
    if not isinstance(params, SimParams):
        raise TypeError(f"params must be a SimParams, got {type(params).__name__}")
    if pour_volume is None:
        pour_volume = min(DEFAULT_POUR_VOLUME, pan.max_volume)
    check_volume("pour_volume", pour_volume, pan.max_volume)
    if not is_bool(track_tracer):
        raise TypeError(f"track_tracer must be a bool (True or False), got {type(track_tracer).__name__}")
    return collapse, params, float(pour_volume)


def checked_heights(heights, n: int, pan: Pan, name: str = "heights") -> np.ndarray:
    """(n, H, W) float64: `heights` (one (H, W) for all or one per pan), checked against `pan`:
    finite, >= 0, 0 outside its cells, and at most its max_volume a pan. ValueErrors name
    `name`."""
    H, W = pan.shape
    fields = as_real_array(heights, name, np.float64)
    if fields.shape == (H, W):
        fields = np.broadcast_to(fields, (n, H, W))
    if fields.shape != (n, H, W):
        raise ValueError(f"{name} must have shape ({H}, {W}) or ({n}, {H}, {W}), got {fields.shape}")
    if not np.all(np.isfinite(fields)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    if np.any(fields < 0):
        raise ValueError(f"{name} must be >= 0 (min {fields.min():.3g} m)")
    outside = fields[:, ~pan.inside]
    if np.any(outside != 0):
        raise ValueError(f"{name} must be 0 outside the pan ({int(np.count_nonzero(outside))} outside cells are not)")
    most = float(fields.sum(axis=(1, 2)).max()) * pan.cell**2 if n else 0.0
    # room for rounding: a pan filled exactly to the cap (in float32, or with a sum that rounds a
    # hair above max_volume) is taken
    if most > pan.max_volume * (1 + 1e-6):
        raise ValueError(
            f"{name} must hold at most {pan.max_volume:.8g} m^3 a pan (the pan filled {MAX_FILL_WALL_HEIGHTS:g} "
            f"wall heights deep), got {most:.8g} m^3"
        )
    return fields


def checked_poses(pose, n: int, limit: float) -> np.ndarray:
    """(n, 2): `pose` (None: level; one (2,) for all or one per pan), checked."""
    if pose is None:
        return np.zeros((n, 2))
    poses = as_real_array(pose, "pose", np.float64)
    if poses.shape == (2,):
        poses = np.broadcast_to(poses, (n, 2))
    if poses.shape != (n, 2):
        raise ValueError(f"pose must have shape (2,) or ({n}, 2), got {poses.shape}")
    if not np.all(np.isfinite(poses)) or np.any(np.abs(poses) > limit):
        raise ValueError(f"pose must be finite pitch, roll within +-max_tilt = {limit:.4f} rad")
    return poses


def checked_pour_inputs(volume, rngs, n: int, max_volume: float) -> list | None:
    """A reset's pour `volume` (None, or a volume in (0, max_volume] m^3) checked, and its `rngs`
    (None: the simulator's own; else one numpy Generator per pan) as a list."""
    if volume is not None:
        check_volume("volume", volume, max_volume)
    if rngs is None:
        return None
    if isinstance(rngs, np.random.Generator) or not hasattr(rngs, "__iter__"):
        raise TypeError(f"rngs must be a sequence of numpy Generators, one per pan, or None, got {type(rngs).__name__}")
    rngs = list(rngs)
    if len(rngs) != n:
        raise ValueError(f"rngs: got {len(rngs)} generators for {n} pans")
    for rng in rngs:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rngs must hold numpy Generators (np.random.default_rng(seed)), got {type(rng).__name__}")
    return rngs


MAX_SUBSTEPS = 1_000_000  # 2.3 h of simulated time at 1/120 s: more in one call only looks like a hang


def checked_step_inputs(tilt_rate, flick, substeps, B: int) -> tuple[np.ndarray, np.ndarray | None]:
    """(tilt rates (B, 2), flick strengths (B,) or None): PanSimulator.step's inputs checked,
    as C-contiguous float64 arrays."""
    rates = as_real_array(tilt_rate, "tilt_rate", np.float64)
    if rates.shape == (2,) and B == 1:
        rates = rates[None]
    if rates.shape != (B, 2):
        raise ValueError(f"tilt_rate must have shape ({B}, 2), got {rates.shape}")
    if not math.isfinite(rates.sum()):  # one reduction: NaN and inf both poison the sum
        if not np.isfinite(rates).all():
            raise ValueError("tilt_rate must be finite (found NaN or inf)")
    strength = None
    if flick is not None:
        strength = as_real_array(flick, "flick", np.float64)
        if strength.shape == () and B == 1:
            strength = strength[None]
        if strength.shape != (B,):
            raise ValueError(f"flick must have shape ({B},), got {strength.shape}")
        if not (strength.min() >= 0.0 and strength.max() <= 1.0):  # NaN fails both
            raise ValueError("flick must be finite and in [0, 1]")
        strength = np.ascontiguousarray(strength)
    check_int("substeps", substeps, 1, MAX_SUBSTEPS, note=" (steps of sim_dt a call)")
    return np.ascontiguousarray(rates), strength
