"""Tilt-driven transport (MODEL.md s.2): pan pose, the body's bulk velocity, and its shift.

The whole body is one object with one bulk velocity per pan: gravity along the bottom minus
Coulomb friction, damped. Because every cell moves with the same velocity, the height field
is moved by whole cells: a sub-cell offset accumulates the body's displacement / cell (its
law solved over the step) and each time it passes half a cell the field shifts one cell.
That is exact (no numerical diffusion, the pile keeps its shape as "one object") and
conserves volume to the last bit. Rice whose target cell is outside the pan stays in its cell
against the wall; the share of the volume so blocked is taken off the velocity along that
axis (an inelastic stop at the wall).
Moving rice piles onto stopped rice only until the target's surface stands BACK_SLOPE x
tan(repose) below its source's in world elevation, and never above the wall height in a wall
cell: a pile slid against the low wall rests with a level or slightly backward-sloping surface
(at least what a liquid would keep), not rising towards the wall at the angle of repose and
not pushed over it. A body that a whole shift could not move is jammed: the wall takes the
drive's component into it (`jam`, per axis) until the drive turns away, so a jammed body
stays stopped instead of restarting every step.
A shift in which less than JAM_SHARE's complement (1%) of the body moves over bare bottom
jams it too: the rest is blocked or piles onto stopped rice, so it is the pile that the wall
holds, not a body sliding on the pan.

Pan frame: x along columns (roll tilts it), y along rows (pitch tilts it); positive pitch
lowers the +y rim, so gravity along the bottom is (g sin(roll) cos(pitch), g sin(pitch)) and
the normal component is g cos(pitch) cos(roll).
"""

from __future__ import annotations

import math

from numba import njit

from .frame import frame_terms, horizontal_distance
from .params import P_DAMP, P_DT, P_G, P_MAX_RATE, P_MAX_TILT, P_MU_K, P_MU_S, P_REST, P_TAN_REPOSE, P_WALL
from .spill import is_wall_cell

# Moving rice stops on stopped rice where its surface would fall towards the target by less
# than BACK_SLOPE x tan(repose) (tuned). Each cell is filled to its source's level before the
# source drops, which leaves the pile's surface rising towards the wall by 10-20% of the
# repose slope; this margin takes that back, so a pile ends about level. It stays below
# every preset's static friction (tan of its friction angle), so a layer that friction
# cannot hold still slides.
BACK_SLOPE = 0.25
# A shift in which all but less than 1 - JAM_SHARE of the body is blocked or piles onto
# stopped rice jams it (tuned). Without it, a body whose last 1% could still spread over the
# pile kept its velocity at that 1%, gravity sped it up again each step, and the trickle fed
# the wall cells, from which the collapse spilled 0.2-0.8% of V0 per s after 5 s of a hold
# (tests/test_sim_hold.py). Counting the rice that piles onto stopped rice as held (since
# 2026-12-25; before, only the blocked share counted): a body just past its friction angle
# that still piled 2-7% of itself per shift onto its pile kept creeping into it (0.06-0.1
# m/s), and the collapse passed the pile's top over the rim: 0.9 V_fluid pours of fried rice
# spilled 1.03-1.60% of V0 at 20-35 deg, now at most 0.08%.
JAM_SHARE = 0.99


@njit(cache=True)
def gravity_in_pan_frame(pitch, roll, g):
    """(gx, gy, gn): gravity along +x, along +y, and into the bottom, in m/s^2."""
    gx = g * math.sin(roll) * math.cos(pitch)
    gy = g * math.sin(pitch)
    gn = g * math.cos(pitch) * math.cos(roll)
    return gx, gy, gn


@njit(cache=True)
def update_pose(pose, rate, command, pr):
    """Clip the commanded rates (rad/s) to the max rate, integrate, clamp to the max tilt.

    `rate` receives the rate actually achieved (zero against the tilt limit). Returns True
    when the pose changed.
    """
    dt = pr[P_DT]
    max_rate = pr[P_MAX_RATE]
    max_tilt = pr[P_MAX_TILT]
    changed = False
    for k in range(2):
        c = min(max(command[k], -max_rate), max_rate)
        new = min(max(pose[k] + c * dt, -max_tilt), max_tilt)
        rate[k] = (new - pose[k]) / dt
        if new != pose[k]:
            changed = True
        pose[k] = new
    return changed


@njit(cache=True)
def _jammed_drive(drive, vel, jam, axis):
    """The drive along `axis` left after a jamming wall takes its part (and the velocity's)
    into it; a drive turned away from the wall ends the jam."""
    if jam[axis] != 0.0:
        if drive * jam[axis] > 0.0:
            vel[axis] = 0.0
            return 0.0
        jam[axis] = 0.0
    return drive


@njit(cache=True)
def damped_integrals(c, t):
    """(e1, e2): the velocity and the displacement at time t (s) of a body under the linear
    damping c (1/s), e1 from a unit velocity and e2 from rest under a unit acceleration:
    e1 = (1 - exp(-c t)) / c, e2 = (t - e1) / c (t and t^2 / 2 at c = 0). Below c t = 0.1
    their series (to the 10th term, 1e-17 off), where the closed forms cancel."""
    x = c * t
    if x >= 0.1:
        e1 = -math.expm1(-x) / c
        return e1, (t - e1) / c
    e1 = e2 = 0.0
    term = 1.0  # (-x)^k / (k + 1)!
    for k in range(10):
        e1 += term
        e2 += term / (k + 2)
        term *= -x / (k + 2)
    return e1 * t, e2 * t * t


@njit(cache=True)
def update_bulk_velocity(vel, pose, pr, jam):
    """Gravity minus Coulomb friction minus damping; static below the friction angle.

    Over the step the body follows dv/dt = a - c v exactly, with c the damping and a gravity
    along the bottom less kinetic friction, taken along the velocity at the step's start (or
    along the drive, from rest): exact while the motion keeps its direction (coasting,
    sliding down a fixed tilt). Returns the displacement over the step, (d_y, d_x) in m: the
    offset advances by it, not by the end velocity times dt (which coasted v0 dt / 2 short of
    each stop). Friction stops the body within the step where the velocity would turn square
    to its start; the displacement is then the one to that time.

    Parameters
    ----------
    vel : (2,) in/out: (v_y, v_x) in m/s, the order of pose (pitch, roll) and of the array axes.
    pose : (2,) in, rad. pr : in, the parameter row.
    jam : (2,) in/out: (y, x), +-1 where the body is jammed against a wall in that direction
        (0: free); the drive's component into a jamming wall is taken by the wall (and the
        velocity's, before the step), and the jam ends when the drive turns away from it.
    """
    dt = pr[P_DT]
    c = pr[P_DAMP]
    gx, gy, gn = gravity_in_pan_frame(pose[0], pose[1], pr[P_G])
    gy = _jammed_drive(gy, vel, jam, 0)
    gx = _jammed_drive(gx, vel, jam, 1)
    vy = vel[0]
    vx = vel[1]
    speed = math.sqrt(vy**2 + vx**2)
    resting = speed <= pr[P_REST]  # (rest_speed 0: a body at rest is at rest)
    if resting:
        drive = math.sqrt(gx**2 + gy**2)
        if drive <= pr[P_MU_S] * gn:
            vel[0] = 0.0
            vel[1] = 0.0
            return 0.0, 0.0
        slide = 1.0 - pr[P_MU_K] * gn / drive
        ay = gy * slide
        ax = gx * slide
    else:
        friction = pr[P_MU_K] * gn / speed
        ay = gy - friction * vy
        ax = gx - friction * vx
    e1, e2 = damped_integrals(c, dt)
    ny = vy * (1.0 - c * e1) + ay * e1  # (1 - c e1 = exp(-c dt))
    nx = vx * (1.0 - c * e1) + ax * e1
    if not resting and ny * vy + nx * vx <= 0.0:
        # friction stops the body within the step (a.v < 0 here): v(t).v(0) = 0 at
        # t = ln(1 + c |v| / |a_par|) / c, |v| / |a_par| at c = 0
        r = speed / -((ay * vy + ax * vx) / speed)
        y = c * r
        t = min(r * (math.log1p(y) / y if y > 0.0 else 1.0), dt)
        e1, e2 = damped_integrals(c, t)
        ny = nx = 0.0
    vel[0] = ny
    vel[1] = nx
    return vy * e1 + ay * e2, vx * e1 + ax * e2


@njit(cache=True)
def shift_field(h, tracer, inside, dy, dx, climb_limit, cn, b, wall_height):
    """Move the rice one cell by (dy, dx) (one of them +-1), in place; return (the blocked
    share, the free share) of the body's volume.

    Cells are taken from the downstream end, so a target's own rice has moved on (or stayed)
    before rice arrives there. Rice stays where it is when its target is outside the pan, and
    in part when the target holds stopped rice: it may pile onto it only until the target's
    surface stands `climb_limit` above the source's (transport_step passes -BACK_SLOPE x
    tan(repose) x the cells' horizontal distance: slightly below it), and never above
    `wall_height` in a wall cell (the wall stops the body; rice leaves over it only when the
    collapse moves it there, s.6; the pan's ring of outside cells keeps the test in bounds).
    So a body that slides into a wall jams cell by cell into a pile whose surface is about
    level. Onto bare bottom inland it all moves (a body sliding along a gently tilted axis
    leaves nothing behind). The free share moved into cells holding no rice (bare bottom, or
    rice that moved on). `b` is the bottom's elevation. tracer: its field, moved along, or
    None (not carried: numba compiles it without the tracer's work).
    """
    H, W = h.shape
    total = blocked = free = 0.0
    n_lines = W if dy != 0 else H
    n_along = H if dy != 0 else W
    step = dy + dx
    for line in range(n_lines):
        for k in range(n_along):
            i = n_along - 1 - k if step > 0 else k
            y, x = (i, line) if dy != 0 else (line, i)
            v = h[y, x]
            if v <= 0.0:
                if v < 0.0 or (tracer is not None and tracer[y, x] != 0.0):
                    h[y, x] = 0.0
                    if tracer is not None:
                        tracer[y, x] = 0.0
                continue
            total += v
            ty, tx = y + dy, x + dx
            accepted = 0.0
            if 0 <= ty < H and 0 <= tx < W and inside[ty, tx]:
                wall = is_wall_cell(inside, ty, tx)
                room = (cn * v + b[y, x] + climb_limit - cn * h[ty, tx] - b[ty, tx]) / cn
                if wall:
                    room = min(room, wall_height - h[ty, tx])
                elif h[ty, tx] <= 0.0:
                    room = v  # bare bottom inland: the margin is for piling onto stopped rice
                accepted = min(v, max(room, 0.0))
            if accepted > 0.0:
                free += accepted if h[ty, tx] <= 0.0 else 0.0
                h[ty, tx] += accepted
                if tracer is not None:
                    tracer[ty, tx] += tracer[y, x] * (accepted / v)
            stay = v - accepted  # (0.0 exactly when it all moved, and so is the tracer's share)
            h[y, x] = stay
            blocked += stay
            if tracer is not None:
                tracer[y, x] = tracer[y, x] * (1.0 - accepted / v)
    if total <= 0.0:
        return 0.0, 0.0
    return blocked / total, free / total


@njit(cache=True)
def transport_step(h, tracer, inside, vel, offset, pose, pr, cell, xs, ys, bottom, jam):
    """Bulk velocity update and whole-cell shifts. Returns True when the field moved.

    A step may move the body several cells (a coarse sim_dt, or a fast slide): the shifts
    are taken one cell at a time, always along the axis with the larger pending offset, so a
    diagonal slide runs as a staircase and meets a wall the way it would in finer steps. A
    shift in which under 1 - JAM_SHARE of the body moves over bare bottom (the rest blocked,
    or piling onto stopped rice) jams the body along its axis (`update_bulk_velocity`).

    Parameters
    ----------
    h, tracer : (H, W) in/out: heights (m) and tracer (or None). inside : (H, W) bool, in.
    vel, offset, jam : (2,) in/out: the body's velocity (m/s), sub-cell offset (cells) and jam.
    pose : (2,) in, rad. pr : in, the parameter row. cell : in, m. xs, ys : (W,), (H,) in:
    cell centres, m. bottom : (H, W) scratch.
    """
    d_y, d_x = update_bulk_velocity(vel, pose, pr, jam)
    moved = False
    cn, bx, by = frame_terms(pose[0], pose[1])
    climb_y = -BACK_SLOPE * pr[P_TAN_REPOSE] * horizontal_distance(cell, 0.0, bx, by)
    climb_x = -BACK_SLOPE * pr[P_TAN_REPOSE] * horizontal_distance(0.0, cell, bx, by)
    prepared = False
    # vel and offset are (y, x): axis 0 shifts rows, axis 1 columns
    offset[0] += d_y / cell
    offset[1] += d_x / cell
    while True:
        axis = 0 if abs(offset[0]) >= abs(offset[1]) else 1
        if abs(offset[axis]) < 0.5:
            break
        step = 1 if offset[axis] > 0.0 else -1
        if not prepared:
            for y in range(h.shape[0]):
                for x in range(h.shape[1]):
                    bottom[y, x] = bx * xs[x] + by * ys[y]
            prepared = True
        offset[axis] -= step
        if axis == 0:
            blocked, free = shift_field(h, tracer, inside, step, 0, climb_y, cn, bottom, pr[P_WALL])
        else:
            blocked, free = shift_field(h, tracer, inside, 0, step, climb_x, cn, bottom, pr[P_WALL])
        if blocked < 1.0:
            moved = True
        vel[axis] *= 1.0 - blocked
        if blocked > 0.0 and free < 1.0 - JAM_SHARE:
            offset[axis] = 0.0
            jam[axis] = float(step)
    return moved
