"""The one policy interface shared by scripted, learned and human policies.

`act(obs)` takes an observation as the env returns it (a single env's dict, or a vector env's
dict of batched arrays) and returns an action of the matching shape, (3,) or (B, 3), in the
env's Box(-1, 1) action space: pitch rate, roll rate, flick. `reset()` is called at the start
of every episode (a vector env's policy may get `reset(env_ids)`).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    def act(self, obs: Any) -> np.ndarray: ...

    def reset(self, env_ids: Any = None) -> None: ...
