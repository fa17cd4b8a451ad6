"""Checks of the planners' arguments: a value is what it must be, or :class:`~hev_cruise_planner.errors.InvalidRequest`
with a one-line reason naming it. Pure Python, no ROS.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidRequest


def finite_number(value, name: str) -> float:
    """``value`` as a finite float, or :class:`InvalidRequest` naming ``name``."""
    try:
        value = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InvalidRequest(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(value):
        raise InvalidRequest(f'{name} must be a finite number, got {value}')
    return value


def integer_in(value, name: str, lo: int, hi: int) -> int:
    """``value`` as an int within [lo, hi] (an integral float is accepted), or :class:`InvalidRequest`."""
    ok = not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.number))
    if ok:
        try:
            ok = float(value) == int(value)
        except (ValueError, OverflowError):
            ok = False
    if not ok or not lo <= int(value) <= hi:
        raise InvalidRequest(f'{name} must be an integer in [{lo}, {hi}], got {value!r}')
    return int(value)
