"""Slow, readable references for the flow's numba kernels (granular_env/sim/transport_flow.py)
and the pan-frame gravity (granular_env/sim/transport.py), for tests/test_naive_flow.py.

Written from the module docstrings and docs/MODEL.md s.2.1 as a reader would, in NumPy over
whole grids, clear over fast: nothing here is compiled, nothing is shared with the kernels but
the packed parameter row's column names (params.py). Where the kernel makes a choice the
documents leave open (the support recursion's ties, the sub-step count's |u|, the limiter's
"sends all of it", the rolling excess of an overhanging surface), the reference follows the
kernel and says so beside it.

Per sub-step (MODEL.md s.2.1 "Scheme"): classify every face from the old field (its rolling
excess q found here, and the rest test taken on the static bed's surface), resolve the
support, update the faces that move (and give every held face its rolling flux), move the
volume, and set aside the rice above the wall top at the wall cells; that rice goes back at
the step's end, for the spill (s.6) to count.

Layout (the kernel's, MODEL.md s.2.1 "Scheme"): heights h[y, x] in cells; face velocities
vel[0, y, x] on the face between cells (y, x) and (y + 1, x), vel[1, y, x] between (y, x) and
(y, x + 1). A face of axis 1 is a face of axis 0 of the transposed grid, so the face
computations are written once, for axis 0, and run on the transposed grid for axis 1.

Unlike the kernel, the reference visits the whole grid, not the rice's bounding box
(`rice_box` is given separately, for its own check): the box is an optimisation, and the
comparison with the whole-grid reference is what shows it changes nothing.
"""

from __future__ import annotations

import math

import numpy as np

from granular_env.sim.params import (
    P_CFL,
    P_DT,
    P_FILM,
    P_G,
    P_K_ACT,
    P_K_PASS,
    P_MAX_SUBSTEPS,
    P_MIN_H,
    P_MU_K,
    P_MU_S,
    P_ROLL,
    P_ROLL_DEPTH,
    P_TAN_REPOSE,
    P_WALL,
)

REST_SPEED = 1e-6  # m/s: a face slower than this after its update is at rest (the kernel's constant)
ROLL_CAP = 0.25  # a rolling face passes at most this share of its excess per sub-step (MODEL.md: "the 1/4 a guard")

# Face states (the kernel's codes, so the two classifications can be compared directly)
NONE, HELD, MOVING, FREE, PUSH_POS, PUSH_NEG = 0.0, 1.0, 2.0, 3.0, 4.0, 5.0


# --- pan frame -------------------------------------------------------------------------------
def gravity_in_pan_frame(pitch, roll, g):
    """(gx, gy, gn): gravity along the bottom's +x (columns; roll tilts it), along +y (rows;
    pitch tilts it, +pitch lowering the +y rim), and into the bottom (MODEL.md s.2)."""
    return g * math.sin(roll) * math.cos(pitch), g * math.sin(pitch), g * math.cos(pitch) * math.cos(roll)


# --- grid helpers ----------------------------------------------------------------------------
def shifted(a, dy, dx, fill=0.0):
    """b[y, x] = a[y + dy, x + dx], `fill` where that index is off the grid. (The kernel's
    reads never leave the grid on a face that matters: a pan's grid keeps a ring of outside
    cells, and faces touching them are walls. The fill only lands on faces that are masked.)"""
    H, W = a.shape
    out = np.full_like(a, fill)
    ys, ye = max(0, -dy), min(H, H - dy)
    xs, xe = max(0, -dx), min(W, W - dx)
    out[ys:ye, xs:xe] = a[ys + dy:ye + dy, xs + dx:xe + dx]
    return out


def faces_of_axis(h, vel, inside, axis):
    """(h, along velocities, across velocities, inside) arranged so that the faces of `axis`
    are the axis-0 faces (between rows y and y + 1) of the arrays returned."""
    if axis == 0:
        return h, vel[0], vel[1], inside
    return h.T, vel[1].T, vel[0].T, inside.T


def central_difference(h, inside, dy, dx):
    """h(ahead) - h(behind) along (dy, dx) at every cell, an outside neighbour reading as the
    cell itself (no pressure from outside the pan)."""
    ahead = np.where(shifted(inside, dy, dx, False), shifted(h, dy, dx), h)
    behind = np.where(shifted(inside, -dy, -dx, False), shifted(h, -dy, -dx), h)
    return ahead - behind


def cell_outflow(vel):
    """Each cell's outflow velocity sum (div u x cell) from its four faces. Only its sign is
    used; it is summed in the kernel's order so that an exactly balanced cell reads 0 here too."""
    return vel[1] - shifted(vel[1], 0, -1) + vel[0] - shifted(vel[0], -1, 0)


def wall_cells(inside):
    """The inside cells with an outside 4-neighbour (MODEL.md s.1; Pan.wall)."""
    outside_next = ~shifted(inside, -1, 0, False) | ~shifted(inside, 1, 0, False)
    outside_next |= ~shifted(inside, 0, -1, False) | ~shifted(inside, 0, 1, False)
    return inside & outside_next


def least_component(g, grad, gn, k_act, k_pass):
    """g - k gn grad with k in [k_act, k_pass] chosen to bring it nearest 0 (a scalar per face,
    vectorised): the drive the best admissible earth pressure leaves in one direction."""
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(grad != 0.0, np.clip(g / (gn * grad), k_act, k_pass), k_act)
    return g - k * gn * grad


class Faces:
    """The terms of every axis-0 face of (h, u_along, u_across, inside) from the old field:
    the face's velocity u, the across velocity v (mean of the four across faces of its two
    cells), grad h along the normal and across it (the mean of the two cells' central
    differences), and its two cells' heights h0 (the - side) and h1 (the + side)."""

    def __init__(self, h, u_along, u_across, inside, cell):
        inv = 1.0 / cell
        self.cell = cell
        self.h0 = h
        self.h1 = shifted(h, 1, 0)
        # a face between two pan cells; the last row has no face (its + cell is off the grid)
        self.valid = inside & shifted(inside, 1, 0, False)
        self.u = u_along
        self.v = 0.25 * (u_across + shifted(u_across, 0, -1) + shifted(u_across, 1, 0) + shifted(u_across, 1, -1))
        self.grad_along = (self.h1 - self.h0) * inv
        c = central_difference(h, inside, 0, 1)
        self.grad_across = 0.25 * (c + shifted(c, 1, 0)) * inv


# --- 1. classification -----------------------------------------------------------------------
def rolling_excess(f, g_along, g_across, gn, pr):
    """q at every axis-0 face (m of height, signed along +y): the rice above the repose surface
    (MODEL.md s.2.1 "Rolling layer"). With the free surface's downhill tilt
    d = g_t - gn grad h (pan frame, along and across the face) and gravity into it
    n = gn + g_t . grad h, the world-frame slope is |S| = sqrt(|d|^2 + (g_t x grad h)^2) / n
    (the angle between the surface normal and gravity), and

        q = (cell / 2) (d_along / gn) (1 - tan(phi) / |S|)   where |S| > tan(phi), else 0.

    Where n <= 0 (a surface facing away from gravity: no slope to compare) q is 0: the
    documents leave it open, this follows the kernel. Only the faces at rest use q (the
    kernel computes it for them alone)."""
    tan_r = pr[P_TAN_REPOSE]
    d_along = g_along - gn * f.grad_along
    d_across = g_across - gn * f.grad_across
    n = gn + g_along * f.grad_along + g_across * f.grad_across
    # |S| = d / n with d = |N x G|, N = (-grad h, 1) the surface normal and G = (g_t, -g_n):
    # d^2 = |g_t - gn grad h|^2 + (g_t x grad h)^2
    twist = g_along * f.grad_across - g_across * f.grad_along
    d = np.sqrt(d_along**2 + d_across**2 + twist**2)
    steeper = (n > 0.0) & (d > tan_r * n)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = 0.5 * d_along * (1.0 - tan_r * n / d) * f.cell / gn
    return np.where(steeper, q, 0.0)


def bed_gradient(f, q, pr):
    """grad h along the face normal of the static bed under the rolling layer (MODEL.md s.2.1:
    the rest test's `grad h` is the bed's): the free surface's with q moved across the face,
    i.e. the downhill cell lower by q and the uphill one higher by q, q clipped to the rolling
    layer's depth and to the rice of the cell it rolls onto (a front onto bare steel keeps its
    full push)."""
    onto = np.where(q > 0.0, f.h1, f.h0)  # the cell q rolls onto: + for q > 0, - for q < 0
    depth = np.minimum(pr[P_ROLL_DEPTH], onto)
    return f.grad_along + 2.0 * np.clip(q, -depth, depth) / f.cell


def classify(f, g_along, g_across, gn, pr, dts):
    """Every face's state from the old field (MODEL.md s.2.1 step 1). The rest test reads the
    static bed's slope along the face (`bed_gradient`), the free surface's across it."""
    film, k_act, k_pass = pr[P_FILM], pr[P_K_ACT], pr[P_K_PASS]
    hold = (pr[P_MU_S] * gn) ** 2  # |drive| within mu_s gn
    brake = pr[P_MU_K] * gn * dts  # the speed kinetic friction takes off in one sub-step
    code = np.full(f.u.shape, NONE)
    has_rice = (f.h0 > film) | (f.h1 > film)
    face = f.valid & has_rice
    # a face whose speed friction alone would take off within the sub-step counts as at rest
    # (stick-slip: the kernel's docstring; MODEL.md only says "at rest")
    moving = face & (np.abs(f.u) > brake)
    at_rest = face & ~moving
    # the bottom under a rolling layer carries only the static bed's pressure
    grad_bed = bed_gradient(f, rolling_excess(f, g_along, g_across, gn, pr), pr)
    # across the face, the least drive any admissible pressure leaves (that direction's own
    # faces decide whether it is held); along it, first the active pressure alone
    across = least_component(g_across, f.grad_across, gn, k_act, k_pass)
    along_active = g_along - k_act * gn * grad_bed
    held = at_rest & (along_active**2 + across**2 <= hold)
    along_least = least_component(g_along, grad_bed, gn, k_act, k_pass)
    free = at_rest & ~held & (along_least**2 + across**2 > hold)
    push = at_rest & ~held & ~free  # held only if a higher pressure (up to k_pass) pushes back
    code[moving] = MOVING
    code[held] = HELD
    # free to move: FREE from exact rest, MOVING if it was creeping (both are updated alike)
    code[free & (f.u == 0.0)] = FREE
    code[free & (f.u != 0.0)] = MOVING
    code[push & (along_active > 0.0)] = PUSH_POS
    code[push & ~(along_active > 0.0)] = PUSH_NEG
    return code


# --- 2. support ------------------------------------------------------------------------------
def resolve_support(code, u, h, inside, film):
    """Decide every PUSH_* face (MODEL.md s.2.1 step 2) by the recursion itself: a face pushing
    towards `sign` is held when the cell it pushes holds rice and that cell's far face along
    the line is a wall, held, moving back, or itself pushing on in the same direction and held.

    The kernel resolves this with two sweeps per line (the + pushes from the + end, then the -
    pushes from the - end) and claims the recursion's result whatever the sweep order; this
    writes the recursion out (memoised, plain loops) so the claim is checked, not copied.

    No face pushes back against another: a face is a PUSH only when gravity along it outweighs
    the active pressure, so it pushes the way gravity does, and every PUSH of one axis has the
    sign of g_along (tests/test_naive_flow.py checks this)."""
    H, W = code.shape
    decided = {}

    def held(y, x, sign):
        if (y, x) in decided:
            return decided[(y, x)]
        cy = y + 1 if sign > 0 else y  # the pushed cell
        if h[cy, x] <= film:
            result = False
        else:
            ny = y + 1 if sign > 0 else y - 1  # its far face (cells ny, ny + 1)
            if ny < 0 or ny + 1 >= H:
                result = True  # off the grid: as a wall
            elif not (inside[ny, x] and inside[ny + 1, x]):
                result = True  # a wall
            else:
                c = code[ny, x]
                if c == HELD:
                    result = True
                elif c == (PUSH_POS if sign > 0 else PUSH_NEG):
                    result = held(ny, x, sign)
                elif c == MOVING:
                    result = u[ny, x] * sign < 0.0
                else:  # FREE or NONE (no rice beyond): nothing pushes back
                    result = False
        decided[(y, x)] = result
        return result

    out = code.copy()
    for y, x in zip(*np.nonzero((code == PUSH_POS) | (code == PUSH_NEG))):
        out[y, x] = HELD if held(y, x, 1 if code[y, x] == PUSH_POS else -1) else FREE
    return out


# --- 3. face update --------------------------------------------------------------------------
def update_faces(f, code, outflow, g_along, g_across, gn, pr, cell, dts):
    """New velocities of the axis-0 faces (MODEL.md s.2.1 step 3), from the old field, and
    whether any of them moves. `outflow`: `cell_outflow` of the old velocities, arranged as f."""
    film, k_act, k_pass = pr[P_FILM], pr[P_K_ACT], pr[P_K_PASS]
    inv = 1.0 / cell
    brake = pr[P_MU_K] * gn * dts
    cap = cell / dts  # Courant number 1: a guard
    u, v, h0, h1 = f.u, f.v, f.h0, f.h1
    update = (code != NONE) & (code != HELD)

    # earth pressure: active where the face's two cells spread (div u >= 0), passive where
    # they converge
    div = outflow + shifted(outflow, 1, 0)
    k = np.where(div >= 0.0, k_act, k_pass)
    # the pressure's push per unit of the rice this face moves: scaled by the face's mean
    # height over its upwind height, capped at 1 (a body's internal pressure has no net push).
    # Upwind: the face's direction, or (from rest) the way the drive points.
    drive_from_rest = g_along - k * gn * f.grad_along
    h_up = np.where((u > 0.0) | ((u == 0.0) & (drive_from_rest > 0.0)), h0, h1)
    with np.errstate(divide="ignore", invalid="ignore"):
        weight = np.where(h_up > 0.0, np.minimum(0.5 * (h0 + h1) / h_up, 1.0), 1.0)
    fa = g_along - k * gn * (f.grad_along * weight)
    fc = g_across - k * gn * f.grad_across

    # upwind advection (u . grad) u, only from upwind faces that carry rice
    behind = shifted(u, -1, 0)  # the face between cells y - 1 and y
    ahead = shifted(u, 1, 0)  # the face between cells y + 1 and y + 2
    du_along = np.where((u > 0.0) & (shifted(h0, -1, 0) > film), u - behind,
                        np.where((u < 0.0) & (shifted(h0, 2, 0) > film), ahead - u, 0.0))
    s = np.sign(v)  # across: the neighbouring face in the column the across flow comes from
    left, right = shifted(u, 0, -1), shifted(u, 0, 1)
    left_rice = (shifted(h0, 0, -1) > film) | (shifted(h0, 1, -1) > film)
    right_rice = (shifted(h0, 0, 1) > film) | (shifted(h0, 1, 1) > film)
    du_across = np.where((v > 0.0) & left_rice, (u - left) * s,
                         np.where((v < 0.0) & right_rice, (u - right) * s, 0.0))

    nu = u + (fa - (u * du_along + v * du_across) * inv) * dts
    nv = v + fc * dts
    speed = np.sqrt(nu * nu + nv * nv)
    # kinetic friction brakes the face along the (face-interpolated) velocity vector,
    # semi-implicitly: it stops a face, never reverses it
    stops = speed <= brake
    with np.errstate(divide="ignore", invalid="ignore"):
        nu = nu * (1.0 - brake / speed)
    nu = np.clip(nu, -cap, cap)
    nu = np.where(np.abs(nu) < REST_SPEED, 0.0, nu)
    # rice flows only out of a cell holding more than the film
    upwind_h = np.where(nu > 0.0, h0, h1)
    nu = np.where(stops | (upwind_h <= film), 0.0, nu)
    new = np.where(update, nu, 0.0)
    return new, bool(np.any(new != 0.0))


def rolling_flux(f, code, q, pr, cell, dts):
    """The rolling layer's flux (m of height, signed along +y) of every axis-0 face this
    sub-step (MODEL.md s.2.1 step 3): a held face (after the support) whose |q| exceeds the
    film, and whose donor (the cell q rolls out of) holds more than the film, passes
    q min(v_r dts / cell, 1/4); every other face none."""
    film = pr[P_FILM]
    donor = np.where(q > 0.0, f.h0, f.h1)
    rolls = (code == HELD) & (np.abs(q) > film) & (donor > film)
    return np.where(rolls, q * min(pr[P_ROLL] * dts / cell, ROLL_CAP), 0.0)


# --- 4. volume -------------------------------------------------------------------------------
def move_volume(h, tracer, vel, roll, wall, dts, cell, pr):
    """Move volume across every face (MODEL.md s.2.1 step 4): velocity x upwind height x dts /
    cell plus the rolling flux `roll` (2, H, W), each cell's outflow scaled to what it holds,
    and all of it sent when less than `film` would stay; then the rice above the wall top at
    the wall cells (`wall`, bool) is set aside, with its share of the tracer. Returns
    (h, tracer, moved_y, moved_x, over_h, over_t): the new fields, the summed signed fluxes
    per axis (cell-heights moved along +y and +x) and what was set aside (over_t None without
    a tracer)."""
    film = pr[P_FILM]
    c = dts / cell
    flux = []
    for axis, (dy, dx) in enumerate(((1, 0), (0, 1))):
        u = vel[axis]
        donor_h = np.where(u > 0.0, h, shifted(h, dy, dx))
        flux.append(np.where(u != 0.0, u * c * donor_h, 0.0) + roll[axis])
    qy, qx = flux
    # each cell's outflow: its + faces with positive flux, its - faces with negative flux
    # (summed in the kernel's order, a rounding detail only)
    out_sum = -np.minimum(shifted(qy, -1, 0), 0.0) + np.maximum(qy, 0.0)
    out_sum = out_sum - np.minimum(shifted(qx, 0, -1), 0.0) + np.maximum(qx, 0.0)
    # limiter. The documents say "limited to what it holds" and "a cell left with less than
    # flow_film sends all of it": both are one rule, scale = h / outflow whenever h - outflow <
    # film (a scale above 1 when a thin remainder is swept out with the rest)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where((out_sum > 0.0) & (h - out_sum < film), h / out_sum, 1.0)
    moved = []
    new_h = h.copy()
    new_t = None if tracer is None else tracer.copy()
    for axis, (dy, dx) in enumerate(((1, 0), (0, 1))):
        q = flux[axis]
        q = np.where(q > 0.0, q * scale, q * shifted(scale, dy, dx, 1.0))
        moved.append(float(q.sum()))
        # the same volume leaves the - cell and arrives in the + cell (a cell's inflow from
        # behind added before its outflow is taken: the kernel's order, a rounding detail)
        new_h = new_h + shifted(q, -dy, -dx) - q
        if tracer is not None:
            # the tracer moves in proportion to the donor's rice, read from the old field
            donor_h = np.where(q > 0.0, h, shifted(h, dy, dx))
            donor_t = np.where(q > 0.0, tracer, shifted(tracer, dy, dx))
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where((q != 0.0) & (donor_h > 0.0), donor_t * (q / donor_h), 0.0)
            new_t = new_t + shifted(t, -dy, -dx) - t
    new_h = np.maximum(new_h, 0.0)  # the rounding of a fully emptied cell
    # rice above the wall top at a wall cell is going over the rim: out of the field until the
    # step's end (so it cannot flow back in within a long step), its tracer share with it
    # (the cell's, after this sub-step's move)
    top = pr[P_WALL]
    cut = wall & (new_h > top)
    over_h = np.where(cut, new_h - top, 0.0)
    over_t = None
    if tracer is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            over_t = np.where(cut, new_t * over_h / new_h, 0.0)
        new_t = new_t - over_t
    new_h = np.where(cut, top, new_h)
    return new_h, new_t, moved[0], moved[1], over_h, over_t


# --- the step --------------------------------------------------------------------------------
def flow_substeps(h, vel, gn, pr, cell):
    """(sub-steps, height sum) for one step of P_DT (MODEL.md s.2.1 "Sub-steps"):
    n = ceil((u_max + v_r + sqrt(k_pass gn h_max) + g dt) dt / (flow_cfl cell)), 1..flow_max_substeps,
    0 when the pan holds no rice (h_max <= min_height). u_max: the kernel takes the largest
    |vel[0]| + |vel[1]| at one index (the y-face below and the x-face right of a cell): a
    bound on any face's speed, which the documents call u_max / |u|."""
    h_max = float(h.max())
    total = float(h.sum())
    if h_max <= pr[P_MIN_H]:
        return 0, total
    u_max = float((np.abs(vel[0]) + np.abs(vel[1])).max())
    dt = pr[P_DT]
    speed = u_max + pr[P_ROLL] + math.sqrt(pr[P_K_PASS] * gn * h_max) + pr[P_G] * dt
    n = math.ceil(speed * dt / (pr[P_CFL] * cell))
    return min(max(n, 1), int(pr[P_MAX_SUBSTEPS])), total


def rice_box(h, vel, film, box=(0, 0, 0, 0)):
    """(y0, y1, x0, x1), half-open: the cells holding more than `film` or with a moving face
    at their index (vel[0] or vel[1] nonzero), widened by 2 and clipped to the grid, joined
    with `box`; (0, 0, 0, 0) when there are none (the kernel's `_rice_box`)."""
    H, W = h.shape
    ys, xs = np.nonzero((h > film) | (vel[0] != 0.0) | (vel[1] != 0.0))
    boxes = [] if box[1] <= box[0] else [box]
    if len(ys):
        boxes.append((ys.min() - 2, ys.max() + 3, xs.min() - 2, xs.max() + 3))
    if not boxes:
        return 0, 0, 0, 0
    y0, y1, x0, x1 = (min(b[0] for b in boxes), max(b[1] for b in boxes),
                      min(b[2] for b in boxes), max(b[3] for b in boxes))
    return max(int(y0), 0), min(int(y1), H), max(int(x0), 0), min(int(x1), W)


def flow_step(h, tracer, vel, inside, pose, rate, pr, cell, *, codes=None):
    """One step of P_DT of the flow. Returns (moving, h, tracer, vel, mean_vel), new arrays
    (the inputs are left alone); tracer may be None. `moving`: whether any face moved or
    rolled in any sub-step, or the pose changed (False: the pan is at rest). `codes`, if a
    list, receives each sub-step's resolved face states (axis 0, axis 1) for diagnosis."""
    h = np.array(h, dtype=float)
    tracer = None if tracer is None else np.array(tracer, dtype=float)
    vel = np.array(vel, dtype=float)
    inside = np.asarray(inside, dtype=bool)
    film = pr[P_FILM]
    _, _, gn_end = gravity_in_pan_frame(pose[0], pose[1], pr[P_G])
    n, total = flow_substeps(h, vel, gn_end, pr, cell)
    if n == 0:
        return False, h, tracer, np.zeros_like(vel), np.zeros(2)
    dt = pr[P_DT]
    dts = dt / n
    wall = wall_cells(inside)
    over_h = np.zeros_like(h)  # the rice set aside above the wall top, back at the step's end
    over_t = None if tracer is None else np.zeros_like(tracer)
    moving = False
    moved_y = moved_x = 0.0
    for sub in range(n):
        # gravity at this sub-step's mid-time pose (the pose is the step's end one, reached at `rate`)
        back = dt * (1.0 - (sub + 0.5) / n)
        gx, gy, gn = gravity_in_pan_frame(pose[0] - rate[0] * back, pose[1] - rate[1] * back, pr[P_G])
        outflow = cell_outflow(vel)
        new = np.zeros_like(vel)
        roll = np.zeros_like(vel)
        step_codes = []
        any_moving = False
        # unsplit: both axes from the same old field
        for axis, (g_along, g_across) in enumerate(((gy, gx), (gx, gy))):
            hh, ua, uc, ins = faces_of_axis(h, vel, inside, axis)
            f = Faces(hh, ua, uc, ins, cell)
            code = classify(f, g_along, g_across, gn, pr, dts)
            code = resolve_support(code, ua, hh, ins, film)
            out = outflow if axis == 0 else outflow.T
            u_new, any_axis = update_faces(f, code, out, g_along, g_across, gn, pr, cell, dts)
            # a held face's rolling layer (its excess q from the same old field as its state)
            rolled = rolling_flux(f, code, rolling_excess(f, g_along, g_across, gn, pr), pr, cell, dts)
            new[axis] = u_new if axis == 0 else u_new.T
            roll[axis] = rolled if axis == 0 else rolled.T
            step_codes.append(code if axis == 0 else code.T)
            any_moving |= any_axis or bool(np.any(rolled != 0.0))  # rolling counts as moving
        vel = new
        if codes is not None:
            codes.append(step_codes)
        if not any_moving:
            if rate[0] == 0.0 and rate[1] == 0.0:
                break  # at rest under a fixed pose: every later sub-step would be the same
            continue  # the pose still changes: a later sub-step may free the rice
        moving = True
        h, tracer, my, mx, cut_h, cut_t = move_volume(h, tracer, vel, roll, wall, dts, cell, pr)
        moved_y += my
        moved_x += mx
        over_h += cut_h
        if tracer is not None:
            over_t += cut_t
    # back above the wall top, where the step's spill (s.6) takes it
    h = h + over_h
    if tracer is not None:
        tracer = tracer + over_t
    mean_vel = np.zeros(2)
    if moving and total > 0.0:
        mean_vel[:] = moved_y * cell / (total * dt), moved_x * cell / (total * dt)
    # a step whose pose changed is not at rest: its last sub-step felt a pose short of the end one
    return moving or not (rate[0] == 0.0 and rate[1] == 0.0), h, tracer, vel, mean_vel
