"""The problem layer: what is optimised, as plain data, for every problem family of the project.

A :class:`ProblemSpec` says what the knotted LGL transcription (:mod:`.transcription`) builds: the speed mode,
the horizon and the smooth phases joined at knots (paper Section III), each a :class:`PhaseSpec` with its
LGL points, its motor mode and its extra bounds. The builders below are the families the project solves:

* :func:`two_phase_spec`: the paper's problem (charge phase, discharge phase, both free in duration);
* :func:`pulse_glide_spec`: the planner's problem, the same with the engine off in the glide;
* :func:`battery_unused`: any spec with P_m = 0 everywhere (Rule B, the planner's engine-only fallback);
* :func:`rule_a_spec`, :func:`rule_b_spec`: the compromise rules of Section VI;
* :func:`fixed_power_spec`: SOC-PnG with the pulse power pinned (Fig. 7(b));
* :func:`horizon_spec`: the closed-loop (receding-horizon) problem: from a measured state, several
  pulse/glide cycles, a free horizon that ends on the periodic orbit, grade preview, speed band,
  acceleration cap, minimum engine-on/off durations, and in fixed mode on a road with descents
  regenerating phases (:class:`ClosedLoopSpec`; see docs/closed_loop.md).

:class:`PhaseTrajectory` is the other plain record: the values of one phase at its LGL points, used for
starts (:mod:`.guesses`), solutions (:mod:`.transcription`) and their checks (:mod:`.forward_sim`).
Nothing here imports CasADi or ROS.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..kinds import Mode

MODES = tuple(Mode)        # 'free', 'fixed'


@dataclass(frozen=True)
class PhaseSpec:
    """One smooth phase of the knotted transcription.

    Attributes
    ----------
    n_points : int
        LGL collocation points in the phase (N_q + 1 of the paper), >= 3.
    charging : bool
        True: charge mode, P_m <= 0 (eq. 7); False: discharge mode, P_m >= 0 (eq. 8).
    duration_fraction : float or None
        Fixed duration as a fraction of the horizon, or None for a free duration.
    engine_power_w : (lo, hi) or None
        Extra bounds on P_e in W (e.g. (P_s, P_s) for Rule A's engine at the sweet spot, (0, 0) for an
        engine that is off); None keeps the engine's own range.
    motor_power_w : (lo, hi) or None
        Extra bounds on P_m in W ((0, 0): battery unused, Rule B); None keeps the mode's half-line.
    max_accel_mps2 : float or None
        Upper bound on dv/dt in the phase (the ride-comfort limit of Section VI), m/s^2.
    min_duration_s : float or None
        Closed-loop family: lower bound on a free phase's duration, s (a minimum engine-on or engine-off
        time; 0 lets the phase vanish); None keeps MIN_PHASE_FRACTION of the horizon.
    free_speed : bool
        Closed-loop family, fixed mode: the speed is free in this phase (the transient that drives the
        measured speed to the target); the other phases hold it.
    regenerating : bool
        Closed-loop family, fixed mode on a grade: a regenerating phase (engine off, charge mode: the motor
        takes the power a descent gives, P_m <= 0).
    speed_band : float
        Closed-loop family, fixed mode: > 0 lets the speed move within this fraction of the target inside the
        phase (the dynamics collocated), the target at both ends; 0 holds it. The engine-off phases of a
        structure with regenerating phases have REGEN_SPEED_BAND: a regenerating phase can then shrink to
        nothing anywhere (one of no duration holding the speed exactly would need P_m <= 0 at that point of
        the road), and the knot between a glide and a regenerating phase need not sit exactly where the
        road load changes sign.
    """

    n_points: int = 15
    charging: bool = True
    duration_fraction: float | None = None
    engine_power_w: tuple[float, float] | None = None
    motor_power_w: tuple[float, float] | None = None
    max_accel_mps2: float | None = None
    min_duration_s: float | None = None
    free_speed: bool = False
    regenerating: bool = False
    speed_band: float = 0.0

    @property
    def engine_off(self) -> bool:
        return self.engine_power_w == (0.0, 0.0)


# The run-time parameters of a closed-loop NLP, in this order after (target speed, SOC_0); then
# ``preview_samples`` grade values (per cent) at k * preview_step_m ahead of the vehicle.
CLOSED_LOOP_PARAMETERS = (
    'v0_mps',              # measured speed: v(0)
    'soc_end',             # SOC(T), the terminal set's charge
    'gap_m',               # distance the vehicle is behind a virtual vehicle at the target: s(T) = v_e T + gap
    'first_min_s',         # remaining minimum duration of the phase the engine is in now
    'ref_rate_l_per_s',    # fuel rate of the periodic optimum (start penalty included): the cost's reference
    'v_min_mps', 'v_max_mps',   # the speed band
    'v_end_mps',           # free mode: lowest v(T), the speed at which the periodic cycle's pulse starts
    'v_end_max_mps',       # free mode: highest v(T) (the cycle's top speed): the terminal set's speed range
    'soc_low', 'soc_high',     # the SOC band of the plan (fixed mode: the orbit's SOC swing around SOC_end)
    'transient_direction',     # fixed mode's speed transient: +1 accelerate to the target, -1 slow to it, 0 none
    'terminal_weight',         # free mode on a grade: the road ahead's terminal value's weight (1; 0: without it)
    'end_s',                   # a held end (ClosedLoopSpec.held_end): the plan's length T, s (else unused)
)
# Fixed mode's speed transient moves the speed towards the target at least this fast, m/s^2. Without it the
# optimiser coasted away from the target first (the fixed-mode problem has no distance condition, and a
# slower car spends less): with a plant 5 % heavier than the model, every re-plan found the car a little
# slow, planned to coast and catch up at the end of a long transient, and the car fell from 40 to 30 km/h
# before the catch-up came. 0.05 m/s^2 is well below what coasting (0.11-0.13 m/s^2 at 20-40 km/h) and the
# motor can do, so the transient stays feasible; it lasts at most |v0 - v_e| / 0.05 s.
TRANSIENT_MIN_ACCEL_MPS2 = 0.05
# Fixed mode with regenerating phases: the engine-off phases' speed stays within this fraction of the target
# (PhaseSpec.speed_band; 0.3 %: 0.033 m/s at 40 km/h, below the 0.05 m/s at which a re-plan starts a speed
# transient). The kinetic energy of that band (1450 kg x 11.1 m/s x 0.033 m/s = 0.5 kJ at 40 km/h) is small
# against what a descent gives the battery (tens of kJ): the speed is held in effect.
REGEN_SPEED_BAND = 0.003


@dataclass(frozen=True)
class ClosedLoopSpec:
    """What makes a :class:`ProblemSpec` a receding-horizon (closed-loop) problem; see :func:`horizon_spec`.

    Attributes
    ----------
    current_phase : int
        Index of the phase the vehicle is in at the measurement (its minimum duration is the parameter
        ``first_min_s``); earlier phases (fixed mode: the speed transient) have no engine meaning.
    engine_on_at_start : bool
        The engine is running at the measurement (the current phase is a pulse): it needs no start.
    start_penalty_l : float
        Fuel charged per engine start, l (a constant of the structure: the number of starts is fixed).
    min_horizon_fraction, max_horizon_fraction : float
        The horizon T is free: sum of phase durations within these multiples of ``horizon_s``.
    held_end : bool
        The horizon T is not free but the parameter ``end_s`` (free mode: a re-plan that keeps the previous
        plan's end, :func:`~hev_cruise_planner.planning.held_end.held_end_s`); the same NLP
        otherwise, the same variables and rows.
    preview_samples : int
        Grade samples of the preview (parameters); 0: flat road, no grade in the dynamics.
    preview_step_m : float
        Spacing of the grade samples, m.
    preview_rounding_steps : float
        How the NLP joins the samples: 0 linearly, r > 0 with its corners rounded (:func:`~.road.preview_grade`).
    current_group : tuple of int
        Phases (the current one among them) whose total duration the remaining minimum ``first_min_s``
        bounds; empty: the current phase alone. Fixed mode with regenerating phases: the current engine-off
        block (its glides and regenerating phases).
    min_groups : tuple of ((int, ...), float)
        Further phase groups whose total duration must be at least the given seconds (the minimum engine-off
        time of an engine-off block of glides and regenerating phases, each of which may vanish).
    """

    current_phase: int = 0
    engine_on_at_start: bool = False
    start_penalty_l: float = 0.0
    min_horizon_fraction: float = 0.25
    max_horizon_fraction: float = 3.0
    held_end: bool = False
    preview_samples: int = 0
    preview_step_m: float = 20.0
    preview_rounding_steps: float = 0.0
    current_group: tuple[int, ...] = ()
    min_groups: tuple[tuple[tuple[int, ...], float], ...] = ()

    @property
    def n_parameters(self) -> int:
        return len(CLOSED_LOOP_PARAMETERS) + self.preview_samples

    def engine_starts(self, spec: 'ProblemSpec') -> int:
        """Engine starts the plan contains: every pulse phase after the current one, and the current one
        if the engine is off now and it is a pulse."""
        starts = 0
        for q, ph in enumerate(spec.phases):
            if ph.free_speed or ph.engine_off or q < self.current_phase:
                continue
            if q == self.current_phase and self.engine_on_at_start:
                continue
            starts += 1
        return starts


@dataclass(frozen=True)
class ProblemSpec:
    """What to optimise: speed mode, horizon and the phases.

    mode 'free': v(0) = v(t_f) and s(t_f) / t_f = target (eq. 25); mode 'fixed': v = target throughout
    (eq. 27). Both: SOC(0) = SOC(t_f) = SOC_0 (eqs. 13, 14).
    """

    mode: Mode                  # given as the member or its name ('free', 'fixed'); held as the member
    horizon_s: float
    phases: tuple[PhaseSpec, ...]
    closed_loop: ClosedLoopSpec | None = None    # None: the paper's periodic problem

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be 'free' or 'fixed', got {self.mode!r}")
        object.__setattr__(self, 'mode', Mode(self.mode))       # the member, whether given it or its name
        if not (np.isfinite(self.horizon_s) and self.horizon_s > 0):
            raise ValueError('horizon_s must be a positive number of seconds')
        if not self.phases:
            raise ValueError('at least one phase is needed')
        for ph in self.phases:
            if ph.n_points < 3:
                raise ValueError('each phase needs at least 3 LGL points')
        fixed = [ph.duration_fraction for ph in self.phases if ph.duration_fraction is not None]
        if any(f <= 0 for f in fixed) or sum(fixed) > 1 + 1e-12:
            raise ValueError('fixed phase fractions must be positive and sum to at most 1')
        if len(fixed) == len(self.phases) and abs(sum(fixed) - 1) > 1e-9:
            raise ValueError('fixed phase fractions must sum to 1 when no phase is free')
        if self.closed_loop is not None:
            if fixed:
                raise ValueError('closed-loop phases must all be free in duration')
            if not 0 <= self.closed_loop.current_phase < len(self.phases):
                raise ValueError('closed_loop.current_phase must index a phase')
            cl = self.closed_loop
            groups = [cl.current_group] + [g for g, _ in cl.min_groups]
            if cl.current_group and cl.current_phase not in cl.current_group:
                raise ValueError('closed_loop.current_group must contain the current phase')
            if any(not 0 <= q < len(self.phases) for g in groups for q in g):
                raise ValueError('closed_loop phase groups must index phases')
        for ph in self.phases:
            if ph.regenerating and (self.closed_loop is None or self.mode is not Mode.FIXED or not ph.charging
                                    or not ph.engine_off or ph.free_speed):
                raise ValueError('a regenerating phase is a fixed-mode closed-loop phase in charge mode with the '
                                 'engine off')
            if ph.speed_band and (self.closed_loop is None or self.mode is not Mode.FIXED or ph.free_speed
                                  or not 0 < ph.speed_band < 0.5):
                raise ValueError('a speed band is for a fixed-mode closed-loop phase that holds the speed, '
                                 'a fraction in (0, 0.5)')
        if self.closed_loop is not None:
            need = sum(ph.min_duration_s or 0.0 for ph in self.phases) + sum(m for _, m in self.closed_loop.min_groups)
            if need > self.closed_loop.max_horizon_fraction * self.horizon_s:
                raise ValueError(f'the minimum phase durations ({need:g} s) do not fit the longest horizon')


@dataclass
class PhaseTrajectory:
    """Values of one phase at its LGL points, SI units; t_s are absolute times from the plan's start."""

    t_s: np.ndarray
    distance_m: np.ndarray
    speed_mps: np.ndarray
    soc: np.ndarray
    engine_power_w: np.ndarray
    motor_power_w: np.ndarray


# --- the families ---------------------------------------------------------------------------------------

def two_phase_spec(mode: str, horizon_s: float, n_points: int = 15) -> ProblemSpec:
    """The paper's problem: phase 1 charge mode, phase 2 discharge mode, both free in duration."""
    return ProblemSpec(mode=mode, horizon_s=horizon_s,
                       phases=(PhaseSpec(n_points=n_points, charging=True),
                               PhaseSpec(n_points=n_points, charging=False)))


def pulse_glide_spec(mode: str, horizon_s: float, n_points: int = 15, pulse_phases: int = 1) -> ProblemSpec:
    """The planner's problem: the paper's two phases, with the engine off in the discharge phase.

    Phase 1 (charge mode, P_m <= 0) is the pulse, phase 2 (discharge mode, P_m >= 0) the glide with the
    engine shut down (P_e = 0). Every optimum the paper reports has this structure (Speed-PnG, SOC-PnG);
    fixing the engine off in phase 2 puts the engine switch on the knot, so that neither phase holds a
    discontinuity that the collocation could exploit. Constant speed is handled exactly on its own.
    ``pulse_phases=2`` splits the pulse once more, for a pulse whose engine power has a kink (the CVT-ratio
    cap binding at low speed): the knot then sits on the kink.
    """
    pulse = tuple(PhaseSpec(n_points=n_points, charging=True) for _ in range(pulse_phases))
    return ProblemSpec(mode=mode, horizon_s=horizon_s,
                       phases=pulse + (PhaseSpec(n_points=n_points, charging=False, engine_power_w=(0.0, 0.0)),))


def battery_unused(spec: ProblemSpec) -> ProblemSpec:
    """The same problem with the motor off (P_m = 0) in every phase: the battery is not used."""
    return dataclasses.replace(spec, phases=tuple(dataclasses.replace(ph, motor_power_w=(0.0, 0.0))
                                                  for ph in spec.phases))


def rule_a_spec(sweet_spot_w: float, max_accel_mps2: float, horizon_s: float, n_points: int = 15,
                drive_points: int = 5) -> ProblemSpec:
    """Rule A: pulse (engine at P_S, charging, dv/dt <= cap) / coast / electric drive (dv/dt <= cap).

    Why the glide has two sub-phases and why the cap binds the electric drive too: see
    :mod:`.analysis.rules`.
    """
    ps = float(sweet_spot_w)
    return ProblemSpec(mode=Mode.FREE, horizon_s=horizon_s, phases=(
        PhaseSpec(n_points=n_points, charging=True, engine_power_w=(ps, ps), max_accel_mps2=max_accel_mps2),
        PhaseSpec(n_points=n_points, charging=False, engine_power_w=(0.0, 0.0), motor_power_w=(0.0, 0.0)),
        PhaseSpec(n_points=drive_points, charging=False, engine_power_w=(0.0, 0.0),
                  max_accel_mps2=max_accel_mps2)))


def rule_b_spec(max_accel_mps2: float, horizon_s: float, n_points: int = 15) -> ProblemSpec:
    """Rule B: battery unused; pulse with the engine free under the acceleration cap, then a coast."""
    return battery_unused(ProblemSpec(mode=Mode.FREE, horizon_s=horizon_s, phases=(
        PhaseSpec(n_points=n_points, charging=True, max_accel_mps2=max_accel_mps2),
        PhaseSpec(n_points=n_points, charging=False, engine_power_w=(0.0, 0.0)))))


def fixed_power_spec(pulse_power_w: float, horizon_s: float, n_points: int = 15) -> ProblemSpec:
    """SOC-PnG at a fixed speed with the engine pinned at ``pulse_power_w`` while on, off in the glide."""
    return ProblemSpec(mode=Mode.FIXED, horizon_s=horizon_s, phases=(
        PhaseSpec(n_points=n_points, charging=True, engine_power_w=(pulse_power_w, pulse_power_w)),
        PhaseSpec(n_points=n_points, charging=False, engine_power_w=(0.0, 0.0))))


def horizon_spec(mode: str, horizon_s: float, cycles: int, *, engine_on: bool, transient: bool = False,
                 n_points: int = 10, min_on_s: float = 0.0, min_off_s: float = 0.0, pulse_min_power_w: float = 0.0,
                 max_accel_mps2: float | None = None, start_penalty_l: float = 0.0, preview_samples: int = 0,
                 preview_step_m: float = 20.0, preview_rounding_steps: float = 0.0,
                 min_horizon_fraction: float = 0.25, max_horizon_fraction: float = 3.0,
                 regenerate: bool | tuple[str, ...] = False) -> ProblemSpec:
    """The closed-loop problem: from the measured state, ``cycles`` pulse/glide cycles, ending on the orbit.

    Phases (P: pulse, charge mode, engine free; G: glide, discharge mode, engine off), after an optional
    speed transient T (fixed mode only: free speed, electric, may vanish):

    * engine on now (``engine_on``): ``[T] P0 G (P G) x (cycles - 1)``;
    * engine off now: ``[T] G0 (P G) x cycles``.

    P0/G0 is the phase the vehicle is in (its remaining minimum duration is a parameter), every other pulse
    lasts at least ``min_on_s`` and every other glide ``min_off_s``; the plan always ends with a full
    glide, at the point of the periodic cycle where the next pulse starts (the terminal set, see
    :mod:`.transcription`). ``horizon_s`` is the nominal horizon: the sum of the durations is free within
    [min, max]_horizon_fraction x horizon_s. ``n_points`` LGL points per phase. ``pulse_min_power_w``: the
    engine's least power in a pulse (W; the engine is on in a pulse: without a floor the optimiser would
    switch it off between LGL points, which the phase's polynomial cannot represent).

    ``regenerate`` (fixed mode, for a road ahead with descents): the engine-off blocks hold regenerating
    phases R (engine off, charge mode, P_m <= 0, :attr:`PhaseSpec.regenerating`) besides the glides G:
    holding the speed down a descent steep enough needs negative wheel power, which a glide (discharge mode)
    cannot give and a pulse gives only with the engine on. ``regenerate`` is one pattern per engine-off block,
    in order, a string of 'G' and 'R' (e.g. ``('G', 'GRG')``: the current glide, then after the pulse a glide,
    a descent, a glide), or True for 'RGR' in every block. Every phase of a block may vanish (no minimum
    duration); the block's minimum engine-off time bounds the block's total (``ClosedLoopSpec.min_groups``,
    and ``current_group`` for the current block: the current phase is then the block's first). The engine-off
    phases let the speed move within REGEN_SPEED_BAND of the target (:attr:`PhaseSpec.speed_band`), so that
    the knots between glides and regenerating phases need not sit exactly where the road load changes sign.
    The planner takes the patterns from where its cold start on the road ahead needs which (a phase of the
    pattern that the road does not need would have no duration: a degenerate phase, each of its collocation
    equations the same, which stalls IPOPT); the knots themselves come out of the optimisation.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be 'free' or 'fixed', got {mode!r}")
    mode = Mode(mode)
    if int(cycles) != cycles or cycles < 1:
        raise ValueError('cycles must be an integer >= 1')
    if transient and mode is not Mode.FIXED:
        raise ValueError('a speed transient phase is for fixed mode only (free mode: the speed is free)')

    def pulse(min_s):
        return PhaseSpec(n_points=n_points, charging=True, max_accel_mps2=max_accel_mps2, min_duration_s=min_s,
                         engine_power_w=(float(pulse_min_power_w), math.inf) if pulse_min_power_w > 0 else None)

    n_blocks = cycles + (0 if engine_on else 1)
    if regenerate is True:
        patterns = ('RGR',) * n_blocks
    elif regenerate is False or regenerate is None:
        patterns = None
    else:
        patterns = tuple(str(x) for x in regenerate)
        if len(patterns) != n_blocks or any(not x or set(x) - {'G', 'R'} for x in patterns):
            raise ValueError(f"regenerate: one pattern of 'G' and 'R' per engine-off block ({n_blocks})")
    regenerate = patterns is not None
    if regenerate and mode is not Mode.FIXED:
        raise ValueError('regenerating phases are for fixed mode only (free mode: the speed absorbs a descent)')
    pattern = iter(patterns or ())

    band = REGEN_SPEED_BAND if regenerate else 0.0

    def glide(min_s):
        return PhaseSpec(n_points=n_points, charging=False, engine_power_w=(0.0, 0.0),
                         max_accel_mps2=max_accel_mps2, min_duration_s=min_s, speed_band=band)

    regen = PhaseSpec(n_points=n_points, charging=True, engine_power_w=(0.0, 0.0), max_accel_mps2=max_accel_mps2,
                      min_duration_s=0.0, regenerating=True, speed_band=band)
    phases, groups, current_group = [], [], ()

    def off_block(min_s, current=False):
        """A glide (or the block's pattern with regeneration); returns the index of its first phase."""
        nonlocal current_group
        if not regenerate:
            phases.append(glide(min_s))
            return len(phases) - 1
        first = len(phases)
        phases.extend(regen if kind == 'R' else glide(0.0) for kind in next(pattern))
        block = tuple(range(first, len(phases)))
        if current:
            current_group = block
        elif min_s > 0:
            groups.append((block, float(min_s)))
        return first

    if transient:
        # electric: the motor accelerates, coasting decelerates (an engine in it would be switched on and off
        # between LGL points, which its polynomial cannot represent)
        phases.append(PhaseSpec(n_points=n_points, charging=False, engine_power_w=(0.0, 0.0),
                                max_accel_mps2=max_accel_mps2, min_duration_s=0.0, free_speed=True))
    if engine_on:
        current = len(phases)
        phases.append(pulse(0.0))
        off_block(min_off_s)
        rest = cycles - 1
    else:
        current = off_block(0.0, current=True)
        rest = cycles
    for _ in range(rest):
        phases.append(pulse(min_on_s))
        off_block(min_off_s)
    closed = ClosedLoopSpec(current_phase=current, engine_on_at_start=bool(engine_on),
                            start_penalty_l=float(start_penalty_l), min_horizon_fraction=float(min_horizon_fraction),
                            max_horizon_fraction=float(max_horizon_fraction), preview_samples=int(preview_samples),
                            preview_step_m=float(preview_step_m),
                            preview_rounding_steps=float(preview_rounding_steps), current_group=current_group,
                            min_groups=tuple(groups))
    return ProblemSpec(mode=mode, horizon_s=float(horizon_s), phases=tuple(phases), closed_loop=closed)
