"""Starts of the closed-loop NLP (:func:`~.problem.horizon_spec`): the cold starts and the warm one.

* :func:`mechanism_start`: the cold start, the periodic orbit (Section V mechanism) entered from the measured
  state on a flat road, the SOC linear;
* fixed mode on a grade: :func:`hill_schedule` searches a cold start along the held speed and gives the
  engine-off blocks their regenerating phases where the road ahead needs them; :func:`scheduled_start` is
  that start;
* :func:`shifted_start_sources`: the warm start, the previous plan from the time elapsed since it, fitted to
  the new structure (and which phase of the previous plan each phase comes from, to carry its multipliers).

The orbit is given as an :class:`Orbit` (the closed-loop planner's
:class:`~hev_cruise_planner.planning.reference.ReferenceCycle`). Pure Python, no ROS.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..kinds import Mode
from ..vehicle import model, pulse_cycles
from ..vehicle.params import HEVParams
from ..vehicle.road import GradePreview
from .lgl import lagrange_interpolate, lgl_nodes
from .problem import PhaseTrajectory, ProblemSpec

# hill_schedule: stretches of the engine-off blocks shorter than this are joined to their neighbours, s
REGEN_MIN_START_S = 1.0


class Orbit(Protocol):
    """What the starts read of the periodic orbit a plan ends on (SI units)."""

    target_speed_mps: float
    period_s: float
    pulse_s: float                  # engine-on time of one period
    v_low_mps: float
    v_high_mps: float
    pulse_power_w: float            # the engine's power in the pulse


def _phase(t0: float, duration: float, n: int, states) -> PhaseTrajectory:
    """A phase on its LGL points from ``states(t_rel) -> (distance, speed, engine, motor, soc)``."""
    t = t0 + (lgl_nodes(n) + 1.0) * duration / 2.0
    s, v, pe, pm, soc = states(t - t0)
    return PhaseTrajectory(t, s, v, soc, pe, pm)


def mechanism_start(p: HEVParams, spec: ProblemSpec, cycle: Orbit, v0: float, soc0: float,
                    soc_end: float) -> list[PhaseTrajectory]:
    """The cold start: the periodic cycle entered from the measured state (flat road, SOC linear).

    Free mode: the current phase runs from v0 to where the orbit leaves it (a pulse up to v_high, a glide
    down to v_low; a moment if v0 is already beyond), then the orbit's pulses and glides. Fixed mode: the
    speed transient (if any) a straight line to the target, then the two-level cycle.
    """
    n_list = [ph.n_points for ph in spec.phases]
    v_e = cycle.target_speed_mps
    seg = []                       # (duration, states) with states relative to the segment start
    if spec.mode == Mode.FREE:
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
            if spec.mode == Mode.FIXED and ph.free_speed:
                pm = np.full(t.size, max(wheel, 0.0))
            elif spec.mode == Mode.FIXED and ph.regenerating:
                pm = np.full(t.size, min(wheel, 0.0))
            elif spec.mode == Mode.FIXED:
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


def hill_schedule(p: HEVParams, spec: ProblemSpec, cycle: Orbit, v0: float, soc0: float,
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


def scheduled_start(p: HEVParams, spec: ProblemSpec, cycle: Orbit, v0: float, soc0: float,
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


def restrict_phase(ph: PhaseTrajectory, t_from: float, n: int, dt: float, ds: float) -> PhaseTrajectory:
    """The part of a phase after ``t_from`` on n LGL points, times and distances moved by -dt, -ds."""
    t0, t1 = float(ph.t_s[0]), float(ph.t_s[-1])
    a = min(max(t_from, t0), t1)
    tau_old = lgl_nodes(ph.t_s.size)
    t_new = a + (lgl_nodes(n) + 1.0) * (t1 - a) / 2.0
    tau = 2.0 * (t_new - t0) / (t1 - t0) - 1.0 if t1 > t0 else np.zeros(n)
    values = np.column_stack([ph.distance_m, ph.speed_mps, ph.soc, ph.engine_power_w, ph.motor_power_w])
    v = lagrange_interpolate(tau_old, values, np.clip(tau, -1.0, 1.0))
    return PhaseTrajectory(t_new - dt, v[:, 0] - ds, v[:, 1], v[:, 2], v[:, 3], v[:, 4])


def shifted_start_sources(old: list[PhaseTrajectory], old_spec: ProblemSpec, spec: ProblemSpec,
                          elapsed_s: float) -> tuple[list[PhaseTrajectory], list[int | None]] | None:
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
    s_now = float(restrict_phase(old[q_now], elapsed_s, 3, 0.0, 0.0).distance_m[0])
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
    out = [restrict_phase(old[q], elapsed_s, spec.phases[i + offset].n_points, elapsed_s, s_now)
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
    out = [ph if ph.t_s.size == sp.n_points else restrict_phase(ph, float(ph.t_s[0]), sp.n_points, 0.0, 0.0)
           for ph, sp in zip(out, spec.phases)]
    return out, sources
