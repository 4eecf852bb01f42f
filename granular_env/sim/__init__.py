"""The granular simulator, batched over pans; knows nothing of Gymnasium.

Its kernels are defined under the package's versioned numba cache (granular_env/__init__.py
imports every module inside `versioned_cache`, and a subpackage is only ever imported after it)."""

from .params import SimParams
from .simulator import PanSimulator

__all__ = ["PanSimulator", "SimParams"]
