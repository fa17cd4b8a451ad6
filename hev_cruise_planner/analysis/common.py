"""Shared pieces of the study: a light result record, plan metrics and a verified solve of a custom spec.

The planner (:class:`~hev_cruise_planner.planning.periodic.CruisePlanner`) answers the paper's two problems. The study
also needs constrained variants (SOC-PnG with a fixed pulse power, compromise Rules A and B) that are
written as :class:`~hev_cruise_planner.ocp.problem.ProblemSpec` objects and solved here from starts built
for them, with the planner's acceptance test (:func:`~hev_cruise_planner.ocp.forward_sim.confirm`).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..ocp.forward_sim import confirm
from ..ocp.lgl import lgl_weights
from ..ocp.problem import PhaseTrajectory, ProblemSpec
from ..ocp.transcription import Transcription, cap_structure
from ..planning.plan import ENGINE_ON_THRESHOLD_W, classify
from ..vehicle import model
from ..vehicle.params import HEVParams

_LOCAL = threading.local()          # (params, structure, max_iter) -> Transcription, one cache per process and thread
DEFAULT_MAX_ITER = 3000              # IPOPT iterations per start of a study solve (see also rules.RULE_MAX_ITER)


def transcription_for(params: HEVParams, spec: ProblemSpec, max_iter: int = DEFAULT_MAX_ITER,
                      max_wall_time_s: float = 30.0) -> Transcription:
    """The transcription of ``spec``, built once per process/thread and (params, structure); building
    costs ~0.1 s. Specs that differ only in their acceleration caps share one NLP
    (:meth:`~..transcription.Transcription.for_spec`).

    CasADi solvers are not safe to call from two threads at once, hence one cache per thread.
    """
    cache = getattr(_LOCAL, 'transcriptions', None)
    if cache is None:
        cache = _LOCAL.transcriptions = {}
    key = (params, cap_structure(spec), max_iter)
    tr = cache.get(key)
    if tr is None:
        tr = Transcription(params, spec, max_iter=max_iter, max_wall_time_s=max_wall_time_s)
        cache[key] = tr
    return tr.for_spec(spec)


def pulse_metrics(p: HEVParams, phases: list[PhaseTrajectory]) -> dict:
    """Engine-on ("pulse") statistics of a trajectory at its LGL points, by LGL quadrature.

    mean_pulse_accel_mps2 is the time mean of dv/dt = eq. (4) while the engine is on (the "average
    optimal acceleration" of Fig. 8(b)); peak_pulse_accel_mps2 its largest node value.
    """
    on_time = on_energy = on_accel = 0.0
    peak = 0.0
    for ph in phases:
        dur = float(ph.t_s[-1] - ph.t_s[0])
        if dur <= 0:
            continue
        w = lgl_weights(ph.t_s.size) * dur / 2.0
        on = ph.engine_power_w > ENGINE_ON_THRESHOLD_W
        acc = np.asarray(model.acceleration(p, ph.speed_mps, ph.engine_power_w, ph.motor_power_w), float)
        on_time += float(np.sum(w[on]))
        on_energy += float(np.sum(w[on] * ph.engine_power_w[on]))
        on_accel += float(np.sum(w[on] * acc[on]))
        if np.any(on):
            peak = max(peak, float(np.max(acc[on])))
    v = np.concatenate([ph.speed_mps for ph in phases])
    soc = np.concatenate([ph.soc for ph in phases])
    horizon = float(phases[-1].t_s[-1] - phases[0].t_s[0])
    mean_v = float(phases[-1].distance_m[-1] - phases[0].distance_m[0]) / horizon
    return {
        'pulse_engine_power_kw': on_energy / on_time / 1e3 if on_time > 0 else 0.0,
        'pulse_fraction': on_time / horizon if horizon > 0 else 0.0,
        'mean_pulse_accel_mps2': on_accel / on_time if on_time > 0 else 0.0,
        'peak_pulse_accel_mps2': peak,
        'speed_swing_percent': float((v.max() - v.min()) / (2.0 * mean_v) * 100.0),
        'soc_swing_percent': float((soc.max() - soc.min()) * 100.0),
    }


@dataclass
class StrategyResult:
    """One solved (or failed) case of the study. SI units unless the name says otherwise."""

    name: str                      # e.g. 'rule_a', 'rule_b', 'soc_png_fixed_power'
    target_speed_mps: float
    success: bool
    fuel_l_per_100km: float
    cs_fuel_l_per_100km: float
    status: str = ''
    strategy: str = ''             # 'speed_png' | 'soc_png' | 'cs' (classification as in the planner)
    pulse_engine_power_kw: float = math.nan
    pulse_fraction: float = math.nan
    mean_pulse_accel_mps2: float = math.nan
    peak_pulse_accel_mps2: float = math.nan
    speed_swing_percent: float = math.nan
    soc_swing_percent: float = math.nan
    solve_time_s: float = 0.0
    start: str = ''
    settings: dict = field(default_factory=dict)
    forward_sim: dict | None = None
    phases: list[PhaseTrajectory] | None = field(default=None, repr=False)

    @property
    def fuel_saving_percent(self) -> float:
        """eta_F of eq. (26) against CS at the same speed; NaN when the case has no solution."""
        if not self.success:
            return math.nan
        return (self.cs_fuel_l_per_100km - self.fuel_l_per_100km) / self.cs_fuel_l_per_100km * 100.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop('phases')
        d['target_speed_kmh'] = self.target_speed_mps * 3.6
        d['fuel_saving_percent'] = self.fuel_saving_percent
        return d


def solve_spec(p: HEVParams, spec: ProblemSpec, name: str, v_mps: float, soc0: float,
               starts: list[tuple[str, list[PhaseTrajectory]]], settings: dict | None = None,
               keep_phases: bool = True, max_iter: int = DEFAULT_MAX_ITER) -> StrategyResult:
    """Solve ``spec`` from every start; return the cheapest point that forward simulation confirms.
    ``max_iter``: IPOPT's iteration limit per start (a start that reaches it counts as failed)."""
    t0 = time.perf_counter()
    cs_fuel = float(model.constant_speed_fuel(p, v_mps)[1])
    tr = transcription_for(p, spec, max_iter=max_iter)
    best, reasons = None, []
    for label, guess in starts:
        if guess is None:
            continue
        sol = tr.solve(v_mps, soc0, guess)
        if not sol.success:
            reasons.append(f'{label}: IPOPT {sol.status}')
            continue
        check, problem = confirm(p, sol.phases, v_mps)
        if problem is not None:
            reasons.append(f'{label}: {problem}')
            continue
        check = check.to_dict()
        if best is None or sol.fuel_l_per_100km < best[0].fuel_l_per_100km:
            best = (sol, label, check)
    elapsed = time.perf_counter() - t0
    if best is None:
        return StrategyResult(name=name, target_speed_mps=v_mps, success=False, fuel_l_per_100km=math.nan,
                              cs_fuel_l_per_100km=cs_fuel, status='; '.join(reasons) or 'no start',
                              solve_time_s=elapsed, settings=dict(settings or {}))
    sol, label, check = best
    m = pulse_metrics(p, sol.phases)
    return StrategyResult(name=name, target_speed_mps=v_mps, success=True,
                          fuel_l_per_100km=float(sol.fuel_l_per_100km), cs_fuel_l_per_100km=cs_fuel,
                          status=sol.status, strategy=classify(m['speed_swing_percent'], m['soc_swing_percent']),
                          solve_time_s=elapsed, start=label, settings=dict(settings or {}), forward_sim=check,
                          phases=sol.phases if keep_phases else None, **m)
