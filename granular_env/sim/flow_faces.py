"""The flow's faces: their states, support and new velocities.

sim/transport_flow.py has the model and the scheme. Each sub-step, every face is classified
(held by static friction, moving, freed, or waiting on the rice it pushes), the waiting ones
are resolved along their grid lines, and the new face velocities and rolling fluxes are made
from the old field.

The kernels compile with NumPy's error model: every division here is guarded (a zero
gradient, speed or upwind height is tested first, and g_n > 0 below the 90 deg tilt limit),
so Python's model, which tests each divisor for zero to raise, only adds a branch to each
division; the results are the same bits."""

from __future__ import annotations

import math

from numba import njit

from .flow_volume import HI, LO
from .params import P_FILM, P_K_ACT, P_K_PASS, P_MU_K, P_MU_S, P_ROLL, P_ROLL_DEPTH, P_TAN_REPOSE


@njit(cache=True, error_model="numpy")
def _face_drive(g_along, g_across, grad_along, grad_across, gn, k, k_act, k_pass):
    """(drive along the face normal, drive across it) at a moving face: g_t - k g_n grad h along it,
    k its own earth pressure (`_earth_pressure`); across it, the least drive any admissible
    pressure leaves, as at rest (`_resting_state`): the pressure across is the other direction's
    (Savage & Hutter's k_y), set by how the rice across deforms, not by this face's motion, and
    rice across at rest holds at whatever pressure it needs. (At the face's own k, k_pass into
    backed rice, a push that moved no rice across turned the friction off the face every
    sub-step by as much however slow the face: it slid on at mm/s on a drive within mu_k g_n.)"""
    return g_along - k * gn * grad_along, _least_component(g_across, grad_across, gn, k_act, k_pass)


@njit(cache=True, error_model="numpy")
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
FACE_BACKED = 6.0  # at rest, held by the rice it pushes against (a FACE_PUSH_* that `_resolve_support` held)


@njit(cache=True, inline="always", error_model="numpy")
def _face_slopes(h, inside, axis, y, x, inv):
    """(grad_along, grad_across, open_pos, open_neg) at the face of `axis` at (y, x) between
    cells a = (y, x) and b ahead of it: grad h along the normal; grad h across (the mean of
    the two cells' central differences, a wall neighbour mirroring the cell: no pressure from
    outside); and the share (0, 0.5 or 1) of a and b whose neighbour across the face, towards
    + and towards -, is in the pan: the wall's reaction takes the rest, so rice pressed
    against a wall spends none of its bottom friction on the push into the wall.

    (Every array read is written out here: numba keeps reference counts on the arrays an
    inlined helper passes on to another, a cost per face.)"""
    dy, dx = (1, 0) if axis == 0 else (0, 1)
    ey, ex = dx, dy  # across the face
    yb, xb = y + dy, x + dx
    in_ap, in_am = inside[y + ey, x + ex], inside[y - ey, x - ex]
    in_bp, in_bm = inside[yb + ey, xb + ex], inside[yb - ey, xb - ex]
    h_a, h_b = h[y, x], h[yb, xb]
    c_a = (h[y + ey, x + ex] if in_ap else h_a) - (h[y - ey, x - ex] if in_am else h_a)
    c_b = (h[yb + ey, xb + ex] if in_bp else h_b) - (h[yb - ey, xb - ex] if in_bm else h_b)
    open_pos, open_neg = 0.5 * (int(in_ap) + int(in_bp)), 0.5 * (int(in_am) + int(in_bm))
    return (h_b - h_a) * inv, 0.25 * (c_a + c_b) * inv, open_pos, open_neg


@njit(cache=True, inline="always", error_model="numpy")
def _held_across(across_code, inside, h_a, h_b, h_min, axis, y, x, positive):
    """At the face of `axis` at (y, x) between cells a = (y, x) and b ahead of it (heights h_a,
    h_b): the share (0, 0.5 or 1) of a and b whose rice stays where it is across the face,
    towards + if `positive` else towards -, though the pan goes on there: the cell's face across
    (of the other axis, `across_code` its FACE_* states) is FACE_BACKED, so that rice leans on
    rice that pushes back, which takes the push into it as a wall does; or the cell holds no
    more than h_min, rice that never moves (`_braked`). This share is within `_face_slopes`'
    open one and comes off it. A face held by its own friction is not counted: that friction
    is the same bottom's. (The reads come first and there is one return, so numba prunes the
    arrays' reference counts as it inlines this into a loop.)"""
    dy, dx = (1, 0) if axis == 0 else (0, 1)
    s = 1 if positive else -1
    fy, fx = (0, 0) if positive else (-dx, -dy)  # a cell's across face on that side: at the cell, or behind it
    c_a, c_b = across_code[y + fy, x + fx], across_code[y + dy + fy, x + dx + fx]
    in_a, in_b = inside[y + s * dx, x + s * dy], inside[y + dy + s * dx, x + dx + s * dy]  # their neighbours there
    held_a = c_a == FACE_BACKED or (in_a and h_a <= h_min)
    held_b = c_b == FACE_BACKED or (in_b and h_b <= h_min)
    return 0.5 * (int(held_a) + int(held_b))


@njit(cache=True, inline="always", error_model="numpy")
def _across_velocity(vel, axis, y, x):
    """The velocity across the face of `axis` at (y, x): the mean of the four across faces of
    its two cells."""
    if axis == 0:
        return 0.25 * (vel[1, y, x] + vel[1, y, x - 1] + vel[1, y + 1, x] + vel[1, y + 1, x - 1])
    return 0.25 * (vel[0, y, x] + vel[0, y - 1, x] + vel[0, y, x + 1] + vel[0, y - 1, x + 1])


@njit(cache=True, error_model="numpy")
def _rolling_excess(g_along, g_across, grad_along, grad_across, gn, tan_r, cell, open_pos, open_neg):
    """The rice (m of height, signed along the face normal) that stands above the angle of
    repose at a face: where its free surface is steeper than repose in the world frame, the
    height the face must pass to bring it back (half the excess drop across it, the along
    share of the excess slope vector); 0 where the surface is at or below repose. open_pos,
    open_neg: the face's open shares towards + and - across it (`_face_slopes`; a wall takes
    the rest of the surface's tilt across it)."""
    a = g_along - gn * grad_along  # the free surface's downhill tilt (pan frame, x g_n)
    c = g_across - gn * grad_across
    open_share = open_pos if c > 0.0 else open_neg
    n = gn + g_along * grad_along + g_across * grad_across  # gravity into the free surface
    if n <= 0.0:
        return 0.0
    # |S| = |N x G| / (N . -G) for the surface normal N = (-grad h, 1) and gravity G = (g_t, -g_n):
    # the cross product's third component is the tilt across the surface's own gradient
    twist = g_along * grad_across - g_across * grad_along
    # a wall across the face takes its share of the tilt across (`_face_slopes`)
    s2 = a * a + open_share * open_share * (c * c + twist * twist)
    t = tan_r * n
    if s2 <= t * t:
        return 0.0
    return 0.5 * a * (1.0 - t / math.sqrt(s2)) * cell / gn


@njit(cache=True, error_model="numpy")
def _resting_state(g_along, g_across, grad_along, grad_across, gn, k_act, k_pass, hold, u, open_pos, open_neg):
    """The FACE_* state of a face at rest (or slow: its velocity u) under the drive g_t - k g_n
    grad h: held when the active pressure leaves a drive within sqrt(hold) = mu_s g_n, free
    when no admissible pressure would, else waiting on the rice it pushes against. open_pos,
    open_neg: the face's open shares towards + and - across it (`_face_slopes`)."""
    # across the face, the rice is taken as held by the faces of that direction (their
    # own chains decide): the least drive any admissible pressure leaves, less what a wall
    # takes (`_face_slopes`)
    fc = _least_component(g_across, grad_across, gn, k_act, k_pass)
    fc *= open_pos if fc > 0.0 else open_neg
    fa = g_along - k_act * gn * grad_along
    if fa * fa + fc * fc <= hold:
        return FACE_HELD
    la = _least_component(g_along, grad_along, gn, k_act, k_pass)
    if la * la + fc * fc > hold:
        return FACE_FREE if u == 0.0 else FACE_MOVING
    return FACE_PUSH_POS if fa > 0.0 else FACE_PUSH_NEG


@njit(cache=True, error_model="numpy")
def _axis_frame(axis, gx, gy):
    """(dy, dx, g_along, g_across) for the faces normal to `axis` (0: y-faces, 1: x-faces):
    the step to the cell ahead and gravity along and across the face normal."""
    return (1, 0, gy, gx) if axis == 0 else (0, 1, gx, gy)


@njit(cache=True, error_model="numpy")
def _face_constants(pr, gn, cell, dts):
    """(h_min, k_act, k_pass, brake, cap, roll, inv) of the face update: the film height, the
    earth-pressure bounds, kinetic friction's speed loss per sub-step, the speed cap (a
    Courant number of 1: the scheme's stability bound, a guard), the rolling layer's share
    of its excess passed per sub-step (at most ROLL_CAP) and 1 / cell."""
    brake = pr[P_MU_K] * gn * dts
    return pr[P_FILM], pr[P_K_ACT], pr[P_K_PASS], brake, cell / dts, roll_share(pr, cell, dts), 1.0 / cell


@njit(cache=True, inline="always", error_model="numpy")
def roll_share(pr, cell, dts):
    """The share of its excess and of its rolling layer a rolling face passes in a sub-step of
    dts: v_r dts / cell, at most ROLL_CAP."""
    return min(pr[P_ROLL] * dts / cell, ROLL_CAP)


@njit(cache=True, error_model="numpy")
def _classify_faces(h, vel, inside, axis, gx, gy, gn, pr, inv, dts, code, excess, waiting, band, spans):
    """code[y, x] = the FACE_* state of every face of `axis` from the old field. A face at
    rest (or slow enough that friction alone stops it within the sub-step: stick-slip) is
    held if the active earth pressure leaves a drive within mu_s g_n; if only a higher
    pressure (up to k_pass) could hold it, it is held when the rice it pushes against can
    push back (`_resolve_support`).

    Parameters
    ----------
    h, vel, inside : in, the old field: (H, W) heights, (2, H, W) face velocities, pan cells.
    axis : in. gx, gy, gn : in, gravity along +x, +y and into the bottom (m/s^2).
    pr : in, the parameter row. inv : in, 1 / cell. dts : in, the sub-step (s).
    code : (H, W) out: the faces' states. excess : (H, W) out: their rolling excess (m), 0
    at walls and at faces empty or too fast to classify (the rolling layer's shares count it,
    `_out_excess`). waiting : (H, W) out: the faces left waiting (FACE_PUSH_*), in the order
    of the scan, as flat indices y W + x (exact in float64), the k-th at [k // W, k % W], for
    `_resolve_support`. band, spans : in, the rows to visit (flow_volume.rice_rows).

    Returns
    -------
    The number of faces left waiting.
    """
    y0, y1 = band
    H, W = h.shape
    dy, dx, g_along, g_across = _axis_frame(axis, gx, gy)
    cell = 1.0 / inv
    h_min, k_act, k_pass, brake = _face_constants(pr, gn, cell, dts)[:4]
    hold = (pr[P_MU_S] * gn) ** 2
    tan_r = pr[P_TAN_REPOSE]
    roll_depth = pr[P_ROLL_DEPTH]
    listed = waiting.reshape(H * W)  # the list, flat (a view)
    n = 0
    for y in range(y0, min(y1, H - dy)):
        for x in range(int(spans[y, LO]), min(int(spans[y, HI]), W - dx)):
            if not (inside[y, x] and inside[y + dy, x + dx]) or (h[y, x] <= h_min and h[y + dy, x + dx] <= h_min):
                code[y, x] = FACE_NONE
                excess[y, x] = 0.0
                continue
            u = vel[axis, y, x]
            if abs(u) > brake:
                code[y, x] = FACE_MOVING
                excess[y, x] = 0.0
                continue
            grad_along, grad_across, open_pos, open_neg = _face_slopes(h, inside, axis, y, x, inv)
            # the bottom carries the static bed's pressure: rice above the repose surface, up
            # to a rolling layer's depth and over rice (the cell it rolls onto holds at least
            # as much), rolls over the bed (`_update_faces`) instead
            q = _rolling_excess(g_along, g_across, grad_along, grad_across, gn, tan_r, cell, open_pos, open_neg)
            excess[y, x] = q
            if q != 0.0:
                depth = min(roll_depth, h[y + dy, x + dx] if q > 0.0 else h[y, x])
                grad_along += 2.0 * min(max(q, -depth), depth) * inv
            code[y, x] = c = _resting_state(g_along, g_across, grad_along, grad_across, gn, k_act, k_pass, hold, u,
                                            open_pos, open_neg)  # fmt: skip
            if c >= FACE_PUSH_POS:
                listed[n] = y * W + x
                n += 1
    return n


@njit(cache=True, error_model="numpy")
def _resolve_support(code, vel, h, inside, axis, h_min, waiting, n):
    """Turn each of the n faces `_classify_faces` left waiting (`waiting`, in the order of its
    scan) into FACE_BACKED or FACE_FREE: held when the rice it pushes can push back, i.e. the
    pushed cell holds rice and that cell's far face is a wall, held, or moving back. A face
    pushing towards + is decided after the faces ahead of it on its grid line (the list
    backwards: the scan reaches them later), one pushing towards - after those behind it, so
    a chain of resting rice against a wall holds as a whole, and a heap whose front slides
    away is released at once. A face's decision depends on its own line only, so the result
    is the recursion's, whatever the order of the lines. (A face waits for support only when
    gravity along it beats the active pressure, so every waiting face of a line pushes the way
    gravity does: two never push against each other.)

    The arrays are read here, not in a helper: numba keeps reference counts, a cost per face,
    on the arrays an inlined helper reads within its branches (`_out_excess` reads first)."""
    H, W = h.shape
    dy, dx = (1, 0) if axis == 0 else (0, 1)
    listed = waiting.reshape(H * W)  # the list, flat (a view: one division a face, not four)
    for sign in (1, -1):
        pushing = FACE_PUSH_POS if sign > 0 else FACE_PUSH_NEG
        for j in range(n):
            f = int(listed[n - 1 - j if sign > 0 else j])
            y = f // W
            x = f - y * W
            if code[y, x] != pushing:
                continue
            cy, cx = (y + dy, x + dx) if sign > 0 else (y, x)  # the pushed cell
            ny, nx = (y + dy, x + dx) if sign > 0 else (y - dy, x - dx)  # its far face
            backs = False
            if h[cy, cx] > h_min:
                off_grid = ny < 0 or nx < 0 or ny + dy >= H or nx + dx >= W
                if off_grid or not (inside[ny, nx] and inside[ny + dy, nx + dx]):
                    backs = True  # the grid's edge or a wall
                else:
                    c = code[ny, nx]
                    backs = c == FACE_HELD or c == FACE_BACKED or (c == FACE_MOVING and vel[axis, ny, nx] * sign < 0.0)
            code[y, x] = FACE_BACKED if backs else FACE_FREE


@njit(cache=True, inline="always", error_model="numpy")
def _upwind_weight(h0, h1, u, drive):
    """The pressure's share for a face between cells of heights h0 (behind) and h1 (ahead):
    its push per unit of the rice that the face moves, the upwind height h_up (h0 when the
    face moves or is driven towards +). The face's own rice is the mean height of its two
    cells, so the push is scaled by mean / h_up (capped at 1), which keeps the pressure's net
    push on a body zero (its forces are internal), as it is for a continuum."""
    h_up = h0 if (u > 0.0 or (u == 0.0 and drive > 0.0)) else h1
    return min(0.5 * (h0 + h1) / h_up, 1.0) if h_up > 0.0 else 1.0


@njit(cache=True, inline="always", error_model="numpy")
def _bore_speed(u, u_up, s, h_behind, h0, h1, cap):
    """The speed that carries a face's velocity u (towards s = +-1) along where it is slower than
    u_up, the face behind it (so u_up runs the same way; the cell behind that face holds
    h_behind, the face's own cells h0, h1): the flux through the cell between the two faces
    over the face's mean height. Where rice runs into slower rice or a wall, this conserves
    momentum across the jump, as a bore does; u itself there (the energy-head form, kept where
    the flow speeds up) carries the rice up the wall by its velocity head (Stelling & Duinmeijer
    2003, Int. J. Numer. Meth. Fluids 43: 1329-1354, for flow one way; MODEL.md s.2.1). Where a
    thick cell behind feeds thin ones it can pass |u_up| many times over (a thin front fed by a
    thicker flow), which the sub-step count does not bound: it is held to +-cap, a Courant
    number of 1, as `_braked` holds the faces, so the face does not overshoot the one behind
    it (past 1 it did: MODEL.md s.2.1 step 3)."""
    h_mid = h0 if s > 0 else h1
    return min(max((u * h_mid + u_up * h_behind) / (h0 + h1), -cap), cap)


@njit(cache=True, inline="always", error_model="numpy")
def _braked(nu, nv, brake, cap, h0, h1, h_min):
    """The normal velocity nu of a face between cells of heights h0 and h1 after kinetic
    friction's loss `brake` on its speed |(nu, nv)| (it stops the face, never reverses it),
    clipped to +-cap, 0 below REST_SPEED, and 0 when its upwind cell holds no more than
    h_min: rice moves only out of a cell that holds some."""
    speed = math.sqrt(nu * nu + nv * nv)
    if speed <= brake:
        return 0.0
    nu = min(max(nu * (1.0 - brake / speed), -cap), cap)
    if abs(nu) < REST_SPEED or (h0 if nu > 0.0 else h1) <= h_min:
        return 0.0
    return nu


@njit(cache=True, inline="always", error_model="numpy")
def _out_excess(ex_y, ex_x, y, x, film):
    """The rolling excess (m) leaving cell (y, x) across its four faces, summed over the faces
    whose |excess| exceeds `film` and points out of the cell: the rolling layer's shares are
    in proportion to it. A face classified at rest that slides instead (freed, or waiting and
    not held) counts too and passes nothing: its share joins the bed. ex_y, ex_x: the y- and
    x-faces' signed excess (`_classify_faces`). (The four reads come first and there is one
    return: numba then drops the arrays' reference counts as it inlines this into a loop.)"""
    plus_y, minus_y, plus_x, minus_x = ex_y[y, x], ex_y[y - 1, x], ex_x[y, x], ex_x[y, x - 1]
    s = 0.0
    if plus_y > film:
        s += plus_y
    if minus_y < -film:
        s -= minus_y
    if plus_x > film:
        s += plus_x
    if minus_x < -film:
        s -= minus_x
    return s


@njit(cache=True, error_model="numpy")
def _rolled(h, rolling, ex_y, ex_x, q, y, x, dy, dx, h_min, roll):
    """The rolling flux (m of height, signed) of a held face at (y, x) with excess q, |q| over
    h_min (the caller's test): 0 unless its donor (the cell q rolls out of) holds more than
    h_min, else roll x (q + the donor's rolling layer's share through this face, in proportion
    to its excess)."""
    cy, cx = (y, x) if q > 0.0 else (y + dy, x + dx)
    donor = h[cy, cx]
    if donor <= h_min:
        return 0.0
    layer = min(rolling[cy, cx], donor) * abs(q) / _out_excess(ex_y, ex_x, cy, cx, h_min)
    return (q + layer if q > 0.0 else q - layer) * roll


@njit(cache=True, error_model="numpy")
def _update_faces(
    h, vel, rolling, new, inside, axis, gx, gy, gn, pr, cell, dts, code, across_code, fluxes, ex_y, ex_x, band, spans
):
    """New velocities of the faces normal to `axis` (0: y, 1: x) into new[axis] from the old
    field and the faces' states `code`, and each face's rolling flux this sub-step (m, signed)
    into `fluxes`: a held or backed face passes its rolling excess and its donor's share of the
    rolling layer (`_rolled`), others none. True when any face of this axis moves or rolls.

    Parameters
    ----------
    h, vel, inside : in, the old field: (H, W) heights, (2, H, W) face velocities, pan cells.
    rolling : (H, W) in: the rolling layer (m). new : (2, H, W) out: new[axis]. axis : in.
    gx, gy, gn : in, gravity along +x, +y and into the bottom (m/s^2). pr : in, the parameter
    row. cell, dts : in, m and s. code, across_code : (H, W) in: this axis's FACE_* states and
    the other axis's (`_held_across`). fluxes : (H, W) out (it may be code itself). ex_y, ex_x
    : (H, W) in: the faces' excess (`_classify_faces`). band, spans : in, the rows (rice_rows).
    """
    y0, y1 = band
    h_min, k_act, k_pass, brake, cap, roll, inv = _face_constants(pr, gn, cell, dts)
    dy, dx, g_along, g_across = _axis_frame(axis, gx, gy)
    u_along, out = vel[axis], new[axis]
    excess, moving = (ex_y if axis == 0 else ex_x), False
    for y in range(y0, min(y1, h.shape[0] - dy)):
        for x in range(int(spans[y, LO]), min(int(spans[y, HI]), h.shape[1] - dx)):
            c = code[y, x]
            fluxes[y, x] = 0.0
            if c == FACE_NONE or c == FACE_HELD or c == FACE_BACKED:
                out[y, x] = 0.0
                q = excess[y, x]  # the rice above the repose surface rolls over the rice under it
                if c != FACE_NONE and abs(q) > h_min:  # (most held faces have none)
                    fluxes[y, x] = f = _rolled(h, rolling, ex_y, ex_x, q, y, x, dy, dx, h_min, roll)
                    moving |= f != 0.0
                continue
            u, v = u_along[y, x], _across_velocity(vel, axis, y, x)
            grad_along, grad_across, open_pos, open_neg = _face_slopes(h, inside, axis, y, x, inv)
            k = _earth_pressure(h, vel, inside, axis, u, grad_along, y, x, h_min, k_act, k_pass)
            h0, h1 = h[y, x], h[y + dy, x + dx]
            weight = _upwind_weight(h0, h1, u, g_along - k * gn * grad_along)
            fa, fc = _face_drive(g_along, g_across, grad_along * weight, grad_across, gn, k, k_act, k_pass)
            fc *= (open_pos if fc > 0.0 else open_neg) - _held_across(across_code, inside, h0, h1, h_min, axis, y, x,
                                                                      fc > 0.0)  # fmt: skip
            du_a = du_c = 0.0  # upwind advection by (u, v), only from faces that carry rice (empty ones bring none)
            adv = u  # the speed carrying u along: u itself, or at a bore the flux's (`_bore_speed`)
            if u != 0.0:
                s = 1 if u > 0.0 else -1
                h_behind = h[y - dy if s > 0 else y + 2 * dy, x - dx if s > 0 else x + 2 * dx]
                if h_behind > h_min:
                    u_up = u_along[y - s * dy, x - s * dx]
                    du_a = (u - u_up) * s
                    if du_a < 0.0:  # slower than the face behind it
                        adv = _bore_speed(u, u_up, s, h_behind, h0, h1, cap)
            if v != 0.0:
                s = 1 if v > 0.0 else -1
                ny, nx = (y, x - s) if axis == 0 else (y - s, x)
                if h[ny, nx] > h_min or h[ny + dy, nx + dx] > h_min:
                    du_c = (u - u_along[ny, nx]) * s
            nu = u + (fa - (adv * du_a + v * du_c) * inv) * dts
            out[y, x] = nu = _braked(nu, v + fc * dts, brake, cap, h0, h1, h_min)
            moving |= nu != 0.0
    return moving


@njit(cache=True, inline="always", error_model="numpy")
def _earth_pressure(h, vel, inside, axis, u, grad_along, y, x, h_min, k_act, k_pass):
    """k at a moving face of `axis` at (y, x) (velocity u, grad h along it grad_along), from the
    old field: k_act where its two cells spread (div u >= 0), k_pass where they converge, and
    k_pass where it moves up the surface into rice that its own grid line backs: the cell it
    moves into holds rice and that cell's far face is a wall, or has rice beyond it and is at
    rest or moving back (after `_resolve_support`'s test, but on the old velocities rather than
    the faces' states: a far face just freed counts, a held one with no rice beyond does not).
    That rice does not make way, so it pushes back with up to the passive pressure, whatever
    leaves it across: the two cells' divergence cancels the face's own velocity and counts the
    outflow across from the cell ahead, so on a diagonal, where every cell has two downhill
    faces, a face sliding into a held bed read as spreading and slid on at k_act (MODEL.md
    s.2.1). (The reads come first and there is one return, as in `_held_across`.)"""
    dy, dx = (1, 0) if axis == 0 else (0, 1)
    s = 1 if u > 0.0 else -1
    cy, cx = (y + dy, x + dx) if s > 0 else (y, x)  # the cell it moves into
    fy, fx = (y + dy, x + dx) if s > 0 else (y - dy, x - dx)  # that cell's far face
    ey, ex = cy + s * dy, cx + s * dx  # the cell beyond it
    h_c, h_e, in_e, u_f = h[cy, cx], h[ey, ex], inside[ey, ex], vel[axis, fy, fx]
    div = _divergence(vel, y, x) + _divergence(vel, y + dy, x + dx)
    backed = grad_along * u > 0.0 and h_c > h_min and (not in_e or (h_e > h_min and u_f * s <= 0.0))
    return k_act if div >= 0.0 and not backed else k_pass


@njit(cache=True, error_model="numpy")
def _divergence(vel, y, x):
    """Cell (y, x)'s outflow velocity sum (div u x cell) from its four faces."""
    return vel[1, y, x] - vel[1, y, x - 1] + vel[0, y, x] - vel[0, y - 1, x]
