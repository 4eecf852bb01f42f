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
on the bottom. The layer is a field (`flow[FS_ROLLING]`, each cell's rolling rice): it rolls
down at the material's rolling speed (`Material.rolling_speed`), taking up the excess at
each face it crosses and laid down where the surface is at or below repose, and the bottom
under it carries only
the static bed's pressure (the excess, up to the rolling layer's depth `flow_roll_depth`, is
left out of the rest test). So rice poured slowly onto a heap runs down its flanks and stops
at the angle of repose instead of setting the whole heap sliding on the steel, and a slope
steeper than repose sheds its excess in about its length over the rolling speed.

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
   velocity vector (semi-implicitly: friction stops a face, never reverses it), the push
   across it taken at the least admissible pressure (as at rest: the face's own k is set by
   its motion along), less what a wall, rice held by the rice it pushes against, or a cell's
   film (which never moves) takes;
2. a face at rest whose surface stands above repose passes its excess and its donor's share
   of the rolling layer; the layer keeps the rest where it rolls on, and joins the bed where
   it does not;
3. volume moves across each face as velocity x the upwind height x dt / cell, plus the
   rolling flux (which joins the rolling layer where it arrives), with every cell's outflow
   limited to what it holds: nothing created or lost,
   no negative height. Rice above the wall top at a wall cell is set aside as each sub-step
   ends (it is going over the rim) and put back at the step's end for the spill to count, so
   the spill does not depend on the step's length.
The faces (steps 1-2) are in flow_faces.py, the volume's move (step 3) in flow_volume.py;
the kernels of all three files compile with NumPy's error model (flow_faces.py says why).
Sub-steps keep the Courant number (s + v_roll + g dts) dts / cell under `flow_cfl`, s being the
field's largest signal speed |u| + sqrt(k_pass g_n h) over the cells (`flow_speed`), g_n the
largest in the time left (`_largest_gn`), counted again after every sub-step from the field as
it is then (`substeps_left`)."""

from __future__ import annotations

import math

from numba import njit

from .flow_faces import (  # noqa: F401 (the face states, re-exported for tests/test_reference_flow.py)
    FACE_BACKED,
    FACE_FREE,
    FACE_HELD,
    FACE_MOVING,
    FACE_NONE,
    FACE_PUSH_NEG,
    FACE_PUSH_POS,
    REST_SPEED,
    ROLL_CAP,
    _classify_faces,
    _out_excess,
    _resolve_support,
    _update_faces,
    roll_share,
)
from .flow_volume import HI, LO, _held_to, _move_volume, _put_back_over, rice_rows
from .packed import FLOW_STATE, FLOW_WORK, FLUX_GRIDS, OVER_GRIDS
from .params import P_CFL, P_DT, P_FILM, P_G, P_K_PASS, P_MAX_SUBSTEPS, P_MIN_H, P_ROLL, P_WALL
from .transport import gravity_in_pan_frame

# The state's and the work grids' places (packed.FLOW_STATE, FLOW_WORK, FLUX_GRIDS, OVER_GRIDS).
FS_VEL, FS_ROLLING = FLOW_STATE.vel, FLOW_STATE.rolling
FW_NEW_VEL, FW_FLUX, FW_OUT_SUM, FW_OVER = FLOW_WORK.new_vel, FLOW_WORK.flux, FLOW_WORK.out_sum, FLOW_WORK.over
FW_WAITING, FW_SPANS, FW_MARKS = FLOW_WORK.waiting, FLOW_WORK.spans, FLOW_WORK.marks
FLUX_VOLUME, FLUX_TRACER, NUM_FLUX_GRIDS = FLUX_GRIDS.volume, FLUX_GRIDS.tracer, FLUX_GRIDS.size
NUM_OVER_GRIDS = OVER_GRIDS.size


@njit(cache=True, inline="always", error_model="numpy")
def _cell_speed(h, vel, y, x, wave, film):
    """Cell (y, x)'s signal speed: the fastest of its two y-faces and of its two x-faces, summed
    (a bound on its rice's speed), plus its pressure wave's, wave sqrt(h) (none within `film`,
    which never moves). (A cell in the grid's first row or column reads its own face twice for
    the missing one: branches inside the max cost 15x here.)"""
    ym, xm = max(y - 1, 0), max(x - 1, 0)
    u = max(abs(vel[0, y, x]), abs(vel[0, ym, x])) + max(abs(vel[1, y, x]), abs(vel[1, y, xm]))
    hy = h[y, x]
    return u + wave * math.sqrt(hy) if hy > film else u


@njit(cache=True, error_model="numpy")
def flow_speed(h, vel, wave, film):
    """(speed, h_max, total) over the grid: the largest signal speed (`_cell_speed`, with wave =
    sqrt(k_pass g_n)), the largest height and the height-sum (the flow conserves it, so it is
    the same after the step)."""
    H, W = h.shape
    speed = 0.0
    h_max = 0.0
    total = 0.0
    for y in range(H):
        for x in range(W):
            total += h[y, x]
            h_max = max(h_max, h[y, x])
            speed = max(speed, _cell_speed(h, vel, y, x, wave, film))
    return speed, h_max, total


@njit(cache=True, error_model="numpy")
def rows_speed(h, vel, wave, film, band, spans):
    """`flow_speed`'s speed over the rows the sub-steps visit (`rice_rows`): the grid's, since a
    cell beyond holds at most `film` and its faces are at rest (a moving face marks the cells
    on both sides)."""
    y0, y1 = band
    speed = 0.0
    for y in range(y0, y1):
        for x in range(int(spans[y, LO]), int(spans[y, HI])):
            speed = max(speed, _cell_speed(h, vel, y, x, wave, film))
    return speed


@njit(cache=True, error_model="numpy")
def substeps_left(speed, pr, cell, left, most):
    """The sub-steps, at least 1 and at most `most`, that split the `left` seconds of the step
    so that each keeps the Courant number (speed + v_roll + g dts) dts / cell under P_CFL, and
    the rolling share v_roll dts / cell within ROLL_CAP (`roll_share`'s guard),
    speed being the field's largest signal speed as it is now (`flow_speed`; the step counts
    again after every sub-step): g dts is what gravity can add to |u| within one (faces that
    speed up further are held to a Courant number of 1 by `_update_faces`)."""
    limit = pr[P_CFL] * cell
    speed += pr[P_ROLL]
    n = max(int(math.ceil(speed * left / limit)), 1)
    n = int(math.ceil((speed + pr[P_G] * left / n) * left / limit))  # g dts with the first count's dts
    # and the rolling layer's share v_roll dts / cell within ROLL_CAP (its guard then never binds)
    n = max(n, int(math.ceil(pr[P_ROLL] * left / (ROLL_CAP * cell))))
    return min(max(n, 1), most)


@njit(cache=True, error_model="numpy")
def _finish_faces(h, vel, rolling, new, code_y, y_fluxes, ex_y, ex_x, roll, film, band, spans):
    """The sub-step's faces done, in one sweep of the rows: the new velocities into vel, the
    y-faces' rolling fluxes (left in `y_fluxes` while the x-faces read code_y) into code_y, and
    the rolling layer after it has passed its shares on (`_update_faces`): a cell that rolls on
    (rolling excess over `film` leaves it, `_out_excess`) keeps 1 - roll of it; in any other
    the rolling rice joins the bed (BCRE's capture of rolling grains where the slope is at or
    below repose, taken at once). (The last row's y-faces and the last column's x-faces are
    walls: never written.)"""
    y0, y1 = band
    H, W = h.shape
    for y in range(y0, y1):
        for x in range(int(spans[y, LO]), int(spans[y, HI])):
            if y < H - 1:
                code_y[y, x] = y_fluxes[y, x]
                vel[0, y, x] = new[0, y, x]
            if x < W - 1:
                vel[1, y, x] = new[1, y, x]
            if rolling[y, x] != 0.0:
                if h[y, x] > film and _out_excess(ex_y, ex_x, y, x, film) > 0.0:
                    rolling[y, x] *= 1.0 - roll
                else:
                    rolling[y, x] = 0.0


@njit(cache=True, error_model="numpy")
def _face_substep(h, vel, rolling, new, flux, waiting, inside, gx, gy, gn, pr, cell, dts, band, spans):
    """Steps 1-2 of a sub-step: classify every face, resolve the waiting ones, and set the new
    face velocities (into vel) and rolling fluxes (into flux's volume grids); then the rolling
    layer that went on keeps its rest (`_finish_faces`). Returns True when any face moves or rolls.

    Parameters
    ----------
    h : (H, W) in. vel : (2, H, W) in/out. rolling : (H, W) in/out: the rolling layer (m).
    new : (2, H, W) scratch. flux : (4, H, W) out (FLUX_GRIDS). waiting : (H, W) scratch
    (the waiting faces' list). inside : (H, W) bool, in. gx, gy, gn : in, gravity at the
    sub-step's pose (m/s^2). pr : in, the parameter row. cell, dts : in, m and s. band, spans :
    in, the rows to visit (flow_volume.rice_rows).
    """
    inv = 1.0 / cell
    for axis in range(2):
        n = _classify_faces(h, vel, inside, axis, gx, gy, gn, pr, inv, dts, flux[FLUX_VOLUME + axis],
                            flux[FLUX_TRACER + axis], waiting, band, spans)  # fmt: skip
        if n:
            _resolve_support(flux[FLUX_VOLUME + axis], vel, h, inside, axis, pr[P_FILM], waiting, n)
    ex_y, ex_x = flux[FLUX_TRACER], flux[FLUX_TRACER + 1]  # the faces' rolling excess, from the classification
    code_y, code_x = flux[FLUX_VOLUME], flux[FLUX_VOLUME + 1]
    # each axis reads the other's states (`_held_across`): the y-faces' rolling fluxes go to
    # `waiting` (its list is read) until the x-faces are done with code_y
    moving_y = _update_faces(h, vel, rolling, new, inside, 0, gx, gy, gn, pr, cell, dts, code_y, code_x, waiting, ex_y,
                             ex_x, band, spans)  # fmt: skip
    moving_x = _update_faces(h, vel, rolling, new, inside, 1, gx, gy, gn, pr, cell, dts, code_x, code_y, code_x, ex_y,
                             ex_x, band, spans)  # fmt: skip
    _finish_faces(h, vel, rolling, new, code_y, waiting, ex_y, ex_x, roll_share(pr, cell, dts), pr[P_FILM], band, spans)
    return moving_y or moving_x


@njit(cache=True, error_model="numpy")
def hold_rolling(h, rolling, film):
    """Every cell's rolling layer within its rice (`_held_to`): what the other stages of a step
    (the spill, a collapse, a launch) took from a cell may have been rolling (step.step_pan
    calls it after them, and flow_step first, for heights edited between steps)."""
    H, W = h.shape
    for y in range(H):
        for x in range(W):
            if rolling[y, x] != 0.0:
                rolling[y, x] = _held_to(rolling[y, x], h[y, x], film)


@njit(cache=True, inline="always", error_model="numpy")
def _gravity_before(pose, rate, back, pr):
    """Gravity (gx, gy, gn) in the pan frame `back` seconds before the step's end, where the
    pose (pitch, roll) is `pose`, reached at `rate`."""
    return gravity_in_pan_frame(pose[0] - rate[0] * back, pose[1] - rate[1] * back, pr[P_G])


@njit(cache=True, inline="always", error_model="numpy")
def _largest_gn(pose, rate, left, pr):
    """The largest g_n over the step's last `left` seconds (the pose is `pose` at the step's end,
    reached at `rate`): g cos(pitch) cos(roll) with each angle at its least |value| in that time
    (0 where it changes sign). The wave speed sqrt(k_pass g_n h) of a count of the sub-steps
    left must hold for all of them; a pan levelling raises g_n as it goes."""
    p0, r0 = pose[0] - rate[0] * left, pose[1] - rate[1] * left
    p = 0.0 if p0 * pose[0] <= 0.0 else min(abs(p0), abs(pose[0]))
    r = 0.0 if r0 * pose[1] <= 0.0 else min(abs(r0), abs(pose[1]))
    return pr[P_G] * math.cos(p) * math.cos(r)


@njit(cache=True, error_model="numpy")
def flow_step(h, tracer, flow, inside, pose, rate, pr, cell, mean_vel, scratch):
    """One step of P_DT of the flow, in place: sub-steps of `_face_substep` and `_move_volume`,
    counted again after each from the field as it is then (`substeps_left`). Each feels gravity
    at its own mid-time pose, so a coarse step tilts as smoothly as fine ones.

    Parameters
    ----------
    h : (H, W) in/out: heights normal to the bottom, m. tracer : (H, W) or None, in/out:
    moved with the volume. flow : (FLOW_STATE.size, H, W) in/out: the face velocities, m/s
    (module docstring), and the rolling layer, m (packed.FLOW_STATE).
    inside : (H, W) bool, in. pose : (2,) in: pitch, roll (rad) at the end of the step,
    reached at `rate` : (2,) in, rad/s. pr : in, the packed parameter row (params.py).
    cell : in, m. mean_vel : (2,) out: the rice's mean velocity (v_y, v_x) over the step, m/s.
    scratch : (FLOW_WORK.size, H, W) float64 scratch (packed.FLOW_WORK).

    Returns True when any rice moved, any face still moves or the pose changed during the
    step (False: the pan is at rest, and stays so until its pose or field changes)."""
    vel, rolling = flow[FS_VEL : FS_VEL + 2], flow[FS_ROLLING]
    film = pr[P_FILM]
    speed, h_max, total = flow_speed(h, vel, math.sqrt(pr[P_K_PASS] * _largest_gn(pose, rate, pr[P_DT], pr)), film)
    mean_vel[:] = 0.0
    if h_max <= pr[P_MIN_H]:
        flow[:] = 0.0
        return False
    hold_rolling(h, rolling, film)
    new, flux = scratch[FW_NEW_VEL : FW_NEW_VEL + 2], scratch[FW_FLUX : FW_FLUX + NUM_FLUX_GRIDS]
    out_sum, waiting, spans, marks = scratch[FW_OUT_SUM], scratch[FW_WAITING], scratch[FW_SPANS], scratch[FW_MARKS]
    over = scratch[FW_OVER : FW_OVER + NUM_OVER_GRIDS]
    cut = moving = False
    moved_y = moved_x = 0.0
    band = rice_rows(h, vel, film, spans, marks)
    still = rate[0] == 0.0 and rate[1] == 0.0
    left, sub = pr[P_DT], 0  # the step's time not yet run, the sub-steps run
    while left > 0.0:
        n = substeps_left(speed, pr, cell, left, int(pr[P_MAX_SUBSTEPS]) - sub)
        dts = left / n
        gx, gy, gn = _gravity_before(pose, rate, left - 0.5 * dts, pr)  # at the sub-step's middle
        left = left - dts if n > 1 else 0.0
        sub += 1
        faces_move = _face_substep(h, vel, rolling, new, flux, waiting, inside, gx, gy, gn, pr, cell, dts, band, spans)
        if not faces_move and still:
            break  # at rest under a fixed pose: every later sub-step is the same
        if faces_move:  # (else every face is at rest, and a later sub-step's pose may free it)
            moving = True
            my, mx, band, cut = _move_volume(h, tracer, vel, rolling, flux, out_sum, over, inside, pr[P_WALL], cut,
                                             dts, cell, film, band, spans, marks)  # fmt: skip
            moved_y += my
            moved_x += mx
        if left > 0.0:  # the next count, from the field now and the largest g_n still to come
            speed = rows_speed(h, vel, math.sqrt(pr[P_K_PASS] * _largest_gn(pose, rate, left, pr)), film, band, spans)
    if cut:  # back above the wall top, where the step's spill takes it
        _put_back_over(h, tracer, over)
    if not moving:
        rolling[:] = 0.0  # nothing rolled: a pan at rest has no rolling layer
    if moving and total > 0.0:
        mean_vel[0], mean_vel[1] = moved_y * cell / (total * pr[P_DT]), moved_x * cell / (total * pr[P_DT])
    # a pan that tilted in this step is not at rest yet: its last sub-step felt a pose short of
    # the end pose, where the rice may slide
    return moving or not still
