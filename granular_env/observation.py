"""The observation's state vector: its named layout (OBS_STATE) and the slices every reader
uses (the envs, the scripted controllers, teleop), so no code indexes it by number.

Entries, each clipped to [-1, 1] (PanEnv's docstring says what each means):
pose (pitch, roll) / max tilt; rate / max tilt rate; velocity / 1.4 m/s; goal (2, per task);
airborne fraction; time (-1 at reset, 1 at the last step); spilled fraction; spilled over the
task's spill budget; landed fraction; plate fraction; progress; success. Entries are only
ever appended.
"""

from __future__ import annotations

from .sim.layout import Layout

OBS_STATE = Layout(
    "obs state",
    pose=2,
    rate=2,
    velocity=2,
    goal=2,
    airborne=1,
    time=1,
    spilled=1,
    spill_budget=1,
    landed=1,
    plate=1,
    progress=1,
    success=1,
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
