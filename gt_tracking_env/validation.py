"""Argument checks shared by the env, the controllers and the harness.

Every check names the bad value and says what was expected, and returns the value as a plain
Python `int` or `float`, so nothing unchecked reaches numpy, numba or pymunk.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

_INTEGERS = (int, np.integer)
_REALS = (int, float, np.integer, np.floating)


def is_integer(value: Any) -> bool:
    """A Python or numpy integer (not a bool)."""
    return isinstance(value, _INTEGERS) and not isinstance(value, (bool, np.bool_))


def is_real(value: Any) -> bool:
    """A Python or numpy real number (not a bool)."""
    return isinstance(value, _REALS) and not isinstance(value, (bool, np.bool_))


def check_int(name: str, value: Any, low: int | None = None, high: int | None = None) -> int:
    """`value` as an int in [low, high] (either bound may be None)."""
    if not is_integer(value):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        if high is None:
            bound = f">= {low}"
        elif low is None:
            bound = f"<= {high}"
        else:
            bound = f"in {low}..{high}"
        raise ValueError(f"{name} must be {bound}, got {value!r}")
    return int(value)


def check_real(
    name: str,
    value: Any,
    *,
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    unit: str = "",
) -> float:
    """`value` as a finite float within the given bounds (gt: >, ge: >=, le: <=, lt: <)."""
    if not is_real(value):
        raise ValueError(f"{name} must be a real number{_in(unit)}, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    conditions = [(gt, ">", value > gt if gt is not None else True),
                  (ge, ">=", value >= ge if ge is not None else True),
                  (le, "<=", value <= le if le is not None else True),
                  (lt, "<", value < lt if lt is not None else True)]
    if not all(ok for _, _, ok in conditions):
        lower = [f"{sym} {b}" for b, sym, _ in conditions[:2] if b is not None]
        upper = [f"{sym} {b}" for b, sym, _ in conditions[2:] if b is not None]
        if lower and upper:
            lo, hi = (ge if ge is not None else gt), (le if le is not None else lt)
            bound = f"in {'[' if ge is not None else '('}{lo}, {hi}{']' if le is not None else ')'}"
        else:
            bound = (lower + upper)[0]
        raise ValueError(f"{name} must be {bound}{_in(unit)}, got {value!r}")
    return float(value)


def _in(unit: str) -> str:
    return f" {unit}" if unit else ""


def check_choice(name: str, value: Any, choices: tuple | list) -> Any:
    """`value` if it is one of `choices`."""
    if not any(value is c or (type(value) is type(c) and value == c) for c in choices):
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
    return value


def first_line(err: BaseException) -> str:
    """An exception's message for a one-line error: its first line, or its type's name when it
    has none (a bare KeyError, EOFError...)."""
    text = str(err)
    return text.splitlines()[0] if text else type(err).__name__
