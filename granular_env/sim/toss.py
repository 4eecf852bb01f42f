"""Toss, serve and tracer (MODEL.md s.6): the flick's launch, the ballistic flight, the flipped
landing, the serving plate, the contact-time tracer and a mixing index.

The whole body stays one object, as in the paper: the launched rice is one airborne layer
(B, H, W) kept over the cells it left from, with one flight state per pan; nothing is
simulated per grain.

Launch (a flick of strength s in (0, 1]): the jerk throws rice off the far rim's curved lip
(+y, high row index), as a wok's rounded side acts as a ski-jump (Ko & Hu, "The physics of
tossing fried rice", J. R. Soc. Interface 17 (2020) 20190622). A cell at distance d (m)
below its column's far-rim cell gives up the share
    toss_share * s * facing(x) * max(0, 1 - d / (toss_reach * s))
of its rice, where facing(x) in [0, 1] grows with the +y component of the rim's outward
normal at that column: 1 where the rim faces straight away from the handle, 0 where it faces
toss_lip_angle (60 deg) or more to the side (a lip throws along its normal; a sideways throw
is not modelled). So the band reaches
deeper and takes more with a stronger flick, more rice at the far rim means more launched,
and an empty rim launches nothing.

Flight: the layer's centroid is a projectile in the world frame (gravity 9.81 m/s^2, straight
down). It leaves with velocity (pan frame) sqrt(2 g toss_lift s) along the bottom's normal
and toss_throw * s / T(s) towards the handle (-y), T(s) = 2 sqrt(2 g toss_lift s) / g: on a
level pan a full flick lifts the rice toss_lift = 10 cm and keeps it aloft 0.29 s (Ko & Hu
2020: a toss period of about 0.3 s), and throws it toss_throw * s towards the handle. The
pan's pose at launch turns that velocity into the world frame; the pan's pose at each step
decides where the rice is in the pan frame, so tilting during a flight moves the landing
(the pan pivots about its centre; its translation during the jerk is not modelled). The
rice lands when its centroid comes back down to the rice surface under it, or to the bottom
plane where the pan is bare (`flight.advance_flight`; or after max_flight_time).

Landing: each column's strip of the layer is reversed front-to-back about its own centroid
(the half turn a tossed layer makes, Ko & Hu's "angular displacement of the rice"), moved by
the flight's pan-frame displacement, split bilinearly over the four nearest cells, and
scattered by a Gaussian of toss_scatter * s (grains leave with a spread of velocities; cut
at 2 sigma, so a gentle flick whose sigma is under half a cell lands unscattered). Rice
whose target is a pan cell lands there (with its tracer); over the plate it goes to the
plate; anywhere else it is spilled. Nothing is lost: pan + airborne + spilled + plate is the
initial volume at every step.

A flick while rice is airborne is ignored: the launched layer is one body on one flight, and
the pan has nothing to add to it until it comes down (so a held flick button tosses once per
flight, which is also how a chef's periodic toss works).

Plate (serving): a round plate beside the rim. Rice spilling over the wall cells that face
the plate (within its angular half-width asin(radius / distance) seen from the pan centre)
and airborne rice coming down over it go to the plate; the plate never gives rice back.

Tracer: sim.tracer is any volume-weighted quantity (tracer = concentration * height) that
transport, collapse, spill and flight carry without creating or losing. Its model here is
contact time: each step the grain layer touching the bottom (contact_depth, one grain) gains
dt, so a cell's concentration is the mean seconds its rice has spent on the hot bottom, the
seed of a browning model. Unmixed, thin rice browns fast and a deep heap's top not at all;
tossing puts the rice that was on the bottom on top. `mixing_index` measures how even it is.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .flight import (  # noqa: F401 (re-exported: the flight's names are the toss's)
    F_ACTIVE,
    F_DX,
    F_DY,
    F_FLIPPED,
    F_PX,
    F_PY,
    F_PZ,
    F_STRENGTH,
    F_TIME,
    F_VX,
    F_VY,
    F_VZ,
    F_X0,
    F_Y0,
    F_Z,
    NUM_FLIGHT,
    advance_flight,
    landing_velocity,
    launch,
    pan_axes,
    surface_under_layer,
)
from .landing import (  # noqa: F401 (re-exported)
    airborne_view_one,
    column_centroids,
    land,
    pass_momentum,
    scatter_taps,
    strip_position,
)
from .packed import LEDGER_ROW
from .params import P_CONTACT_DEPTH, P_DT, P_TOSS_SCATTER
from .plate import (  # noqa: F401 (re-exported)
    G_COL,
    G_HAS_PLATE,
    G_RADIUS,
    G_ROW,
    Plate,
    far_rim,
    plate_facing_wall,
    plate_geometry,
    rim_distance,
)

# The ledger's columns (packed.LEDGER_ROW), cumulative since reset: m^3 (tracer: m^3 s).
L_PLATE, L_PLATE_TRACER, L_LAUNCHED = LEDGER_ROW.plate, LEDGER_ROW.plate_tracer, LEDGER_ROW.launched
L_LANDED, L_TRACER_ADDED = LEDGER_ROW.landed, LEDGER_ROW.tracer_added
NUM_LEDGER = LEDGER_ROW.size


@njit(cache=True)
def toss_step(h, tracer, air_h, air_t, inside, xs, ys, rim_y, facing, flight, ledger, pose, strength, pr, geom, cell,
              centroid, flow_vel, before, carry_momentum):  # fmt: skip
    """One step of the toss for one pan: advance (and maybe land, on the rice under it) a
    flight, or launch on a flick (ignored while airborne).

    Parameters
    ----------
    h, tracer, air_h, air_t : (H, W) in/out: heights (m), tracer (or None), the airborne layer
    and its tracer. inside : (H, W) bool, in. xs, ys : (W,), (H,) in: cell centres, m.
    rim_y, facing : (W,) in: `far_rim`. flight : (NUM_FLIGHT,) in/out. ledger : (NUM_LEDGER,)
    in/out: launched, landed and plate volumes are added. pose : (2,) in, rad. strength : in,
    the flick (0: none). pr : in, the parameter row. geom : in, the plate's row. cell : in, m.
    centroid : (W,) scratch. flow_vel : (2, H, W) in/out: the flow's face velocities, which
    the landed rice's velocity joins when `carry_momentum` (in; `pass_momentum`).
    before : (H, W) scratch.

    Returns
    -------
    (changed, spilled height-sum, spilled tracer) for the caller's spill tally.
    """
    area = cell * cell
    if flight[F_ACTIVE] > 0.0:
        if advance_flight(flight, pose, pr, surface_under_layer(h, inside, xs, ys, flight, cell)):
            sigma_cells = pr[P_TOSS_SCATTER] * flight[F_STRENGTH] / cell
            vy, vx = landing_velocity(flight, pose)
            if carry_momentum:
                before[:] = h
            landed, spilled, spilled_t, plate, plate_t = land(h, tracer, air_h, air_t, inside, flight, geom, cell,
                                                              centroid, sigma_cells)  # fmt: skip
            if carry_momentum:
                pass_momentum(h, before, inside, flow_vel, vy, vx)
            ledger[L_LANDED] += landed * area
            ledger[L_PLATE] += plate * area
            ledger[L_PLATE_TRACER] += plate_t * area
            return True, spilled, spilled_t
        return False, 0.0, 0.0
    if strength > 0.0:
        launched = launch(h, tracer, air_h, air_t, inside, xs, ys, rim_y, facing, flight, pose, strength, pr)
        if launched > 0.0:
            ledger[L_LAUNCHED] += launched * area
            return True, 0.0, 0.0
    return False, 0.0, 0.0


@njit(cache=True)
def add_contact_time(h, tracer, inside, pr):
    """The grain layer on the bottom gains dt of contact time. Returns the tracer height-sum added."""
    depth = pr[P_CONTACT_DEPTH]
    if tracer is None or depth <= 0.0:
        return 0.0
    dt = pr[P_DT]
    H, W = h.shape
    added = 0.0
    for y in range(H):
        for x in range(W):
            if inside[y, x] and h[y, x] > 0.0:
                gain = dt * min(h[y, x], depth)
                tracer[y, x] += gain
                added += gain
    return added


def mixing_index(heights, tracer, min_height: float = 1e-6) -> np.ndarray | float:
    """How evenly the tracer's concentration is spread through the rice, in (0, 1].

    concentration c = tracer / height per cell (cells under `min_height` m are left out);
    with volume weights, index = 1 / (1 + CV^2), CV = std(c) / mean(c): 1 when every cell's
    rice has the same concentration, towards 0 as it gathers in a few cells. A pan without
    tracer (or without rice) counts as evenly mixed (1). heights and tracer: (H, W) or
    (B, H, W); returns a float or a (B,) array.
    """
    h = np.asarray(heights, dtype=float)
    t = np.asarray(tracer, dtype=float)
    if h.shape != t.shape or h.ndim not in (2, 3):
        raise ValueError(f"heights and tracer must share a shape (H, W) or (B, H, W), got {h.shape} and {t.shape}")
    if not (np.isfinite(min_height) and min_height > 0):
        raise ValueError(f"min_height must be a finite height > 0 in m, got {min_height!r}")
    single = h.ndim == 2
    if single:
        h, t = h[None], t[None]
    mask = h > min_height
    weight = np.where(mask, h, 0.0)
    conc = np.where(mask, t / np.where(mask, h, 1.0), 0.0)
    mass = weight.sum(axis=(1, 2))
    safe = np.where(mass > 0, mass, 1.0)
    mean = (weight * conc).sum(axis=(1, 2)) / safe
    var = (weight * (conc - mean[:, None, None]) ** 2).sum(axis=(1, 2)) / safe
    ok = (mass > 0) & (mean > 0)
    cv2 = np.where(ok, var / np.where(ok, mean, 1.0) ** 2, 0.0)
    index = 1.0 / (1.0 + cv2)
    return float(index[0]) if single else index
