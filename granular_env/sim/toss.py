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
rice lands when its centroid comes back down to the bottom plane (or after max_flight_time).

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

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .params import (
    P_CONTACT_DEPTH,
    P_DT,
    P_G,
    P_MAX_FLIGHT,
    P_MIN_H,
    P_TOSS_LIFT,
    P_TOSS_REACH,
    P_TOSS_SCATTER,
    P_TOSS_SHARE,
    P_TOSS_THROW,
)

# Columns of the per-pan flight state (B, NUM_FLIGHT): world position and velocity of the
# layer's centroid relative to the pan's centre (X along the pan's x at zero tilt, Z up),
# the launch centroid in the pan frame, and the current pan-frame displacement and height.
F_ACTIVE, F_TIME = 0, 1
F_PX, F_PY, F_PZ, F_VX, F_VY, F_VZ = 2, 3, 4, 5, 6, 7
F_Y0, F_X0, F_DY, F_DX, F_Z, F_FLIPPED, F_STRENGTH = 8, 9, 10, 11, 12, 13, 14
NUM_FLIGHT = 15

# Columns of the per-pan ledger (B, NUM_LEDGER), cumulative since reset: m^3 (tracer: m^3 s).
L_PLATE, L_PLATE_TRACER, L_LAUNCHED, L_LANDED, L_TRACER_ADDED = 0, 1, 2, 3, 4
NUM_LEDGER = 5

# Plate geometry as the kernel sees it: (has_plate, centre row, centre column, radius), cells.
G_HAS_PLATE, G_ROW, G_COL, G_RADIUS = 0, 1, 2, 3


@dataclass(frozen=True)
class Plate:
    """A round serving plate beside the pan, level with its rim.

    angle: direction of the plate's centre from the pan's centre, radians in the pan frame
        (0 = +x, towards increasing column index, where positive roll slides rice; pi/2 = +y,
        the far rim).
    gap: metres between the pan's rim and the plate's edge along that direction (>= 0).
    radius: the plate's radius in metres (> 0).
    """

    angle: float = 0.0
    gap: float = 0.03
    radius: float = 0.10

    def __post_init__(self):
        for key in ("angle", "gap", "radius"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise TypeError(f"Plate.{key} must be a number, got {type(value).__name__}")
            if not math.isfinite(value):
                raise ValueError(f"Plate.{key} must be finite, got {value!r}")
        if self.gap < 0:
            raise ValueError(f"Plate.gap must be >= 0 m (the plate sits beyond the rim), got {self.gap!r}")
        if self.radius <= 0:
            raise ValueError(f"Plate.radius must be > 0 m, got {self.radius!r}")

    @property
    def direction(self) -> tuple[float, float]:
        """Unit vector (y, x) from the pan's centre towards the plate."""
        return math.sin(self.angle), math.cos(self.angle)


def rim_distance(pan, angle: float) -> float:
    """Metres from the pan's centre to its polygon rim along `angle` (pan frame, 0 = +x)."""
    cx, cy = pan.centre
    ux, uy = math.cos(angle), math.sin(angle)
    best = math.inf
    poly = pan.polygon
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        ex, ey = b[0] - a[0], b[1] - a[1]
        denom = ux * ey - uy * ex
        if abs(denom) < 1e-15:
            continue
        # centre + t u = a + s e
        wx, wy = a[0] - cx, a[1] - cy
        t = (wx * ey - wy * ex) / denom
        s = (wx * uy - wy * ux) / denom
        if t > 0 and -1e-12 <= s <= 1 + 1e-12:
            best = min(best, t)
    return best * pan.cell


def plate_geometry(pan, plate: Plate | None) -> np.ndarray:
    """The kernel's (has_plate, centre row, centre column, radius) in cells."""
    geom = np.zeros(4)
    if plate is None:
        return geom
    cx, cy = pan.centre
    dist = rim_distance(pan, plate.angle) + plate.gap + plate.radius
    uy, ux = plate.direction
    geom[G_HAS_PLATE] = 1.0
    geom[G_ROW] = cy + dist * uy / pan.cell
    geom[G_COL] = cx + dist * ux / pan.cell
    geom[G_RADIUS] = plate.radius / pan.cell
    return geom


def plate_facing_wall(pan, plate: Plate | None) -> np.ndarray:
    """(H, W) bool: the wall cells whose spill goes to the plate (they face it)."""
    wall = pan.wall
    if plate is None:
        return np.zeros_like(wall)
    cx, cy = pan.centre
    ys, xs = np.indices(pan.shape, dtype=float)
    dist = rim_distance(pan, plate.angle) + plate.gap + plate.radius
    half_width = math.asin(min(plate.radius / dist, 1.0))
    bearing = np.arctan2(ys - cy, xs - cx)
    off = np.abs((bearing - plate.angle + np.pi) % (2 * np.pi) - np.pi)
    return wall & (off <= half_width)


def far_rim(pan, lip_angle: float = math.radians(60.0)) -> tuple[np.ndarray, np.ndarray]:
    """Per column: the far-rim cell's y (m from the pan centre; -inf for an empty column) and
    facing in [0, 1]: 1 where the rim's outward normal points along +y, falling linearly in
    its +y component to 0 where the normal is `lip_angle` (rad) away from +y."""
    cos_lip = math.cos(lip_angle)
    H, W = pan.shape
    cx, cy = pan.centre
    rim_y = np.full(W, -np.inf)
    facing = np.zeros(W)
    poly = pan.polygon
    for x in range(W):
        rows = np.nonzero(pan.inside[:, x])[0]
        if rows.size == 0:
            continue
        rim_y[x] = (rows.max() - cy) * pan.cell
        # the polygon edge crossing this column highest up gives the far rim's normal
        best_y = -math.inf
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            lo, hi = min(a[0], b[0]), max(a[0], b[0])
            if not (lo <= x <= hi) or hi == lo:
                continue
            y_at = a[1] + (x - a[0]) * (b[1] - a[1]) / (b[0] - a[0])
            if y_at > best_y:
                best_y = y_at
                ex, ey = b[0] - a[0], b[1] - a[1]
                length = math.hypot(ex, ey)
                normal_y = abs(ex) / length  # the upper edge's outward normal points to +y
                facing[x] = normal_y
    facing = np.clip((facing - cos_lip) / (1.0 - cos_lip), 0.0, 1.0) if cos_lip < 1.0 else facing
    return rim_y, facing


# --- numba physics -----------------------------------------------------------------------


@njit(cache=True)
def pan_axes(pitch, roll):
    """World components (X, Y, Z up) of the pan's x axis, y axis and bottom normal.

    Consistent with transport.gravity_in_pan_frame and frame.frame_terms: gravity (0, 0, -g)
    has pan-frame components (g sin(roll) cos(pitch), g sin(pitch), -g cos(pitch) cos(roll)).
    """
    sp, cp = math.sin(pitch), math.cos(pitch)
    sr, cr = math.sin(roll), math.cos(roll)
    return (cr, -sr * sp, -sr * cp), (0.0, cp, -sp), (sr, cr * sp, cr * cp)


@njit(cache=True)
def launch(h, tracer, air_h, air_t, inside, xs, ys, rim_y, facing, flight, pose, strength, pr):
    """Move the flick's share of the far-rim rice into the airborne layer and start its
    flight. Returns the launched height-sum (m; times cell^2 for m^3), 0 when none."""
    H, W = h.shape
    reach = pr[P_TOSS_REACH] * strength
    share = pr[P_TOSS_SHARE] * strength
    min_h = pr[P_MIN_H]
    total = 0.0
    sum_y = 0.0
    sum_x = 0.0
    for x in range(W):
        f_col = share * facing[x]
        if f_col <= 0.0:
            continue
        for y in range(H):
            if not inside[y, x] or h[y, x] <= min_h:
                continue
            d = rim_y[x] - ys[y]
            w = 1.0 - d / reach
            if w <= 0.0:
                continue
            frac = f_col * w
            take = h[y, x] * frac
            h[y, x] -= take
            air_h[y, x] += take
            if tracer is not None:  # None: the tracer is not carried (with air_t None too)
                take_t = tracer[y, x] * frac
                tracer[y, x] -= take_t
                air_t[y, x] += take_t
            total += take
            sum_y += take * ys[y]
            sum_x += take * xs[x]
    if total <= 0.0:
        return 0.0
    y0 = sum_y / total
    x0 = sum_x / total
    g = pr[P_G]
    up = math.sqrt(2.0 * g * pr[P_TOSS_LIFT] * strength)
    back = -pr[P_TOSS_THROW] * strength / (2.0 * up / g)
    ex, ey, n = pan_axes(pose[0], pose[1])
    flight[F_ACTIVE] = 1.0
    flight[F_TIME] = 0.0
    for k in range(3):
        flight[F_PX + k] = x0 * ex[k] + y0 * ey[k]
        flight[F_VX + k] = back * ey[k] + up * n[k]
    flight[F_Y0] = y0
    flight[F_X0] = x0
    flight[F_DY] = 0.0
    flight[F_DX] = 0.0
    flight[F_Z] = 0.0
    flight[F_FLIPPED] = 0.0
    flight[F_STRENGTH] = strength
    return total


@njit(cache=True)
def advance_flight(flight, pose, pr, surface=0.0):
    """One exact ballistic step of dt; updates the pan-frame displacement. True on landing.

    The layer lands when, coming down, its centroid reaches `surface` (m above the bottom:
    the rice under it, `surface_under_layer`; 0 over a bare bottom). The displacement and
    time are taken back to where the path crossed it (linear between the step's ends), so a
    coarse dt does not land the rice late and below it: at dt = 1/30 s the layer falls at
    ~1.4 m/s, 4.7 cm per step."""
    dt = pr[P_DT]
    g = pr[P_G]
    dy0, dx0, z0, t0 = flight[F_DY], flight[F_DX], flight[F_Z], flight[F_TIME]
    flight[F_TIME] += dt
    flight[F_PX] += flight[F_VX] * dt
    flight[F_PY] += flight[F_VY] * dt
    flight[F_PZ] += flight[F_VZ] * dt - 0.5 * g * dt * dt
    flight[F_VZ] -= g * dt
    ex, ey, n = pan_axes(pose[0], pose[1])
    px, py, pz = flight[F_PX], flight[F_PY], flight[F_PZ]
    flight[F_DY] = px * ey[0] + py * ey[1] + pz * ey[2] - flight[F_Y0]
    flight[F_DX] = px * ex[0] + py * ex[1] + pz * ex[2] - flight[F_X0]
    flight[F_Z] = px * n[0] + py * n[1] + pz * n[2]
    if flight[F_VZ] < 0.0:
        flight[F_FLIPPED] = 1.0  # past the apex: the layer has turned over (for the view)
    level = surface if flight[F_FLIPPED] > 0.0 else 0.0  # rising from the rice, it cannot land on it
    if flight[F_Z] <= level:
        if z0 > level:
            share = (z0 - level) / (z0 - flight[F_Z])
            flight[F_DY] = dy0 + share * (flight[F_DY] - dy0)
            flight[F_DX] = dx0 + share * (flight[F_DX] - dx0)
            flight[F_TIME] = t0 + share * dt
            flight[F_Z] = level
        return True
    return flight[F_TIME] >= pr[P_MAX_FLIGHT]


@njit(cache=True)
def surface_under_layer(h, inside, xs, ys, flight, cell):
    """The rice's height (m, bilinear over the four nearest cells; outside cells count as
    bare) under the airborne layer's centroid now, where it will come down."""
    fy = (flight[F_Y0] + flight[F_DY] - ys[0]) / cell
    fx = (flight[F_X0] + flight[F_DX] - xs[0]) / cell
    y_lo = int(math.floor(fy))
    x_lo = int(math.floor(fx))
    wy = fy - y_lo
    wx = fx - x_lo
    H, W = h.shape
    total = 0.0
    for k in range(4):
        y = y_lo + k // 2
        x = x_lo + k % 2
        if 0 <= y < H and 0 <= x < W and inside[y, x]:
            total += h[y, x] * (wy if k // 2 == 1 else 1.0 - wy) * (wx if k % 2 == 1 else 1.0 - wx)
    return total


@njit(cache=True)
def landing_velocity(flight, pose):
    """The layer's velocity along the bottom at landing, (v_y, v_x) m/s in the pan frame (its
    component into the bottom is lost in the impact)."""
    ex, ey, _ = pan_axes(pose[0], pose[1])
    vy = flight[F_VX] * ey[0] + flight[F_VY] * ey[1] + flight[F_VZ] * ey[2]
    vx = flight[F_VX] * ex[0] + flight[F_VY] * ex[1] + flight[F_VZ] * ex[2]
    return vy, vx


@njit(cache=True)
def pass_momentum(h, before, inside, flow_vel, vy, vx):
    """The landed rice (h - before) brings its velocity (vy, vx) along the bottom into the
    flow: each face's velocity becomes the mass-weighted mean of its own (over the mean
    height of its two cells before) and the landed rice's (over their mean landed height)."""
    H, W = h.shape
    for axis in range(2):
        dy, dx = (1, 0) if axis == 0 else (0, 1)
        v = vy if axis == 0 else vx
        for y in range(H - dy):
            for x in range(W - dx):
                if not (inside[y, x] and inside[y + dy, x + dx]):
                    continue
                landed = 0.5 * (h[y, x] - before[y, x] + h[y + dy, x + dx] - before[y + dy, x + dx])
                if landed <= 0.0:
                    continue
                old = 0.5 * (before[y, x] + before[y + dy, x + dx])
                flow_vel[axis, y, x] = (old * flow_vel[axis, y, x] + landed * v) / (old + landed)


@njit(cache=True)
def column_centroids(air_h, centroid):
    """Row centroid of each column's strip of the layer (cell index units); -1 when empty."""
    H, W = air_h.shape
    for x in range(W):
        m = 0.0
        my = 0.0
        for y in range(H):
            m += air_h[y, x]
            my += air_h[y, x] * y
        centroid[x] = my / m if m > 0.0 else -1.0


@njit(cache=True)
def scatter_taps(sigma, taps):
    """Fill taps[0:2K+1] with a discrete Gaussian of `sigma` cells cut at K = floor(2 sigma),
    normalised to sum 1; return K (0: no scatter)."""
    reach = int(math.floor(2.0 * sigma))
    reach = min(reach, (taps.shape[0] - 1) // 2)
    if reach <= 0:
        taps[0] = 1.0
        return 0
    total = 0.0
    for k in range(-reach, reach + 1):
        w = math.exp(-0.5 * (k / sigma) ** 2)
        taps[k + reach] = w
        total += w
    for k in range(2 * reach + 1):
        taps[k] /= total
    return reach


@njit(cache=True)
def strip_position(y, x, centroid_y, dy, dx, flipped):
    """Where the airborne rice from cell (y, x) is now, in fractional cells: its column's strip
    reversed about the strip's centroid row once flipped, moved by the flight (dy, dx).
    Returns (row, column, their fractions) for bilinear splitting: (y_lo, x_lo, fy, fx)."""
    ty = (2.0 * centroid_y - y if flipped else float(y)) + dy
    tx = x + dx
    y_lo = math.floor(ty)
    x_lo = math.floor(tx)
    return int(y_lo), int(x_lo), ty - y_lo, tx - x_lo


@njit(cache=True)
def land(h, tracer, air_h, air_t, inside, flight, geom, cell, centroid, sigma_cells):
    """Deposit the layer flipped, displaced and scattered (a Gaussian of sigma_cells, cut at
    2 sigma); clear the flight.

    Returns height-sums (m) of (landed in the pan, spilled, spilled tracer, on the plate,
    plate tracer).
    """
    H, W = h.shape
    column_centroids(air_h, centroid)
    taps = np.empty(2 * max(H, W) + 1)
    reach = scatter_taps(sigma_cells, taps)
    dy = flight[F_DY] / cell
    dx = flight[F_DX] / cell
    has_plate = geom[G_HAS_PLATE] > 0.0
    plate_r2 = geom[G_RADIUS] * geom[G_RADIUS]
    landed = 0.0
    spilled = 0.0
    spilled_t = 0.0
    plate = 0.0
    plate_t = 0.0
    for x in range(W):
        if centroid[x] < 0.0:
            continue
        for y in range(H):
            v = air_h[y, x]
            if v <= 0.0:
                continue
            t = 0.0
            if tracer is not None:
                t = air_t[y, x]
            y_lo, x_lo, fy, fx = strip_position(y, x, centroid[x], dy, dx, True)
            for k in range(4):
                wy = fy if k // 2 == 1 else 1.0 - fy
                wx = fx if k % 2 == 1 else 1.0 - fx
                if wy * wx <= 0.0:
                    continue
                for oy in range(-reach, reach + 1):
                    yy = y_lo + k // 2 + oy
                    for ox in range(-reach, reach + 1):
                        xx = x_lo + k % 2 + ox
                        w = wy * wx * taps[oy + reach] * taps[ox + reach]
                        part = v * w
                        part_t = t * w
                        if 0 <= yy < H and 0 <= xx < W and inside[yy, xx]:
                            h[yy, xx] += part
                            if tracer is not None:
                                tracer[yy, xx] += part_t
                            landed += part
                        elif has_plate and (yy - geom[G_ROW]) ** 2 + (xx - geom[G_COL]) ** 2 <= plate_r2:
                            plate += part
                            plate_t += part_t
                        else:
                            spilled += part
                            spilled_t += part_t
            air_h[y, x] = 0.0
            if tracer is not None:
                air_t[y, x] = 0.0
    flight[:] = 0.0
    return landed, spilled, spilled_t, plate, plate_t


@njit(cache=True)
def toss_step(h, tracer, air_h, air_t, inside, xs, ys, rim_y, facing, flight, ledger, pose, strength,
              pr, geom, cell, centroid, flow_vel, before, carry_momentum):
    """One step of the toss for one pan: advance (and maybe land, on the rice under it) a
    flight, or launch on a flick (ignored while airborne). Adds to the ledger; returns
    (changed, spilled height-sum, spilled tracer) for the caller's spill tally.
    carry_momentum: the landed rice brings its velocity along the bottom into the flow's face
    velocities flow_vel (2, H, W) (`pass_momentum`; `before` (H, W) is scratch space)."""
    area = cell * cell
    if flight[F_ACTIVE] > 0.0:
        if advance_flight(flight, pose, pr, surface_under_layer(h, inside, xs, ys, flight, cell)):
            sigma_cells = pr[P_TOSS_SCATTER] * flight[F_STRENGTH] / cell
            vy, vx = landing_velocity(flight, pose)
            if carry_momentum:
                before[:] = h
            landed, spilled, spilled_t, plate, plate_t = land(h, tracer, air_h, air_t, inside, flight, geom,
                                                              cell, centroid, sigma_cells)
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


@njit(cache=True)
def airborne_view_one(air_h, flight, inside, cell, out, centroid):
    """(H, W) one pan's airborne rice over the pan cells it is above now (flipped once past
    the apex); rice over no pan cell is left out of the view (not out of the accounting).
    `out` is overwritten; centroid: the layer's `column_centroids` (W,)."""
    H, W = air_h.shape
    out[:, :] = 0.0
    if flight[F_ACTIVE] <= 0.0:
        return
    dy = flight[F_DY] / cell
    dx = flight[F_DX] / cell
    flipped = flight[F_FLIPPED] > 0.0
    for x in range(W):
        if centroid[x] < 0.0:
            continue
        for y in range(H):
            v = air_h[y, x]
            if v <= 0.0:
                continue
            y_lo, x_lo, fy, fx = strip_position(y, x, centroid[x], dy, dx, flipped)
            for k in range(4):
                yy = y_lo + k // 2
                xx = x_lo + k % 2
                if 0 <= yy < H and 0 <= xx < W and inside[yy, xx]:
                    wy = fy if k // 2 == 1 else 1.0 - fy
                    wx = fx if k % 2 == 1 else 1.0 - fx
                    out[yy, xx] += v * wy * wx


# --- read-outs ---------------------------------------------------------------------------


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
