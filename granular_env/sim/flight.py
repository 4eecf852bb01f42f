"""The toss's launch and ballistic flight.

sim/toss.py has the model: the flick's share of the far-rim rice leaves as one airborne layer
whose centroid flies as a projectile until it comes down."""

from __future__ import annotations

import math

from numba import njit

from .packed import FLIGHT_ROW
from .params import P_DT, P_G, P_MAX_FLIGHT, P_MIN_H, P_TOSS_LIFT, P_TOSS_REACH, P_TOSS_SHARE, P_TOSS_THROW

# The flight row's columns (packed.FLIGHT_ROW); px, py, pz and vx, vy, vz are consecutive.
F_ACTIVE, F_TIME = FLIGHT_ROW.active, FLIGHT_ROW.time
F_PX, F_PY, F_PZ = FLIGHT_ROW.px, FLIGHT_ROW.py, FLIGHT_ROW.pz
F_VX, F_VY, F_VZ = FLIGHT_ROW.vx, FLIGHT_ROW.vy, FLIGHT_ROW.vz
F_Y0, F_X0, F_DY, F_DX, F_Z = FLIGHT_ROW.y0, FLIGHT_ROW.x0, FLIGHT_ROW.dy, FLIGHT_ROW.dx, FLIGHT_ROW.z
F_FLIPPED, F_STRENGTH = FLIGHT_ROW.flipped, FLIGHT_ROW.strength
NUM_FLIGHT = FLIGHT_ROW.size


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
def _take_band(h, tracer, air_h, air_t, inside, xs, ys, rim_y, facing, share, reach, min_h):
    """Move the launch band's share of each cell's rice (and tracer) into the airborne layer:
    share x facing(x) x max(0, 1 - d / reach) at distance d (m) below its column's far rim.

    Parameters
    ----------
    h, tracer : (H, W) in/out: heights (m) and tracer (None: not carried, with air_t None too).
    air_h, air_t : (H, W) in/out: the airborne layer and its tracer. inside : (H, W) bool, in.
    xs, ys : (W,), (H,) in: cell centres, m. rim_y, facing : (W,) in: `far_rim`.
    share, reach : in, the flick's share at the rim and the band's depth (m). min_h : in, m.

    Returns
    -------
    (the height-sum taken (m), its moments sum take y and sum take x (m^2)).
    """
    H, W = h.shape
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
            if tracer is not None:
                take_t = tracer[y, x] * frac
                tracer[y, x] -= take_t
                air_t[y, x] += take_t
            total += take
            sum_y += take * ys[y]
            sum_x += take * xs[x]
    return total, sum_y, sum_x


@njit(cache=True)
def _start_flight(flight, pose, pr, strength, y0, x0):
    """Start the flight of a layer launched from its centroid (y0, x0) (m, pan frame)."""
    g = pr[P_G]
    up = math.sqrt(2.0 * g * pr[P_TOSS_LIFT] * strength)
    back = -pr[P_TOSS_THROW] * strength / (2.0 * up / g)
    ex, ey, n = pan_axes(pose[0], pose[1])
    flight[F_ACTIVE] = 1.0
    flight[F_TIME] = 0.0
    for k in range(3):  # (px, py, pz) and (vx, vy, vz) are consecutive columns
        flight[F_PX + k] = x0 * ex[k] + y0 * ey[k]
        flight[F_VX + k] = back * ey[k] + up * n[k]
    flight[F_Y0] = y0
    flight[F_X0] = x0
    flight[F_DY] = 0.0
    flight[F_DX] = 0.0
    flight[F_Z] = 0.0
    flight[F_FLIPPED] = 0.0
    flight[F_STRENGTH] = strength


@njit(cache=True)
def launch(h, tracer, air_h, air_t, inside, xs, ys, rim_y, facing, flight, pose, strength, pr):
    """Move the flick's share of the far-rim rice into the airborne layer and start its flight.

    Parameters
    ----------
    h, tracer, air_h, air_t, inside, xs, ys, rim_y, facing : as `_take_band` takes them.
    flight : (NUM_FLIGHT,) out: the flight row (packed.FLIGHT_ROW). pose : (2,) in: pitch,
    roll (rad). strength : in, the flick's, in (0, 1]. pr : in, the packed parameter row.

    Returns
    -------
    The launched height-sum (m; times cell^2 for m^3), 0 when none.
    """
    share, reach = pr[P_TOSS_SHARE] * strength, pr[P_TOSS_REACH] * strength
    total, sum_y, sum_x = _take_band(h, tracer, air_h, air_t, inside, xs, ys, rim_y, facing, share, reach,
                                     pr[P_MIN_H])  # fmt: skip
    if total <= 0.0:
        return 0.0
    _start_flight(flight, pose, pr, strength, sum_y / total, sum_x / total)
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
