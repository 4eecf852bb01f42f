"""Per-cell granular flow with inertia (docs/MODEL.md s.2.1): the default transport.

A depth-averaged Savage-Hutter model (Savage & Hutter 1989, J. Fluid Mech. 199: 177-215) on
the height field, in the pan frame (bottom flat, gravity tilted):

    dh/dt + div(h u) = 0
    du/dt + (u . grad) u = g_t - k g_n grad h - mu g_n u / |u|

g_t is gravity along the bottom, g_n into it; k is the earth-pressure coefficient (k_act
where the flow spreads, k_pass where it converges; at rest any value between them, the
static indeterminacy of a granular body); mu the Coulomb friction on the bottom (mu_s holds
rice at rest, mu_k brakes it while it slides).

Over rice that holds, a second, thin layer rolls (after Bouchaud, Cates, Ravi Prakash &
Edwards 1994, J. Phys. I France 4: 1383): where the free surface stands steeper than the
angle of repose in the world frame, the rice above the repose surface shears on grains, not
on the bottom. It rolls down at the rolling speed (`flow_roll_speed`), in proportion to that
excess, and the bottom under it carries only the static bed's pressure (the excess, up to
the rolling layer's depth `flow_roll_depth`, is left out of the rest test). So rice poured
slowly onto a heap runs down its flanks and stops at the angle of repose instead of setting
the whole heap sliding on the steel.

Scheme (why: correct at rest and cheap): a staggered (MAC) grid. Velocities live on the faces
between cells (`vel[1]` on the face between (y, x) and (y, x + 1), `vel[0]` on the face
between (y, x) and (y + 1, x)); heights in the cells. A face between a pan cell and an
outside cell is a wall: its velocity is always 0, so walls stop the momentum normal to them
and pass no rice. Per sub-step:
1. every face's velocity is updated from the old field at once (unsplit, so the result does
   not depend on the order of the scan, and a symmetric pile stays symmetric): a face at
   rest stays exactly at rest while the smallest admissible drive |g_t - k g_n grad h|,
   k in [k_act, k_pass], is within mu_s g_n (no creep); otherwise gravity, pressure and
   upwind momentum advection act and kinetic friction brakes it along the face-interpolated
   velocity vector (semi-implicitly: friction stops a face, never reverses it);
2. a face at rest whose surface stands above repose passes its rolling layer's flux;
3. volume moves across each face as velocity x the upwind height x dt / cell, plus the
   rolling flux, with every cell's outflow limited to what it holds: nothing created or lost,
   no negative height. Rice above the wall top at a wall cell is set aside as each sub-step
   ends (it is going over the rim) and put back at the step's end for the spill to count, so
   the spill does not depend on the step's length.
Sub-steps keep the Courant number (|u| + v_roll + sqrt(k_pass g_n h)) dt / cell under `flow_cfl`.
"""

from __future__ import annotations

import math

from numba import njit

from .params import (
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
from .transport import gravity_in_pan_frame


@njit(cache=True)
def _face_drive(g_along, g_across, grad_along, grad_across, gn, k):
    """(drive along the face normal, drive across it) = g_t - k g_n grad h at a face."""
    return g_along - k * gn * grad_along, g_across - k * gn * grad_across


@njit(cache=True)
def _least_component(g, grad, gn, k_act, k_pass):
    """g - k g_n grad with k in [k_act, k_pass] chosen to bring it nearest 0 (one direction)."""
    k = k_act
    if grad != 0.0:
        k = min(max(g / (gn * grad), k_act), k_pass)
    return g - k * gn * grad


REST_SPEED = 1e-6  # m/s: a face slower than this is at rest (it would move 1 um in a second)
ROLL_CAP = 0.25  # a guard: a rolling face passes at most this share of its excess per sub-step

# Face states in the classification grid (`_classify_faces`, `_resolve_support`)
FACE_NONE = 0.0  # a wall, or no rice on either side: velocity 0
FACE_HELD = 1.0  # at rest and held by static friction: velocity stays 0
FACE_MOVING = 2.0  # moving: gravity, pressure, advection and kinetic friction act
FACE_FREE = 3.0  # at rest, but static friction cannot hold it: it starts to move
FACE_PUSH_POS = 4.0  # at rest, held only if the rice ahead (+ side) can push back
FACE_PUSH_NEG = 5.0  # the same towards the - side


@njit(cache=True)
def _face_terms(h, vel, inside, axis, y, x, inv):
    """(u, v, grad_along, grad_across) at the face of `axis` at (y, x): its velocity, the
    across velocity (the mean of the four across faces of the two cells), grad h along the
    normal, and grad h across (the mean of the two cells' central differences, a wall
    neighbour mirroring the cell: no pressure from outside)."""
    if axis == 0:
        v = 0.25 * (vel[1, y, x] + vel[1, y, x - 1] + vel[1, y + 1, x] + vel[1, y + 1, x - 1])
        grad_along = (h[y + 1, x] - h[y, x]) * inv
        c0 = _central(h, inside, y, x, 0, 1) + _central(h, inside, y + 1, x, 0, 1)
    else:
        v = 0.25 * (vel[0, y, x] + vel[0, y - 1, x] + vel[0, y, x + 1] + vel[0, y - 1, x + 1])
        grad_along = (h[y, x + 1] - h[y, x]) * inv
        c0 = _central(h, inside, y, x, 1, 0) + _central(h, inside, y, x + 1, 1, 0)
    return vel[axis, y, x], v, grad_along, 0.25 * c0 * inv


@njit(cache=True)
def _rolling_excess(g_along, g_across, grad_along, grad_across, gn, tan_r, cell):
    """The rice (m of height, signed along the face normal) that stands above the angle of
    repose at a face: where its free surface is steeper than repose in the world frame, the
    height the face must pass to bring it back (half the excess drop across it, the along
    share of the excess slope vector); 0 where the surface is at or below repose."""
    a = g_along - gn * grad_along  # the free surface's downhill tilt (pan frame, x g_n)
    c = g_across - gn * grad_across
    n = gn + g_along * grad_along + g_across * grad_across  # gravity into the free surface
    if n <= 0.0:
        return 0.0
    # |S| = |N x G| / (N . -G) for the surface normal N = (-grad h, 1) and gravity G = (g_t, -g_n):
    # the cross product's third component is the tilt across the surface's own gradient
    twist = g_along * grad_across - g_across * grad_along
    s2 = a * a + c * c + twist * twist
    t = tan_r * n
    if s2 <= t * t:
        return 0.0
    return 0.5 * a * (1.0 - t / math.sqrt(s2)) * cell / gn


@njit(cache=True)
def _classify_faces(h, vel, inside, axis, gx, gy, gn, pr, inv, dts, code, excess, box):
    """code[y, x] = the FACE_* state of every face of `axis` from the old field. A face at
    rest (or slow enough that friction alone stops it within the sub-step: stick-slip) is
    held if the active earth pressure leaves a drive within mu_s g_n; if only a higher
    pressure (up to k_pass) could hold it, it is held when the rice it pushes against can
    push back (`_resolve_support`)."""
    y0, y1, x0, x1 = box
    H, W = h.shape
    dy, dx = (1, 0) if axis == 0 else (0, 1)
    g_along, g_across = (gy, gx) if axis == 0 else (gx, gy)
    h_min = pr[P_FILM]
    hold = (pr[P_MU_S] * gn) ** 2
    brake = pr[P_MU_K] * gn * dts
    k_act = pr[P_K_ACT]
    k_pass = pr[P_K_PASS]
    tan_r = pr[P_TAN_REPOSE]
    cell = 1.0 / inv
    roll_depth = pr[P_ROLL_DEPTH]
    for y in range(y0, min(y1, H - dy)):
        for x in range(x0, min(x1, W - dx)):
            if not (inside[y, x] and inside[y + dy, x + dx]) or (h[y, x] <= h_min and h[y + dy, x + dx] <= h_min):
                code[y, x] = FACE_NONE
                continue
            u = vel[axis, y, x]
            if abs(u) > brake:
                code[y, x] = FACE_MOVING
                continue
            u, v, grad_along, grad_across = _face_terms(h, vel, inside, axis, y, x, inv)
            # the bottom carries the static bed's pressure: rice above the repose surface, up
            # to a rolling layer's depth and over rice (the cell it rolls onto holds at least
            # as much), rolls over the bed (`_update_faces`) instead
            q = _rolling_excess(g_along, g_across, grad_along, grad_across, gn, tan_r, cell)
            excess[y, x] = q
            if q != 0.0:
                depth = min(roll_depth, h[y + dy, x + dx] if q > 0.0 else h[y, x])
                grad_along += 2.0 * min(max(q, -depth), depth) * inv
            # across the face, the rice is taken as held by the faces of that direction (their
            # own chains decide): the least drive any admissible pressure leaves
            fc = _least_component(g_across, grad_across, gn, k_act, k_pass)
            fa = g_along - k_act * gn * grad_along
            if fa * fa + fc * fc <= hold:
                code[y, x] = FACE_HELD
                continue
            la = _least_component(g_along, grad_along, gn, k_act, k_pass)
            if la * la + fc * fc > hold:
                code[y, x] = FACE_FREE if u == 0.0 else FACE_MOVING
            else:
                code[y, x] = FACE_PUSH_POS if fa > 0.0 else FACE_PUSH_NEG


@njit(cache=True)
def _backs(code, vel, h, inside, axis, y, x, sign, h_min):
    """Whether the rice that the face at (y, x) pushes towards `sign` can push back: the cell
    it pushes holds rice and that cell's far face is a wall, held, or moving back. (A face
    waits for support only when gravity along it beats the active pressure, so every waiting
    face of a line pushes the way gravity does: two never push against each other.)"""
    dy, dx = (1, 0) if axis == 0 else (0, 1)
    cy, cx = (y + dy, x + dx) if sign > 0 else (y, x)  # the pushed cell
    if h[cy, cx] <= h_min:
        return False
    ny, nx = (y + dy, x + dx) if sign > 0 else (y - dy, x - dx)  # its far face
    if ny < 0 or nx < 0 or ny + dy >= h.shape[0] or nx + dx >= h.shape[1]:
        return True
    if not (inside[ny, nx] and inside[ny + dy, nx + dx]):
        return True  # a wall
    c = code[ny, nx]
    if c == FACE_HELD:
        return True
    if c == FACE_MOVING:
        return vel[axis, ny, nx] * sign < 0.0
    return False


@njit(cache=True)
def _resolve_support(code, vel, h, inside, axis, h_min, box):
    """Turn every FACE_PUSH_* into FACE_HELD or FACE_FREE along each grid line: a face pushing
    towards + is decided after the faces ahead of it (a sweep from the + end), so a chain of
    resting rice against a wall holds as a whole, and a heap whose front slides away is
    released at once. The result is the recursion's, whatever the sweep order."""
    H, W = h.shape
    dy, dx = (1, 0) if axis == 0 else (0, 1)
    y0, y1, x0, x1 = box
    lo, hi = (y0, min(y1, H - dy)) if axis == 0 else (x0, min(x1, W - dx))
    first, last = (x0, x1) if axis == 0 else (y0, y1)
    for line in range(first, last):
        for i in range(hi - 1, lo - 1, -1):  # + pushes, from the + end
            y, x = (i, line) if axis == 0 else (line, i)
            if code[y, x] == FACE_PUSH_POS:
                code[y, x] = FACE_HELD if _backs(code, vel, h, inside, axis, y, x, 1, h_min) else FACE_FREE
        for i in range(lo, hi):  # - pushes, from the - end
            y, x = (i, line) if axis == 0 else (line, i)
            if code[y, x] == FACE_PUSH_NEG:
                code[y, x] = FACE_HELD if _backs(code, vel, h, inside, axis, y, x, -1, h_min) else FACE_FREE


@njit(cache=True)
def _update_faces(h, vel, new, inside, axis, gx, gy, gn, pr, cell, dts, code, excess, box):
    """New velocities of the faces normal to `axis` (0: y-faces, 1: x-faces) into new[axis],
    from the old field (h, vel) and the faces' states `code`; each face's code is then replaced
    by its rolling layer's flux this sub-step (m of height, signed): a held face passes
    roll speed x dts / cell of its rolling excess (`excess`, from `_classify_faces`), every
    other face none. Returns True when any face of this axis moves or rolls."""
    y0, y1, x0, x1 = box
    H, W = h.shape
    h_min = pr[P_FILM]
    k_act = pr[P_K_ACT]
    k_pass = pr[P_K_PASS]
    brake = pr[P_MU_K] * gn * dts
    cap = cell / dts  # a Courant number of 1: the scheme's stability bound (a guard)
    roll = min(pr[P_ROLL] * dts / cell, ROLL_CAP)
    inv = 1.0 / cell
    dy, dx = (1, 0) if axis == 0 else (0, 1)
    g_along, g_across = (gy, gx) if axis == 0 else (gx, gy)
    u_along = vel[axis]
    out = new[axis]
    moving = False
    for y in range(y0, min(y1, H - dy)):
        for x in range(x0, min(x1, W - dx)):
            c = code[y, x]
            code[y, x] = 0.0
            if c == FACE_NONE or c == FACE_HELD:
                out[y, x] = 0.0
                if c == FACE_HELD:
                    # the rolling layer: the rice above the repose surface rolls down over the
                    # rice under it (a thin layer shearing on grains, not on the bottom)
                    q = excess[y, x]
                    if abs(q) > h_min and (h[y, x] if q > 0.0 else h[y + dy, x + dx]) > h_min:
                        code[y, x] = q * roll
                        moving = True
                continue
            u, v, grad_along, grad_across = _face_terms(h, vel, inside, axis, y, x, inv)
            # spreading (div u >= 0) takes the active pressure, converging the passive one
            div = _divergence(vel, y, x) + _divergence(vel, y + dy, x + dx)
            k = k_act if div >= 0.0 else k_pass
            # the pressure's push per unit of the rice that this face moves (the upwind height
            # h_up): the face's own rice is the mean height of its two cells, so the push is
            # scaled by mean / h_up (capped at 1), which keeps the pressure's net push on a
            # body zero (its forces are internal), as it is for a continuum
            h0 = h[y, x]
            h1 = h[y + dy, x + dx]
            h_up = h0 if (u > 0.0 or (u == 0.0 and g_along - k * gn * grad_along > 0.0)) else h1
            weight = min(0.5 * (h0 + h1) / h_up, 1.0) if h_up > 0.0 else 1.0
            fa, fc = _face_drive(g_along, g_across, grad_along * weight, grad_across, gn, k)
            # upwind advection of the face velocity by (u, v), from upwind faces that carry
            # rice (an empty region has no velocity to bring)
            du_a = 0.0
            if u > 0.0:
                if h[y - dy, x - dx] > h_min:
                    du_a = u - u_along[y - dy, x - dx]
            elif u < 0.0:
                if h[y + 2 * dy, x + 2 * dx] > h_min:
                    du_a = u_along[y + dy, x + dx] - u
            du_c = 0.0
            if v != 0.0:
                s = 1 if v > 0.0 else -1
                ny, nx = (y, x - s) if axis == 0 else (y - s, x)
                if h[ny, nx] > h_min or h[ny + dy, nx + dx] > h_min:
                    du_c = (u - u_along[ny, nx]) * s
            nu = u + (fa - (u * du_a + v * du_c) * inv) * dts
            nv = v + fc * dts
            speed = math.sqrt(nu * nu + nv * nv)
            if speed <= brake:  # kinetic friction stops it, never reverses it
                out[y, x] = 0.0
                continue
            nu *= 1.0 - brake / speed
            nu = min(max(nu, -cap), cap)
            if abs(nu) < REST_SPEED:
                nu = 0.0
            # rice moves only out of a cell that holds some: a face with nothing upwind is at rest
            if (h[y, x] if nu > 0.0 else h[y + dy, x + dx]) <= h_min:
                nu = 0.0
            out[y, x] = nu
            moving |= nu != 0.0
    return moving


@njit(cache=True)
def _central(h, inside, y, x, dy, dx):
    """h(ahead) - h(behind) along (dy, dx) around cell (y, x), an outside neighbour reading as
    the cell itself."""
    ahead = h[y + dy, x + dx] if inside[y + dy, x + dx] else h[y, x]
    behind = h[y - dy, x - dx] if inside[y - dy, x - dx] else h[y, x]
    return ahead - behind


@njit(cache=True)
def _divergence(vel, y, x):
    """Cell (y, x)'s outflow velocity sum (div u x cell) from its four faces."""
    return vel[1, y, x] - vel[1, y, x - 1] + vel[0, y, x] - vel[0, y - 1, x]


@njit(cache=True)
def _face_flux(h, u, y, x, dy, dx, c):
    """Upwind flux across the face at (y, x) of velocity u (cell-heights, signed)."""
    if u > 0.0:
        return u * c * h[y, x]
    if u < 0.0:
        return u * c * h[y + dy, x + dx]
    return 0.0


@njit(cache=True)
def _move_volume(h, tracer, vel, flux, out_sum, over, inside, wall, cut, dts, cell, film, box):
    """Move volume across every face (upwind height x velocity x dts / cell, plus the rolling
    layer's flux that `_update_faces` left in flux[0:2]), each cell's outflow limited to what
    it holds, and all of it sent when less than `film` would stay
    (a residue thinner than that never moves: `_update_faces`). Returns the sum of the face
    fluxes x their sign per axis (cell-heights moved along +y and +x), for the mean velocity,
    and the new `_rice_box` (found in the same sweep that applies the fluxes), and whether any
    rice has gone over the rim this step (`cut`, in: so far).

    Rice above the wall top at a wall cell is going over the rim: it is taken out of the field
    into over[0] (its tracer into over[1]) as each sub-step ends, so it cannot flow back in
    within a long step, and `flow_step` puts it back at the step's end for the spill (s.6) to
    count. over is zeroed at the step's first cut."""
    y0, y1, x0, x1 = box
    H, W = h.shape
    c = dts / cell
    # 1. raw fluxes and every cell's outflow
    for y in range(y0, y1):
        for x in range(x0, x1):
            out_sum[y, x] = 0.0
    for y in range(y0, y1):
        for x in range(x0, x1):
            q0 = _face_flux(h, vel[0, y, x], y, x, 1, 0, c) + flux[0, y, x] if y < H - 1 else 0.0
            q1 = _face_flux(h, vel[1, y, x], y, x, 0, 1, c) + flux[1, y, x] if x < W - 1 else 0.0
            flux[0, y, x] = q0
            flux[1, y, x] = q1
            if q0 > 0.0:
                out_sum[y, x] += q0
            elif q0 < 0.0:
                out_sum[y + 1, x] -= q0
            if q1 > 0.0:
                out_sum[y, x] += q1
            elif q1 < 0.0:
                out_sum[y, x + 1] -= q1
    # 2. limiter: a cell gives at most what it holds (scale its outflows)
    for y in range(y0, y1):
        for x in range(x0, x1):
            s = out_sum[y, x]
            out_sum[y, x] = h[y, x] / s if s > 0.0 and h[y, x] - s < film else 1.0
    # 3. limited fluxes (and the tracer's share, read from the old heights)
    moved_y = 0.0
    moved_x = 0.0
    for y in range(y0, y1):
        for x in range(x0, x1):
            for axis in range(2):
                q = flux[axis, y, x]
                if q == 0.0:
                    continue
                dy, dx = (1, 0) if axis == 0 else (0, 1)
                donor_y, donor_x = (y, x) if q > 0.0 else (y + dy, x + dx)
                q *= out_sum[donor_y, donor_x]
                flux[axis, y, x] = q
                if axis == 0:
                    moved_y += q
                else:
                    moved_x += q
                if tracer is not None:
                    hd = h[donor_y, donor_x]
                    flux[2 + axis, y, x] = tracer[donor_y, donor_x] * (q / hd if hd > 0.0 else 0.0)
    # 4. apply; a cell is final once its own two faces are applied (the other two, shared with
    # the cells above and to the left, came before it in the scan), so it is clamped and
    # joined into the new box then
    ny0, ny1, nx0, nx1 = H, 0, W, 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            for axis in range(2):
                q = flux[axis, y, x]
                if q == 0.0:
                    continue
                dy, dx = (1, 0) if axis == 0 else (0, 1)
                h[y, x] -= q
                h[y + dy, x + dx] += q
                if tracer is not None:
                    t = flux[2 + axis, y, x]
                    tracer[y, x] -= t
                    tracer[y + dy, x + dx] += t
            if h[y, x] < 0.0:  # rounding of a fully emptied cell
                h[y, x] = 0.0
            elif h[y, x] > wall and not (inside[y - 1, x] and inside[y + 1, x] and inside[y, x - 1]
                                         and inside[y, x + 1]):
                if not cut:
                    over[:] = 0.0
                    cut = True
                excess = h[y, x] - wall
                over[0, y, x] += excess
                if tracer is not None:
                    t = tracer[y, x] * excess / h[y, x]
                    tracer[y, x] -= t
                    over[1, y, x] += t
                h[y, x] = wall
            if h[y, x] > film or vel[0, y, x] != 0.0 or vel[1, y, x] != 0.0:
                ny0 = min(ny0, y - 2)
                ny1 = max(ny1, y + 3)
                nx0 = min(nx0, x - 2)
                nx1 = max(nx1, x + 3)
    # the box only grows (a face that stopped inside it may start again)
    if ny1 > ny0:
        y0, y1, x0, x1 = min(y0, max(ny0, 0)), max(y1, min(ny1, H)), min(x0, max(nx0, 0)), max(x1, min(nx1, W))
    return moved_y, moved_x, (y0, y1, x0, x1), cut


@njit(cache=True)
def flow_substeps(h, vel, gn, pr, cell):
    """Sub-steps for one step of P_DT: the Courant number (|u| + v_roll + sqrt(k_pass g_n
    h_max)) dt / (cell n) stays under P_CFL (faces that speed up within the step are held to a
    Courant number of 1 by `_update_faces`), 0 when the pan holds no rice; and the rice's height-sum
    (the flow conserves it, so it is the same after the step)."""
    H, W = h.shape
    h_max = 0.0
    u_max = 0.0
    total = 0.0
    for y in range(H):
        for x in range(W):
            total += h[y, x]
            if h[y, x] > h_max:
                h_max = h[y, x]
            a = abs(vel[0, y, x]) + abs(vel[1, y, x])
            if a > u_max:
                u_max = a
    if h_max <= pr[P_MIN_H]:
        return 0, total
    dt = pr[P_DT]
    speed = u_max + pr[P_ROLL] + math.sqrt(pr[P_K_PASS] * gn * h_max) + pr[P_G] * dt
    n = int(math.ceil(speed * dt / (pr[P_CFL] * cell)))
    return min(max(n, 1), int(pr[P_MAX_SUBSTEPS])), total


@njit(cache=True)
def _rice_box(h, vel, film, box):
    """The cells (y0, y1, x0, x1), half-open, that hold more than `film` or touch a moving
    face, widened by 2 cells and joined with `box` (an empty box is (0, 0, 0, 0)): every
    face outside it is empty and at rest, so the sub-steps skip it."""
    H, W = h.shape
    y0, y1, x0, x1 = box
    if y1 <= y0:
        y0, y1, x0, x1 = H, 0, W, 0
    for y in range(H):
        for x in range(W):
            if h[y, x] > film or vel[0, y, x] != 0.0 or vel[1, y, x] != 0.0:
                y0 = min(y0, y - 2)
                y1 = max(y1, y + 3)
                x0 = min(x0, x - 2)
                x1 = max(x1, x + 3)
    if y1 <= y0:
        return 0, 0, 0, 0
    return max(y0, 0), min(y1, H), max(x0, 0), min(x1, W)


@njit(cache=True)
def flow_step(h, tracer, vel, inside, pose, rate, pr, cell, mean_vel, scratch):
    """One step of P_DT of the flow, in place. Returns True when any rice moved, any face
    still moves or the pose changed during the step (False: the pan is at rest, and stays so
    until its pose or field changes).

    h (H, W) m, in/out: heights normal to the bottom. tracer (H, W) or None, in/out: moved
    with the volume. vel (2, H, W) m/s, in/out: face velocities (module docstring). inside
    (H, W) bool. pose (2,) pitch, roll rad at the end of the step, reached at `rate` (2,)
    rad/s: each sub-step feels gravity at its own mid-time pose, so a coarse step tilts as
    smoothly as fine ones. pr: the packed parameter row (params.py).
    cell: m. mean_vel (2,) out: the rice's mean velocity (v_y, v_x) over the step, m/s.
    scratch (9, H, W) float64: work space (new face velocities, fluxes, outflow sums, the rice
    gone over the rim).
    """
    gx, gy, gn = gravity_in_pan_frame(pose[0], pose[1], pr[P_G])
    n, total = flow_substeps(h, vel, gn, pr, cell)
    mean_vel[0] = 0.0
    mean_vel[1] = 0.0
    if n == 0:
        vel[:] = 0.0
        return False
    dts = pr[P_DT] / n
    new = scratch[0:2]
    flux = scratch[2:6]
    out_sum = scratch[6]
    over = scratch[7:9]
    wall = pr[P_WALL]
    cut = False
    moving = False
    moved_y = 0.0
    moved_x = 0.0
    box = _rice_box(h, vel, pr[P_FILM], (0, 0, 0, 0))
    y0, y1, x0, x1 = box
    inv = 1.0 / cell
    film = pr[P_FILM]
    H, W = h.shape
    still = rate[0] == 0.0 and rate[1] == 0.0
    for sub in range(n):
        back = pr[P_DT] * (1.0 - (sub + 0.5) / n)  # from this sub-step's middle to the step's end
        gx, gy, gn = gravity_in_pan_frame(pose[0] - rate[0] * back, pose[1] - rate[1] * back, pr[P_G])
        for axis in range(2):
            _classify_faces(h, vel, inside, axis, gx, gy, gn, pr, inv, dts, flux[axis], flux[2 + axis], box)
            _resolve_support(flux[axis], vel, h, inside, axis, film, box)
        moving_y = _update_faces(h, vel, new, inside, 0, gx, gy, gn, pr, cell, dts, flux[0], flux[2], box)
        moving_x = _update_faces(h, vel, new, inside, 1, gx, gy, gn, pr, cell, dts, flux[1], flux[3], box)
        # (the last row's y-faces and the last column's x-faces are walls: never written)
        vel[0, y0:min(y1, H - 1), x0:x1] = new[0, y0:min(y1, H - 1), x0:x1]
        vel[1, y0:y1, x0:min(x1, W - 1)] = new[1, y0:y1, x0:min(x1, W - 1)]
        if not (moving_y or moving_x):
            if still:
                break  # at rest under a fixed pose: every later sub-step is the same
            continue  # a later sub-step's pose may free it
        moving = True
        my, mx, box, cut = _move_volume(h, tracer, vel, flux, out_sum, over, inside, wall, cut, dts, cell, film, box)
        moved_y += my
        moved_x += mx
        y0, y1, x0, x1 = box
    if cut:  # back above the wall top, where the step's spill takes it
        for y in range(H):
            for x in range(W):
                if over[0, y, x] != 0.0:
                    h[y, x] += over[0, y, x]
                    if tracer is not None:
                        tracer[y, x] += over[1, y, x]
    if moving and total > 0.0:
        mean_vel[0] = moved_y * cell / (total * pr[P_DT])
        mean_vel[1] = moved_x * cell / (total * pr[P_DT])
    # a pan that tilted in this step is not at rest yet: its last sub-step felt a pose short of
    # the end pose, where the rice may slide
    return moving or not still
