"""Checks of the planners' arguments: a value is what it must be, or :class:`~hev_cruise_planner.errors.InvalidRequest`
with a one-line reason naming it. Pure Python, no ROS.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidRequest
from ..vehicle.road import MAX_GRADE_PERCENT, GradePreview


def finite_number(value, name: str) -> float:
    """``value`` as a finite float, or :class:`InvalidRequest` naming ``name``."""
    try:
        value = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InvalidRequest(f'{name} must be a number, got {_short(value)}') from None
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


def non_negative(value, name: str, unit: str) -> float:
    """``value`` as a finite float >= 0 (in ``unit``), or :class:`InvalidRequest` naming ``name``."""
    value = finite_number(value, name)
    if value < 0:
        raise InvalidRequest(f'{name} must be >= 0 {unit}, got {value:g}')
    return value


def boolean(value, name: str, default: bool) -> bool:
    """``value`` as a bool (True, False, NumPy's bool; None: ``default``), or :class:`InvalidRequest`: a number
    or a text ('no') is not taken for a truth value."""
    if value is None:
        return default
    if not isinstance(value, (bool, np.bool_)):
        raise InvalidRequest(f'{name} must be True or False, got {_short(value)}')
    return bool(value)


def grade_preview(preview) -> GradePreview | None:
    """``preview`` (None: a flat road ahead) if it is a :class:`~hev_cruise_planner.vehicle.road.GradePreview`
    of at least two finite grades within +-MAX_GRADE_PERCENT (per cent) a finite positive step apart from a
    finite origin, with a finite rounding >= 0; else :class:`InvalidRequest`. Samples given as a sequence are
    returned as a float array (the same preview)."""
    if preview is None:
        return None
    if not isinstance(preview, GradePreview):
        raise InvalidRequest(f'grade_preview must be a GradePreview or None, got {type(preview).__name__}')
    step = finite_number(preview.step_m, 'grade_preview step_m')
    if not step > 0:
        raise InvalidRequest(f'grade_preview step_m must be a positive number of metres, got {step:g}')
    s0 = finite_number(preview.s0_m, 'grade_preview s0_m')
    rounding = non_negative(preview.rounding_steps, 'grade_preview rounding_steps', 'steps')
    try:
        values = np.asarray(preview.values, dtype=float)
    except (TypeError, ValueError):
        raise InvalidRequest('grade_preview values must be numbers (grades in per cent)') from None
    if values.ndim != 1 or values.size < 2:
        raise InvalidRequest(f'grade_preview values must be a sequence of at least 2 grades, got shape {values.shape}')
    if not np.all(np.isfinite(values)):
        raise InvalidRequest('grade_preview values must be finite numbers (grades in per cent)')
    if np.max(np.abs(values)) > MAX_GRADE_PERCENT:
        raise InvalidRequest(f'grade_preview has a grade of {values[np.argmax(np.abs(values))]:g} %, beyond '
                             f'+-{MAX_GRADE_PERCENT:g} % (grades are in per cent, not fractions or degrees)')
    if preview.values is values and (step, s0, rounding) == (preview.step_m, preview.s0_m, preview.rounding_steps):
        return preview
    return GradePreview(step, s0, values, rounding)


def _short(value) -> str:
    """``repr(value)`` cut to one short line, for a reason."""
    text = repr(value).replace('\n', ' ')
    return text if len(text) <= 60 else text[:57] + '...'
