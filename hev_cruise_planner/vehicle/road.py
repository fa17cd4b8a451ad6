"""Road grade as a function of distance: profiles from a CSV file, a constant or uniform samples.

A :class:`GradeProfile` gives the grade in per cent (rise over run x 100, positive uphill) at any distance
along the road, in metres from where the drive starts:

- :meth:`GradeProfile.from_csv`: a file with the header ``distance_m,grade_percent`` and one row per
  point, distances strictly increasing; the grade is interpolated linearly between rows and the road is
  **flat (0 %) before the first row and beyond the last one**, so a file describes a stretch of hills on an
  otherwise level road (end it with a 0 % row if it should not step back to level);
- :meth:`GradeProfile.constant`: one grade everywhere;
- :meth:`GradeProfile.from_samples`: uniform samples ``values[k]`` at ``s0_m + k * step_m``, linear in
  between, flat outside, the layout of the ``road_grade`` topic
  (``distance;step_m=10;s0_m=0;unit=percent``, :func:`layout_label` / :func:`parse_layout_label`);
- :func:`rolling_hills`: a sine of grade over distance (the test roads).

Bad input (missing header, non-monotone distances, NaN, a grade beyond +-MAX_GRADE_PERCENT, an
unreadable file) raises one :class:`ValueError` with a one-line reason.

**Preview for the LGL transcription.** A receding-horizon planner needs the grade over the next D metres
relative to the vehicle. :meth:`GradeProfile.preview` returns it as a :class:`GradePreview`: ``n`` samples
of the grade at ``s_vehicle + s0_m + k * step_m`` (``s0_m = 0``), a fixed-size vector that can be given to
a CasADi NLP as a parameter (so the NLP is built once and each re-plan only sets new values).
:func:`preview_grade` evaluates the same piecewise-linear interpolation inside
CasADi: for a relative distance expression ``s`` (the collocated distance state minus its start value)
and a parameter vector ``g`` it is ``sum_k g[k] * max(0, 1 - |(s - s0_m) / step_m - k|)``, i.e. exactly
:meth:`GradePreview.grade_percent` over the samples (outside them it falls linearly to 0 over one step,
where NumPy steps to 0: the expression stays continuous; make the preview reach beyond the horizon);
with :func:`hev_cruise_planner.vehicle.model.road_load_force` (argument ``grade_percent``) it gives the dynamics
on the grade. The hat sum costs n terms per evaluation point. (CasADi's parametric linear interpolant gives
the same values at O(log n) per point, but inside an SX graph each call costs microseconds: no faster here.)

**Rounded corners.** A piecewise-linear grade has a kink at every sample, and so have the dynamics: an NLP
whose collocation points cross samples from one iteration to the next sees its gradients jump, and IPOPT can
cycle for hundreds of iterations. With ``rounding_steps = r > 0`` (a :class:`GradePreview` field, and an
argument of :func:`preview_grade`) the interpolant is written as a sum of ramps, ``L(u) = g[0] + (g[1] -
g[0]) u + sum_j c_j max(0, u - j)`` over j = 1..n-1 (u = (s - s0_m) / step_m, c_j the second differences of
the samples, held flat beyond the last one), and each ramp is replaced by the softplus ``r log(1 +
exp(x / r))``. The result is smooth, within ``r ln 2 x |c_j|`` of ``L`` at sample j, and its effect falls off
as ``r exp(-|x| / r)`` away from a corner (for the 3 % rolling hills sampled every 40 m and r = 0.5: within
0.0035 points of the road at the vehicle and 0.024 anywhere; the linear interpolant is within 0.006). A flat
preview stays exactly 0. There is no corner at the first sample, where the vehicle is: before it the first
segment goes on. Two earlier forms put one there and moved the grade at the vehicle, where every re-plan's
first second is driven: dropping to 0 outside the samples (2.75 % came out 1.97 %) and holding the first
sample flat before it (up to 0.17 points off on those hills, half the first segment's slope change; the
square-root ramp ``(x + sqrt(x^2 + r^2)) / 2`` used then also falls off only as ``r^2 / (4 |x|)``, 0.07
points off at worst).
Pure Python with NumPy and CasADi, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..csvio import read_pairs

MAX_GRADE_PERCENT = 30.0          # steeper than any public road; beyond it the data is taken as a mistake
CSV_HEADER = ('distance_m', 'grade_percent')
LAYOUT_NAME = 'distance'
DEFAULT_PREVIEW_STEP_M = 10.0


def _check_grades(values: np.ndarray, where: str) -> None:
    if not np.all(np.isfinite(values)):
        k = int(np.flatnonzero(~np.isfinite(values))[0])
        raise ValueError(f'{where}: grade {values[k]} at index {k} is not a finite number')
    if values.size and np.max(np.abs(values)) > MAX_GRADE_PERCENT:
        k = int(np.argmax(np.abs(values)))
        raise ValueError(f'{where}: grade {values[k]:g} % at index {k} is beyond +-{MAX_GRADE_PERCENT:g} % '
                         f'(grades are in per cent, not fractions or degrees)')


def _positive_step(step_m, where: str) -> float:
    try:
        step = float(step_m)
    except (TypeError, ValueError):
        raise ValueError(f'{where}: step_m must be a number of metres, got {step_m!r}') from None
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f'{where}: step_m must be a positive number of metres, got {step_m!r}')
    return step


@dataclass(frozen=True, eq=False)
class GradeProfile:
    """Road grade in per cent over distance in metres (see the module docstring for the rules).

    ``distance_m`` (strictly increasing) and ``grades_percent`` are the interpolation points; a constant
    profile has none and holds ``constant_percent`` everywhere. Build it with the class methods.
    """

    distance_m: np.ndarray
    grades_percent: np.ndarray
    constant_percent: float | None = None
    source: str = ''

    # --- constructors -----------------------------------------------------------------------------

    @classmethod
    def flat(cls) -> 'GradeProfile':
        return cls.constant(0.0)

    @classmethod
    def constant(cls, grade_percent: float) -> 'GradeProfile':
        try:
            g = float(grade_percent)
        except (TypeError, ValueError):
            raise ValueError(f'constant grade must be a number in per cent, got {grade_percent!r}') from None
        _check_grades(np.array([g]), 'constant grade')
        return cls(np.empty(0), np.empty(0), g, f'constant {g:g} %')

    @classmethod
    def from_points(cls, distance_m, grades_percent, source: str = 'points') -> 'GradeProfile':
        """Linear interpolation through (distance, grade) points; flat before the first and after the last."""
        try:
            d = np.asarray(distance_m, dtype=float).ravel()
            g = np.asarray(grades_percent, dtype=float).ravel()
        except (TypeError, ValueError):
            raise ValueError(f'{source}: distances and grades must be numbers') from None
        if d.size != g.size:
            raise ValueError(f'{source}: {d.size} distances but {g.size} grades')
        if d.size < 2:
            raise ValueError(f'{source}: need at least two points, got {d.size}')
        if not np.all(np.isfinite(d)):
            raise ValueError(f'{source}: distance {d[~np.isfinite(d)][0]} is not a finite number')
        steps = np.diff(d)
        if np.any(steps <= 0):
            k = int(np.flatnonzero(steps <= 0)[0]) + 1
            raise ValueError(f'{source}: distances must be strictly increasing, but point {k} '
                             f'({d[k]:g} m) follows {d[k - 1]:g} m')
        _check_grades(g, source)
        d.flags.writeable = False
        g.flags.writeable = False
        return cls(d, g, None, source)

    @classmethod
    def from_samples(cls, values, step_m: float, s0_m: float = 0.0, source: str = 'samples') -> 'GradeProfile':
        """Uniform samples ``values[k]`` at ``s0_m + k * step_m`` metres (the ``road_grade`` layout)."""
        step = _positive_step(step_m, source)
        try:
            s0 = float(s0_m)
        except (TypeError, ValueError):
            raise ValueError(f'{source}: s0_m must be a number of metres, got {s0_m!r}') from None
        if not math.isfinite(s0):
            raise ValueError(f'{source}: s0_m must be finite, got {s0_m!r}')
        g = np.asarray(values, dtype=float).ravel()
        return cls.from_points(s0 + step * np.arange(g.size), g, source)

    @classmethod
    def from_csv(cls, path: str) -> 'GradeProfile':
        """Read a ``distance_m,grade_percent`` file (blank lines and lines starting with ``#`` ignored)."""
        rows, _ = read_pairs(path, CSV_HEADER, 'grade file')
        distances, grades = [r[1] for r in rows], [r[2] for r in rows]
        return cls.from_points(distances, grades, source=path)

    # --- evaluation -------------------------------------------------------------------------------

    @property
    def end_m(self) -> float:
        """Distance beyond which the road is flat (inf for a constant profile), m."""
        return math.inf if self.constant_percent is not None else float(self.distance_m[-1])

    def grade_percent(self, distance_m):
        """Grade in per cent at the distance(s) in metres (float in, float out; arrays elementwise)."""
        if isinstance(distance_m, (float, int)):          # the plant's hot path: a scalar
            if self.constant_percent is not None:
                return self.constant_percent
            return float(np.interp(distance_m, self.distance_m, self.grades_percent, left=0.0, right=0.0))
        if self.constant_percent is not None:
            out = np.full(np.shape(distance_m), self.constant_percent)
        else:
            out = np.interp(distance_m, self.distance_m, self.grades_percent, left=0.0, right=0.0)
        return float(out) if np.ndim(out) == 0 else out

    def preview(self, distance_m: float, length_m: float, step_m: float = DEFAULT_PREVIEW_STEP_M) -> 'GradePreview':
        """The grade over [distance_m, distance_m + length_m] ahead as uniform samples (k = 0..n-1).

        ``n = ceil(length_m / step_m) + 1``, so the samples cover at least ``length_m``.
        """
        step = _positive_step(step_m, 'preview')
        if not (math.isfinite(length_m) and length_m >= 0 and math.isfinite(distance_m)):
            raise ValueError(f'preview: need a finite distance and a length >= 0, got {distance_m!r}, {length_m!r}')
        n = int(math.ceil(length_m / step - 1e-9)) + 1
        values = np.asarray(self.grade_percent(distance_m + step * np.arange(n)), dtype=float)
        return GradePreview(step_m=step, s0_m=0.0, values=values)

    def is_flat(self) -> bool:
        if self.constant_percent is not None:
            return self.constant_percent == 0.0
        return bool(np.all(self.grades_percent == 0.0))


@dataclass(frozen=True, eq=False)
class GradePreview:
    """The road ahead of the vehicle: ``values[k]`` (per cent) at ``s0_m + k * step_m`` metres from it."""

    step_m: float
    s0_m: float
    values: np.ndarray
    rounding_steps: float = 0.0       # 0: linear between samples; r > 0: corners rounded (module docstring)

    def grade_percent(self, relative_distance_m):
        """Linear between samples and flat (0 %) outside them; or, with ``rounding_steps`` > 0, with its
        corners rounded, the first segment continued before the first sample and the last sample held beyond
        the last; the same as :func:`preview_grade`."""
        if self.rounding_steps > 0.0:
            out = preview_grade(self.values, self.step_m, np.asarray(relative_distance_m, dtype=float), self.s0_m,
                                self.rounding_steps)
        else:
            out = np.interp(relative_distance_m, self.s0_m + self.step_m * np.arange(self.values.size),
                            self.values, left=0.0, right=0.0)
        return float(out) if np.ndim(out) == 0 else out

    @property
    def length_m(self) -> float:
        return self.step_m * (self.values.size - 1)

    def label(self) -> str:
        return layout_label(self.step_m, self.s0_m)

    def to_profile(self, origin_m: float = 0.0) -> GradeProfile:
        """The preview as a profile in absolute distance, the vehicle being at ``origin_m`` (linear between
        the samples; rounded corners are not carried over)."""
        return GradeProfile.from_samples(self.values, self.step_m, origin_m + self.s0_m, source='preview')


def _second_differences(values):
    """c_j = g[j+1] - 2 g[j] + g[j-1] for j = 1..n-1, held flat beyond the last sample (g[n] = g[n-1]): the
    weights of the ramps max(0, u - j) whose sum plus g[0] + (g[1] - g[0]) u is the piecewise-linear
    interpolant, continued along its first segment before the first sample and flat at g[n-1] after the
    last. Numbers or CasADi entries; n >= 2."""
    n = values.numel() if hasattr(values, 'numel') else len(values)

    def g(j):
        return values[min(j, n - 1)]
    return [g(j + 1) - 2.0 * g(j) + g(j - 1) for j in range(1, n)]


def _smooth_ramp(x, rounding):
    """The softplus r log(1 + exp(x / r)): max(0, x) with its corner rounded over about r (NumPy or CasADi),
    written max(0, x) + r log(1 + exp(-|x| / r)) so that it cannot overflow; its curvature peaks at
    1 / (4 r), at x = 0."""
    if isinstance(x, (ca.SX, ca.MX)):
        return ca.fmax(x, 0.0) + rounding * ca.log1p(ca.exp(-ca.fabs(x) / rounding))
    return rounding * np.logaddexp(0.0, x / rounding)


def preview_grade(values, step_m: float, relative_distance_m, s0_m: float = 0.0, rounding_steps: float = 0.0):
    """Piecewise-linear grade (per cent) at a relative distance, for CasADi (SX/MX) or floats.

    ``values``: the n preview samples (a CasADi parameter vector or a sequence of numbers), at
    ``s0_m + k * step_m``; equal to :meth:`GradePreview.grade_percent` between the first and the last
    sample, falling linearly to zero over one step outside them and zero beyond. A sum of hat functions,
    one per sample (n terms per evaluation point). ``rounding_steps`` r > 0: the same between the samples
    with its corners rounded, the first segment plus a sum of n - 1 smooth ramps (module docstring),
    continued along the first segment before the first sample and held flat beyond the last; as
    :meth:`GradePreview.grade_percent` with that ``rounding_steps``.
    """
    step = _positive_step(step_m, 'preview_grade')
    if not (math.isfinite(rounding_steps) and rounding_steps >= 0.0):
        raise ValueError(f'preview_grade: rounding_steps must be >= 0, got {rounding_steps!r}')
    u = (relative_distance_m - s0_m) / step
    n = values.numel() if hasattr(values, 'numel') else len(values)
    total = 0
    if rounding_steps > 0.0:
        if n < 2:
            return values[0] if n else total
        # no corner at the first sample, where the vehicle is: a rounded one there would move the grade at
        # the vehicle (module docstring)
        total = values[0] + (values[1] - values[0]) * u
        for j, c in enumerate(_second_differences(values), start=1):
            total = total + c * _smooth_ramp(u - j, rounding_steps)
        return total
    for k in range(n):
        total = total + values[k] * ca.fmax(0.0, 1.0 - ca.fabs(u - k))
    return total


def layout_label(step_m: float, s0_m: float = 0.0, unit: str = 'percent') -> str:
    """``distance;step_m=10.0;s0_m=0.0;unit=percent``: the one dimension of a ``road_grade`` array (and, with
    its own unit, of any array sampled by distance ahead, such as the node's ``speed_limit``)."""
    return f'{LAYOUT_NAME};step_m={float(step_m)!r};s0_m={float(s0_m)!r};unit={unit}'


def layout_fields(label: str, what: str) -> dict[str, str]:
    """The ``key=value`` fields of a :func:`layout_label` (``what``: whose label, for the message); ValueError if
    it does not start with LAYOUT_NAME or a field is not ``key=value``."""
    name, *items = str(label).split(';')
    if name.strip() != LAYOUT_NAME:
        raise ValueError(f'{what} label {label!r} does not start with {LAYOUT_NAME!r}')
    fields = {}
    for item in items:
        key, sep, value = item.partition('=')
        if not sep:
            raise ValueError(f'{what} label {label!r}: {item!r} is not key=value')
        fields[key.strip()] = value.strip()
    return fields


def parse_layout_label(label: str, values) -> GradePreview:
    """A :class:`GradePreview` from a ``road_grade`` label and its values; ValueError with the reason."""
    fields = layout_fields(label, 'road grade')
    if 'step_m' not in fields:
        raise ValueError(f'road grade label {label!r} has no step_m')
    unit = fields.get('unit', 'percent')
    if unit not in ('percent', '%'):
        raise ValueError(f'road grade label {label!r}: unit must be percent, got {unit!r}')
    step = _positive_step(fields['step_m'], 'road grade label')
    try:
        s0 = float(fields.get('s0_m', 0.0))
    except ValueError:
        raise ValueError(f'road grade label {label!r}: s0_m is not a number') from None
    if not math.isfinite(s0):
        raise ValueError(f'road grade label {label!r}: s0_m is not finite')
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 0:
        raise ValueError('road grade: no samples')
    _check_grades(v, 'road grade')
    return GradePreview(step_m=step, s0_m=s0, values=v)


def rolling_hills(amplitude_percent: float = 3.0, wavelength_m: float = 2000.0, length_m: float = 20000.0,
                  step_m: float = DEFAULT_PREVIEW_STEP_M) -> GradeProfile:
    """Grade ``A sin(2 pi s / wavelength)`` for 0 <= s <= length (sampled every step_m), flat beyond.

    With a whole number of wavelengths the road ends at the height it started.
    """
    step = _positive_step(step_m, 'rolling_hills')
    if not (math.isfinite(wavelength_m) and wavelength_m > 0 and math.isfinite(length_m) and length_m > 0):
        raise ValueError('rolling_hills: wavelength_m and length_m must be positive numbers of metres')
    s = np.arange(int(math.floor(length_m / step + 1e-9)) + 1) * step
    return GradeProfile.from_samples(amplitude_percent * np.sin(2.0 * math.pi * s / wavelength_m), step,
                                     source=f'rolling hills +-{amplitude_percent:g} % every {wavelength_m:g} m')
