"""Receding-horizon pulse-and-glide: plans from the measured state, re-planned while the vehicle drives.

:class:`HorizonPlanner` solves the closed-loop problem family (:func:`~hev_cruise_planner.ocp.problem.horizon_spec`,
transcribed by :mod:`~hev_cruise_planner.ocp.transcription`): from the measured speed and SOC, a few pulse/glide
cycles over a free horizon that ends on the periodic orbit, on the grade ahead, with the speed band, the
acceleration cap, a fuel penalty per engine start and minimum engine-on/off durations. It returns a
:class:`HorizonPlan`. :class:`~.controller.HorizonController` drives it in the harness and in the node.

The pieces, each in its own module:

* :mod:`.reference`: the periodic orbit the plans end on and the reference fuel rate of the cost, from the
  Section V mechanism with the start penalty and the minimum durations; its period sets the number of cycles
  in the horizon;
* :mod:`~hev_cruise_planner.ocp.closed_loop_starts`: the NLP's starts, cold (the orbit entered from the
  measured state; in fixed mode on a grade a schedule with regenerating phases, :meth:`HorizonPlanner.regeneration`)
  and warm (the previous plan shifted by the time elapsed since it);
* every NLP point is verified by :func:`~hev_cruise_planner.ocp.forward_sim.confirm` (forward simulation, on
  the grade);
* :mod:`.hold`: what holding the target speed from the same state costs on the same road ahead (the baseline
  cruise control run on the model, at the speed that closes the gap to the virtual vehicle over the nominal
  horizon); :mod:`.choice` returns the NLP plan where it is no worse than that (by
  :func:`~hev_cruise_planner.vehicle.equivalence.corrected_fuel_l`, which counts the SOC and speed left at the
  end as fuel) and, in free mode, does not run away from the virtual vehicle.

Defaults: :mod:`.reference`'s and :mod:`.horizon_defaults`' (docs/closed_loop.md). Pure Python, no ROS.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidRequest, PlanningError
from ..kinds import Mode
from ..ocp.closed_loop_starts import hill_schedule, mechanism_start, scheduled_start, shifted_start_sources
from ..ocp.forward_sim import confirm
from ..ocp.problem import CLOSED_LOOP_PARAMETERS, PhaseTrajectory, ProblemSpec, horizon_spec
from ..ocp.transcription import Transcription
from ..sim.baseline import BASELINE_MAX_ACCEL_MPS2
from ..sim.plant import PlantError
from ..solvers.options import IPOPT_NO_WALL_TIME_S, NLP_TOL, PLAN_GRADE_SPEED_REL_TOL, PLAN_SIM_RTOL, PLAN_SOC_TOL
from ..vehicle import model, pulse_cycles
from ..vehicle.loader import load_params
from ..vehicle.params import HEVParams
from ..vehicle.road import GradePreview
from . import checks
from .chain import Attempt, Budget, Candidate, Iterations, Share, StartChain, Tally, WallClock, run_chain
from .checks import integer_in
from .choice import choose
from .cold_start import ColdStarts, better_cold_point
from .held_end import held_end_s, with_held_end
from .horizon_defaults import (
    CLOSED_LOOP_HORIZON_RANGE_S,
    CLOSED_LOOP_HORIZON_S,
    CURRENT_PHASE_MIN_S,
    DEFAULT_GRADE_ROUNDING_STEPS,
    DEFAULT_MAX_WALL_TIME_S,
    DEFAULT_NODES,
    DEFAULT_PREVIEW_STEP_M,
    GAP_LIMIT_S,
    HORIZON_FRACTION_RANGE,
    LONGEST_PLAN_FRACTION,
    PULSE_MIN_POWER_FRACTION,
    SOC_END_STEP,
    SPEED_AT_TARGET_MPS,
)
from .outcomes import HorizonPlan, PlanKind, Rejection, RejectionKind, Start
from .reference import (
    DEFAULT_MIN_OFF_S,
    DEFAULT_MIN_ON_S,
    DEFAULT_START_PENALTY_L,
    ReferenceCycle,
    plan_cycles,
    plan_horizon_s,
    reference_cycle,
)
from .sustain import plan_soc_band


@dataclass(frozen=True)
class PlanRequest:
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
    soc_reference: float                # the SOC the drive sustains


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
        Engine-start fuel penalty (l) and minimum engine-on/off durations (s); defaults in :mod:`.reference`.
    max_accel_mps2 : float
        Acceleration cap of every phase (default: the baseline cruise control's 1 m/s^2).
    speed_band_mps : (lo, hi), optional
        Absolute speed band; or ``speed_band_percent`` (lo, hi) in per cent of the target (e.g. (-20, 20)).
        Default: the vehicle's speed range.
    preview_step_m : float
        Spacing of the grade samples the NLP takes, m (their number: from the speed band and the horizon,
        :meth:`preview_length_m`).
    grade_rounding_steps : float, optional
        r > 0: the NLP's grade joins its samples with their corners rounded over r steps
        (:func:`~hev_cruise_planner.vehicle.road.preview_grade`); 0: linear between them. Default: the mode's
        DEFAULT_GRADE_ROUNDING_STEPS (free 0.5, fixed 0).
    max_wall_time_s : float
        Budget of one :meth:`plan`, s (all its attempts, each but the last with half of what is left): for a
        host that plans in real time. The plan then depends on the machine's speed and load.
    max_plan_iterations : int, optional
        If given, the budget of one :meth:`plan` instead: IPOPT iterations and Newton steps over all its
        attempts (each but the last with half of what is left), no deadline; a plan then depends on nothing
        but its inputs (for simulated drives: DEFAULT_PLAN_ITERATIONS). The wall time is still reported
        (``HorizonPlan.solve_time_s``).
    max_iter : int
        IPOPT's iteration limit of one attempt.
    keep_end : bool
        Free mode: a warm re-plan in the phase the previous plan began in keeps that plan's end (:mod:`.held_end`);
        False: every plan chooses its horizon (the car-following planner's, whose target moves).
    """

    def __init__(self, params: HEVParams | None = None, mode: Mode | str = Mode.FREE,
                 horizon_s: float = CLOSED_LOOP_HORIZON_S, *, nodes_per_phase: int = DEFAULT_NODES,
                 start_penalty_l: float = DEFAULT_START_PENALTY_L, min_on_s: float = DEFAULT_MIN_ON_S,
                 min_off_s: float = DEFAULT_MIN_OFF_S,
                 max_accel_mps2: float = BASELINE_MAX_ACCEL_MPS2, speed_band_mps=None, speed_band_percent=None,
                 preview_step_m: float = DEFAULT_PREVIEW_STEP_M, grade: bool = True,
                 grade_rounding_steps: float | None = None,
                 max_wall_time_s: float = DEFAULT_MAX_WALL_TIME_S, max_plan_iterations: int | None = None,
                 max_iter: int = 300, keep_end: bool = True):
        try:
            mode = Mode(mode)
        except (TypeError, ValueError):
            raise InvalidRequest(f"mode must be 'free' or 'fixed', got {mode!r}") from None
        if grade_rounding_steps is None:
            grade_rounding_steps = DEFAULT_GRADE_ROUNDING_STEPS[mode]
        for name, value in (('horizon_s', horizon_s), ('start_penalty_l', start_penalty_l), ('min_on_s', min_on_s),
                            ('min_off_s', min_off_s), ('max_accel_mps2', max_accel_mps2),
                            ('max_wall_time_s', max_wall_time_s), ('grade_rounding_steps', grade_rounding_steps)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise InvalidRequest(f'{name} must be a finite number >= 0, got {value!r}')
        lo_h, hi_h = CLOSED_LOOP_HORIZON_RANGE_S
        if not lo_h <= horizon_s <= hi_h:
            raise InvalidRequest(f'horizon_s must be within [{lo_h:g}, {hi_h:g}] s, got {horizon_s:g}')
        if not max_accel_mps2 > 0:
            raise InvalidRequest('max_accel_mps2 must be positive')
        if max_plan_iterations is not None:
            max_plan_iterations = integer_in(max_plan_iterations, 'max_plan_iterations', 1, 10 ** 6)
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
        self.max_plan_iterations = max_plan_iterations
        self.max_iter = int(max_iter)
        self.keep_end = bool(keep_end) and mode is Mode.FREE
        self._transcriptions: dict[ProblemSpec, Transcription] = {}
        self._last: Candidate | None = None   # the last confirmed NLP plan: the next one's warm start
        self._published: float | None = None  # the target of the last plan, if it was the NLP's (.held_end)
        self._cold = ColdStarts()             # on a grade: whether the cold start is tried, the refused point
        self.min_target_speed_mps, self.max_target_speed_mps = pulse_cycles.cruise_speed_range_mps(self.params)

    def budget(self, started: float | None = None) -> Budget:
        """A new budget for one plan (:mod:`.chain`): ``max_plan_iterations`` iterations if it is set, else
        ``max_wall_time_s`` from ``started`` (``time.perf_counter()``; default now)."""
        if self.max_plan_iterations is not None:
            return Iterations(self.max_plan_iterations)
        return WallClock(self.max_wall_time_s, started, split=True)

    @property
    def budget_text(self) -> str:
        """The budget of one plan, for people: '0.8 s' or '370 iterations'."""
        if self.max_plan_iterations is not None:
            return f'{self.max_plan_iterations} iterations'
        return f'{self.max_wall_time_s:g} s'

    def checkpoint(self):
        """What :meth:`plan` changes in the planner: the last confirmed NLP plan, the next plan's warm start, and
        the refused point that starts it where there is none (:class:`~.cold_start.ColdStarts`), and whether the
        last plan was that NLP plan (the end it keeps, :mod:`.held_end`; for :meth:`restore`)."""
        return self._last, self._cold.refused, self._published

    def restore(self, checkpoint) -> None:
        """Back to a :meth:`checkpoint` (None: no plan yet): the next plan starts warm from the point kept then."""
        self._last, self._cold.refused, self._published = (None, None, None) if checkpoint is None else checkpoint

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
             regenerate: bool | tuple[bool, ...] = False, one_cycle: bool = False) -> ProblemSpec:
        """The closed-loop structure for this target and engine state; fixed mode: ``transient`` (a speed
        transient first) and ``regenerate`` (regenerating phases on a road ahead with descents: see
        :meth:`regeneration`; such a structure, and ``one_cycle``, has one cycle)."""
        cycle = self.cycle(target_speed_mps)
        cycles = plan_cycles(self.mode, self.horizon_s, cycle.period_s, one_cycle or bool(regenerate))
        nominal = plan_horizon_s(self.mode, cycles, cycle.period_s, one_cycle or bool(regenerate))
        n_grade = 0
        if self.grade:
            reach = min(self.band(target_speed_mps)[1], 1.5 * target_speed_mps) * LONGEST_PLAN_FRACTION * nominal
            n_grade = int(math.ceil(reach / self.preview_step_m)) + 2
        lo, hi = HORIZON_FRACTION_RANGE[self.mode]
        floor = PULSE_MIN_POWER_FRACTION * min(model.best_efficiency_point(self.params)[0], max(
            0.0, float(model.engine_power_cap_w(self.params, 0.7 * cycle.v_low_mps))))
        if not (self.mode is Mode.FIXED and n_grade > 0):
            regenerate = False
        nodes = self.nodes
        spec = horizon_spec(self.mode, nominal, cycles, engine_on=engine_on, transient=transient, n_points=nodes,
                            pulse_min_power_w=floor,
                            min_on_s=self.min_on_s, min_off_s=self.min_off_s, max_accel_mps2=self.max_accel_mps2,
                            start_penalty_l=self.start_penalty_l, preview_samples=n_grade,
                            preview_step_m=self.preview_step_m, preview_rounding_steps=self.grade_rounding_steps,
                            min_horizon_fraction=lo, max_horizon_fraction=hi, regenerate=regenerate)
        return spec

    def regeneration(self, req: PlanRequest, grade_preview: GradePreview | None,
                     transient: bool) -> tuple[bool | tuple[str, ...], list[PhaseTrajectory] | None]:
        """(regenerating phases of the plan, its cold start): the first is ``regenerate`` of
        :func:`~.problem.horizon_spec`, False on a flat road ahead (exactly the structure without them), in free
        mode, or where the road needs no regenerating phase; else the engine-off blocks' patterns of
        :func:`hill_schedule`, the cold start on the road ahead, whose :func:`scheduled_start` is the second
        (None with False)."""
        if not (self.mode is Mode.FIXED and self.grade and grade_preview is not None
                and np.any(np.asarray(grade_preview.values) != 0.0)):
            return False, None
        base = self.spec(req.target, req.engine_on, transient, one_cycle=True)
        if len(base.phases) - int(transient) > 3:       # more than one pulse: not a structure it knows
            return False, None
        grade = self.nlp_grade(base, grade_preview)
        band = plan_soc_band(self.params.battery, req)
        schedule = hill_schedule(self.params, base, req.cycle, req.v0, req.soc_in, req.soc_end, grade,
                                 req.first_min_s, self.min_on_s, self.min_off_s, band)
        if schedule is None or 'R' not in ''.join(schedule[0]):
            return False, None
        patterns, durations = schedule
        spec = self.spec(req.target, req.engine_on, transient, patterns)
        return patterns, scheduled_start(self.params, spec, req.cycle, req.v0, req.soc_in, req.soc_end, grade,
                                         durations)

    def transcription(self, spec: ProblemSpec) -> Transcription:
        if spec not in self._transcriptions:
            # IPOPT's own wall-time limit: the plan's budget where that is wall time, else IPOPT's default (none)
            wall = self.max_wall_time_s if self.max_plan_iterations is None else IPOPT_NO_WALL_TIME_S
            self._transcriptions[spec] = Transcription(self.params, spec, max_iter=self.max_iter,
                                                       max_wall_time_s=wall, tol=NLP_TOL)
        return self._transcriptions[spec]

    def prepare(self, target_speed_mps: float) -> None:
        """Build the NLPs a drive at this target needs (engine on and off now; in fixed mode with and
        without the speed transient), each with its warm-start solvers (IPOPT's and Newton's method on the
        barrier problem), so that no re-plan pays for a build (about half a second for an NLP, 0.2 s for each
        warm-start solver). Fixed mode's structures with regenerating phases are built by the first re-plan that
        needs one (with a wall-time budget it runs out of it and holds). With ``keep_end``: each also with its end
        held (:mod:`.held_end`), the warm re-plans' NLP. Where the orbit does not pay: nothing."""
        if not self.cycle(target_speed_mps).pays:
            return
        for engine_on in (False, True):
            for transient in ((False, True) if self.mode is Mode.FIXED else (False,)):
                spec = self.spec(target_speed_mps, engine_on, transient)
                for held in ((False, True) if self.keep_end else (False,)):
                    tr = self.transcription(with_held_end(spec, held))
                    _ = tr.warm_solver          # built on first use: here rather than in a re-plan
                    _ = tr.barrier_newton

    def preview_length_m(self, target_speed_mps: float) -> float:
        """How far ahead the plans read the grade, m: the NLP's preview; where the orbit does not pay, the hold plan's
        reach (its horizon at the band's top speed); 0 with ``grade=False``. Beyond it the road is flat."""
        if not self.grade:
            return 0.0
        v = target_speed_mps
        n = (self.spec(v, False).closed_loop.preview_samples if self.cycle(v).pays
             else int(math.ceil(self.band(v)[1] * self.horizon_s / self.preview_step_m)) + 2)
        return max(n - 1, 0) * self.preview_step_m

    @property
    def structures_built(self) -> int:
        """How many closed-loop NLPs (one a structure) this planner has built."""
        return len(self._transcriptions)

    def _grade_samples(self, spec: ProblemSpec, preview: GradePreview | None) -> np.ndarray:
        n = spec.closed_loop.preview_samples
        if n == 0:
            return np.zeros(0)
        if preview is None:
            return np.zeros(n)
        return np.asarray(preview.grade_percent(self.preview_step_m * np.arange(n)), dtype=float)

    def nlp_grade(self, spec: ProblemSpec, preview: GradePreview | None) -> GradePreview:
        """The road ahead as the NLP of ``spec`` sees it: its grade samples, joined with its rounding."""
        return GradePreview(self.preview_step_m, 0.0, self._grade_samples(spec, preview),
                            spec.closed_loop.preview_rounding_steps)

    # --- a plan ----------------------------------------------------------------------------------------

    def plan(self, v0_mps: float, soc0: float, target_speed_mps: float, grade_preview: GradePreview | None = None,
             gap_m: float = 0.0, *, soc_reference: float | None = None, engine_on: bool | None = None,
             first_min_s: float = 0.0, elapsed_s: float | None = None) -> HorizonPlan:
        """Plan from the measured speed (m/s) and SOC (a fraction) for a target (mean) speed (m/s).

        ``grade_preview``: the road ahead (a :class:`~hev_cruise_planner.vehicle.road.GradePreview` of finite
        grades within +-MAX_GRADE_PERCENT; None: flat). ``gap_m``: how far the vehicle is behind a virtual
        vehicle at the target, m (negative: ahead; closed by the end of the plan, clipped to GAP_LIMIT_S at
        the target). ``soc_reference``: the SOC the drive sustains, within the SOC limits (default: soc0);
        each plan ends at it, or SOC_END_STEP from soc0 towards it. ``engine_on``: whether the engine runs
        now (True or False; None: False); ``first_min_s``: how much longer the current engine state must
        last, >= 0 s. ``elapsed_s``: time since the previous plan of this planner, >= 0 s (warm start from
        it); None: cold. Any measured speed in the model's range is a request (a target below it too: the
        driver lowered it).

        Raises :class:`~hev_cruise_planner.errors.InvalidRequest` for bad input (a non-number, NaN, a value
        out of its range; nothing changes) and :class:`~hev_cruise_planner.errors.PlanningError` where no
        plan can be made (holding the target from this state leaves the model's range). Otherwise returns a
        plan, every figure finite: the NLP's, or the hold candidate where no NLP point is confirmed within the
        plan's budget (:meth:`budget`), the NLP's is no cheaper (by ``corrected_fuel_l``, which may be
        negative: see :class:`~.outcomes.HorizonPlan`) or it runs away from the virtual vehicle
        (:func:`~.choice.runs_away`).
        """
        started = time.perf_counter()
        req = self.request(v0_mps, soc0, target_speed_mps, gap_m, soc_reference, engine_on, first_min_s)
        grade_preview = checks.grade_preview(grade_preview)
        if elapsed_s is not None:
            elapsed_s = checks.non_negative(elapsed_s, 'elapsed_s', 's')
        tally = Tally(self.budget(started))
        candidate = self._solve_nlp(req, grade_preview, elapsed_s, tally) if req.cycle.pays else None
        try:
            result = choose(self, req, candidate, grade_preview, tally)
        except PlantError as exc:       # holding the target leaves the model's range (a climb too steep for it)
            raise PlanningError(f'holding the target from this state: {exc}') from None
        self._last = candidate
        self._published = req.target if result.kind is PlanKind.PULSE_GLIDE else None
        if not req.cycle.pays:
            self._cold.refused = None
        result.solve_time_s = time.perf_counter() - started
        return result

    # --- the steps of a plan ---------------------------------------------------------------------------

    def request(self, v0, soc0, target, gap_m=0.0, soc_reference=None, engine_on=None,
                first_min_s=0.0) -> PlanRequest:
        """The checked request (see :meth:`plan`; :class:`~hev_cruise_planner.errors.InvalidRequest` for bad
        input): measured state inside the model's limits, the gap clipped, the terminal SOC."""
        v0, soc0, target = self._validate(v0, soc0, target)
        gap_m = checks.finite_number(gap_m, 'gap_m')
        first_min_s = checks.non_negative(first_min_s, 'first_min_s', 's')
        engine_on = checks.boolean(engine_on, 'engine_on', False)
        b = self.params.battery
        soc_ref = soc0 if soc_reference is None else checks.finite_number(soc_reference, 'soc_reference')
        if not b.soc_min <= soc_ref <= b.soc_max:
            raise InvalidRequest(f'soc_reference {soc_ref:g} is outside the SOC limits [{b.soc_min:g}, '
                                 f'{b.soc_max:g}] (a fraction)')
        soc_in = min(max(soc0, b.soc_min + 1e-6), b.soc_max - 1e-6)
        cycle = self.cycle(target)
        # the cycle's SOC centred on the reference: a plan ends (after a glide) half its swing below it (free: none)
        centre = soc_ref - 0.5 * cycle.soc_swing
        soc_end = float(np.clip(soc_in + np.clip(centre - soc_in, -SOC_END_STEP, SOC_END_STEP),
                                b.soc_min + 0.01, b.soc_max - 0.01))
        return PlanRequest(v0=v0, soc0=soc0, soc_in=soc_in, target=target,
                           gap_m=float(np.clip(gap_m, -GAP_LIMIT_S * target, GAP_LIMIT_S * target)),
                           soc_end=soc_end, engine_on=bool(engine_on), first_min_s=max(0.0, float(first_min_s)),
                           cycle=cycle, soc_reference=soc_ref)

    def nlp_parameters(self, req: PlanRequest, spec: ProblemSpec, grade: GradePreview,
                       end_s: float | None = None) -> np.ndarray:
        """The values of CLOSED_LOOP_PARAMETERS and the grade samples (``grade``: :meth:`nlp_grade`); ``end_s``:
        the horizon a held end keeps, s (:mod:`.held_end`)."""
        b, cycle = self.params.battery, req.cycle
        lo, hi = self.band(req.target)
        values = {'v0_mps': req.v0, 'soc_end': req.soc_end, 'gap_m': req.gap_m, 'v_min_mps': lo, 'v_max_mps': hi,
                  'first_min_s': max(req.first_min_s, CURRENT_PHASE_MIN_S), 'ref_rate_l_per_s': cycle.rate_l_per_s,
                  'v_end_mps': cycle.v_low_mps, 'v_end_max_mps': cycle.v_high_mps,
                  'transient_direction': float(np.sign(req.target - req.v0)) if spec.phases[0].free_speed else 0.0,
                  'soc_low': b.soc_min, 'soc_high': b.soc_max, 'terminal_weight': 1.0,
                  'end_s': 0.0 if end_s is None else float(end_s)}
        if self.mode is Mode.FIXED:     # the orbit's SOC swing from SOC_end, with a margin, and room for now
            values['soc_low'], values['soc_high'] = plan_soc_band(self.params.battery, req)
        return np.concatenate(([values[k] for k in CLOSED_LOOP_PARAMETERS], grade.values))

    def starts(self, req: PlanRequest, spec: ProblemSpec, elapsed_s, cold=None, held: bool = False) -> list[Attempt]:
        """The NLP's attempts in the order tried: the last plan shifted, with its optimum's multipliers when the
        structure is the same (Start.WARM), then without IPOPT's warm start (Start.SHIFTED: where the structure
        differs, the last optimum's multipliers carried onto it phase by phase, for Newton's method on the
        barrier problem only), then the cold start (Start.MECHANISM): ``cold`` if given (on a grade with
        regenerating phases, the :func:`~hev_cruise_planner.ocp.closed_loop_starts.scheduled_start` of
        :meth:`regeneration`), else :func:`~hev_cruise_planner.ocp.closed_loop_starts.mechanism_start`, as a
        function that makes it (most re-plans never try it). ``held``: the warm starts keep the previous plan's end
        (:mod:`.held_end`); the cold start's horizon stays free."""
        starts, free = [], spec
        spec = with_held_end(spec, held)
        last = self._last if self._last is not None else self._cold.refused
        if elapsed_s is not None and last is not None:
            shifted = shifted_start_sources(last.solution.phases, last.spec, spec, float(elapsed_s))
            if shifted is not None:
                warm, sources = shifted
                optimum, carried = last.solution, None
                if with_held_end(last.spec, held) == spec:      # held or not: the same variables and rows
                    starts.append(Attempt(Start.WARM, spec, warm, {'lam_x0': optimum.lam_x, 'lam_g0': optimum.lam_g}))
                else:
                    carried = dict(zip(('lam_x0', 'lam_g0'), self.transcription(spec).carry_multipliers(
                        self.transcription(last.spec), optimum.lam_x, optimum.lam_g, sources)))
                starts.append(Attempt(Start.SHIFTED, spec, [PhaseTrajectory(*(np.copy(a) for a in (
                    ph.t_s, ph.distance_m, ph.speed_mps, ph.soc, ph.engine_power_w, ph.motor_power_w)))
                    for ph in warm], carried))
        if cold is None:
            starts.append(Attempt(Start.MECHANISM, free, lambda: mechanism_start(
                self.params, free, req.cycle, req.v0, req.soc_in, req.soc_end)))
        else:
            starts.append(Attempt(Start.MECHANISM, free, cold))
        return starts

    def _solve_nlp(self, req: PlanRequest, grade_preview, elapsed_s, tally: Tally) -> Candidate | None:
        """The first of :meth:`starts` whose point is solved and confirmed, or None (every outcome in ``tally``)."""
        transient = self.mode is Mode.FIXED and abs(req.v0 - req.target) > SPEED_AT_TARGET_MPS
        patterns, hill_start = self.regeneration(req, grade_preview, transient)
        spec = self.spec(req.target, req.engine_on, transient, patterns)
        end_s = (held_end_s(spec, self._last, self._published, req.target, req.first_min_s, elapsed_s)
                 if self.keep_end else None)
        grade = self.nlp_grade(spec, grade_preview)
        parameters = self.nlp_parameters(req, spec, grade, end_s)
        flat = not np.any(grade.values)
        tolerances = {'soc_tol': PLAN_SOC_TOL, 'rtol': PLAN_SIM_RTOL,
                      **({} if flat else {'speed_rel_tol': PLAN_GRADE_SPEED_REL_TOL})}

        def solve(attempt: Attempt, share: Share, tally: Tally):
            guess = attempt.start() if callable(attempt.start) else attempt.start
            guess[0].speed_mps[0], guess[0].soc[0] = req.v0, req.soc_in
            tr, sol = self.transcription(attempt.spec), None
            if flat and attempt.multipliers is not None:
                # Newton's method on the barrier problem first (solvers.barrier_newton), IPOPT if it fails; where
                # the preview is flat only: on a grade the road's new stretch moves the optimum, the attempt
                # converged in half the re-plans of the hilly drive, and the NLP's functions cost 10x
                sol = tr.solve_barrier(req.target, req.soc_in, guess, deadline=share.deadline,
                                       parameters=parameters, **attempt.multipliers)
                if sol is None:
                    tally.rejected[f'{attempt.label}/barrier'] = Rejection(RejectionKind.NEWTON,
                                                                          tr.barrier_newton.last_failure)
            if sol is None:
                # IPOPT's warm start only on the same structure (Start.SHIFTED starts without multipliers)
                multipliers = attempt.multipliers if attempt.label is Start.WARM else {}
                sol = tr.solve(req.target, req.soc_in, guess, deadline=share.deadline, parameters=parameters,
                               max_iter=share.max_iter, **multipliers)
                if self.mode is Mode.FREE and not flat and attempt.label is Start.MECHANISM:
                    sol = better_cold_point(tr, req.target, req.soc_in, guess, parameters, share, sol)
            return sol

        refused = []

        def check(attempt: Attempt, sol):
            result, problem = confirm(self.params, sol.phases, req.target, grade=None if flat else grade,
                                      **tolerances)
            if problem is not None:
                refused.append(Candidate(attempt.label, sol, attempt.spec, result))
            return result, problem
        if flat:
            self._cold.reset()
        attempts = self.starts(req, spec, elapsed_s, hill_start, held=end_s is not None)
        if not flat:
            attempts = self._cold.attempts(attempts, tally)
        candidate = run_chain(StartChain('closed_loop', attempts), solve, check, tally)
        if not flat:
            self._cold.record(candidate, tally, refused[-1] if refused else None)
        return candidate

    def validate(self, v0_mps: float, soc0: float, target_speed_mps: float) -> None:
        """Raise :class:`~hev_cruise_planner.errors.InvalidRequest` if :meth:`plan` would refuse this state and
        target."""
        self._validate(v0_mps, soc0, target_speed_mps)

    def _validate(self, v0, soc0, target):
        try:
            v0, soc0, target = float(v0), float(soc0), float(target)
        except (TypeError, ValueError, OverflowError):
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
