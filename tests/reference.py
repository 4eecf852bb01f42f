"""Slow, readable NumPy references of the simulator's compiled kernels, for the agreement tests
(tests/test_reference_*.py): the flow (granular_env/sim/transport_flow.py) and the pan-frame
gravity, the rigid one-object body (sim/transport.py), the legacy and the proposed collapse and
the spill (sim/collapse.py), and the toss's launch, flight and landing (sim/toss.py).

Each is written from docs/MODEL.md and the kernel's documented contract as a reader would, in
plain NumPy and loops, clear over fast: nothing here is compiled, nothing is shared with the
kernels but the packed parameter row's column names (params.py) and the model's named tuned
constants (imported, not restated). Where the kernel makes a choice the documents leave open
(a tie, an order of visits, a rounding guard), the reference follows the kernel and says so
beside it. Each function returns new arrays or works in place as its docstring says; none
keeps state between calls.

The flow (MODEL.md s.2.1). Per sub-step ("Scheme"): classify every face from the old field
(its rolling excess q found here, and the rest test taken on the static bed's surface),
resolve the support, update the faces that move (and give every held face its rolling flux),
move the volume, and set aside the rice above the wall top at the wall cells; that rice goes
back at the step's end, for the spill (s.6) to count. Layout (the kernel's): heights h[y, x]
in cells; face velocities vel[0, y, x] on the face between cells (y, x) and (y + 1, x),
vel[1, y, x] between (y, x) and (y, x + 1). A face of axis 1 is a face of axis 0 of the
transposed grid, so the face computations are written once, for axis 0, and run on the
transposed grid for axis 1. Unlike the kernel, the reference visits the whole grid, not the
rows around the rice (`rice_rows` is given separately, for its own check): the rows are an
optimisation, and the comparison with the whole-grid reference is what shows they change nothing.
The same holds for the proposed collapse's scan box around a region.
"""

from __future__ import annotations

import math

import numpy as np

from granular_env.pan import Pan
from granular_env.sim.collapse import LEGACY_RELAXATION, TIE
from granular_env.sim.params import (
    P_BISECT,
    P_CFL,
    P_COLLAPSE_TOL,
    P_CONTACT_DEPTH,
    P_DAMP,
    P_DT,
    P_FILM,
    P_G,
    P_K_ACT,
    P_K_PASS,
    P_LEGACY_PASSES,
    P_MAX_FLIGHT,
    P_MAX_RATE,
    P_MAX_REGIONS,
    P_MAX_SUBSTEPS,
    P_MAX_TILT,
    P_MIN_H,
    P_MU_K,
    P_MU_S,
    P_REGION_TRIGGER,
    P_REST,
    P_ROLL,
    P_ROLL_DEPTH,
    P_SPEED,
    P_TALUS_PASSES,
    P_TALUS_RATE,
    P_TALUS_TOL,
    P_TAN_REPOSE,
    P_TOSS_LIFT,
    P_TOSS_REACH,
    P_TOSS_SCATTER,
    P_TOSS_SHARE,
    P_TOSS_THROW,
    P_WALL,
    pack_params,
)
from granular_env.sim.transport import BACK_SLOPE, JAM_SHARE
from granular_env.sim.transport_flow import REST_SPEED, ROLL_CAP

# Face states (the kernel's codes, so the two classifications can be compared directly)
NONE, HELD, MOVING, FREE, PUSH_POS, PUSH_NEG, BACKED = 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0


# --- pan frame -------------------------------------------------------------------------------
def gravity_in_pan_frame(pitch, roll, g):
    """(gx, gy, gn): gravity along the bottom's +x (columns; roll tilts it), along +y (rows;
    pitch tilts it, +pitch lowering the +y rim), and into the bottom (MODEL.md s.2)."""
    return g * math.sin(roll) * math.cos(pitch), g * math.sin(pitch), g * math.cos(pitch) * math.cos(roll)


# --- grid helpers ----------------------------------------------------------------------------
def grid_coordinates(pan):
    """(xs, ys): the cell centres' pan coordinates, m from the pan's centre along x (columns)
    and y (rows), as PanSimulator hands them to the kernels."""
    cx, cy = pan.centre
    H, W = pan.shape
    return (np.arange(W) - cx) * pan.cell, (np.arange(H) - cy) * pan.cell


def pan_case(case, material, radii, steps):
    """(params, pan, pr) of an agreement test's `case`: the step length cycles through `steps`
    (SimParams), the pan size through round pans of `radii` every other case, and pr is the
    packed parameter row PanSimulator gives the kernels for that material."""
    params = steps[case % len(steps)]
    pan = Pan.round(radii[(case // len(steps)) % len(radii)])
    return params, pan, pack_params(params, material, pan.cell, pan.wall_height)


def assert_close(got, ref, scale, what, tol=1e-12):
    """|got - ref| <= tol x scale everywhere (the agreement tests' check; scale: the quantity's)."""
    np.testing.assert_allclose(got, ref, rtol=0, atol=tol * max(scale, 1e-30), err_msg=what)


def shifted(a, dy, dx, fill=0.0):
    """b[y, x] = a[y + dy, x + dx], `fill` where that index is off the grid. (The kernel's
    reads never leave the grid on a face that matters: a pan's grid keeps a ring of outside
    cells, and faces touching them are walls. The fill only lands on faces that are masked.)"""
    H, W = a.shape
    out = np.full_like(a, fill)
    ys, ye = max(0, -dy), min(H, H - dy)
    xs, xe = max(0, -dx), min(W, W - dx)
    out[ys:ye, xs:xe] = a[ys + dy : ye + dy, xs + dx : xe + dx]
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
    differences), its two cells' heights h0 (the - side) and h1 (the + side), and the share of
    its two cells whose neighbour across it, towards + and towards -, is in the pan."""

    def __init__(self, h, u_along, u_across, inside, cell):
        inv = 1.0 / cell
        self.cell = cell
        self.h0 = h
        self.h1 = shifted(h, 1, 0)
        # a face between two pan cells; the last row has no face (its + cell is off the grid)
        self.valid = inside & shifted(inside, 1, 0, False)
        self.inside = inside
        self.u = u_along
        self.v = 0.25 * (u_across + shifted(u_across, 0, -1) + shifted(u_across, 1, 0) + shifted(u_across, 1, -1))
        self.grad_along = (self.h1 - self.h0) * inv
        c = central_difference(h, inside, 0, 1)
        self.grad_across = 0.25 * (c + shifted(c, 1, 0)) * inv
        self.open_pos = 0.5 * (shifted(inside, 0, 1, False).astype(float) + shifted(inside, 1, 1, False))
        self.open_neg = 0.5 * (shifted(inside, 0, -1, False).astype(float) + shifted(inside, 1, -1, False))

    def across_open(self, push):
        """The share of the drive `push` across the face that the wall does not take: rice
        pressed against a wall spends none of its bottom friction on the push into it."""
        return np.where(push > 0.0, self.open_pos, self.open_neg)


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
    # a wall across the face takes its share of the tilt across it
    d = np.sqrt(d_along**2 + f.across_open(d_across) ** 2 * (d_across**2 + twist**2))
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


def faces_at_rest(f, gn, pr, dts):
    """(face, moving, at_rest) masks of the axis-0 faces: between two pan cells with rice on a
    side; of those, moving faster than kinetic friction stops within the sub-step, or not (a
    face whose speed friction alone would take off within the sub-step counts as at rest:
    stick-slip, the kernel's docstring; MODEL.md only says "at rest")."""
    film = pr[P_FILM]
    brake = pr[P_MU_K] * gn * dts  # the speed kinetic friction takes off in one sub-step
    face = f.valid & ((f.h0 > film) | (f.h1 > film))
    moving = face & (np.abs(f.u) > brake)
    return face, moving, face & ~moving


def classify(f, g_along, g_across, gn, pr, dts):
    """Every face's state from the old field (MODEL.md s.2.1 step 1). The rest test reads the
    static bed's slope along the face (`bed_gradient`), the free surface's across it."""
    k_act, k_pass = pr[P_K_ACT], pr[P_K_PASS]
    hold = (pr[P_MU_S] * gn) ** 2  # |drive| within mu_s gn
    code = np.full(f.u.shape, NONE)
    _, moving, at_rest = faces_at_rest(f, gn, pr, dts)
    # the bottom under a rolling layer carries only the static bed's pressure
    grad_bed = bed_gradient(f, rolling_excess(f, g_along, g_across, gn, pr), pr)
    # across the face, the least drive any admissible pressure leaves (that direction's own
    # faces decide whether it is held); along it, first the active pressure alone
    across = least_component(g_across, f.grad_across, gn, k_act, k_pass)
    across = across * f.across_open(across)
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
    sign of g_along (tests/test_reference_flow.py checks this)."""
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
        out[y, x] = BACKED if held(y, x, 1 if code[y, x] == PUSH_POS else -1) else FREE
    return out


# --- 3. face update --------------------------------------------------------------------------
def held_across(f, across_code, film):
    """(held_pos, held_neg): the share of each axis-0 face's two cells whose rice stays where it
    is across it, towards + and towards -, though the pan goes on there, in the other axis's
    states `across_code` arranged as f (the face at (y, x) leads from cell (y, x) to (y, x + 1)):
    the cell's face across is BACKED (held by the rice it pushes against), whose rice takes the
    push into it as a wall does, or the cell holds no more than the film (rice that never
    moves). A face held by its own friction does not count (the same bottom's). The share
    comes off the face's open one (`Faces.across_open`)."""

    def held(face_dx, side):  # the cells' faces across at x + face_dx, their neighbours there at x + side
        a = (shifted(across_code, 0, face_dx, NONE) == BACKED) | (shifted(f.inside, 0, side, False) & (f.h0 <= film))
        b = (shifted(across_code, 1, face_dx, NONE) == BACKED) | (shifted(f.inside, 1, side, False) & (f.h1 <= film))
        return 0.5 * (a.astype(float) + b)

    return held(0, 1), held(-1, -1)


def pushes_backed(f, film):
    """Every axis-0 face that moves into rice its own grid line backs (MODEL.md s.2.1 step 3:
    it takes the passive pressure whatever its cells' divergence): the cell it moves into holds
    more than the film, and that cell's far face along the line is a wall (the cell beyond is
    outside the pan), or has rice beyond it and was at rest or moving back."""
    u = f.u
    forward = u > 0.0
    pushed = np.where(forward, f.h1, f.h0)
    far_u = np.where(forward, shifted(u, 1, 0), shifted(u, -1, 0))
    beyond = np.where(forward, shifted(f.h0, 2, 0), shifted(f.h0, -1, 0))
    beyond_inside = np.where(forward, shifted(f.inside, 2, 0, False), shifted(f.inside, -1, 0, False))
    backs = ~beyond_inside | ((beyond > film) & (far_u * np.sign(u) <= 0.0))
    return (u != 0.0) & (pushed > film) & backs


def update_faces(f, code, across_code, outflow, g_along, g_across, gn, pr, cell, dts):
    """New velocities of the axis-0 faces (MODEL.md s.2.1 step 3), from the old field, and
    whether any of them moves. `outflow`: `cell_outflow` of the old velocities, arranged as f;
    `across_code`: the other axis's resolved states, arranged as f (`held_across`)."""
    film, k_act, k_pass = pr[P_FILM], pr[P_K_ACT], pr[P_K_PASS]
    inv = 1.0 / cell
    brake = pr[P_MU_K] * gn * dts
    cap = cell / dts  # Courant number 1: a guard
    u, v, h0, h1 = f.u, f.v, f.h0, f.h1
    update = (code != NONE) & (code != HELD) & (code != BACKED)

    # earth pressure: active where the face's two cells spread (div u >= 0), passive where
    # they converge or where the face moves up the surface into rice its line backs
    div = outflow + shifted(outflow, 1, 0)
    backed = (f.grad_along * u > 0.0) & pushes_backed(f, film)
    k = np.where((div >= 0.0) & ~backed, k_act, k_pass)
    # the pressure's push per unit of the rice this face moves: scaled by the face's mean
    # height over its upwind height, capped at 1 (a body's internal pressure has no net push).
    # Upwind: the face's direction, or (from rest) the way the drive points.
    drive_from_rest = g_along - k * gn * f.grad_along
    h_up = np.where((u > 0.0) | ((u == 0.0) & (drive_from_rest > 0.0)), h0, h1)
    with np.errstate(divide="ignore", invalid="ignore"):
        weight = np.where(h_up > 0.0, np.minimum(0.5 * (h0 + h1) / h_up, 1.0), 1.0)
    fa = g_along - k * gn * (f.grad_along * weight)
    fc = least_component(g_across, f.grad_across, gn, k_act, k_pass)
    held_pos, held_neg = held_across(f, across_code, film)
    fc = fc * (f.across_open(fc) - np.where(fc > 0.0, held_pos, held_neg))  # a wall, backed rice, a film take it

    # upwind advection (u . grad) u, only from upwind faces that carry rice
    behind = shifted(u, -1, 0)  # the face between cells y - 1 and y
    ahead = shifted(u, 1, 0)  # the face between cells y + 1 and y + 2
    h_back, h_ahead = shifted(h0, -1, 0), shifted(h0, 2, 0)  # the cells behind those faces
    du_along = np.where(
        (u > 0.0) & (h_back > film),
        u - behind,
        np.where((u < 0.0) & (h_ahead > film), ahead - u, 0.0),
    )
    # where the face is slower than the face behind it (rice running into slower rice or a
    # wall, a bore) u is carried at the flux through the cell between the two faces over the
    # face's mean height, which conserves momentum across the jump (Stelling & Duinmeijer 2003)
    forward = u > 0.0
    u_up, h_behind = np.where(forward, behind, ahead), np.where(forward, h_back, h_ahead)
    h_mid = np.where(forward, h0, h1)  # the cell between the two faces
    with np.errstate(divide="ignore", invalid="ignore"):
        adv = np.where(du_along < 0.0, np.clip((u * h_mid + u_up * h_behind) / (h0 + h1), -cap, cap), u)
    s = np.sign(v)  # across: the neighbouring face in the column the across flow comes from
    left, right = shifted(u, 0, -1), shifted(u, 0, 1)
    left_rice = (shifted(h0, 0, -1) > film) | (shifted(h0, 1, -1) > film)
    right_rice = (shifted(h0, 0, 1) > film) | (shifted(h0, 1, 1) > film)
    du_across = np.where((v > 0.0) & left_rice, (u - left) * s, np.where((v < 0.0) & right_rice, (u - right) * s, 0.0))

    nu = u + (fa - (adv * du_along + v * du_across) * inv) * dts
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


def roll_share(pr, cell, dts):
    """The share of its excess and of its rolling layer that a rolling face passes in a
    sub-step: v_r dts / cell, at most ROLL_CAP (MODEL.md s.2.1 step 3)."""
    return min(pr[P_ROLL] * dts / cell, ROLL_CAP)


def out_excess(ex_y, ex_x, film):
    """Every cell's rolling excess leaving it (m), summed over its four faces whose |excess|
    exceeds the film (MODEL.md s.2.1 "Rolling layer": the layer's shares are in proportion to
    it). ex_y, ex_x: the y- and x-faces' excess, in the grid's frame (a face's excess is 0 at
    walls and at faces empty or moving faster than friction stops: `faces_at_rest`)."""
    up, left = shifted(ex_y, -1, 0), shifted(ex_x, 0, -1)  # the faces between y - 1, y and x - 1, x
    total = np.where(ex_y > film, ex_y, 0.0) + np.where(up < -film, -up, 0.0)
    return total + np.where(ex_x > film, ex_x, 0.0) + np.where(left < -film, -left, 0.0)


def rolling_flux(f, code, q, layer, out, pr, cell, dts):
    """The rolling flux (m of height, signed along +y) of every axis-0 face this sub-step
    (MODEL.md s.2.1 step 3): a held face (after the support) whose |q| exceeds the film, and
    whose donor (the cell q rolls out of) holds more than the film, passes `roll_share` of q
    and of the donor's share of its rolling layer, min(layer, donor's height) |q| / out
    (`layer`, `out`: the rolling layer and `out_excess` arranged as f); every other face none."""
    film = pr[P_FILM]
    plus = q > 0.0
    donor = np.where(plus, f.h0, f.h1)
    rolls = ((code == HELD) | (code == BACKED)) & (np.abs(q) > film) & (donor > film)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.minimum(np.where(plus, layer, shifted(layer, 1, 0)), donor) * np.abs(q) / np.where(
            plus, out, shifted(out, 1, 0)
        )
    return np.where(rolls, (q + np.sign(q) * share) * roll_share(pr, cell, dts), 0.0)


def layer_held(layer, h, film):
    """The rolling layer held within each cell's rice: at most h, none where h is within the film."""
    return np.where(h > film, np.minimum(layer, h), 0.0)


# --- 4. volume -------------------------------------------------------------------------------
def move_volume(h, tracer, layer, vel, roll, wall, dts, cell, pr):
    """Move volume across every face (MODEL.md s.2.1 step 4): velocity x upwind height x dts /
    cell plus the rolling flux `roll` (2, H, W), each cell's outflow scaled to what it holds,
    and all of it sent when less than `film` would stay; what rolled (the limited flux of a
    face with a rolling flux) joins the rolling layer `layer` of the cell it arrives in; then
    the rice above the wall top at the wall cells (`wall`, bool) is set aside, with its share
    of the tracer, and the layer is held within the new heights (`layer_held`). Returns
    (h, tracer, layer, moved_y, moved_x, over_h, over_t): the new fields, the summed signed
    fluxes per axis (cell-heights moved along +y and +x) and what was set aside (over_t None
    without a tracer)."""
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
    layer = layer.copy()
    for axis, (dy, dx) in enumerate(((1, 0), (0, 1))):
        q = flux[axis]
        q = np.where(q > 0.0, q * scale, q * shifted(scale, dy, dx, 1.0))
        moved.append(float(q.sum()))
        rolled = np.where(roll[axis] != 0.0, q, 0.0)
        layer = layer + shifted(np.maximum(rolled, 0.0), -dy, -dx) - np.minimum(rolled, 0.0)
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
    return new_h, new_t, layer_held(layer, new_h, film), moved[0], moved[1], over_h, over_t


# --- the step --------------------------------------------------------------------------------
def signal_speed(h, vel, wave, film):
    """The field's largest signal speed (MODEL.md s.2.1 "Sub-steps"): over the cells, the
    fastest of a cell's two y-faces plus the fastest of its two x-faces, plus wave sqrt(h)
    where h > film (wave = sqrt(k_pass g_n))."""
    a0 = np.abs(vel[0])
    a1 = np.abs(vel[1])
    below = np.vstack([a0[:1], a0[:-1]])  # the face at y - 1 (a first-row cell: its own again)
    left = np.hstack([a1[:, :1], a1[:, :-1]])
    u = np.maximum(a0, below) + np.maximum(a1, left)
    return float(np.max(u + np.where(h > film, wave * np.sqrt(np.maximum(h, 0.0)), 0.0)))


def substeps_left(speed, pr, cell, left, most):
    """Sub-steps splitting the `left` seconds so that each keeps (speed + v_r + g dts) dts / cell
    under flow_cfl, the g dts with the dts of the count without it; 1..most."""
    limit = pr[P_CFL] * cell
    speed += pr[P_ROLL]
    n = max(math.ceil(speed * left / limit), 1)
    n = math.ceil((speed + pr[P_G] * left / n) * left / limit)
    n = max(n, math.ceil(pr[P_ROLL] * left / (ROLL_CAP * cell)))  # v_r dts / cell within ROLL_CAP
    return min(max(n, 1), most)


def largest_gn(pose, rate, left, g):
    """A bound on g_n over the step's last `left` seconds (the pose is `pose` at its end, reached
    at `rate`): each angle at its least |value| in that time, 0 where it changes sign."""
    least = []
    for end, r in zip(pose, rate):
        start = end - r * left
        least.append(0.0 if start * end <= 0.0 else min(abs(start), abs(end)))
    return g * math.cos(least[0]) * math.cos(least[1])


def rice_rows(h, vel, film):
    """The cells the kernel's sub-steps visit (its `rice_rows`), as a (H, W) bool mask: in each
    row, from the first to the last cell that holds more than `film` or has a moving face at
    its index (vel[0] or vel[1] nonzero), or is one of the eight around such a cell."""
    marked = (h > film) | (vel[0] != 0.0) | (vel[1] != 0.0)
    padded = np.pad(marked, 1)
    H, W = h.shape
    near = np.any([padded[1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
    columns = np.arange(W)
    first = np.where(near.any(axis=1), np.argmax(near, axis=1), W)
    last = np.where(near.any(axis=1), W - 1 - np.argmax(near[:, ::-1], axis=1), -1)
    return (columns >= first[:, None]) & (columns <= last[:, None])


def flow_step(h, tracer, vel, layer, inside, pose, rate, pr, cell, *, codes=None):
    """One step of P_DT of the flow. Returns (moving, h, tracer, vel, layer, mean_vel), new
    arrays (the inputs are left alone); tracer may be None; layer: the rolling layer (m).
    `moving`: whether any face moved or rolled in any sub-step, or the pose changed (False:
    the pan is at rest). `codes`, if a list, receives each sub-step's resolved face states
    (axis 0, axis 1) for diagnosis."""
    h = np.array(h, dtype=float)
    tracer = None if tracer is None else np.array(tracer, dtype=float)
    vel = np.array(vel, dtype=float)
    inside = np.asarray(inside, dtype=bool)
    film = pr[P_FILM]
    dt = pr[P_DT]
    total = float(h.sum())
    if float(h.max()) <= pr[P_MIN_H]:
        return False, h, tracer, np.zeros_like(vel), np.zeros_like(h), np.zeros(2)
    speed = signal_speed(h, vel, math.sqrt(pr[P_K_PASS] * largest_gn(pose, rate, dt, pr[P_G])), film)
    # what the other stages of a step took from a cell may have been rolling
    layer = layer_held(np.array(layer, dtype=float), h, film)
    wall = wall_cells(inside)
    over_h = np.zeros_like(h)  # the rice set aside above the wall top, back at the step's end
    over_t = None if tracer is None else np.zeros_like(tracer)
    moving = False
    moved_y = moved_x = 0.0
    left, sub = dt, 0  # the step's time not yet run; the count is made again after every sub-step
    while left > 0.0:
        n = substeps_left(speed, pr, cell, left, int(pr[P_MAX_SUBSTEPS]) - sub)
        dts = left / n
        # gravity at this sub-step's mid-time pose (the pose is the step's end one, reached at `rate`)
        back = left - 0.5 * dts
        left = left - dts if n > 1 else 0.0
        sub += 1
        gx, gy, gn = gravity_in_pan_frame(pose[0] - rate[0] * back, pose[1] - rate[1] * back, pr[P_G])
        outflow = cell_outflow(vel)
        new = np.zeros_like(vel)
        roll = np.zeros_like(vel)
        step_codes = []
        any_moving = False
        # unsplit: both axes from the same old field. First every face's state and rolling
        # excess (the excess of the faces classified at rest: `faces_at_rest`), in the frame
        # of its axis and in the grid's (for the rolling layer's shares)
        classified = []
        excess = []
        for axis, (g_along, g_across) in enumerate(((gy, gx), (gx, gy))):
            hh, ua, uc, ins = faces_of_axis(h, vel, inside, axis)
            f = Faces(hh, ua, uc, ins, cell)
            code = resolve_support(classify(f, g_along, g_across, gn, pr, dts), ua, hh, ins, film)
            q = np.where(faces_at_rest(f, gn, pr, dts)[2], rolling_excess(f, g_along, g_across, gn, pr), 0.0)
            classified.append((f, code, q, g_along, g_across))
            excess.append(q if axis == 0 else q.T)
        out_q = out_excess(excess[0], excess[1], film)
        for axis, (f, code, q, g_along, g_across) in enumerate(classified):
            out = outflow if axis == 0 else outflow.T
            # the other axis's states, arranged as f (the other axis's code is in the grid's
            # frame for axis 0 and transposed for axis 1, both its own frames)
            across = classified[1 - axis][1].T
            u_new, any_axis = update_faces(f, code, across, out, g_along, g_across, gn, pr, cell, dts)
            # a held face's rolling flux: its excess and its donor's share of the rolling layer
            on_axis = (lambda a: a) if axis == 0 else (lambda a: a.T)
            rolled = rolling_flux(f, code, q, on_axis(layer), on_axis(out_q), pr, cell, dts)
            new[axis] = on_axis(u_new)
            roll[axis] = on_axis(rolled)
            step_codes.append(on_axis(code))
            any_moving |= any_axis or bool(np.any(rolled != 0.0))  # rolling counts as moving
        vel = new
        # the layer that rolls on keeps 1 - roll_share of itself (the rest went on in the
        # fluxes); where nothing rolls on, it joins the bed
        layer = np.where((h > film) & (out_q > 0.0), layer * (1.0 - roll_share(pr, cell, dts)), 0.0)
        if codes is not None:
            codes.append(step_codes)
        if not any_moving and rate[0] == 0.0 and rate[1] == 0.0:
            break  # at rest under a fixed pose: every later sub-step would be the same
        if any_moving:  # (else the pose still changes: a later sub-step may free the rice)
            moving = True
            h, tracer, layer, my, mx, cut_h, cut_t = move_volume(h, tracer, layer, vel, roll, wall, dts, cell, pr)
            moved_y += my
            moved_x += mx
            over_h += cut_h
            if tracer is not None:
                over_t += cut_t
        # the next sub-step's count, from the largest g_n still to come
        speed = signal_speed(h, vel, math.sqrt(pr[P_K_PASS] * largest_gn(pose, rate, left, pr[P_G])), film)
    # back above the wall top, where the step's spill (s.6) takes it
    h = h + over_h
    if tracer is not None:
        tracer = tracer + over_t
    mean_vel = np.zeros(2)
    if moving and total > 0.0:
        mean_vel[:] = moved_y * cell / (total * dt), moved_x * cell / (total * dt)
    if not moving:
        layer = np.zeros_like(h)  # nothing rolled: a pan at rest has no rolling layer
    # a step whose pose changed is not at rest: its last sub-step felt a pose short of the end one
    return moving or not (rate[0] == 0.0 and rate[1] == 0.0), h, tracer, vel, layer, mean_vel


# =============================================================================================
# The rigid one-object body (granular_env/sim/transport.py; MODEL.md s.2.2)
# =============================================================================================
def frame_terms(pitch, roll):
    """(cn, bx, by) of the world elevation e = cn h + bx x + by y of rice h over the bottom
    point (x, y) m from the pan centre (MODEL.md s.1): the bottom's normal has vertical
    component cos(pitch) cos(roll), and +roll lowers the +x rim, +pitch the +y rim."""
    return math.cos(pitch) * math.cos(roll), -math.sin(roll) * math.cos(pitch), -math.sin(pitch)


def horizontal_distance(dy_m, dx_m, bx, by):
    """The horizontal length of the bottom-plane vector (dx_m, dy_m): its length with its
    rise (bx dx + by dy) taken off, sqrt(|d|^2 - rise^2)."""
    rise = bx * dx_m + by * dy_m
    return math.sqrt(max(dx_m * dx_m + dy_m * dy_m - rise * rise, 0.0))


def bottom_elevation(xs, ys, bx, by):
    """b[y, x] = bx xs[x] + by ys[y]: the bottom's world elevation under every cell."""
    b = np.zeros((len(ys), len(xs)))
    for y in range(len(ys)):
        for x in range(len(xs)):
            b[y, x] = bx * xs[x] + by * ys[y]
    return b


def update_pose(pose, command, pr):
    """(new pose, achieved rate, changed): each axis's commanded rate clipped to the max rate,
    integrated over dt, the tilt clamped to the max tilt; the achieved rate is the move / dt."""
    dt = pr[P_DT]
    new = np.zeros(2)
    rate = np.zeros(2)
    for k in range(2):
        c = min(max(command[k], -pr[P_MAX_RATE]), pr[P_MAX_RATE])
        new[k] = min(max(pose[k] + c * dt, -pr[P_MAX_TILT]), pr[P_MAX_TILT])
        rate[k] = (new[k] - pose[k]) / dt
    return new, rate, bool(np.any(new != np.asarray(pose)))


def damped_integrals(c, t):
    """(e1, e2) = ((1 - exp(-c t)) / c, (t - e1) / c): over t, the velocity of a body starting at
    unit velocity and the displacement of one starting from rest under unit acceleration, with
    damping c (the limits t and t^2 / 2 at c = 0). Below c t = 0.1 (the kernel's guard) from
    their series, e1 = t sum (-c t)^k / (k + 1)!, e2 = t^2 sum (-c t)^k / (k + 2)!, 10 terms."""
    x = c * t
    if x >= 0.1:
        e1 = -math.expm1(-x) / c
        return e1, (t - e1) / c
    k = np.arange(10)
    factorial = np.cumprod(np.concatenate([[1.0], np.arange(1.0, 12.0)]))  # 0! .. 11!
    powers = (-x) ** k
    return t * float(np.sum(powers / factorial[k + 1])), t * t * float(np.sum(powers / factorial[k + 2]))


def update_bulk_velocity(vel, pose, pr, jam):
    """(vel, jam, displacement) after one step of the bulk velocity (v_y, v_x) (MODEL.md s.2.2).
    Jam first: along an axis jammed towards a wall (jam +-1) the wall takes a drive into it (and
    the velocity along it); a drive away from it ends the jam. A body at rest (no faster than
    P_REST) stays at rest while the drive is within mu_s gn (no displacement). Otherwise the step
    solves dv/dt = a - c v exactly: c the damping, a the drive less kinetic friction mu_k gn along
    the velocity at the step's start (from rest: along the drive), held over the step, so
    v(t) = v e^(-c t) + a e1(t) and the displacement v e1(t) + a e2(t) (`damped_integrals`). A
    moving body whose v(dt) points back (v(dt).v <= 0) stops at the t where v(t).v = 0,
    t = ln(1 + c |v| / |a_par|) / c (|v| / |a_par| at c = 0; a_par = a.v / |v| < 0), and is
    displaced by v e1(t) + a e2(t)."""
    vel = np.array(vel, dtype=float)
    jam = np.array(jam, dtype=float)
    dt, c = pr[P_DT], pr[P_DAMP]
    gx, gy, gn = gravity_in_pan_frame(pose[0], pose[1], pr[P_G])
    drive = [gy, gx]  # (y, x), the order of vel
    for axis in range(2):
        if jam[axis] != 0.0:
            if drive[axis] * jam[axis] > 0.0:
                drive[axis] = 0.0
                vel[axis] = 0.0
            else:
                jam[axis] = 0.0
    gy, gx = drive
    speed = math.sqrt(vel[0] ** 2 + vel[1] ** 2)
    if speed <= pr[P_REST]:
        g_t = math.sqrt(gx**2 + gy**2)
        if g_t <= pr[P_MU_S] * gn:
            return np.zeros(2), jam, np.zeros(2)
        acc = np.array([gy, gx]) * (1.0 - pr[P_MU_K] * gn / g_t)
    else:
        acc = np.array([gy, gx]) - pr[P_MU_K] * gn / speed * vel
    e1, e2 = damped_integrals(c, dt)
    new = vel * (1.0 - c * e1) + acc * e1
    if speed > pr[P_REST] and new[0] * vel[0] + new[1] * vel[1] <= 0.0:
        a_par = (acc[0] * vel[0] + acc[1] * vel[1]) / speed
        stop = -speed / a_par if c == 0.0 else math.log1p(-c * speed / a_par) / c
        e1, e2 = damped_integrals(c, min(stop, dt))
        return np.zeros(2), jam, vel * e1 + acc * e2
    return new, jam, vel * e1 + acc * e2


def shift_field(h, tracer, inside, dy, dx, climb_limit, cn, b, wall_height):
    """(h, tracer, blocked share, free share): the rice moved one cell by (dy, dx) (MODEL.md s.2.2), new
    arrays. Each cell sends its rice to the target cell unless the target is outside the pan;
    onto the target's rice it sends only as much as keeps the target's surface at most
    `climb_limit` above the source's (world elevation, `b` the bottom's), and never above
    `wall_height` in a wall cell; onto bare bottom inland, all of it; the rest stays (with its
    share of the tracer). The free share is the rice that moved into a cell holding none (bare
    bottom, or rice that moved on) over the body's volume.

    Order (the kernel's, and part of the result): along each line the cells are taken from the
    downstream end, so a target has already sent its own rice on (or kept it) when rice
    arrives, and the source's rice is what it held before the shift. A cell with no rice but a
    stray negative height or tracer is cleared (the kernel's tidy-up)."""
    h = np.array(h, dtype=float)
    tracer = None if tracer is None else np.array(tracer, dtype=float)
    H, W = h.shape
    wall = wall_cells(inside)
    # downstream first: lines along the move are independent, so one order by the position
    # along the move, farthest first (a stable sort), serves them all
    cells = sorted(((y, x) for y in range(H) for x in range(W)), key=lambda c: -(c[0] * dy + c[1] * dx))
    total = blocked = free = 0.0
    for src in cells:
        v = h[src]
        if v <= 0.0:  # no rice: a stray negative height, or a tracer left without rice, is cleared
            h[src] = 0.0
            if tracer is not None:
                tracer[src] = 0.0
            continue
        total += v
        dst = (src[0] + dy, src[1] + dx)
        room = 0.0  # how much the target takes
        if 0 <= dst[0] < H and 0 <= dst[1] < W and inside[dst]:
            # up to where the target's surface stands climb_limit above the source's
            room = (cn * v + b[src] + climb_limit - cn * h[dst] - b[dst]) / cn
            if wall[dst]:
                room = min(room, wall_height - h[dst])
            elif h[dst] <= 0.0:  # bare bottom inland: the limit is for piling onto stopped rice
                room = v
        sent = min(v, max(room, 0.0))
        share = sent / v
        if sent > 0.0:
            if h[dst] <= 0.0:
                free += sent
            h[dst] += sent
            if tracer is not None:
                tracer[dst] += tracer[src] * share
        kept = v - sent
        blocked += kept
        h[src] = kept
        if tracer is not None:
            tracer[src] = tracer[src] * (1.0 - share) if kept > 0.0 else 0.0
    return h, tracer, (blocked / total if total > 0.0 else 0.0), (free / total if total > 0.0 else 0.0)


def transport_step(h, tracer, inside, vel, offset, pose, pr, cell, xs, ys, jam):
    """One step of the rigid body (MODEL.md s.2.2). Returns (moved, h, tracer, vel, offset,
    jam), new arrays. The velocity is updated first; the sub-cell offset gains the step's
    displacement / cell (`update_bulk_velocity`); while an axis's pending offset reaches half a
    cell the field shifts one cell along the axis with the larger pending |offset| (ties: rows,
    the kernel's choice), the offset losing that cell; each shift's blocked share is taken off
    the velocity along its axis, and a shift that moves (almost) nothing over bare bottom (free
    share under 1 - JAM_SHARE, some rice blocked: the rest piles onto stopped rice) drops that
    axis's offset and jams it."""
    vel, jam, displacement = update_bulk_velocity(vel, pose, pr, jam)
    offset = np.array(offset, dtype=float)
    h = np.array(h, dtype=float)
    tracer = None if tracer is None else np.array(tracer, dtype=float)
    cn, bx, by = frame_terms(pose[0], pose[1])
    b = bottom_elevation(xs, ys, bx, by)
    slope = BACK_SLOPE * pr[P_TAN_REPOSE]
    climb = (-slope * horizontal_distance(cell, 0.0, bx, by), -slope * horizontal_distance(0.0, cell, bx, by))
    offset += displacement / cell
    moved = False
    while True:
        axis = 0 if abs(offset[0]) >= abs(offset[1]) else 1
        if abs(offset[axis]) < 0.5:
            break
        step = 1 if offset[axis] > 0.0 else -1
        offset[axis] -= step
        dy, dx = (step, 0) if axis == 0 else (0, step)
        h, tracer, blocked, free = shift_field(h, tracer, inside, dy, dx, climb[axis], cn, b, pr[P_WALL])
        moved |= blocked < 1.0
        vel[axis] *= 1.0 - blocked
        if blocked > 0.0 and free < 1.0 - JAM_SHARE:
            offset[axis] = 0.0
            jam[axis] = float(step)
    return moved, h, tracer, vel, offset, jam


# =============================================================================================
# Collapse (granular_env/sim/collapse.py): the legacy rule (MODEL.md s.3), the proposed region
# collapse (s.4), the spill over the wall (s.6)
# =============================================================================================
NEIGHBOURS_8 = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]  # the kernel's order


def apply_fluxes(h, tracer, delta_h, delta_t, share=1.0):
    """h + share delta_h (and the tracer's), in place, a cell cut to below 0 by rounding left
    at 0 with no tracer; cells with no flux untouched (a tracer flux alone counts)."""
    changed = delta_h != 0.0
    h[changed] = np.maximum(h[changed] + share * delta_h[changed], 0.0)
    if tracer is not None:
        changed |= delta_t != 0.0
        tracer[changed] += share * delta_t[changed]
        tracer[changed & (h == 0.0)] = 0.0


def legacy_collapse(h, tracer, inside, pr, centre_y, centre_x, cell):
    """The paper's rule (MODEL.md s.3) as Jacobi passes. Returns (changed, h, tracer), new
    arrays. Each pass: every inside cell with rice whose neighbour one cell towards the centre
    along x, and along y (none along an axis where the cell is within a cell of the centre
    line), is lower by more than T = tan(repose) cell forms a group with those neighbours;
    each neighbour moves LEGACY_RELAXATION of the way to the group's mean, the cell giving
    (or taking) the difference, the rice carrying the giver's tracer concentration. All
    groups are judged on the pass's starting field and applied at once; passes stop when
    nothing moves, after P_LEGACY_PASSES at most."""
    h = np.array(h, dtype=float)
    tracer = None if tracer is None else np.array(tracer, dtype=float)
    H, W = h.shape
    threshold = pr[P_TAN_REPOSE] * cell
    changed = False
    for _ in range(int(pr[P_LEGACY_PASSES])):
        moves = []  # (giver, taker, volume), all judged on the pass's starting field
        for y in range(H):
            for x in range(W):
                if not inside[y, x] or h[y, x] <= 0.0:
                    continue
                group = []
                for offset, towards in ((x - centre_x, (0, 1)), (y - centre_y, (1, 0))):  # x first: the kernel's
                    if abs(offset) < 1.0:
                        continue
                    step = -1 if offset > 0 else 1
                    ny, nx = y + step * towards[0], x + step * towards[1]
                    if inside[ny, nx] and h[y, x] - h[ny, nx] > threshold:
                        group.append((ny, nx))
                mean = (h[y, x] + sum(h[n] for n in group)) / (len(group) + 1)
                for n in group:
                    q = LEGACY_RELAXATION * (mean - h[n])  # > 0: the cell gives to n; < 0: n gives to it
                    moves.append(((y, x), n, q) if q > 0.0 else (n, (y, x), -q))
        if not moves:
            break
        delta_h = np.zeros_like(h)
        delta_t = np.zeros_like(h)
        for giver, taker, q in moves:
            delta_h[taker] += q
            delta_h[giver] -= q
            if tracer is not None:
                c = tracer[giver] / h[giver]
                delta_t[taker] += q * c
                delta_t[giver] -= q * c
        apply_fluxes(h, tracer, delta_h, delta_t)
        changed = True
    return changed, h, tracer


def spill_over_wall(h, tracer, cells, wall_height):
    """(spilled height-sum, its tracer): the rice above `wall_height` at `cells` (bool (H, W))
    leaves, each cell's tracer in proportion; h and tracer in place."""
    spilled = spilled_t = 0.0
    for y, x in zip(*np.nonzero(cells)):
        if h[y, x] > wall_height:
            excess = h[y, x] - wall_height
            if tracer is not None:
                t = tracer[y, x] * excess / h[y, x]
                tracer[y, x] -= t
                spilled_t += t
            h[y, x] = wall_height
            spilled += excess
    return spilled, spilled_t


def add_contact_time(h, tracer, inside, pr):
    """The grain layer on the bottom (P_CONTACT_DEPTH deep, or all a thinner cell holds) gains
    dt of contact time, in place (MODEL.md s.6). Returns the tracer added."""
    if tracer is None or pr[P_CONTACT_DEPTH] <= 0.0:
        return 0.0
    gain = np.where(inside & (h > 0.0), pr[P_DT] * np.minimum(h, pr[P_CONTACT_DEPTH]), 0.0)
    tracer += gain
    return float(gain.sum())


def gravity_reach(dt, g, height):
    """How far gravity carries rice in dt after a fall of `height` m: 1/2 g dt^2 + sqrt(2 g H) dt."""
    return 0.5 * g * dt * dt + math.sqrt(2.0 * g * max(height, 0.0)) * dt


def gravity_share(shift, column, used, pr, cn):
    """The share of a centre-of-mass move by `shift` m that fits in what is left (after
    `used` m) of the gravity reach of a column `column` m tall."""
    room = gravity_reach(pr[P_DT], pr[P_G], cn * column) - used
    return 1.0 if shift <= room else max(room, 0.0) / shift


def steep_drops(tan_r, tol, cell, bx, by):
    """The elevation drop to each of the 8 neighbours beyond which the slope exceeds
    tan(repose) (1 + tol), over the horizontal distance to it."""
    return [tan_r * horizontal_distance(dy * cell, dx * cell, bx, by) * (1.0 + tol) for dy, dx in NEIGHBOURS_8]


def is_candidate(e, inside, y, x):
    """Above the mean of its two x-neighbours and of its two y-neighbours (MODEL.md s.4, item 1), an
    outside neighbour left out of its mean (no test along an axis with none inside)."""
    for pair in (((-1, 0), (1, 0)), ((0, -1), (0, 1))):
        near = [e[y + dy, x + dx] for dy, dx in pair if inside[y + dy, x + dx]]
        if near and not e[y, x] > sum(near) / len(near):
            return False
    return True


def slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell, cand_limits=None):
    """The slope-limited relaxation's fluxes (MODEL.md s.4, item 6) and, with `cand_limits`, the
    candidate apexes (s.4, item 1), from one field. Each inside cell with more than P_MIN_H whose
    drop to an inside neighbour exceeds the relaxation limit tan(repose) (1 + talus_tolerance)
    has, towards each such neighbour, an excess (the drop beyond the exact repose slope); it
    gives out = P_TALUS_RATE sum(excess^2) / sum(excess) / (2 cn) (at most its rice), shared in
    proportion to the excesses. Returns (candidates in raster order, delta_h, delta_t, moved,
    the centre of mass's move (m) and the tallest giving column (m))."""
    H, W = h.shape
    tan_r, min_h = pr[P_TAN_REPOSE], pr[P_MIN_H]
    target = steep_drops(tan_r, 0.0, cell, bx, by)
    relax = [t * (1.0 + pr[P_TALUS_TOL]) for t in target]
    delta_h = np.zeros_like(h)
    delta_t = np.zeros_like(h)
    cand = []
    moved = False
    volume = float(h[inside].sum())  # the pan's rice, for the centre of mass's move
    moment = [0.0, 0.0]
    column = 0.0
    for y, x in zip(*np.nonzero(inside & (h > min_h))):  # raster order, as the candidates are listed
        excess = {}
        steep = False
        for k, (dy, dx) in enumerate(NEIGHBOURS_8):
            if not inside[y + dy, x + dx]:
                continue
            drop = e[y, x] - e[y + dy, x + dx]
            if cand_limits is not None and drop > cand_limits[k]:
                steep = True
            if drop > relax[k]:
                excess[k] = drop - target[k]
        if steep and is_candidate(e, inside, y, x):
            cand.append((y, x))
        total = sum(excess.values())
        if total <= 0.0:
            continue
        out = min(pr[P_TALUS_RATE] * sum(v * v for v in excess.values()) / total / (2.0 * cn), h[y, x])
        c = tracer[y, x] / h[y, x] if tracer is not None else 0.0
        for k, v in excess.items():
            dy, dx = NEIGHBOURS_8[k]
            q = out * v / total
            moment[0] += q * dy
            moment[1] += q * dx
            delta_h[y + dy, x + dx] += q
            delta_t[y + dy, x + dx] += q * c
        delta_h[y, x] -= out
        delta_t[y, x] -= out * c
        column = max(column, h[y, x])
        moved = True
    shift = cell * math.sqrt(moment[0] ** 2 + moment[1] ** 2) / volume if moved else 0.0
    return cand, delta_h, delta_t, moved, shift, column


class Region:
    """An apex region (MODEL.md s.4, item 2): a plateau's cells, its top elevation, and its boundary
    (the cells with an 8-neighbour outside it)."""

    def __init__(self, cells, top, boundary):
        self.cells, self.top, self.boundary = cells, top, boundary
        self.members = set(cells)


def apex_regions(h, e, inside, cand, min_h):
    """Each candidate's plateau, in the candidates' order, a candidate already in a region
    starting none: the 8-connected cells with more than min_h whose elevation is within TIE
    of the candidate's (its own elevation, not a neighbour's: the kernel's reading), none of
    them in an earlier region."""
    taken = set()
    regions = []
    for start in cand:
        if start in taken:
            continue
        e0 = e[start]
        cells, todo = [start], [start]
        taken.add(start)
        while todo:
            y, x = todo.pop()
            for dy, dx in NEIGHBOURS_8:
                n = (y + dy, x + dx)
                if n not in taken and inside[n] and h[n] > min_h and abs(e[n] - e0) <= TIE:
                    taken.add(n)
                    cells.append(n)
                    todo.append(n)
        members = set(cells)
        boundary = [c for c in cells if any((c[0] + dy, c[1] + dx) not in members for dy, dx in NEIGHBOURS_8)]
        regions.append(Region(sorted(cells), max(e[c] for c in cells), boundary))
    return regions


def distance_to_region(y, x, region, cell, bx, by):
    """The horizontal distance from cell (y, x) to the region's nearest cell (0 inside it); the
    nearest cell to an outside point is a boundary cell."""
    if (y, x) in region.members:
        return 0.0
    return min(horizontal_distance((y - ry) * cell, (x - rx) * cell, bx, by) for ry, rx in region.boundary)


def surviving_regions(regions, tan_r, cell, bx, by):
    """The regions inside no higher survivor's cone (MODEL.md s.4, item 3), highest first (ties in
    the regions' order, a stable sort: the kernel's): Q is covered by a kept P when
    top_Q <= top_P - gap tan(repose), gap the horizontal distance between their nearest cells."""
    kept = []
    for q in sorted(regions, key=lambda r: -r.top):
        covered = False
        for p in kept:
            gap = min(distance_to_region(y, x, p, cell, bx, by) for y, x in q.boundary)
            if q.top <= p.top - gap * tan_r:
                covered = True
                break
        if not covered:
            kept.append(q)
    return kept


def cut_levels(region, foot, h, e, dist, tan_r, min_h):
    """For every footprint cell Q (a dict cell -> index into `foot`), the highest cone apex at
    which Q is cut along with the region: Q stands above the cone of apex a where
    a < e_Q + tan(repose) d_Q, and is cut where such cells (with more than min_h) connect it
    to the region, 8-neighbour to neighbour over the footprint, the region's boundary cells
    starting it at their own elevation. Its level is the best path's bottleneck, found here
    by relaxing to the fixed point (the kernel runs a widest-path search; both give the one
    max-min value). -inf: never cut."""
    index = {c: i for i, c in enumerate(foot)}
    level = np.full(len(foot), -np.inf)
    for c in region.boundary:
        level[index[c]] = e[c]
    changed = True
    while changed:
        changed = False
        for i, (y, x) in enumerate(foot):
            if h[y, x] <= min_h:
                continue
            w = e[y, x] + tan_r * dist[i]
            for dy, dx in NEIGHBOURS_8:
                j = index.get((y + dy, x + dx))
                if j is not None and min(level[j], w) > level[i]:
                    level[i] = min(level[j], w)
                    changed = True
    return level


def cone_amounts(region, foot, h, e, dist, a_lo, pr, cn):
    """(cut, fill) per footprint cell relaxing the region `P_SPEED` of the way to the stable
    cone holding the same rice (MODEL.md s.4, item 5), or None. The apex a: P_BISECT bisection steps
    on [a_lo, top] keeping cut(a) <= fill(a) at the upper end (cut: the rice of the connected
    cells above the cone, fill: the room below it elsewhere), then a = the upper end; both
    sides then move speed x min(cut, fill), scaled alike."""
    tan_r, min_h = pr[P_TAN_REPOSE], pr[P_MIN_H]
    level = cut_levels(region, foot, h, e, dist, tan_r, min_h)
    hs = np.array([h[c] for c in foot])
    es = np.array([e[c] for c in foot])

    def gaps(a):  # room between the rice and the cone of apex a (m of height; < 0: above it)
        return (a - tan_r * dist - es) / cn

    def cut_and_fill(a):
        g = gaps(a)
        cut = fill = 0.0
        for i in range(len(foot)):  # summed in the footprint's (raster) order, as the kernel sums
            if level[i] > a:
                cut += min(hs[i], -g[i])
            elif g[i] > 0.0:
                fill += g[i]
        return cut, fill

    lo, hi = a_lo, region.top
    for _ in range(int(pr[P_BISECT])):
        mid = 0.5 * (lo + hi)
        cut, fill = cut_and_fill(mid)
        lo, hi = (mid, hi) if cut > fill else (lo, mid)
    cut, fill = cut_and_fill(hi)
    if cut <= min_h or fill <= min_h:
        return None
    transfer = pr[P_SPEED] * min(cut, fill)
    g = gaps(hi)
    cut_f = np.where(level > hi, transfer / cut * np.maximum(np.minimum(hs, -g), 0.0), 0.0)
    fill_f = np.where((level <= hi) & (g > 0.0), g * (transfer / fill), 0.0)
    return cut_f, fill_f


def gaussian_amounts(region, foot, h, dist, strength, cell, min_h):
    """(cut, fill) per footprint cell of the paper's surface (fig. 7; MODEL.md s.4, item 5), or None:
    a narrow Gaussian (sigma one cell) of distance from the region lowers it, a wide one
    (sigma half the footprint's reach, at least 1.5 cells) normalised over the footprint puts
    the same rice on the skirt; amplitude `strength` x the region's mean height, at most what
    keeps every footprint cell >= 0."""
    hs = np.array([h[c] for c in foot])
    narrow = np.exp(-0.5 * (dist / cell) ** 2)
    wide = np.exp(-0.5 * (dist / max(0.5 * dist.max(), 1.5 * cell)) ** 2)
    amplitude = strength * sum(h[c] for c in region.cells) / len(region.cells)
    for i in range(len(foot)):
        if narrow[i] > 0.0:
            amplitude = min(amplitude, hs[i] / narrow[i])
    cut = amplitude * narrow
    moved = float(sum(cut))
    if moved <= min_h:
        return None
    return cut, moved * wide / float(sum(wide))


def footprint(region, h, inside, tan_r, cn, bx, by, xs, ys, cell):
    """(cells in raster order, their distances from the region, V_P, V_e, the lowest the cone's
    apex can go): the pan cells under the region's cone (apex its top elevation, slope
    tan(repose), distances from its nearest cell) where the cone stands above the bottom; V_P
    the cone's volume over them, V_e the rice within it (height units summed over cells)."""
    H, W = h.shape
    foot, dist, vp, ve, a_lo = [], [], 0.0, 0.0, region.top
    for y in range(H):
        for x in range(W):
            if not inside[y, x]:
                continue
            d = distance_to_region(y, x, region, cell, bx, by)
            b = bx * xs[x] + by * ys[y]
            cone = (region.top - tan_r * d - b) / cn  # the cone's height over the bottom here
            if cone > 0.0:
                foot.append((y, x))
                dist.append(d)
                vp += cone
                ve += min(h[y, x], cone)
                a_lo = min(a_lo, b + tan_r * d)
    return foot, np.array(dist), vp, ve, a_lo


def region_collapse(region, h, tracer, e, inside, pr, cn, bx, by, xs, ys, cell, surface):
    """Region's cuts and fills (H, W) and the fills' tracer, or None (MODEL.md s.4, items 4-5), on
    the field as it stands, over its `footprint`; the region collapses when
    V_e / V_P < 1 - P_COLLAPSE_TOL. Its heap's centre of mass (the rice over the
    footprint) moves at most the gravity reach of its tallest column; the tracer leaves a cut
    cell at its concentration and is shared among the fills like the rice."""
    foot, dist, vp, ve, a_lo = footprint(region, h, inside, pr[P_TAN_REPOSE], cn, bx, by, xs, ys, cell)
    if not (vp > 0.0 and ve / vp < 1.0 - pr[P_COLLAPSE_TOL]):
        return None
    if surface == "gaussian":
        amounts = gaussian_amounts(region, foot, h, dist, pr[P_SPEED] * (1.0 - ve / vp), cell, pr[P_MIN_H])
    else:
        amounts = cone_amounts(region, foot, h, e, dist, a_lo, pr, cn)
    if amounts is None:
        return None
    cut_f, fill_f = amounts
    body = sum(h[c] for c in foot)
    net = fill_f - cut_f
    moment_y = sum(net[i] * ys[y] for i, (y, x) in enumerate(foot))
    moment_x = sum(net[i] * xs[x] for i, (y, x) in enumerate(foot))
    shift = math.sqrt(moment_y**2 + moment_x**2) / body
    limit = gravity_reach(pr[P_DT], pr[P_G], cn * max(h[c] for c in region.cells))
    scale = min(1.0, limit / shift) if shift > 0.0 else 1.0
    cut, fill, fill_t = np.zeros_like(h), np.zeros_like(h), np.zeros_like(h)
    pooled = 0.0
    for i, c in enumerate(foot):
        if cut_f[i] > 0.0:
            cut[c] = scale * cut_f[i]
            if tracer is not None:
                pooled += tracer[c] * (scale * cut_f[i] / h[c])
    filled = float(sum(fill_f))
    for i, c in enumerate(foot):
        if fill_f[i] > 0.0:
            fill[c] = scale * fill_f[i]
            fill_t[c] = pooled * (fill_f[i] / filled)
    return cut, fill, fill_t


def proposed_collapse(h, tracer, inside, pr, pitch, roll, xs, ys, cell, surface="cone"):
    """One step of the proposed collapse (MODEL.md s.4). Returns (changed, h, tracer), new
    arrays. One scan gives the candidates and the relaxation's fluxes; the candidates' apex
    regions are pruned, the highest P_MAX_REGIONS survivors (and every one tied within TIE with
    the last) are each judged on the field as it stands, and their cuts and fills summed and
    applied at once, all scaled by the one share at which no cell is cut below 0 and the pan's
    centre of mass moves within the gravity reach of the tallest cut column. After a region
    collapse the relaxation is judged again on the new field, within what is left of the
    reach; without one, the scan's fluxes are applied (within the whole reach). Then further
    relaxation passes, up to P_TALUS_PASSES in all, each judged on the field the last left,
    while one moves rice and the reach has room."""
    h = np.array(h, dtype=float)
    tracer = None if tracer is None else np.array(tracer, dtype=float)
    tan_r = pr[P_TAN_REPOSE]
    cn, bx, by = frame_terms(pitch, roll)
    b = bottom_elevation(xs, ys, bx, by)
    e = np.where(inside, cn * h + b, 0.0)
    limits = steep_drops(tan_r, pr[P_REGION_TRIGGER], cell, bx, by)
    cand, delta_h, delta_t, moved, shift, column = slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell, limits)
    collapsed = False
    used = 0.0
    if cand:
        kept = surviving_regions(apex_regions(h, e, inside, cand, pr[P_MIN_H]), tan_r, cell, bx, by)
        count = min(len(kept), int(pr[P_MAX_REGIONS]))
        while count < len(kept) and kept[count].top >= kept[count - 1].top - TIE:
            count += 1
        acc_cut, acc_fill, acc_fill_t = np.zeros_like(h), np.zeros_like(h), np.zeros_like(h)
        for region in kept[:count]:
            amounts = region_collapse(region, h, tracer, e, inside, pr, cn, bx, by, xs, ys, cell, surface)
            if amounts is not None:
                collapsed = True
                acc_cut += amounts[0]
                acc_fill += amounts[1]
                acc_fill_t += amounts[2]
        if collapsed:
            used = apply_region_collapses(h, tracer, acc_cut, acc_fill, acc_fill_t, pr, cn, xs, ys)
            e = np.where(inside, cn * h + b, 0.0)
    passes = int(pr[P_TALUS_PASSES])
    if not collapsed:  # the first pass's fluxes came with the candidates
        passes -= 1
        if moved:
            share = gravity_share(shift, column, 0.0, pr, cn)
            apply_fluxes(h, tracer, delta_h, delta_t, share)
            used = share * shift
    more = moved or collapsed
    for _ in range(passes):
        if not more:
            break
        e = np.where(inside, cn * h + b, 0.0)
        _, delta_h, delta_t, more, shift, giving = slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell)
        column = min(giving, column)  # the reach is judged on the step's first scan's columns
        share = gravity_share(shift, column, used, pr, cn) if more else 0.0
        if share <= 0.0:
            more = False
            continue
        apply_fluxes(h, tracer, delta_h, delta_t, share)
        used += share * shift
    return collapsed or moved, h, tracer


def apply_region_collapses(h, tracer, cut, fill, fill_t, pr, cn, xs, ys):
    """Apply the summed cuts and fills in place at one share: the largest at which no cell is
    cut below 0 and the pan's centre of mass (all its rice) moves within the gravity reach of
    the tallest cut column. Returns how far it moved the centre of mass (m)."""
    cutting = cut > 0.0
    share = 1.0
    column = 0.0
    if np.any(cutting):
        column = float(h[cutting].max())
        over = cutting & (cut > h)
        if np.any(over):
            share = float((h[over] / cut[over]).min())
    total = float(h.sum())
    net = fill - cut
    moment_y = float((net.sum(axis=1) * ys).sum())
    moment_x = float((net.sum(axis=0) * xs).sum())
    shift = math.sqrt(moment_y**2 + moment_x**2) / total if total > 0.0 else 0.0
    share = min(share, gravity_share(shift, column, 0.0, pr, cn))
    touched = cutting | (fill != 0.0)
    old = h.copy()
    h[touched] = np.maximum(old[touched] + share * (fill[touched] - cut[touched]), 0.0)
    if tracer is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            lost = np.where(cutting, tracer * (share * cut / old), 0.0)
        tracer[touched] += share * fill_t[touched] - lost[touched]
        tracer[touched & (h == 0.0)] = 0.0
    return share * shift


# =============================================================================================
# Toss: launch, flight and landing (granular_env/sim/toss.py; MODEL.md s.6)
# =============================================================================================
def pan_axes(pitch, roll):
    """The world components (X, Y, Z up) of the pan's x axis, y axis and bottom normal: the
    columns of R = Rx(-pitch) Ry(roll), so that +pitch lowers the +y rim and +roll the +x rim
    (gravity (0, 0, -g) then reads (g sin(roll) cos(pitch), g sin(pitch), -gn) in the pan
    frame, as `gravity_in_pan_frame` has it)."""
    sp, cp, sr, cr = math.sin(pitch), math.cos(pitch), math.sin(roll), math.cos(roll)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])
    ry = np.array([[cr, 0.0, sr], [0.0, 1.0, 0.0], [-sr, 0.0, cr]])
    r = rx @ ry
    return r[:, 0], r[:, 1], r[:, 2]


class Flight:
    """One pan's airborne layer's flight: the centroid's world position p and velocity v
    (relative to the pan's centre), its launch point (y0, x0) in the pan frame, its current
    pan-frame displacement (dy, dx) and height z over the bottom, the time aloft, whether it
    has passed its apex (flipped) and the flick's strength."""

    def __init__(self):
        self.active = False
        self.time = 0.0
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.y0 = self.x0 = self.dy = self.dx = self.z = 0.0
        self.flipped = False
        self.strength = 0.0


def launch(h, tracer, inside, xs, ys, rim_y, facing, pose, strength, pr):
    """A flick of `strength` (MODEL.md s.6, toss.py's docstring). Returns (launched height-sum,
    air_h, air_t, flight); h and tracer in place. A pan cell with more than P_MIN_H at distance
    d below its column's far-rim cell gives up the share
    toss_share s facing(x) max(0, 1 - d / (toss_reach s)) of its rice (and tracer). The flight
    starts at the launched rice's centroid with velocity sqrt(2 g toss_lift s) along the
    bottom's normal and toss_throw s / T towards the handle (-y), T = 2 up / g, turned into
    the world frame by the pan's pose."""
    H, W = h.shape
    air_h = np.zeros_like(h)
    air_t = None if tracer is None else np.zeros_like(h)
    flight = Flight()
    reach = pr[P_TOSS_REACH] * strength
    share = pr[P_TOSS_SHARE] * strength
    for x in range(W):
        if share * facing[x] <= 0.0:
            continue
        for y in range(H):
            if not inside[y, x] or h[y, x] <= pr[P_MIN_H]:
                continue
            w = 1.0 - (rim_y[x] - ys[y]) / reach
            if w <= 0.0:
                continue
            frac = share * facing[x] * w
            take = h[y, x] * frac
            h[y, x] -= take
            air_h[y, x] += take
            if tracer is not None:
                take_t = tracer[y, x] * frac
                tracer[y, x] -= take_t
                air_t[y, x] += take_t
    total = float(air_h.sum())
    if total <= 0.0:
        return 0.0, air_h, air_t, flight
    flight.y0 = float((air_h.sum(axis=1) * ys).sum()) / total
    flight.x0 = float((air_h.sum(axis=0) * xs).sum()) / total
    g = pr[P_G]
    up = math.sqrt(2.0 * g * pr[P_TOSS_LIFT] * strength)
    back = -pr[P_TOSS_THROW] * strength / (2.0 * up / g)
    ex, ey, n = pan_axes(pose[0], pose[1])
    flight.active = True
    flight.p = flight.x0 * ex + flight.y0 * ey
    flight.v = back * ey + up * n
    flight.strength = strength
    return total, air_h, air_t, flight


def surface_under(h, inside, xs, ys, flight, cell):
    """The rice's height under the layer's centroid now: bilinear over the four nearest cells,
    outside cells (and off the grid) as bare bottom."""
    fy = (flight.y0 + flight.dy - ys[0]) / cell
    fx = (flight.x0 + flight.dx - xs[0]) / cell
    y0, x0 = math.floor(fy), math.floor(fx)
    total = 0.0
    for y, wy in ((y0, 1.0 - (fy - y0)), (y0 + 1, fy - y0)):
        for x, wx in ((x0, 1.0 - (fx - x0)), (x0 + 1, fx - x0)):
            if 0 <= y < h.shape[0] and 0 <= x < h.shape[1] and inside[y, x]:
                total += h[y, x] * wy * wx
    return total


def advance_flight(flight, pose, pr, surface):
    """One exact ballistic step of dt (gravity straight down), in place; the pan-frame
    displacement and height from the pan's pose now. True when the layer lands: coming down
    (past its apex) its height reaches `surface` (rising, the bottom), the crossing then taken
    back linearly within the step; or when it has been aloft P_MAX_FLIGHT."""
    dt, g = pr[P_DT], pr[P_G]
    before = (flight.dy, flight.dx, flight.z, flight.time)
    flight.time += dt
    flight.p = flight.p + flight.v * dt - np.array([0.0, 0.0, 0.5 * g * dt * dt])
    flight.v = flight.v - np.array([0.0, 0.0, g * dt])
    ex, ey, n = pan_axes(pose[0], pose[1])
    flight.dy = float(flight.p @ ey) - flight.y0
    flight.dx = float(flight.p @ ex) - flight.x0
    flight.z = float(flight.p @ n)
    if flight.v[2] < 0.0:
        flight.flipped = True
    level = surface if flight.flipped else 0.0
    if flight.z <= level:
        dy0, dx0, z0, t0 = before
        if z0 > level:
            share = (z0 - level) / (z0 - flight.z)
            flight.dy = dy0 + share * (flight.dy - dy0)
            flight.dx = dx0 + share * (flight.dx - dx0)
            flight.time = t0 + share * dt
            flight.z = level
        return True
    return flight.time >= pr[P_MAX_FLIGHT]


def scatter_weights(sigma):
    """The landing's scatter along one axis: a Gaussian of `sigma` cells at offsets -K..K,
    K = floor(2 sigma) (none under half a cell), normalised to 1. (The kernel also caps K at
    max(H, W); no flick here reaches it.)"""
    k = math.floor(2.0 * sigma)
    if k <= 0:
        return np.array([1.0])
    w = np.array([math.exp(-0.5 * (i / sigma) ** 2) for i in range(-k, k + 1)])
    return w / w.sum()


def land(h, tracer, air_h, air_t, inside, flight, plate, cell, sigma):
    """Deposit the layer (MODEL.md s.6), h and tracer in place. Each column's strip is reversed
    about its own centroid row, moved by the flight's displacement, split bilinearly over the
    four nearest cells and scattered by `scatter_weights(sigma)` along each axis; a part whose
    cell is in the pan lands there, one within the plate (`plate` (row, column, radius) in
    cells, or None) goes to the plate, the rest is spilled. Returns (landed, spilled,
    spilled tracer, plate, plate tracer) height-sums."""
    H, W = h.shape
    taps = scatter_weights(sigma)
    reach = (len(taps) - 1) // 2
    dy, dx = flight.dy / cell, flight.dx / cell
    landed = spilled = spilled_t = on_plate = plate_t = 0.0
    for x in range(W):
        strip = air_h[:, x]
        if strip.sum() <= 0.0:
            continue
        centroid = (strip * np.arange(H)).sum() / strip.sum()
        for y in range(H):
            v = air_h[y, x]
            if v <= 0.0:
                continue
            t = air_t[y, x] if tracer is not None else 0.0
            ty, tx = 2.0 * centroid - y + dy, x + dx
            y_lo, x_lo = math.floor(ty), math.floor(tx)
            fy, fx = ty - y_lo, tx - x_lo
            for cy, wy in ((y_lo, 1.0 - fy), (y_lo + 1, fy)):
                for cx, wx in ((x_lo, 1.0 - fx), (x_lo + 1, fx)):
                    if wy * wx <= 0.0:
                        continue
                    for oy in range(-reach, reach + 1):
                        for ox in range(-reach, reach + 1):
                            yy, xx = cy + oy, cx + ox
                            w = wy * wx * taps[oy + reach] * taps[ox + reach]
                            if 0 <= yy < H and 0 <= xx < W and inside[yy, xx]:
                                h[yy, xx] += v * w
                                if tracer is not None:
                                    tracer[yy, xx] += t * w
                                landed += v * w
                            elif plate is not None and (yy - plate[0]) ** 2 + (xx - plate[1]) ** 2 <= plate[2] ** 2:
                                on_plate += v * w
                                plate_t += t * w
                            else:
                                spilled += v * w
                                spilled_t += t * w
    return landed, spilled, spilled_t, on_plate, plate_t


def landing_velocity(flight, pose):
    """The layer's velocity along the bottom at landing, (v_y, v_x) in the pan frame."""
    ex, ey, _ = pan_axes(pose[0], pose[1])
    return float(flight.v @ ey), float(flight.v @ ex)


def pass_momentum(h, before, inside, flow_vel, vy, vx):
    """The landed rice (h - before) brings its velocity along the bottom into the flow's faces
    (in place): each face between two pan cells where rice landed takes the mean of its own
    velocity (weighted by its two cells' mean height before) and the landed rice's (weighted
    by their mean landed height)."""
    H, W = h.shape
    for axis, (dy, dx), v in ((0, (1, 0), vy), (1, (0, 1), vx)):
        for y in range(H - dy):
            for x in range(W - dx):
                if not (inside[y, x] and inside[y + dy, x + dx]):
                    continue
                landed = 0.5 * (h[y, x] - before[y, x] + h[y + dy, x + dx] - before[y + dy, x + dx])
                if landed > 0.0:
                    old = 0.5 * (before[y, x] + before[y + dy, x + dx])
                    flow_vel[axis, y, x] = (old * flow_vel[axis, y, x] + landed * v) / (old + landed)


class Toss:
    """One pan's toss state between steps: the airborne layer, its tracer and its flight."""

    def __init__(self, shape, tracer):
        self.air_h = np.zeros(shape)
        self.air_t = np.zeros(shape) if tracer else None
        self.flight = Flight()


def toss_step(h, tracer, toss, inside, xs, ys, rim_y, facing, pose, strength, pr, plate, cell, flow_vel=None):
    """One step of the toss for one pan (in place): a flight in progress advances and maybe
    lands (on the rice under it), and a flick while rice is airborne is ignored; else a flick
    (strength > 0) launches. flow_vel: the flow's faces, given the landed rice's momentum
    (None: the rigid body, none). Returns (changed, {"launched", "landed", "spilled",
    "spilled_tracer", "plate", "plate_tracer"} height-sums)."""
    tally = dict.fromkeys(("launched", "landed", "spilled", "spilled_tracer", "plate", "plate_tracer"), 0.0)
    if toss.flight.active:
        surface = surface_under(h, inside, xs, ys, toss.flight, cell)
        if not advance_flight(toss.flight, pose, pr, surface):
            return False, tally
        vy, vx = landing_velocity(toss.flight, pose)
        before = h.copy()
        sigma = pr[P_TOSS_SCATTER] * toss.flight.strength / cell
        amounts = land(h, tracer, toss.air_h, toss.air_t, inside, toss.flight, plate, cell, sigma)
        if flow_vel is not None:
            pass_momentum(h, before, inside, flow_vel, vy, vx)
        tally["landed"], tally["spilled"], tally["spilled_tracer"], tally["plate"], tally["plate_tracer"] = amounts
        toss.air_h[:] = 0.0
        if toss.air_t is not None:
            toss.air_t[:] = 0.0
        toss.flight = Flight()
        return True, tally
    if strength > 0.0:
        launched, air_h, air_t, flight = launch(h, tracer, inside, xs, ys, rim_y, facing, pose, strength, pr)
        if launched > 0.0:
            toss.air_h, toss.air_t, toss.flight = air_h, air_t, flight
            tally["launched"] = launched
            return True, tally
    return False, tally
