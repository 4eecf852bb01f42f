"""The observation: its named layouts (the state vector OBS_STATE, the task's observed row, the
read-out's constants and volume rows) and the compiled kernels that write the grid and the state.

The state's entries, each clipped to [-1, 1] (PanEnv's docstring says what each means):
pose (pitch, roll) / max tilt; rate / max tilt rate; velocity / 1.4 m/s; goal (2, per task);
airborne fraction; time (-1 at reset, 1 at the last step); spilled fraction; spilled over the
task's spill budget; landed fraction; plate fraction; progress; success. Entries are only
ever appended. The readers (the envs, the scripted controllers, teleop) use the slices below,
so no code indexes it by number.
"""

from __future__ import annotations

from numba import njit

from .sim.layout import Layout
from .sim.simulator import C_POSE, C_RATE, C_VEL, VOLUME_KEYS

# The task's extras: written by its score at every read-out, observed as the state's tail.
TASK_EXTRAS = Layout("task extras", spilled=1, spill_budget=1, landed=1, plate=1, progress=1, success=1)
OBS_STATE = Layout(
    "obs state",
    pose=2,
    rate=2,
    velocity=2,
    goal=2,
    airborne=1,
    time=1,
    **{field: TASK_EXTRAS.width(field) for field in TASK_EXTRAS.fields},
)
STATE_SIZE = OBS_STATE.size  # 16
OBS_POSE = OBS_STATE.slice("pose")
OBS_RATE = OBS_STATE.slice("rate")
OBS_VEL = OBS_STATE.slice("velocity")
OBS_GOAL = OBS_STATE.slice("goal")
OBS_AIRBORNE = OBS_STATE.airborne
OBS_TIME = OBS_STATE.time
OBS_SPILLED = OBS_STATE.spilled
OBS_SPILL_BUDGET = OBS_STATE.spill_budget
OBS_LANDED = OBS_STATE.landed
OBS_PLATE = OBS_STATE.plate
OBS_PROGRESS = OBS_STATE.progress
OBS_SUCCESS = OBS_STATE.success
OBS_EXTRAS = slice(OBS_STATE.spilled, OBS_STATE.size)  # the task's extras (Task.extras), in order

# What the state carries of the task, one row per env (Task.observed): the goal, then the extras.
TASK_OBSERVED = Layout("task observed", goal=2, extras=TASK_EXTRAS.size)
OBSERVED_GOAL = TASK_OBSERVED.goal
OBSERVED_EXTRAS = TASK_OBSERVED.extras
NUM_EXTRAS = TASK_EXTRAS.size

# The observation grid's channels (3, H, W).
OBS_GRID = Layout("obs grid", heights=1, airborne=1, goal=1)
G_HEIGHTS, G_AIRBORNE, G_GOAL = OBS_GRID.heights, OBS_GRID.airborne, OBS_GRID.goal

# The read-out's constants (PanCore's obs_consts): one array instead of six arguments per call.
OBS_CONSTS = Layout("obs consts", inv_wall=1, grid_max=1, episode_steps=1, inv_tilt=1, inv_rate=1, inv_speed=1)
K_INV_WALL, K_GRID_MAX, K_EPISODE_STEPS = OBS_CONSTS.inv_wall, OBS_CONSTS.grid_max, OBS_CONSTS.episode_steps
K_INV_TILT, K_INV_RATE, K_INV_SPEED = OBS_CONSTS.inv_tilt, OBS_CONSTS.inv_rate, OBS_CONSTS.inv_speed

# The volume table's rows (the simulator's VOLUME_KEYS, in its order), read by the state and the scores.
VOLUME_ROWS = Layout("volume table", **dict.fromkeys(VOLUME_KEYS, 1))
V_PAN, V_AIRBORNE, V_SPILLED, V_PLATE = VOLUME_ROWS.pan, VOLUME_ROWS.airborne, VOLUME_ROWS.spilled, VOLUME_ROWS.plate
V_INITIAL, V_LANDED = VOLUME_ROWS.initial, VOLUME_ROWS.landed

_S_POSE, _S_RATE, _S_VEL, _S_GOAL = OBS_STATE.pose, OBS_STATE.rate, OBS_STATE.velocity, OBS_STATE.goal
_S_EXTRAS = OBS_EXTRAS.start


@njit(cache=True)
def observe_grid(heights, airborne, flying, goal, consts, grid):
    """One env's float32 observation grid: (heights, airborne heights (while `flying`)) / wall
    height clipped to the grid maximum, and the goal. Returns the goal sum, sum(heights *
    goal) over the goal's cells in grid order: Gather's rice in its region, to the bit what a
    read-out weight field equal to the region would sum (`weighted_sums`), for no extra pass.
    consts: the OBS_CONSTS row."""
    H, W = heights.shape
    inv_wall = consts[K_INV_WALL]
    grid_max = consts[K_GRID_MAX]
    goal_sum = 0.0
    for y in range(H):
        for x in range(W):
            v = heights[y, x]
            grid[G_HEIGHTS, y, x] = min(v * inv_wall, grid_max)
            g = goal[y, x]
            grid[G_GOAL, y, x] = g
            if g != 0.0:
                goal_sum += v * g
    if flying:
        for y in range(H):
            for x in range(W):
                grid[G_AIRBORNE, y, x] = min(airborne[y, x] * inv_wall, grid_max)
    else:
        grid[G_AIRBORNE] = 0.0
    return goal_sum


@njit(cache=True)
def observe_state(row, observed, volumes, b, elapsed, consts, state):
    """Env b's state vector (OBS_STATE), clipped to [-1, 1]. row: its simulator state row
    (pose, rates, velocity columns); observed: its task's TASK_OBSERVED row (the goal, then the
    extras); volumes: the volume table (VOLUME_ROWS); consts: the OBS_CONSTS row."""
    episode_steps = consts[K_EPISODE_STEPS]
    for k in range(2):  # the (pitch, roll) pairs and the goal's two entries
        state[_S_POSE + k] = unit_clip(row[C_POSE + k] * consts[K_INV_TILT])
        state[_S_RATE + k] = unit_clip(row[C_RATE + k] * consts[K_INV_RATE])
        state[_S_VEL + k] = unit_clip(row[C_VEL + k] * consts[K_INV_SPEED])
        state[_S_GOAL + k] = unit_clip(observed[OBSERVED_GOAL + k])
    initial = volumes[V_INITIAL, b]
    state[OBS_AIRBORNE] = unit_clip(volumes[V_AIRBORNE, b] / initial if initial > 0 else 0.0)
    state[OBS_TIME] = unit_clip(2.0 * min(elapsed, episode_steps) / episode_steps - 1.0)
    for k in range(NUM_EXTRAS):
        state[_S_EXTRAS + k] = unit_clip(observed[OBSERVED_EXTRAS + k])


@njit(cache=True)
def unit_clip(value):
    return min(max(value, -1.0), 1.0)
