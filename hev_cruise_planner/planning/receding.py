"""Receding-horizon pulse-and-glide: plans from the measured state, re-planned while the vehicle drives.

:class:`HorizonPlanner` solves the closed-loop problem family (:func:`~.problem.horizon_spec`, transcribed
by :mod:`.transcription`): from the measured speed and SOC, a few pulse/glide cycles over a free horizon
that ends on the periodic orbit, on the grade ahead, with the speed band, the acceleration cap, a fuel
penalty per engine start and minimum engine-on/off durations. :class:`HorizonController` is its
:class:`~.drive.RecedingHorizonController` for :func:`~.drive.drive`.

The pieces, each in one place:

* :func:`reference_cycle`: the periodic orbit the plans end on and the reference fuel rate of the cost,
  from the Section V mechanism (:class:`~.physics.OnOffCycle` at the sweet spot in free mode, the best
  two-level cycle in fixed mode) with the start penalty and the minimum durations; its period sets the
  number of cycles in the horizon;
* :func:`mechanism_start`: the cold start, the periodic cycle shifted to the measured state;
  :func:`shifted_start`: the warm start, the previous plan shifted by the time elapsed since it;
* fixed mode on a grade (:meth:`HorizonPlanner.regeneration`): :func:`hill_schedule` searches a cold start
  along the held speed and gives the engine-off blocks their regenerating phases where the road ahead needs
  them; :func:`scheduled_start` is that start;
* every NLP point is verified by :func:`~.simulate.confirm` (forward simulation, on the grade);
* :func:`hold_candidate`: what holding the target speed from the same state costs on the same road
  ahead (the baseline cruise control of :mod:`.drive` run on the model); the plan returned is never
  worse than it (by :func:`corrected_fuel_l`, which counts the SOC and speed left at the end as fuel).

Defaults (documented in docs/closed_loop.md with their reasons): DEFAULT_START_PENALTY_L,
DEFAULT_MIN_ON_S, DEFAULT_MIN_OFF_S. Pure Python (NumPy, SciPy, CasADi), no ROS.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..errors import InvalidRequest, PlanningError
from ..ocp.forward_sim import confirm, planned_fuel_l
from ..ocp.lgl import lagrange_interpolate, lgl_nodes
from ..ocp.problem import CLOSED_LOOP_PARAMETERS, PhaseTrajectory, ProblemSpec, horizon_spec
from ..ocp.transcription import DEADLINE_STATUS, Transcription
from ..sim.drive import (
    BASELINE_MAX_ACCEL_MPS2,
    BaselineCruiseController,
    Measurement,
    RecedingHorizonController,
    soc_fuel_equivalent_l,
)
from ..sim.plant import PlantError, VehiclePlant
from ..solvers.options import NLP_TOL, PLAN_GRADE_SPEED_REL_TOL, PLAN_SIM_RTOL, PLAN_SOC_TOL
from ..vehicle import model, pulse_cycles
from ..vehicle.loader import load_params
from ..vehicle.params import HEVParams
from ..vehicle.road import GradePreview
from . import hold
from .periodic import DEFAULT_HORIZON_S as PERIODIC_HORIZON_S
from .periodic import ENGINE_ON_THRESHOLD_W, Plan

# Engine starts (docs/closed_loop.md): a warm restart of a conventional car with its starter costs about
# the fuel of 10 s of idling (US DOE Vehicle Technologies Office, Fact of the Week #1239, 2022, after
# Argonne National Laboratory 2013). An HEV spins its warm engine up with the motor-generator in a
# fraction of a second and has no idle phase; we charge a third of that: 3 s at an assumed warm idle rate
# of 0.6 l/h = 0.5 ml per start (a chosen value, not a measurement; the model itself has no idle).
DEFAULT_START_PENALTY_L = 0.5e-3
# Minimum engine-on and engine-off times, s: a start or stop takes a few hundred milliseconds in which the
# quasi-static model does not hold; below a couple of seconds a pulse is an artefact of the model, not a
# drivable command (a chosen value).
DEFAULT_MIN_ON_S = 2.0
DEFAULT_MIN_OFF_S = 2.0
DEFAULT_HORIZON_S = 60.0             # nominal plan length: the number of cycles is horizon / period
DEFAULT_NODES = 8                    # LGL points per phase
DEFAULT_PREVIEW_STEP_M = 40.0        # grade samples of the NLP's preview
DEFAULT_MAX_WALL_TIME_S = 0.8        # per plan (all attempts), s
# HorizonPlanner(grade_rounding_steps=r): the NLP's grade joins its samples with the corners rounded over
# r steps (road.preview_grade, a softplus per corner; 0: piecewise linear). The kinks of the linear form make
# IPOPT cycle where collocation points cross them. r = 0.5 step: the curvature of the rounded corner peaks at
# 1 / (4 r) = 0.5 per step, as the square-root rounding over 1 step that was chosen for convergence before
# (60 cold re-plans of a 300 s drive on the 3 % hills at 60 km/h: starts stopped at 300 iterations 5 -> 0,
# iterations p90 184 -> 108), and the softplus keeps the road within 0.0035 points of the true one at the
# vehicle (0.024 anywhere). Free mode rounds: in the 600 s hill drives it takes the re-plan p99 from 0.82 s to
# 0.28-0.38 s and saves at least as much fuel at 40, 60 and 80 km/h. Fixed mode keeps the linear grade: its
# hill re-plans are as slow either way (p99 0.84-0.86 s, the NLP builds of new regenerating structures), and
# with the rounding more of its cold starts end infeasible (135 against 58 in a 600 s drive at 40 km/h) and it
# saves less (-0.27 % against +1.05 %, without a deadline). docs/closed_loop.md.
DEFAULT_GRADE_ROUNDING_STEPS = {'free': 0.5, 'fixed': 0.0}
PERIOD_RANGE_S = (6.0, 120.0)        # periods searched for the reference cycle (free mode)
PULSE_MIN_POWER_FRACTION = 0.5      # a pulse runs the engine at >= this x min(sweet spot, CVT cap at 0.7 v_low)
# hill_schedule: stretches of the engine-off blocks shorter than this are joined to their neighbours, s
REGEN_MIN_START_S = 1.0
SOC_BAND_MARGIN = 0.25              # fixed mode: the plan's SOC band is the orbit's swing +- this share of it
SOC_END_STEP = 0.1                   # a plan ends at the SOC reference, at most this far from the measured SOC
HOLD_STEP_S = 1.0                    # step of the hold candidate's simulation, s
SPEED_AT_TARGET_MPS = 0.05           # fixed mode: closer than this to the target needs no speed transient
GAP_LIMIT_S = 10.0                   # the gap to the virtual vehicle is clipped to this many seconds at target
NO_TIME_LEFT = 'no time left'        # an NLP start not tried: the plan's budget was spent
# rejections that depend on the wall clock: a plan with one of them may come out otherwise on another machine
OUT_OF_TIME_REASONS = (NO_TIME_LEFT, f'IPOPT: {DEADLINE_STATUS}', 'IPOPT: Maximum_WallTime_Exceeded')


@dataclass(frozen=True)
class ReferenceCycle:
    """The periodic orbit at a target speed (SI units): what every plan ends on, and the cost's reference.

    ``rate_l_per_s`` is the orbit's fuel per second with the start penalty spread over its period; the
    closed-loop cost is fuel - rate x T. ``pays`` says whether the orbit beats holding the target (CS).
    """

    mode: str
    target_speed_mps: float
    period_s: float
    pulse_s: float
    v_low_mps: float
    v_high_mps: float
    pulse_power_w: float
    fuel_l_per_100km: float              # the orbit's own fuel, without start penalties
    rate_l_per_s: float                  # with the start penalty, l/s
    cs_rate_l_per_s: float
    pays: bool
    soc_swing: float = 0.0               # fixed mode: SOC gained in the pulse (and spent in the glide)


@lru_cache(maxsize=64)
def reference_cycle(p: HEVParams, mode: str, target_speed_mps: float, start_penalty_l: float = DEFAULT_START_PENALTY_L,
                    min_on_s: float = DEFAULT_MIN_ON_S, min_off_s: float = DEFAULT_MIN_OFF_S) -> ReferenceCycle:
    """The periodic cycle that minimises fuel plus start penalties per distance (Section V mechanism).

    Free mode: the engine-on/off cycle at the sweet spot (:class:`~.physics.OnOffCycle`), its period chosen
    in PERIOD_RANGE_S: a longer cycle swings the speed more (more drag), a shorter one starts the engine
    more often; pulse >= min_on_s, glide >= min_off_s. Fixed mode: the best two-level SOC cycle, whose
    fuel per distance does not depend on the period, over the paper's 100 s (longer only if the minimum
    durations ask for it).
    """
    v = float(target_speed_mps)
    cs_power, cs_fuel = model.constant_speed_fuel(p, v)
    cs_rate = float(cs_fuel) * v / 1e5
    none = ReferenceCycle(mode, v, math.nan, 0.0, v, v, float(cs_power), float(cs_fuel), cs_rate, cs_rate, False)
    if mode == 'fixed':
        best = pulse_cycles.best_two_level_soc_cycle(p, v)
        if best is None:
            return none
        power, fuel, fraction = best
        period = max(float(PERIODIC_HORIZON_S['fixed']), min_on_s / fraction, min_off_s / max(1.0 - fraction, 1e-9))
        rate = fuel * v / 1e5 + start_penalty_l / period
        pm_charge = float(model.cruise_wheel_power(p, v)) - p.vehicle.cvt_efficiency * power
        swing = float(model.soc_rate(p, model.battery_power_w(p, v, pm_charge, True))) * fraction * period
        return ReferenceCycle(mode, v, period, fraction * period, v, v, float(power), float(fuel), float(rate),
                              cs_rate, rate < cs_rate, swing)
    sweet = model.best_efficiency_point(p)[0]
    best = None
    for period in np.arange(PERIOD_RANGE_S[0], PERIOD_RANGE_S[1] + 1e-9, 1.0):
        cycle = pulse_cycles.on_off_cycle_solution(p, sweet, v, float(period))
        if cycle is None:
            continue
        v_low, v_high, t_pulse, fuel = cycle
        if t_pulse < min_on_s or period - t_pulse < min_off_s:
            continue
        rate = fuel * v / 1e5 + start_penalty_l / period
        if best is None or rate < best[0]:
            best = (rate, float(period), cycle)
    if best is None:
        return none
    rate, period, (v_low, v_high, t_pulse, fuel) = best
    return ReferenceCycle(mode, v, period, float(t_pulse), float(v_low), float(v_high), float(sweet), float(fuel),
                          float(rate), cs_rate, rate < cs_rate)


# --- starts ------------------------------------------------------------------------------------------------

def _phase(t0: float, duration: float, n: int, states) -> PhaseTrajectory:
    """A phase on its LGL points from ``states(t_rel) -> (distance, speed, engine, motor, soc)``."""
    t = t0 + (lgl_nodes(n) + 1.0) * duration / 2.0
    s, v, pe, pm, soc = states(t - t0)
    return PhaseTrajectory(t, s, v, soc, pe, pm)


def mechanism_start(p: HEVParams, spec: ProblemSpec, cycle: ReferenceCycle, v0: float, soc0: float,
                    soc_end: float) -> list[PhaseTrajectory]:
    """The cold start: the periodic cycle entered from the measured state (flat road, SOC linear).

    Free mode: the current phase runs from v0 to where the orbit leaves it (a pulse up to v_high, a glide
    down to v_low; a moment if v0 is already beyond), then the orbit's pulses and glides. Fixed mode: the
    speed transient (if any) a straight line to the target, then the two-level cycle.
    """
    n_list = [ph.n_points for ph in spec.phases]
    v_e = cycle.target_speed_mps
    seg = []                       # (duration, states) with states relative to the segment start
    if spec.mode == 'free':
        on_off = pulse_cycles.OnOffCycle(p, cycle.pulse_power_w)

        def pulse(a, b):
            if b <= a + 1e-6:
                return 0.2, lambda t: (a * t, np.full(t.size, a), on_off.engine_power(np.full(t.size, a)))
            dur = float(on_off.pulse_integrals(a, b)[0])

            def states(t):
                s, v = on_off.pulse_states(a, b, t)
                return s, v, on_off.engine_power(v)
            return dur, states

        def glide(a, b):
            if a <= b + 1e-6:
                return 1.0, lambda t: (a * t, np.full(t.size, a), np.zeros(t.size))
            dur = float((np.arctan(a / on_off.k) - np.arctan(b / on_off.k)) / on_off.omega)
            return dur, lambda t: (on_off.glide_distance(a, t), on_off.glide_speed(a, t), np.zeros(t.size))

        v = v0                         # each segment starts where the last one ended
        for ph in spec.phases:
            if ph.engine_off:
                seg.append(glide(v, cycle.v_low_mps))
                v = min(v, cycle.v_low_mps)
            else:
                seg.append(pulse(v, cycle.v_high_mps))
                v = max(v, cycle.v_high_mps)
    else:
        power = cycle.pulse_power_w
        wheel = float(model.cruise_wheel_power(p, v_e))
        pm_charge = wheel - p.vehicle.cvt_efficiency * power
        for ph in spec.phases:
            if ph.free_speed:
                dur = max(abs(v_e - v0) / 0.5, 0.2)
                seg.append((dur, lambda t, d=dur: (v0 * t + 0.5 * (v_e - v0) * t ** 2 / d, v0 + (v_e - v0) * t / d,
                                                   np.zeros(t.size))))
            elif ph.regenerating:          # a moment (the flat-road mechanism has no descent to regenerate on)
                seg.append((0.0, lambda t: (v_e * t, np.full(t.size, v_e), np.zeros(t.size))))
            elif ph.engine_off:
                seg.append((cycle.period_s - cycle.pulse_s,
                            lambda t: (v_e * t, np.full(t.size, v_e), np.zeros(t.size))))
            else:
                seg.append((cycle.pulse_s, lambda t: (v_e * t, np.full(t.size, v_e), np.full(t.size, power))))
    total = sum(d for d, _ in seg)
    out, t0, s0 = [], 0.0, 0.0
    for (dur, states), n, ph in zip(seg, n_list, spec.phases):
        def full(t, states=states, t0=t0, s0=s0, ph=ph):
            s, v, pe = states(t)
            if spec.mode == 'fixed' and ph.free_speed:
                pm = np.full(t.size, max(wheel, 0.0))
            elif spec.mode == 'fixed' and ph.regenerating:
                pm = np.full(t.size, min(wheel, 0.0))
            elif spec.mode == 'fixed':
                pm = np.full(t.size, wheel if ph.engine_off else pm_charge)
            else:
                pm = np.zeros(t.size)
            soc = soc0 + (soc_end - soc0) * (t0 + t) / total
            return s0 + s, v, pe, pm, soc
        phase = _phase(t0, dur, n, full)
        out.append(phase)
        t0 += dur
        s0 = float(phase.distance_m[-1])
    return out


def hill_schedule(p: HEVParams, spec: ProblemSpec, cycle: ReferenceCycle, v0: float, soc0: float,
                  soc_end: float, grade: GradePreview, first_min_s: float = 0.0, min_on_s: float = 0.0,
                  min_off_s: float = 0.0, soc_band: tuple[float, float] = (0.0, 1.0),
                  step_s: float = 0.25) -> tuple[tuple[str, ...], list[float]] | None:
    """Fixed mode on a grade: where the cold start puts the pulse, and the engine-off blocks around it.

    ``spec`` gives the shape (a transient or not, the engine on now or not, one pulse; else None). With the
    speed held (after a speed transient, as in :func:`mechanism_start`) the road load at each time is known,
    and with the engine off the motor power is the road load: a regenerating phase R where that is negative,
    a glide G where it is not. The pulse's start is searched every ``step_s`` (the engine at the orbit's pulse
    power, or what holds the speed if that is more) and, for each, its length that brings the SOC to
    ``soc_end``, keeping the minimum durations and the SOC band; the one that burns least is taken. Returns
    the engine-off blocks' patterns (:func:`~.problem.horizon_spec`'s ``regenerate``; stretches shorter than
    REGEN_MIN_START_S joined to their neighbours) and every phase's duration, or None.
    """
    kinds = ['T' if ph.free_speed else 'R' if ph.regenerating else 'G' if ph.engine_off else 'P'
             for ph in spec.phases]
    if kinds.count('P') != 1:
        return None
    v_e, eta_c = cycle.target_speed_mps, p.vehicle.cvt_efficiency
    horizon = spec.horizon_s * spec.closed_loop.max_horizon_fraction
    first = mechanism_start(p, spec, cycle, v0, soc0, soc_end)[0] if kinds[0] == 'T' else None
    t0 = _transient_end(first)[0]
    n = max(int(round((horizon - t0) / step_s)), 2)
    t = np.linspace(t0, horizon, n + 1)
    speed = np.full(t.size, v_e)
    wheel = _held_wheel_power(p, cycle, grade, t, _transient_end(first))
    pe_on = np.maximum(cycle.pulse_power_w, np.maximum(wheel, 0.0) / eta_c)
    rate_off = np.asarray(model.soc_rate(p, model.battery_power_any_sign(p, speed, wheel)), dtype=float)
    rate_on = np.asarray(model.soc_rate(p, model.battery_power_any_sign(p, speed, np.minimum(wheel - eta_c * pe_on,
                                                                                              0.0))), dtype=float)

    def cumulative(y):
        return np.concatenate(([0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))))

    soc_off, soc_on = cumulative(rate_off), cumulative(rate_on)
    burnt = cumulative(np.asarray(model.fuel_rate_l_per_s(p, pe_on), dtype=float))
    on_now = kinds.index('P') == spec.closed_loop.current_phase
    need_on = max(first_min_s if on_now else min_on_s, 1.0)
    best = None
    for i in ([0] if on_now else range(0, n + 1)):
        if not on_now and t[i] - t0 < first_min_s - 1e-9:
            continue
        j0 = int(np.searchsorted(t, t[i] + need_on - 1e-9))
        jmax = int(np.searchsorted(t, horizon - min_off_s + 1e-9)) - 1
        if j0 > jmax:
            continue
        js = np.arange(j0, jmax + 1)
        final = soc0 + soc_off[i] + (soc_on[js] - soc_on[i]) + (soc_off[-1] - soc_off[js])   # increasing in j
        k = min(int(np.searchsorted(final, soc_end)), js.size - 1)
        j = int(js[k])
        traj = np.concatenate((soc0 + soc_off[:i + 1], soc0 + soc_off[i] + soc_on[i + 1:j + 1] - soc_on[i],
                               soc0 + soc_off[i] + soc_on[j] - soc_on[i] + soc_off[j + 1:] - soc_off[j]))
        miss = abs(final[k] - soc_end) + max(0.0, soc_band[0] - traj.min()) + max(0.0, traj.max() - soc_band[1])
        key = (round(miss, 4), burnt[j] - burnt[i])
        if best is None or key < best[0]:
            best = (key, i, j)
    if best is None:
        return None
    _, i, j = best

    def runs(a, b):               # the block [t_a, t_b] as (kind, duration) stretches, short ones joined
        out = []
        for k in range(a, b):
            kind = 'R' if wheel[k] < 0.0 and wheel[k + 1] < 0.0 else 'G'
            if out and out[-1][0] == kind:
                out[-1][1] += t[k + 1] - t[k]
            else:
                out.append([kind, t[k + 1] - t[k]])
        if not out:
            return [['G', 0.0]]
        joined = []
        for kind, dur in out:
            if joined and (dur < REGEN_MIN_START_S or joined[-1][1] < REGEN_MIN_START_S):
                joined[-1][1] += dur
                if joined[-1][1] - dur < REGEN_MIN_START_S:
                    joined[-1][0] = kind
            else:
                joined.append([kind, dur])
        merged = []                  # neighbours of the same kind after joining
        for kind, dur in joined:
            if merged and merged[-1][0] == kind:
                merged[-1][1] += dur
            else:
                merged.append([kind, dur])
        return merged

    blocks = ([] if on_now else [runs(0, i)]) + [runs(j, n)]
    patterns = tuple(''.join(kind for kind, _ in block) for block in blocks)
    durations = [t0] if kinds[0] == 'T' else []
    if not on_now:
        durations += [dur for _, dur in blocks[0]]
    durations.append(t[j] - t[i])
    durations += [dur for _, dur in blocks[-1]]
    return patterns, durations


def _transient_end(first: PhaseTrajectory | None) -> tuple[float, float]:
    """(time s, distance m) at the end of :func:`mechanism_start`'s speed transient ``first``; (0, 0) without one."""
    return (0.0, 0.0) if first is None else (float(first.t_s[-1]), float(first.distance_m[-1]))


def _held_wheel_power(p, cycle, grade, t, transient_end):
    """Wheel power that holds the target at times t after the transient ending at ``transient_end`` (time s,
    distance m; :func:`_transient_end`), W."""
    v_e = cycle.target_speed_mps
    t0, s0 = transient_end
    return np.asarray(model.cruise_wheel_power(p, v_e, grade.grade_percent(s0 + v_e * (np.asarray(t) - t0))),
                      dtype=float)


def scheduled_start(p: HEVParams, spec: ProblemSpec, cycle: ReferenceCycle, v0: float, soc0: float,
                    soc_end: float, grade: GradePreview, durations: list[float]) -> list[PhaseTrajectory]:
    """The cold start of a structure with regenerating phases from :func:`hill_schedule`'s durations: the
    speed held, the motor giving the road load with the engine off, the pulse as there; SOC integrated."""
    v_e, eta_c = cycle.target_speed_mps, p.vehicle.cvt_efficiency
    first = mechanism_start(p, spec, cycle, v0, soc0, soc_end)[0] if spec.phases[0].free_speed else None
    out, start, soc = [], 0.0, soc0
    s_start = 0.0
    for ph, dur in zip(spec.phases, durations):
        if ph.free_speed:
            out.append(PhaseTrajectory(first.t_s, first.distance_m, first.speed_mps,
                                       np.full(first.t_s.size, soc0), first.engine_power_w, first.motor_power_w))
            start, s_start = _transient_end(first)
            continue
        tq = start + (lgl_nodes(ph.n_points) + 1.0) * dur / 2.0
        w = _held_wheel_power(p, cycle, grade, tq, _transient_end(first))
        if ph.engine_off:
            pe, pm = np.zeros(tq.size), (np.minimum(w, 0.0) if ph.regenerating else np.maximum(w, 0.0))
        else:
            pe = np.maximum(cycle.pulse_power_w, np.maximum(w, 0.0) / eta_c)
            pm = np.minimum(w - eta_c * pe, 0.0)
        fine = np.linspace(tq[0], tq[-1], 101)
        pm_fine = np.interp(fine, tq, pm)
        rate = np.asarray(model.soc_rate(p, model.battery_power_any_sign(p, np.full(fine.size, v_e), pm_fine)),
                          dtype=float)
        cum = soc + np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(fine))))
        out.append(PhaseTrajectory(tq, s_start + v_e * (tq - start), np.full(tq.size, v_e), np.interp(tq, fine, cum),
                                   pe, pm))
        soc, start, s_start = float(cum[-1]), start + dur, s_start + v_e * dur
    return out


def _restrict(ph: PhaseTrajectory, t_from: float, n: int, dt: float, ds: float) -> PhaseTrajectory:
    """The part of a phase after ``t_from`` on n LGL points, times and distances moved by -dt, -ds."""
    t0, t1 = float(ph.t_s[0]), float(ph.t_s[-1])
    a = min(max(t_from, t0), t1)
    tau_old = lgl_nodes(ph.t_s.size)
    t_new = a + (lgl_nodes(n) + 1.0) * (t1 - a) / 2.0
    tau = 2.0 * (t_new - t0) / (t1 - t0) - 1.0 if t1 > t0 else np.zeros(n)
    values = np.column_stack([ph.distance_m, ph.speed_mps, ph.soc, ph.engine_power_w, ph.motor_power_w])
    v = lagrange_interpolate(tau_old, values, np.clip(tau, -1.0, 1.0))
    return PhaseTrajectory(t_new - dt, v[:, 0] - ds, v[:, 1], v[:, 2], v[:, 3], v[:, 4])


def shifted_start(old: list[PhaseTrajectory], old_spec: ProblemSpec, spec: ProblemSpec, elapsed_s: float,
                  cycle: ReferenceCycle) -> list[PhaseTrajectory] | None:
    """The warm start: the previous plan from ``elapsed_s`` on, fitted to the new structure (the phases of
    :func:`shifted_start_sources`)."""
    shifted = shifted_start_sources(old, old_spec, spec, elapsed_s, cycle)
    return None if shifted is None else shifted[0]


def shifted_start_sources(old: list[PhaseTrajectory], old_spec: ProblemSpec, spec: ProblemSpec, elapsed_s: float,
                          cycle: ReferenceCycle) -> tuple[list[PhaseTrajectory], list[int | None]] | None:
    """(the warm start, the phase of the previous plan each of its phases comes from: None for a moment):
    the previous plan from ``elapsed_s`` on, fitted to the new structure.

    Phases that have ended are dropped, the current one is cut at the elapsed time, and the orbit's last
    cycle is repeated at the end where the new structure has one more (after a pulse ended). None if the
    previous plan does not reach the elapsed time or the structures do not match.
    """
    end = float(old[-1].t_s[-1])
    if not 0.0 <= elapsed_s < end:
        return None
    q_now = next(q for q, ph in enumerate(old) if ph.t_s[-1] > elapsed_s)
    s_now = float(_restrict(old[q_now], elapsed_s, 3, 0.0, 0.0).distance_m[0])
    engine = [(o.free_speed, o.engine_off, o.regenerating) for o in old_spec.phases]
    kept = list(range(q_now, len(old)))
    # drop a speed transient the new structure does not have; add none (the new one starts as a moment)
    new_kinds = [(ph.free_speed, ph.engine_off, ph.regenerating) for ph in spec.phases]
    if engine[kept[0]][0] and not new_kinds[0][0]:
        kept = kept[1:]
    if not kept:
        return None
    offset = 1 if new_kinds[0][0] and not engine[kept[0]][0] else 0      # room for a transient of a moment
    # no more phases than the new structure has: the old plan may have more (e.g. it still glides where
    # the engine runs now, and the new structure starts with the pulse); the kinds below then disagree
    kept = kept[:len(spec.phases) - offset]
    out = [_restrict(old[q], elapsed_s, spec.phases[i + offset].n_points, elapsed_s, s_now)
           for i, q in enumerate(kept)]
    kinds, sources = [engine[q] for q in kept], list(kept)
    if new_kinds[0][0] and not engine[kept[0]][0]:        # a transient of a moment at the start
        first = out[0]
        moment = PhaseTrajectory(np.linspace(0.0, 0.0, spec.phases[0].n_points), np.zeros(spec.phases[0].n_points),
                                 np.full(spec.phases[0].n_points, first.speed_mps[0]),
                                 np.full(spec.phases[0].n_points, first.soc[0]),
                                 np.full(spec.phases[0].n_points, first.engine_power_w[0]),
                                 np.full(spec.phases[0].n_points, min(first.motor_power_w[0], 0.0)))
        out, kinds, sources = [moment] + out, [new_kinds[0]] + kinds, [None] + sources
    # the orbit's cycle: the last pulse and what follows it (P G, or P R G R with regenerating phases)
    cycle_len = len(spec.phases) - max(q for q, kind in enumerate(new_kinds) if not (kind[0] or kind[1]))
    while len(out) < len(spec.phases) and len(out) >= cycle_len:   # repeat the last cycle at the end
        last = out[-cycle_len:]
        t_end, s_end = float(last[-1].t_s[-1]), float(last[-1].distance_m[-1])
        dt, ds = t_end - float(last[0].t_s[0]), s_end - float(last[0].distance_m[0])
        for ph in last:
            out.append(PhaseTrajectory(ph.t_s + dt, ph.distance_m + ds, ph.speed_mps.copy(), ph.soc.copy(),
                                       ph.engine_power_w.copy(), ph.motor_power_w.copy()))
        kinds += kinds[-cycle_len:]
        sources += sources[-cycle_len:]
    out, kinds, sources = out[:len(spec.phases)], kinds[:len(spec.phases)], sources[:len(spec.phases)]
    if kinds != new_kinds or len(out) != len(spec.phases):
        return None
    # each phase on the new structure's number of points
    out = [ph if ph.t_s.size == sp.n_points else _restrict(ph, float(ph.t_s[0]), sp.n_points, 0.0, 0.0)
           for ph, sp in zip(out, spec.phases)]
    return out, sources


# --- the hold candidate and the common measure ----------------------------------------------------------

def kinetic_fuel_equivalent_l(p: HEVParams, v_end_mps: float, target_speed_mps: float) -> float:
    """Fuel (l) that brings the vehicle from v_end back to the target: 1/2 M (v_e^2 - v_end^2) at the
    sweet-spot efficiency through the CVT (negative, a credit, if it ends faster)."""
    eta = model.best_efficiency_point(p)[1] * p.vehicle.cvt_efficiency
    return 0.5 * p.vehicle.mass * (target_speed_mps ** 2 - v_end_mps ** 2) / eta / p.fuel.energy_per_litre


def corrected_fuel_l(p: HEVParams, fuel_l: float, starts: int, start_penalty_l: float, soc_from: float,
                     soc_to: float, v_end_mps: float, target_speed_mps: float) -> float:
    """The one measure by which a plan and the hold candidate are compared: fuel burnt, start penalties,
    and the fuel equivalents of the SOC (:func:`~.drive.soc_fuel_equivalent_l`) and of the speed left at
    the end (:func:`kinetic_fuel_equivalent_l`), l."""
    return (fuel_l + starts * start_penalty_l + soc_fuel_equivalent_l(p, soc_from, soc_to, target_speed_mps)
            + kinetic_fuel_equivalent_l(p, v_end_mps, target_speed_mps))


@dataclass
class HoldCandidate:
    """Holding the target from the measured state (the baseline cruise control on the model), sampled."""

    step_s: float
    engine_power_w: np.ndarray
    motor_power_w: np.ndarray
    fuel_l: float
    distance_m: float
    final_speed_mps: float
    final_soc: float
    starts: int
    speed_mps: np.ndarray | None = None      # the model's speed and SOC at the start of each step
    soc: np.ndarray | None = None


def hold_candidate(p: HEVParams, v0: float, soc0: float, target_speed_mps: float, soc_end: float,
                   duration_s: float, grade: GradePreview | None, engine_on: bool) -> HoldCandidate:
    """Drive the model (no mass error) on the road ahead under :class:`~.drive.BaselineCruiseController`
    for ``duration_s``, charge-sustaining towards ``soc_end``; at HOLD_STEP_S. By the compiled copy of the same
    steps once there is one (:mod:`.hold`: the same numbers)."""
    road = grade.to_profile(0.0) if grade is not None and np.any(grade.values != 0.0) else None
    # the plant and the controller check the request (and clip the SOC) for the compiled path too
    plant = VehiclePlant(p, v0, min(max(soc0, p.battery.soc_min), p.battery.soc_max), road=road,
                         max_substep_s=HOLD_STEP_S)
    ctrl = BaselineCruiseController(p, target_speed_mps, soc_reference=soc_end)
    n = max(1, int(math.ceil(duration_s / HOLD_STEP_S)))
    if n <= hold.STEPS and (road is None or road.constant_percent is None):
        points = 0 if road is None else road.distance_m.size
        compiled = hold.compiled_hold(p, HOLD_STEP_S, ENGINE_ON_THRESHOLD_W, points)
        reference = plant.state.soc if ctrl.soc_reference is None else ctrl.soc_reference
        result = (hold.run(compiled, p, plant.state.speed_mps, plant.state.soc, ctrl.target_speed_mps, reference, n,
                           engine_on, road) if compiled is not None else None)
        if result is not None:
            pe, pm, speed, soc, distance, final_speed, final_soc, fuel, starts = result
            return HoldCandidate(HOLD_STEP_S, pe, pm, fuel, distance, final_speed, final_soc, starts, speed, soc)
    pe, pm, speed, soc = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    starts, on = 0, engine_on
    for k in range(n):
        st = plant.state
        speed[k], soc[k] = st.speed_mps, st.soc
        meas = Measurement(st.t_s, st.distance_m, st.speed_mps, st.soc)
        applied = plant.step(*ctrl.command(meas, plant.grade_percent(), HOLD_STEP_S), HOLD_STEP_S)
        pe[k], pm[k] = applied.engine_power_w, applied.motor_power_w + applied.brake_power_w
        now_on = applied.engine_power_w > ENGINE_ON_THRESHOLD_W
        starts += int(now_on and not on)
        on = now_on
    st = plant.state
    return HoldCandidate(HOLD_STEP_S, pe, pm, st.fuel_l, st.distance_m, st.speed_mps, st.soc, starts, speed, soc)


# --- the planner ------------------------------------------------------------------------------------------

class HoldReason(enum.Enum):
    """Why a closed-loop plan is the hold candidate."""

    CYCLE_DOES_NOT_PAY = 'cycle_does_not_pay'    # pulse-and-glide saves nothing at this target: no NLP tried
    CHEAPER = 'cheaper'                          # the confirmed NLP plan was no cheaper than holding the target
    NO_PLAN_CONFIRMED = 'no_plan_confirmed'      # every NLP start was refused (solver, check or budget)


@dataclass
class HorizonPlan:
    """One closed-loop plan (SI units; times from the measurement). ``kind``: 'pulse_glide' (an NLP plan,
    forward-simulated) or 'hold' (the hold candidate, for ``hold_reason``)."""

    kind: str
    target_speed_mps: float
    horizon_s: float
    corrected_fuel_l: float             # by corrected_fuel_l
    distance_m: float
    hold_corrected_fuel_l: float
    hold_distance_m: float
    engine_starts: int
    solve_time_s: float
    start: str                          # 'warm', 'mechanism' or 'hold'
    converged: bool
    iterations: int
    plan: Plan | None = None            # the NLP plan ('pulse_glide')
    hold: HoldCandidate | None = None
    rejected: dict = field(default_factory=dict)
    spec: ProblemSpec | None = None
    params: HEVParams | None = field(default=None, repr=False)   # the model's vehicle (engine speed, CVT)
    hold_reason: HoldReason | None = None                        # set on a hold plan

    @property
    def fallback(self) -> bool:
        """A hold plan for want of a confirmed pulse-and-glide plan (not because holding is cheaper)."""
        return self.hold_reason is HoldReason.NO_PLAN_CONFIRMED

    @property
    def corrected_l_per_100km(self) -> float:
        return model.l_per_100km(self.corrected_fuel_l, self.distance_m)

    @property
    def out_of_time(self) -> bool:
        """An NLP start was stopped by, or not tried for, the wall-time budget: the plan depends on the
        machine's speed and load. A drive none of whose plans ran out of time is deterministic."""
        return any(reason in OUT_OF_TIME_REASONS for reason in self.rejected.values())

    @property
    def hold_corrected_l_per_100km(self) -> float:
        return model.l_per_100km(self.hold_corrected_fuel_l, self.hold_distance_m)

    def resample(self, period_s: float) -> dict:
        """Setpoints on t_k = k period_s from the measurement, the keys of :meth:`~.planner.Plan.resample`
        (``t_s``, ``engine_power_w``, ``motor_power_w``, ``speed_mps``, ``soc``, ``engine_speed_radps``,
        ``cvt_ratio``). A hold plan's powers are held over each of its steps; its speed and SOC are the
        model's at the start of the step (piecewise constant, exact at the step boundaries)."""
        if self.plan is not None:
            return self.plan.resample(period_s)
        h = self.hold
        n = int(math.floor(h.step_s * h.engine_power_w.size / period_s + 1e-9)) + 1
        t = np.arange(n) * period_s
        k = np.minimum((t / h.step_s + 1e-9).astype(int), h.engine_power_w.size - 1)
        out = {'t_s': t, 'engine_power_w': h.engine_power_w[k], 'motor_power_w': h.motor_power_w[k]}
        if h.speed_mps is not None:
            p = self.params or load_params()
            pe, v = out['engine_power_w'], h.speed_mps[k]
            on = pe > ENGINE_ON_THRESHOLD_W
            out.update(speed_mps=v, soc=h.soc[k],
                       engine_speed_radps=np.where(on, model.engine_speed_radps(p, pe), 0.0),
                       cvt_ratio=np.where(on, model.cvt_ratio(p, v, pe), 0.0))
        return out


@dataclass(frozen=True)
class _PlanRequest:
    """One checked request of :meth:`HorizonPlanner.plan` (SI units; soc_in: the SOC inside its limits)."""

    v0: float
    soc0: float
    soc_in: float
    target: float
    gap_m: float
    soc_end: float
    engine_on: bool
    first_min_s: float
    cycle: ReferenceCycle


class HorizonPlanner:
    """Plans the closed-loop problem for one mode and target; reuse it for every re-plan of a drive.

    Parameters
    ----------
    params : HEVParams, optional
        The model's vehicle; default the bundled file.
    mode : {'free', 'fixed'}
    horizon_s : float
        Nominal horizon, s: the plan holds max(1, round(horizon / period)) cycles after the current phase.
    nodes_per_phase : int
    start_penalty_l, min_on_s, min_off_s : float
        Engine-start fuel penalty (l) and minimum engine-on/off durations (s); defaults above.
    max_accel_mps2 : float
        Acceleration cap of every phase (default: the baseline cruise control's 1 m/s^2).
    speed_band_mps : (lo, hi), optional
        Absolute speed band; or ``speed_band_percent`` (lo, hi) in per cent of the target (e.g. (-20, 20)).
        Default: the vehicle's speed range.
    preview_m, preview_step_m : float
        Grade preview the NLP takes (length from the speed band and horizon if None), m.
    grade_rounding_steps : float, optional
        r > 0: the NLP's grade joins its samples with their corners rounded over r steps
        (:func:`~.road.preview_grade`); 0: linear between them. Default: the mode's
        DEFAULT_GRADE_ROUNDING_STEPS (free 0.5, fixed 0).
    max_wall_time_s : float
        Budget of one :meth:`plan`, s.
    """

    def __init__(self, params: HEVParams | None = None, mode: str = 'free', horizon_s: float = DEFAULT_HORIZON_S,
                 *, nodes_per_phase: int = DEFAULT_NODES, start_penalty_l: float = DEFAULT_START_PENALTY_L,
                 min_on_s: float = DEFAULT_MIN_ON_S, min_off_s: float = DEFAULT_MIN_OFF_S,
                 max_accel_mps2: float = BASELINE_MAX_ACCEL_MPS2, speed_band_mps=None, speed_band_percent=None,
                 preview_step_m: float = DEFAULT_PREVIEW_STEP_M, grade: bool = True,
                 grade_rounding_steps: float | None = None,
                 max_wall_time_s: float = DEFAULT_MAX_WALL_TIME_S, max_iter: int = 300):
        if mode not in ('free', 'fixed'):
            raise InvalidRequest(f"mode must be 'free' or 'fixed', got {mode!r}")
        if grade_rounding_steps is None:
            grade_rounding_steps = DEFAULT_GRADE_ROUNDING_STEPS[mode]
        for name, value in (('horizon_s', horizon_s), ('start_penalty_l', start_penalty_l), ('min_on_s', min_on_s),
                            ('min_off_s', min_off_s), ('max_accel_mps2', max_accel_mps2),
                            ('max_wall_time_s', max_wall_time_s), ('grade_rounding_steps', grade_rounding_steps)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise InvalidRequest(f'{name} must be a finite number >= 0, got {value!r}')
        if not 5.0 <= horizon_s <= 600.0:
            raise InvalidRequest(f'horizon_s must be within [5, 600] s, got {horizon_s:g}')
        if not max_accel_mps2 > 0:
            raise InvalidRequest('max_accel_mps2 must be positive')
        self.params = params or load_params()
        self.mode = mode
        self.horizon_s = float(horizon_s)
        self.nodes = int(nodes_per_phase)
        self.start_penalty_l, self.min_on_s, self.min_off_s = float(start_penalty_l), float(min_on_s), float(min_off_s)
        self.max_accel_mps2 = float(max_accel_mps2)
        self.grade_rounding_steps = float(grade_rounding_steps)
        self.speed_band_mps, self.speed_band_percent = speed_band_mps, speed_band_percent
        self.preview_step_m = float(preview_step_m)
        self.grade = bool(grade)
        self.max_wall_time_s = float(max_wall_time_s)
        self.max_iter = int(max_iter)
        self._transcriptions: dict[ProblemSpec, Transcription] = {}
        self._last = None                 # (spec, phases, solution x) of the last confirmed NLP plan
        self.min_target_speed_mps, self.max_target_speed_mps = pulse_cycles.cruise_speed_range_mps(self.params)

    # --- structure -------------------------------------------------------------------------------------

    def cycle(self, target_speed_mps: float) -> ReferenceCycle:
        return reference_cycle(self.params, self.mode, float(target_speed_mps), self.start_penalty_l,
                               self.min_on_s, self.min_off_s)

    def band(self, target_speed_mps: float) -> tuple[float, float]:
        """(v_min, v_max) of the plans, m/s."""
        lo, hi = self.params.vehicle.min_speed * 1.05, self.params.max_speed
        if self.speed_band_mps is not None:
            lo, hi = max(lo, self.speed_band_mps[0]), min(hi, self.speed_band_mps[1])
        if self.speed_band_percent is not None:
            lo = max(lo, target_speed_mps * (1 + self.speed_band_percent[0] / 100.0))
            hi = min(hi, target_speed_mps * (1 + self.speed_band_percent[1] / 100.0))
        return float(lo), float(hi)

    def spec(self, target_speed_mps: float, engine_on: bool, transient: bool = False,
             regenerate: bool | tuple[bool, ...] = False) -> ProblemSpec:
        """The closed-loop structure for this target and engine state; fixed mode: ``transient`` (a speed
        transient first) and ``regenerate`` (regenerating phases on a road ahead with descents: see
        :meth:`regeneration`)."""
        cycle = self.cycle(target_speed_mps)
        cycles = max(1, int(round(self.horizon_s / cycle.period_s)))
        nominal = cycles * cycle.period_s
        n_grade = 0
        if self.grade:
            reach = min(self.band(target_speed_mps)[1], 1.5 * target_speed_mps) * 2.0 * nominal
            n_grade = int(math.ceil(reach / self.preview_step_m)) + 2
        # free mode: the horizon is free (the cost's reference rate sets it); fixed mode: held at the nominal
        # length, since a two-level cycle's fuel per second does not depend on its period and a free horizon
        # would only be stretched to its bound (postponing the glide, the SOC drifting)
        lo, hi = (0.5, 2.0) if self.mode == 'free' else (1.0, 1.0)
        floor = PULSE_MIN_POWER_FRACTION * min(model.best_efficiency_point(self.params)[0], max(
            0.0, float(model.engine_power_cap_w(self.params, 0.7 * cycle.v_low_mps))))
        if not (self.mode == 'fixed' and n_grade > 0):
            regenerate = False
        nodes = self.nodes
        spec = horizon_spec(self.mode, nominal, cycles, engine_on=engine_on, transient=transient, n_points=nodes,
                            pulse_min_power_w=floor,
                            min_on_s=self.min_on_s, min_off_s=self.min_off_s, max_accel_mps2=self.max_accel_mps2,
                            start_penalty_l=self.start_penalty_l, preview_samples=n_grade,
                            preview_step_m=self.preview_step_m, preview_rounding_steps=self.grade_rounding_steps,
                            min_horizon_fraction=lo, max_horizon_fraction=hi, regenerate=regenerate)
        return spec

    def regeneration(self, req: '_PlanRequest', grade_preview: GradePreview | None,
                     transient: bool) -> tuple[bool | tuple[str, ...], list[PhaseTrajectory] | None]:
        """(regenerating phases of the plan, its cold start): the first is ``regenerate`` of
        :func:`~.problem.horizon_spec`, False on a flat road ahead (exactly the structure without them), in free
        mode, or where the road needs no regenerating phase; else the engine-off blocks' patterns of
        :func:`hill_schedule`, the cold start on the road ahead, whose :func:`scheduled_start` is the second
        (None with False)."""
        if not (self.mode == 'fixed' and self.grade and grade_preview is not None
                and np.any(np.asarray(grade_preview.values) != 0.0)):
            return False, None
        base = self.spec(req.target, req.engine_on, transient)
        if len(base.phases) - int(transient) > 3:       # more than one pulse: not a structure it knows
            return False, None
        grade = self._nlp_grade(base, grade_preview)
        schedule = hill_schedule(self.params, base, req.cycle, req.v0, req.soc_in, req.soc_end, grade,
                                 req.first_min_s, self.min_on_s, self.min_off_s, self._soc_band(req))
        if schedule is None or 'R' not in ''.join(schedule[0]):
            return False, None
        patterns, durations = schedule
        spec = self.spec(req.target, req.engine_on, transient, patterns)
        return patterns, scheduled_start(self.params, spec, req.cycle, req.v0, req.soc_in, req.soc_end, grade,
                                         durations)

    def transcription(self, spec: ProblemSpec) -> Transcription:
        if spec not in self._transcriptions:
            self._transcriptions[spec] = Transcription(self.params, spec, max_iter=self.max_iter,
                                                       max_wall_time_s=self.max_wall_time_s, tol=NLP_TOL)
        return self._transcriptions[spec]

    def prepare(self, target_speed_mps: float) -> None:
        """Build the NLPs a drive at this target needs (engine on and off now; in fixed mode with and
        without the speed transient), each with its warm-start solvers (IPOPT's and :mod:`.interior`'s),
        so that no re-plan pays for a build (about half a second for an NLP, 0.2 s for each warm-start
        solver). The fixed-mode structures with regenerating phases depend on the road ahead: each is built
        by the first re-plan that needs it (that re-plan then runs out of its budget and holds the target)."""
        for engine_on in (False, True):
            for transient in ((False, True) if self.mode == 'fixed' else (False,)):
                tr = self.transcription(self.spec(target_speed_mps, engine_on, transient))
                _ = tr.warm_solver          # built on first use: here rather than in a re-plan
                _ = tr.barrier_newton

    def preview_length_m(self, target_speed_mps: float) -> float:
        """How far ahead the plans read the grade (beyond it the road is taken as flat), m."""
        n = self.spec(target_speed_mps, False).closed_loop.preview_samples
        return max(n - 1, 0) * self.preview_step_m

    def _grade_samples(self, spec: ProblemSpec, preview: GradePreview | None) -> np.ndarray:
        n = spec.closed_loop.preview_samples
        if n == 0:
            return np.zeros(0)
        if preview is None:
            return np.zeros(n)
        return np.asarray(preview.grade_percent(self.preview_step_m * np.arange(n)), dtype=float)

    def _nlp_grade(self, spec: ProblemSpec, preview: GradePreview | None) -> GradePreview:
        """The road ahead as the NLP of ``spec`` sees it: its grade samples, joined with its rounding."""
        return GradePreview(self.preview_step_m, 0.0, self._grade_samples(spec, preview),
                            spec.closed_loop.preview_rounding_steps)

    # --- a plan ----------------------------------------------------------------------------------------

    def plan(self, v0_mps: float, soc0: float, target_speed_mps: float, grade_preview: GradePreview | None = None,
             gap_m: float = 0.0, *, soc_reference: float | None = None, engine_on: bool | None = None,
             first_min_s: float = 0.0, elapsed_s: float | None = None) -> HorizonPlan:
        """Plan from the measured speed (m/s) and SOC for a target (mean) speed (m/s) on the grade ahead.

        ``gap_m``: how far the vehicle is behind a virtual vehicle at the target (closed by the end of the
        plan). ``soc_reference``: the SOC the drive sustains (default: soc0); each plan ends at it, or
        SOC_END_STEP from soc0 towards it. ``engine_on``: the engine runs now (default False);
        ``first_min_s``: how much longer the current engine state must last. ``elapsed_s``: time since the
        previous plan of this planner (warm start from it); None: cold. Raises
        :class:`~.planner.InvalidRequest` for bad input; otherwise always returns a plan (the hold candidate
        if no NLP point is confirmed in time).
        """
        started = time.perf_counter()
        req = self._request(v0_mps, soc0, target_speed_mps, gap_m, soc_reference, engine_on, first_min_s)
        rejected, iterations, candidate = {}, 0, None
        if req.cycle.pays:
            candidate, iterations = self._solve_nlp(req, grade_preview, elapsed_s, started + self.max_wall_time_s,
                                                    rejected)
        self._last = candidate[1:] if candidate is not None else None
        result = self._choose(req, candidate, grade_preview, rejected, iterations)
        result.solve_time_s = time.perf_counter() - started
        return result

    # --- the steps of a plan ---------------------------------------------------------------------------

    def _request(self, v0, soc0, target, gap_m, soc_reference, engine_on, first_min_s) -> '_PlanRequest':
        """The checked request: measured state inside the model's limits, the gap clipped, the terminal SOC."""
        v0, soc0, target = self._validate(v0, soc0, target)
        b = self.params.battery
        soc_in = min(max(soc0, b.soc_min + 1e-6), b.soc_max - 1e-6)
        soc_ref = soc0 if soc_reference is None else float(soc_reference)
        soc_end = float(np.clip(soc_in + np.clip(soc_ref - soc_in, -SOC_END_STEP, SOC_END_STEP),
                                b.soc_min + 0.01, b.soc_max - 0.01))
        return _PlanRequest(v0=v0, soc0=soc0, soc_in=soc_in, target=target,
                            gap_m=float(np.clip(gap_m, -GAP_LIMIT_S * target, GAP_LIMIT_S * target)),
                            soc_end=soc_end, engine_on=bool(engine_on), first_min_s=max(0.0, float(first_min_s)),
                            cycle=self.cycle(target))

    def _parameters(self, req: '_PlanRequest', spec: ProblemSpec, grade: GradePreview) -> np.ndarray:
        """The values of CLOSED_LOOP_PARAMETERS and the grade samples (``grade``: :meth:`_nlp_grade`)."""
        b, cycle = self.params.battery, req.cycle
        lo, hi = self.band(req.target)
        values = {'v0_mps': req.v0, 'soc_end': req.soc_end, 'gap_m': req.gap_m, 'first_min_s': req.first_min_s,
                  'ref_rate_l_per_s': cycle.rate_l_per_s, 'v_min_mps': lo, 'v_max_mps': hi,
                  'v_end_mps': cycle.v_low_mps, 'v_end_max_mps': cycle.v_high_mps,
                  'transient_direction': float(np.sign(req.target - req.v0)) if spec.phases[0].free_speed else 0.0,
                  'soc_low': b.soc_min, 'soc_high': b.soc_max}
        if self.mode == 'fixed':     # the orbit's SOC swing from SOC_end, with a margin, and room for now
            values['soc_low'], values['soc_high'] = self._soc_band(req)
        return np.concatenate(([values[k] for k in CLOSED_LOOP_PARAMETERS], grade.values))

    def _soc_band(self, req: '_PlanRequest') -> tuple[float, float]:
        """Fixed mode: the plan's SOC band, the orbit's swing from SOC_end with a margin, and room for now."""
        b, cycle = self.params.battery, req.cycle
        margin = SOC_BAND_MARGIN * cycle.soc_swing
        return (max(b.soc_min, min(req.soc_end - margin, req.soc_in)),
                min(b.soc_max, max(req.soc_end + cycle.soc_swing + margin, req.soc_in)))

    def _starts(self, req: '_PlanRequest', spec: ProblemSpec, elapsed_s, cold=None) -> list:
        """(label, guess, multipliers) in the order tried: the last plan shifted, with its multipliers when the
        structure is the same ('warm'), then without them ('shifted': where the structure differs, the last
        optimum's multipliers carried onto it phase by phase, for Newton's method on the barrier problem only),
        then the cold start 'mechanism': ``cold`` if given (on a grade with regenerating phases, the
        :func:`scheduled_start` of :meth:`regeneration`), else :func:`mechanism_start`, as a function that makes
        it (most re-plans never try it). ``multipliers``: {'lam_x0', 'lam_g0'} or None."""
        starts = []
        if elapsed_s is not None and self._last is not None:
            shifted = shifted_start_sources(self._last[1], self._last[0], spec, float(elapsed_s), req.cycle)
            if shifted is not None:
                warm, sources = shifted
                last, carried = self._last[2], None
                if self._last[0] == spec:
                    starts.append(('warm', warm, {'lam_x0': last.lam_x, 'lam_g0': last.lam_g}))
                else:
                    carried = dict(zip(('lam_x0', 'lam_g0'), self.transcription(spec).carry_multipliers(
                        self.transcription(self._last[0]), last.lam_x, last.lam_g, sources)))
                starts.append(('shifted', [PhaseTrajectory(*(np.copy(a) for a in (
                    ph.t_s, ph.distance_m, ph.speed_mps, ph.soc, ph.engine_power_w, ph.motor_power_w)))
                    for ph in warm], carried))
        if cold is None:
            starts.append(('mechanism', lambda: mechanism_start(self.params, spec, req.cycle, req.v0, req.soc_in,
                                                                 req.soc_end), None))
        else:
            starts.append(('mechanism', cold, None))
        return starts

    def _solve_nlp(self, req: '_PlanRequest', grade_preview, elapsed_s, deadline: float, rejected: dict):
        """((label, spec, solution, check) of the first confirmed start or None, IPOPT iterations)."""
        transient = self.mode == 'fixed' and abs(req.v0 - req.target) > SPEED_AT_TARGET_MPS
        patterns, hill_start = self.regeneration(req, grade_preview, transient)
        spec = self.spec(req.target, req.engine_on, transient, patterns)
        tr = self.transcription(spec)
        grade = self._nlp_grade(spec, grade_preview)
        parameters = self._parameters(req, spec, grade)
        flat = not np.any(grade.values)
        tolerances = {'soc_tol': PLAN_SOC_TOL, 'rtol': PLAN_SIM_RTOL,
                      **({} if flat else {'speed_rel_tol': PLAN_GRADE_SPEED_REL_TOL})}
        starts = self._starts(req, spec, elapsed_s, hill_start)
        iterations = 0
        for i, (label, guess, start_multipliers) in enumerate(starts):
            now = time.perf_counter()
            if now > deadline:
                rejected[label] = NO_TIME_LEFT
                continue
            # an attempt but the last gets half of what is left, so that a stalled one leaves time for the next
            attempt_deadline = deadline if i == len(starts) - 1 else now + 0.5 * (deadline - now)
            if callable(guess):
                guess = guess()
            guess[0].speed_mps[0], guess[0].soc[0] = req.v0, req.soc_in
            # IPOPT's warm start only on the same structure ('shifted' then starts without multipliers)
            multipliers = start_multipliers if label == 'warm' else {}
            sol = None
            if flat and start_multipliers is not None:
                # Newton's method on the barrier problem first (:mod:`.interior`), IPOPT if it fails; where the
                # preview is flat only: on a grade the road's new stretch moves the optimum, the attempt converged
                # in half the re-plans of the hilly drive, and the NLP's functions cost 10x
                sol = tr.solve_barrier(req.target, req.soc_in, guess, deadline=attempt_deadline,
                                       parameters=parameters, **start_multipliers)
                if sol is None:
                    rejected[f'{label}/barrier'] = tr.barrier_newton.last_failure
            if sol is None:
                sol = tr.solve(req.target, req.soc_in, guess, deadline=attempt_deadline, parameters=parameters,
                               **multipliers)
            iterations += sol.iterations
            if not sol.success:
                rejected[label] = f'IPOPT: {sol.status}'
                continue
            check, problem = confirm(self.params, sol.phases, req.target, grade=None if flat else grade, **tolerances)
            if problem is not None:
                rejected[label] = problem
                continue
            return (label, spec, sol.phases, sol, check), iterations
        return None, iterations

    def _choose(self, req: '_PlanRequest', candidate, grade_preview, rejected: dict, iterations: int) -> HorizonPlan:
        """The NLP plan if it is no dearer than holding the target (by corrected_fuel_l per distance), else
        the hold plan, over the NLP plan's horizon (or the nominal one)."""
        p, target = self.params, req.target
        horizon = (sum(float(ph.t_s[-1] - ph.t_s[0]) for ph in candidate[2]) if candidate is not None
                   else self.horizon_s)
        hold = hold_candidate(p, req.v0, req.soc0, target, req.soc_end, horizon, grade_preview, req.engine_on)
        hold_cost = corrected_fuel_l(p, hold.fuel_l, hold.starts, self.start_penalty_l, req.soc_end, hold.final_soc,
                                     hold.final_speed_mps, target)
        common = dict(target_speed_mps=target, horizon_s=horizon, hold_corrected_fuel_l=hold_cost,
                      hold_distance_m=hold.distance_m, solve_time_s=0.0, iterations=iterations, hold=hold,
                      rejected=rejected, params=p)
        if candidate is not None:
            label, spec, phases, sol, check = candidate
            last = phases[-1]
            fuel = planned_fuel_l(p, phases)
            starts = spec.closed_loop.engine_starts(spec)
            cost = corrected_fuel_l(p, fuel, starts, self.start_penalty_l, req.soc_end, float(last.soc[-1]),
                                    float(last.speed_mps[-1]), target)
            distance = float(last.distance_m[-1])
            if model.l_per_100km(cost, distance) <= model.l_per_100km(hold_cost, hold.distance_m):
                cs_power, cs_fuel = model.constant_speed_fuel(p, target)
                plan = Plan(mode=self.mode, target_speed_mps=target, soc0=req.soc_in, horizon_s=horizon,
                            fuel_l_per_100km=model.l_per_100km(fuel, distance), cs_fuel_l_per_100km=float(cs_fuel),
                            cs_engine_power_w=float(cs_power), knot_times_s=list(sol.knot_times_s),
                            converged=sol.converged, solve_time_s=0.0, phases=phases,
                            charging_modes=sol.charging_modes, start=label, iterations=iterations,
                            forward_sim=check, rejected=rejected, _params=p)
                return HorizonPlan(kind='pulse_glide', corrected_fuel_l=cost, distance_m=distance,
                                   engine_starts=starts, start=label, converged=sol.converged, plan=plan, spec=spec,
                                   **common)
            rejected[label] = 'no cheaper than holding the target'
            reason = HoldReason.CHEAPER
        else:
            reason = HoldReason.NO_PLAN_CONFIRMED if rejected else HoldReason.CYCLE_DOES_NOT_PAY
        return HorizonPlan(kind='hold', corrected_fuel_l=hold_cost, distance_m=hold.distance_m,
                           engine_starts=hold.starts, start='hold', converged=True, hold_reason=reason, **common)

    def validate(self, v0_mps: float, soc0: float, target_speed_mps: float) -> None:
        """Raise :class:`~.planner.InvalidRequest` if :meth:`plan` would refuse this state and target."""
        self._validate(v0_mps, soc0, target_speed_mps)

    def _validate(self, v0, soc0, target):
        try:
            v0, soc0, target = float(v0), float(soc0), float(target)
        except (TypeError, ValueError):
            raise InvalidRequest('speeds and SOC must be numbers') from None
        if not all(math.isfinite(x) for x in (v0, soc0, target)):
            raise InvalidRequest('speeds and SOC must be finite numbers')
        lo, hi = self.min_target_speed_mps, self.max_target_speed_mps
        if not lo <= target <= hi:
            raise InvalidRequest(f'target speed {target * 3.6:.1f} km/h is outside '
                                 f'[{lo * 3.6:.1f}, {hi * 3.6:.1f}] km/h, '
                                 'the speeds the engine can hold alone')
        if not self.params.vehicle.min_speed < v0 <= self.params.max_speed:
            raise InvalidRequest(f'measured speed {v0:.3f} m/s is outside the model\'s range')
        b = self.params.battery
        if not b.soc_min <= soc0 <= b.soc_max:
            raise InvalidRequest(f'SOC {soc0} is outside its limits [{b.soc_min}, {b.soc_max}] (a fraction)')
        return v0, soc0, target


# --- the controller for drive.drive ---------------------------------------------------------------------

def engine_state(engine_power_w, t0_s: float, period_s: float, t_s: float, switch_t_s: float) -> tuple[bool, float]:
    """(engine on at t_s, how long it has been in that state, s) for a vehicle that follows engine power setpoints
    sampled at ``period_s`` from ``t0_s`` (sample and hold: sample k is in force on [t_k, t_k+1); at a sample's
    time, that sample's state). A switch the setpoints schedule for now is taken as made, so that a re-plan
    then starts in the new state (the setpoints kept the minimum durations) rather than with a phase of no
    length before it. ``switch_t_s``: the last switch before these setpoints (if they have none up to t_s)."""
    on = np.asarray(engine_power_w) > ENGINE_ON_THRESHOLD_W
    k = max(min(int(math.floor((t_s - t0_s) / period_s + 1e-9)), on.size - 1), 0)
    changes = np.flatnonzero(on[1:k + 1] != on[:k])
    since = t0_s + (changes[-1] + 1) * period_s if changes.size else switch_t_s
    return bool(on[k]), t_s - since


class HorizonController(RecedingHorizonController):
    """:class:`HorizonPlanner` in the drive harness: re-plans from each measurement, warm from the last plan.

    It keeps what a vehicle controller knows: when it last planned, the engine state it commanded and since
    when (for the minimum on/off durations), the SOC to sustain (the first measurement's) and a virtual
    vehicle at the target that started with it (the gap closes the mean speed: s(T) = v_e T + gap).
    """

    name = 'receding_horizon'

    def __init__(self, planner: HorizonPlanner, target_speed_mps: float, setpoint_period_s: float = 0.1):
        self.planner = planner
        self.target_speed_mps = float(target_speed_mps)
        self.setpoint_period_s = float(setpoint_period_s)
        started = time.perf_counter()
        planner.prepare(self.target_speed_mps)
        self.build_time_s = time.perf_counter() - started
        self.plans: list[HorizonPlan] = []
        self._origin = None               # (t, s) of the first measurement
        self._soc_ref = None
        self._last_t = None
        self._setpoints = None
        self._switch_t = 0.0              # when the commanded engine state last changed

    def _engine_state(self, t: float) -> tuple[bool, float]:
        """(engine on now, how long it has been in that state) from the setpoints being followed
        (:func:`engine_state`)."""
        if self._setpoints is None:
            return False, math.inf
        return engine_state(self._setpoints['engine_power_w'], self._last_t, self.setpoint_period_s, t,
                            self._switch_t)

    def checkpoint(self) -> tuple:
        """What :meth:`plan` changes in the controller and its planner (the setpoints being followed, when
        they started, the engine's last switch, the warm-start point), for :meth:`restore`."""
        return self._setpoints, self._last_t, self._switch_t, self.planner._last

    def restore(self, checkpoint: tuple) -> None:
        """Back to a :meth:`checkpoint`: for a vehicle that keeps following the previous plan instead of the
        one just made (the next plan then starts warm from the plan being followed)."""
        self._setpoints, self._last_t, self._switch_t, self.planner._last = checkpoint

    def plan(self, measurement: Measurement, road_ahead: GradePreview) -> dict:
        t = measurement.t_s
        if self._origin is None:
            self._origin = (t, measurement.distance_m)
            self._soc_ref = measurement.soc
        engine_on, age = self._engine_state(t)
        if self._setpoints is not None:
            self._switch_t = t - age
        minimum = self.planner.min_on_s if engine_on else self.planner.min_off_s
        gap = self._origin[1] + self.target_speed_mps * (t - self._origin[0]) - measurement.distance_m
        elapsed = None if self._last_t is None else t - self._last_t
        try:
            result = self.planner.plan(measurement.speed_mps, measurement.soc, self.target_speed_mps, road_ahead,
                                       gap, soc_reference=self._soc_ref, engine_on=engine_on,
                                       first_min_s=max(0.0, minimum - age), elapsed_s=elapsed)
        except (InvalidRequest, PlantError) as exc:
            raise PlanningError(str(exc)) from None
        self.plans.append(result)
        self._setpoints = result.resample(self.setpoint_period_s)
        self._last_t = t
        return self._setpoints
