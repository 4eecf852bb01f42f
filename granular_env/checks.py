"""The argument checks the env and the agents share: what counts as a bool, an integer or a real
number (and an array of real numbers), one message for an integer out of its range, the keywords
a function does not take, and one message for a dict that is not a dataclass's fields."""

from __future__ import annotations

import inspect
import numbers
from dataclasses import MISSING
from typing import Any, TypeGuard

import numpy as np


def is_int(value: Any) -> TypeGuard[int]:
    """An integer, Python's or numpy's, but not a bool (True and False are ints to Python). The
    TypeGuard lets a type checker read the value as an int after the check."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def is_bool(value: Any) -> TypeGuard[bool]:
    """True or False, Python's or numpy's (np.True_ is not a bool to Python)."""
    return isinstance(value, (bool, np.bool_))


def is_real(value: Any) -> TypeGuard[float]:
    """A real number (int, float, numpy's, Fraction), not a bool; it may still be NaN or inf."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def check_int(name: str, value: Any, low: int, high: int | None = None, note: str = "") -> int:
    """`value` as a Python int when it is an integer in low..high (no upper end when None); else
    a ValueError naming `name` and the allowed values, with `note` after them (" (env steps)")."""
    if not is_int(value) or value < low or (high is not None and value > high):
        allowed = f"an int >= {low}" if high is None else f"an int in {low}..{high}"
        raise ValueError(f"{name} must be {allowed}{note}, got {value!r}")
    return int(value)


def as_real_array(values: Any, name: str, dtype: Any = None) -> np.ndarray:
    """`values` as an array of real numbers in native byte order (cast to `dtype` when given, else
    float32/float64 kept and other dtypes cast to float64); TypeError naming `name` for complex,
    bool, text or object values, which would otherwise be cast with a warning or not at all."""
    a = np.asarray(values)
    if a.dtype.kind not in "iuf":
        kind = {"c": "complex", "b": "bool", "U": "text", "S": "bytes", "O": "object"}.get(a.dtype.kind, "")
        raise TypeError(f"{name} must hold real numbers (an int or float dtype), got {kind} dtype {a.dtype}")
    if dtype is not None:
        return a.astype(dtype, copy=False)
    if a.dtype.char in "fd" and a.dtype.isnative:
        return a
    return a.astype(np.float64)


def keywords_not_taken(given: Any, function: Any, set_by_caller: Any = (), extra: Any = ()) -> tuple[list, list]:
    """(unknown, allowed), sorted: the keys of `given` that `function` takes no argument for,
    and those it does, less `set_by_caller` (the ones its caller sets itself), plus `extra`."""
    allowed = sorted((set(inspect.signature(function).parameters) - set(set_by_caller)) | set(extra))
    return sorted(set(given) - set(allowed)), allowed


def check_fields(name: str, cls: type, fields: dict) -> None:
    """ValueError naming `name` and the allowed fields where `fields` (a dataclass `cls`'s
    keyword arguments, e.g. from a JSON env spec) has keys `cls` does not, or lacks one it needs."""
    allowed = cls.__dataclass_fields__  # type: ignore[attr-defined]
    unknown = sorted(set(fields) - set(allowed))
    if unknown:
        raise ValueError(f"{name}: unknown {cls.__name__} field(s) {unknown}; allowed: {sorted(allowed)}")
    required = (key for key, f in allowed.items() if f.default is MISSING and f.default_factory is MISSING)
    missing = sorted(set(required) - set(fields))
    if missing:
        raise ValueError(f"{name}: missing {cls.__name__} field(s) {missing}")
