"""Knotted multi-phase LGL transcription of the cruising OCP (paper Section III, eqs. 16-24), in CasADi.

The horizon [0, t_f] is split into phases q = 1..Q (a :class:`~.problem.ProblemSpec`). Each phase is mapped
to tau in [-1, 1] (eq. 16), has its own number of LGL points, a mode (charging: P_m <= 0, or discharging:
P_m >= 0) and a free or fixed duration. States s, v, SOC and controls P_e, P_m are decision variables at the
LGL points (eq. 17); the dynamics are collocated with the differentiation matrix (eq. 20), the fuel is
integrated by LGL quadrature (eq. 21) and consecutive phases are joined by continuity of s, v and SOC at the
knots (eq. 23).

The NLP is built once per (problem structure, vehicle), in named steps over one record per phase
(:meth:`Transcription._build`: parameters, variables, dynamics defects, path constraints, boundary and knot
conditions, cost), with the target speed and the initial SOC as CasADi parameters, so one solver object
serves every request. Internally the variables are scaled: s / (v_e t_f), v / 10 m/s (free mode; v / v_e in
fixed mode), SOC in per cent and powers / 10 kW. Nothing here imports ROS.

The closed-loop family (:func:`~.problem.horizon_spec`, a spec with ``closed_loop`` set) is built by the
same steps with options, its run-time data being further CasADi parameters (``CLOSED_LOOP_PARAMETERS``
and the grade preview): v(0) = v0 (measured), the grade of the distance travelled in the dynamics
(:func:`~.road.preview_grade`), the speed band, a free horizon T whose end is the terminal set
(s(T) = v_e T + gap, v_end <= v(T) <= v_end_max in free mode, SOC(T) = SOC_end), the current phase's remaining minimum
duration, and the cost fuel - r_ref T (+ the start penalties), r_ref being the periodic optimum's fuel rate
(docs/closed_loop.md). In fixed mode on a road with descents, regenerating phases (engine off, charge mode) and
engine-off phases whose speed moves within a narrow band (``PhaseSpec.speed_band``; the plan then covers the
distance at the target) join them. A spec without ``closed_loop`` builds exactly the NLP it always did.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..solvers.barrier_newton import BARRIER_STATUS, BarrierNewton
from ..solvers.build_lock import CASADI_BUILD_LOCK
from ..solvers.kkt_newton import NEWTON_STATUS, KKTNewton, Linearization
from ..vehicle import model
from ..vehicle.params import HEVParams
from ..vehicle.road import preview_grade
from .lgl import lgl_diff_matrix, lgl_nodes, lgl_weights
from .problem import CLOSED_LOOP_PARAMETERS, TRANSIENT_MIN_ACCEL_MPS2, PhaseSpec, PhaseTrajectory, ProblemSpec

POWER_SCALE_W = 1.0e4      # decision variables hold power / 10 kW
SOC_SCALE = 100.0          # decision variables hold the SOC in per cent
SPEED_REF_MPS = 10.0       # free mode: decision variables hold v / 10 m/s (fixed mode: v / v_e = 1)
MIN_PHASE_FRACTION = 0.005  # a free phase lasts at least 0.5 % of the horizon
REGEN_POWER_WEIGHT = 1e-6   # closed loop, regenerating phases: cost weight on (P_m / 10 kW)^2 (see _cost)
DEADLINE_STATUS = 'User_Requested_Stop'   # IPOPT's status when the deadline callback stopped it
# The deadline is checked every this many IPOPT iterations (~1 ms each), so a start overruns what is left of
# its budget by at most ~10 ms. Each check re-enters Python and needs the GIL: checked at every iteration, a
# node whose executor thread is busy with a flood of input messages made solves 6x slower (1.3x this way).
DEADLINE_CHECK_EVERY = 10


@dataclass
class NLPSolution:
    phases: list[PhaseTrajectory]
    knot_times_s: list[float]           # interior knots
    fuel_l_per_100km: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    x: np.ndarray = field(repr=False)
    lam_x: np.ndarray = field(repr=False)
    lam_g: np.ndarray = field(repr=False)
    charging_modes: list[bool] = field(default_factory=list)
    parameters: np.ndarray | None = field(default=None, repr=False)   # the NLP's parameter values
    # the factorised KKT matrix at (or near) this point, for Newton re-plans from it (planner's cache):
    # None = not made yet, False = could not be made
    linearization: object = field(default=None, repr=False)

    @property
    def converged(self) -> bool:
        """IPOPT met its full tolerance (not only the acceptable level), Newton's method on the KKT system
        met its (:mod:`.newton`) or on the barrier problem IPOPT's (:mod:`.interior`), or the plan is exact."""
        return self.status in ('Solve_Succeeded', NEWTON_STATUS, BARRIER_STATUS, 'exact')


def cap_structure(spec: ProblemSpec) -> ProblemSpec:
    """``spec`` with the value of every acceleration cap replaced by 1 m/s^2: two specs with the same
    structure have one NLP (see :meth:`Transcription.for_spec`)."""
    return dataclasses.replace(spec, phases=tuple(
        ph if ph.max_accel_mps2 is None else dataclasses.replace(ph, max_accel_mps2=1.0) for ph in spec.phases))


class _Deadline(ca.Callback):
    """IPOPT iteration callback that stops the solve once ``perf_counter()`` passes ``deadline``, or once
    ``max_iter`` iterations are done (None: no such limit).

    IPOPT's own ``max_wall_time`` and ``max_iter`` are fixed when the solver is built; this lets each call get
    only what is left of a request's budget. Called every DEADLINE_CHECK_EVERY iterations (and at the first):
    call k comes at iteration DEADLINE_CHECK_EVERY (k - 1), so an iteration limit stops the solve at the first
    such iteration at or past it (the same one on any machine).
    """

    def __init__(self, n_x: int, n_g: int, n_p: int):
        ca.Callback.__init__(self)
        self._sizes = {'x': n_x, 'lam_x': n_x, 'g': n_g, 'lam_g': n_g, 'lam_p': n_p, 'f': 1}
        self.deadline = float('inf')
        self.max_iter: int | None = None
        self.calls = 0
        self.construct('hev_lgl_deadline', {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return 'stop'

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg):
        self.calls += 1
        done = self.max_iter is not None and DEADLINE_CHECK_EVERY * (self.calls - 1) >= self.max_iter
        return [1 if done or time.perf_counter() > self.deadline else 0]


class _NLP:
    """The decision vector and the constraints as they are built, with their bounds. Each block is filed
    under (the part being built, its name), e.g. (('phase', 1), 'defect_v'), so that the multipliers of
    one structure can be carried onto another (:meth:`Transcription.carry_multipliers`)."""

    def __init__(self):
        self.w, self.lbw, self.ubw = [], [], []
        self.g, self.lbg, self.ubg = [], [], []
        self.n_w = 0
        self.part = ('start',)
        self.w_blocks, self.g_blocks = {}, {}

    def variable(self, name: str, size: int, lo, hi):
        """A block of ``size`` scaled decision variables; returns (symbol, slice into w)."""
        sym = ca.SX.sym(name, size)
        self.w.append(sym)
        self.lbw.extend(np.broadcast_to(lo, size).tolist())
        self.ubw.extend(np.broadcast_to(hi, size).tolist())
        sl = slice(self.n_w, self.n_w + size)
        self.n_w += size
        self.w_blocks[(self.part, name.rstrip('0123456789').rstrip('_'))] = sl
        return sym, sl

    def constraint(self, expr, lo, hi, name: str | None = None) -> None:
        expr = ca.vec(expr)
        if name is not None:
            self.g_blocks[(self.part, name)] = slice(len(self.lbg), len(self.lbg) + expr.numel())
        self.g.append(expr)
        self.lbg.extend(np.broadcast_to(lo, expr.numel()).tolist())
        self.ubg.extend(np.broadcast_to(hi, expr.numel()).tolist())


@dataclass
class _ClosedLoopParameters:
    """The closed-loop family's CasADi parameters (names: CLOSED_LOOP_PARAMETERS) and the grade preview,
    with the target speed they are used with."""

    target: ca.SX
    symbols: dict
    grade: ca.SX

    @classmethod
    def make(cls, target, n_grade: int) -> '_ClosedLoopParameters':
        return cls(target, {name: ca.SX.sym(name) for name in CLOSED_LOOP_PARAMETERS},
                   ca.SX.sym('grade_percent', n_grade))

    def __getitem__(self, name):
        return self.symbols[name]

    def vector(self):
        return ca.vertcat(*[self.symbols[n] for n in CLOSED_LOOP_PARAMETERS], self.grade)


@dataclass
class _Phase:
    """One phase while it is transcribed: its spec, scaled symbols, slices into w and physical values."""

    spec: PhaseSpec
    s: ca.SX                  # s / (v_e t_f)
    v: ca.SX                  # v / SPEED_REF_MPS (free) or v / v_e (fixed)
    soc: ca.SX                # SOC in per cent
    pe: ca.SX                 # P_e / POWER_SCALE_W
    pm: ca.SX                 # P_m / POWER_SCALE_W
    theta: object             # duration / t_f: a symbol (free duration) or a float (fixed)
    slices: dict
    speed_mps: ca.SX = None
    engine_power_w: ca.SX = None
    motor_power_w: ca.SX = None
    half_dt_s: ca.SX = None   # Delta T_q / 2 of eq. (20)
    accel_mps2: ca.SX = None  # dv/dt, eq. (4)
    battery_power_w: ca.SX = None   # P_b, eqs. (7), (8)


class Transcription:
    """The NLP of one :class:`ProblemSpec` for one vehicle, built once and solved many times."""

    def __init__(self, params: HEVParams, spec: ProblemSpec, *, max_iter: int = 500,
                 max_wall_time_s: float = 10.0, tol: float = 1e-9, print_level: int = 0):
        self.params = params
        self.spec = spec
        self.max_iter = int(max_iter)
        self.max_wall_time_s = float(max_wall_time_s)
        self.tol = float(tol)
        self._build(print_level)

    # --- construction, in named steps -------------------------------------------------------------------

    def _build(self, print_level: int) -> None:
        nlp = _NLP()
        self._accel_rows = []       # the rows of g of each acceleration cap, in the order of the phases
        target, soc0 = ca.SX.sym('target_speed_mps'), ca.SX.sym('soc0')
        cl = self.spec.closed_loop
        extra = _ClosedLoopParameters.make(target, cl.preview_samples) if cl is not None else None
        phases = []
        for q, ph in enumerate(self.spec.phases):
            nlp.part = ('phase', q)
            phase = self._phase_variables(nlp, q, ph, target, extra)
            self._dynamics_defects(nlp, phase, target)
            self._path_constraints(nlp, phase, extra)
            phases.append(phase)
        nlp.part = ('boundary',)
        self._boundary_and_knots(nlp, phases, soc0, extra)
        objective = self._cost(phases, target, extra)
        self._slices = [phase.slices for phase in phases]
        self._w_blocks, self._g_blocks = nlp.w_blocks, nlp.g_blocks
        parameters = ca.vertcat(target, soc0) if extra is None else ca.vertcat(target, soc0, extra.vector())
        self._make_solvers(nlp, objective, parameters, print_level)

    def _free_fraction_total(self) -> float:
        return 1.0 - sum(ph.duration_fraction or 0.0 for ph in self.spec.phases)

    def _phase_variables(self, nlp: _NLP, q: int, ph: PhaseSpec, target, extra=None) -> _Phase:
        """States and controls at the LGL points (eq. 17) with their bounds, and the phase's duration."""
        p, mode = self.params, self.spec.mode
        n = ph.n_points
        sl = {}
        s, sl['s'] = nlp.variable(f's_{q}', n, -np.inf, np.inf)
        if mode == 'fixed' and ph.free_speed:   # closed loop: v / v_e free (the band is a constraint)
            v, sl['v'] = nlp.variable(f'v_{q}', n, 0.1, 3.0)
        elif mode == 'fixed' and ph.speed_band > 0:
            # closed loop on a grade: v / v_e within 1 +- band inside, the target at its ends (where it meets
            # the phases that hold the speed, and at the plan's start and end)
            lo, hi = np.full(n, 1.0 - ph.speed_band), np.full(n, 1.0 + ph.speed_band)
            lo[[0, -1]] = hi[[0, -1]] = 1.0
            v, sl['v'] = nlp.variable(f'v_{q}', n, lo, hi)
        elif mode == 'fixed':     # v / v_e, fixed at 1 (IPOPT removes fixed variables)
            v, sl['v'] = nlp.variable(f'v_{q}', n, 1.0, 1.0)
        else:                     # v / V_REF, with the speed limits as plain bounds
            v, sl['v'] = nlp.variable(f'v_{q}', n, p.vehicle.min_speed / SPEED_REF_MPS,
                                      p.max_speed / SPEED_REF_MPS)
        soc, sl['soc'] = nlp.variable(f'soc_{q}', n, p.battery.soc_min * SOC_SCALE,
                                      p.battery.soc_max * SOC_SCALE)
        pe_lo, pe_hi = 0.0, p.engine.power_max / POWER_SCALE_W
        if ph.engine_power_w is not None:
            pe_lo = max(pe_lo, ph.engine_power_w[0] / POWER_SCALE_W)
            pe_hi = min(pe_hi, ph.engine_power_w[1] / POWER_SCALE_W)
        pe, sl['pe'] = nlp.variable(f'pe_{q}', n, pe_lo, pe_hi)
        motor_abs_max = p.motor.power_max / POWER_SCALE_W
        pm_lo, pm_hi = (-motor_abs_max, 0.0) if ph.charging else (0.0, motor_abs_max)   # eqs. (7), (8)
        if ph.motor_power_w is not None:
            pm_lo = max(pm_lo, ph.motor_power_w[0] / POWER_SCALE_W)
            pm_hi = min(pm_hi, ph.motor_power_w[1] / POWER_SCALE_W)
        pm, sl['pm'] = nlp.variable(f'pm_{q}', n, pm_lo, pm_hi)
        if ph.duration_fraction is None:
            cl = self.spec.closed_loop
            lo = MIN_PHASE_FRACTION if ph.min_duration_s is None else ph.min_duration_s / self.spec.horizon_s
            hi = self._free_fraction_total() if cl is None else cl.max_horizon_fraction
            theta, sl['theta'] = nlp.variable(f'theta_{q}', 1, lo, hi)
        else:
            theta, sl['theta'] = ph.duration_fraction, None
        phase = _Phase(spec=ph, s=s, v=v, soc=soc, pe=pe, pm=pm, theta=theta, slices=sl)
        phase.speed_mps = v * (target if mode == 'fixed' else SPEED_REF_MPS)
        phase.engine_power_w = pe * POWER_SCALE_W
        phase.motor_power_w = pm * POWER_SCALE_W
        phase.half_dt_s = theta * self.spec.horizon_s / 2.0
        if extra is not None and self.spec.closed_loop.preview_samples > 0:
            # the grade of the distance travelled since the plan's start (s(0) = 0), from the preview
            cl = self.spec.closed_loop
            grade = preview_grade(extra.grade, cl.preview_step_m, s * target * self.spec.horizon_s,
                                  rounding_steps=cl.preview_rounding_steps)
            phase.accel_mps2 = model.acceleration(p, phase.speed_mps, phase.engine_power_w, phase.motor_power_w,
                                                  grade)
        else:
            phase.accel_mps2 = model.acceleration(p, phase.speed_mps, phase.engine_power_w, phase.motor_power_w)
        phase.battery_power_w = model.battery_power_w(p, phase.speed_mps, phase.motor_power_w, ph.charging)
        return phase

    def _dynamics_defects(self, nlp: _NLP, phase: _Phase, target) -> None:
        """eq. (20), scaled: D x = (Delta T_q / 2) f(x, u) for s, v (free mode) and SOC."""
        p, tf = self.params, self.spec.horizon_s
        D = ca.DM(lgl_diff_matrix(phase.spec.n_points))
        speed, acc, pb, half_dt = phase.speed_mps, phase.accel_mps2, phase.battery_power_w, phase.half_dt_s
        nlp.constraint(ca.mtimes(D, phase.s) - half_dt / tf * speed / target, 0.0, 0.0, 'defect_s')
        if self.spec.mode == 'free':
            nlp.constraint(ca.mtimes(D, phase.v) - half_dt * acc / SPEED_REF_MPS, 0.0, 0.0, 'defect_v')
        elif phase.spec.free_speed or phase.spec.speed_band > 0:       # closed loop: transient, speed band
            nlp.constraint(ca.mtimes(D, phase.v) - half_dt * acc / target, 0.0, 0.0, 'defect_v')
        else:
            nlp.constraint(acc, 0.0, 0.0, 'speed_held')                # v = v_e: wheel power = road load
        if self.spec.closed_loop is not None and phase.spec.motor_power_w == (0.0, 0.0):
            # closed loop, battery unused: the SOC is constant; D SOC = 0 would repeat one equation per phase
            # (D has the constants as null space), a rank-deficient Jacobian that stalls IPOPT
            nlp.constraint(phase.soc[1:] - phase.soc[0], 0.0, 0.0, 'soc_constant')
        else:
            nlp.constraint(ca.mtimes(D, phase.soc) - half_dt * SOC_SCALE * model.soc_rate(p, pb), 0.0, 0.0,
                           'defect_soc')

    def _path_constraints(self, nlp: _NLP, phase: _Phase, extra=None) -> None:
        """eq. (12) at every LGL point: CVT ratio, motor torque, battery power, the optional comfort cap;
        closed loop: the speed band v_min <= v <= v_max wherever the speed is free, and the SOC band
        soc_low <= SOC <= soc_high (in fixed mode the orbit's swing: without it the order of pulse and glide
        would not matter to the cost, and a receding horizon would put the pulse off for ever).

        The SOC and (free mode) speed limits are plain variable bounds (see :meth:`_phase_variables`).
        """
        p, ph = self.params, phase.spec
        speed = phase.speed_mps
        nlp.constraint(phase.engine_power_w - model.engine_power_cap_w(p, speed), -np.inf, 0.0,   # i_C <= i_C,max
                       'cvt_ratio')
        torque_room = model.motor_power_limit_w(p, speed) / POWER_SCALE_W
        if ph.charging:                                                                 # |T_m| <= T_max
            nlp.constraint(phase.pm + torque_room, 0.0, np.inf, 'motor_torque')
        else:
            nlp.constraint(phase.pm - torque_room, -np.inf, 0.0, 'motor_torque')
        nlp.constraint(phase.battery_power_w / model.battery_power_limit_w(p), -1.0, 1.0, 'battery_power')
        if ph.max_accel_mps2 is not None:
            first = len(nlp.ubg)
            nlp.constraint(phase.accel_mps2, -np.inf, ph.max_accel_mps2, 'accel_cap')
            self._accel_rows.append(slice(first, len(nlp.ubg)))
        if extra is not None and ph.free_speed:                    # fixed mode's transient: towards the target
            nlp.constraint(extra['transient_direction'] * phase.accel_mps2 - TRANSIENT_MIN_ACCEL_MPS2, 0.0, np.inf,
                           'transient')
        if extra is not None and (self.spec.mode == 'free' or ph.free_speed):
            nlp.constraint((speed - extra['v_min_mps']) / SPEED_REF_MPS, 0.0, np.inf, 'v_min')
            nlp.constraint((extra['v_max_mps'] - speed) / SPEED_REF_MPS, 0.0, np.inf, 'v_max')
        if extra is not None and ph.motor_power_w != (0.0, 0.0):     # the plan's SOC band
            nlp.constraint(phase.soc - SOC_SCALE * extra['soc_low'], 0.0, np.inf, 'soc_low')
            nlp.constraint(SOC_SCALE * extra['soc_high'] - phase.soc, 0.0, np.inf, 'soc_high')

    def _boundary_and_knots(self, nlp: _NLP, phases: list[_Phase], soc0, extra=None) -> None:
        """Start, periodicity (eqs. 13, 14), mean speed (eq. 25), knots (eq. 23), phases fill t_f.

        Closed loop instead of periodicity: the measured start, the terminal set and a free horizon
        (:meth:`_closed_loop_boundary`).
        """
        first, last = phases[0], phases[-1]
        nlp.constraint(first.s[0], 0.0, 0.0, 's0')
        nlp.constraint(first.soc[0] - SOC_SCALE * soc0, 0.0, 0.0, 'soc0')          # SOC(0) = SOC_0
        if extra is not None:
            self._knots(nlp, phases)
            self._closed_loop_boundary(nlp, phases, extra)
            return
        nlp.constraint(last.soc[-1] - SOC_SCALE * soc0, 0.0, 0.0)          # SOC(t_f) = SOC(0), eq. (14)
        if self.spec.mode == 'free':
            nlp.constraint(first.v[0] - last.v[-1], 0.0, 0.0)              # eq. (13)
            nlp.constraint(last.s[-1], 1.0, 1.0)                           # s_f / t_f = v_e, eq. (25)
        self._knots(nlp, phases)
        free = [phase.theta for phase in phases if phase.spec.duration_fraction is None]
        if free:
            nlp.constraint(sum(free) - self._free_fraction_total(), 0.0, 0.0)

    @staticmethod
    def _knots(nlp: _NLP, phases: list[_Phase]) -> None:
        part = nlp.part
        for q, (a, b) in enumerate(zip(phases[:-1], phases[1:])):          # eq. (23)
            nlp.part = ('knot', q)
            nlp.constraint(a.s[-1] - b.s[0], 0.0, 0.0, 's')
            nlp.constraint(a.v[-1] - b.v[0], 0.0, 0.0, 'v')
            nlp.constraint(a.soc[-1] - b.soc[0], 0.0, 0.0, 'soc')
        nlp.part = part

    def _closed_loop_boundary(self, nlp: _NLP, phases: list[_Phase], extra: _ClosedLoopParameters) -> None:
        """Closed loop: v(0) = v0; the terminal set SOC(T) = SOC_end and (free mode) v(T) in [v_end, v_end_max] with
        s(T) = v_e T + gap (the mean-speed condition); the horizon T = sum of the durations within its
        range; the current phase (``current_group``: its engine-off block) lasts at least ``first_min_s``, and
        each of ``min_groups`` its minimum."""
        cl, tf = self.spec.closed_loop, self.spec.horizon_s
        first, last = phases[0], phases[-1]
        horizon_fraction = sum(phase.theta for phase in phases)
        nlp.constraint(horizon_fraction, cl.min_horizon_fraction, cl.max_horizon_fraction, 'horizon')
        if not all(phase.spec.motor_power_w == (0.0, 0.0) for phase in phases):   # battery unused: SOC constant
            nlp.constraint(last.soc[-1] - SOC_SCALE * extra['soc_end'], 0.0, 0.0, 'soc_end')
        # the current phase (or engine-off block) lasts at least first_min_s
        current = (sum(phases[q].theta for q in cl.current_group) if cl.current_group
                   else phases[cl.current_phase].theta)
        nlp.constraint(current * tf - extra['first_min_s'], 0.0, np.inf, 'first_min')
        for group, min_s in cl.min_groups:             # an engine-off block lasts its minimum in all
            nlp.constraint(sum(phases[q].theta for q in group) * tf - min_s, 0.0, np.inf)
        if self.spec.mode == 'free' or first.spec.free_speed:
            nlp.constraint((first.speed_mps[0] - extra['v0_mps']) / SPEED_REF_MPS, 0.0, 0.0, 'v0')
        banded = [q for q, phase in enumerate(phases) if phase.spec.speed_band > 0]
        if self.spec.mode == 'fixed' and banded:
            # the speed moves within a band in some phases: the phases after the transient (if any) cover the
            # distance at the target in their time, so that the plan gains nothing by running below it
            held = [phase for phase in phases if not phase.spec.free_speed]
            nlp.constraint(held[-1].s[-1] - held[0].s[0] - sum(phase.theta for phase in held), 0.0, 0.0,
                           'held_distance')
        if self.spec.mode == 'free':
            nlp.constraint((last.speed_mps[-1] - extra['v_end_mps']) / SPEED_REF_MPS, 0.0, np.inf, 'v_end_min')
            nlp.constraint((extra['v_end_max_mps'] - last.speed_mps[-1]) / SPEED_REF_MPS, 0.0, np.inf, 'v_end_max')
            # s / (v_e t_f) at T equals T / t_f + gap / (v_e t_f)
            nlp.constraint(last.s[-1] - horizon_fraction - extra['gap_m'] / (extra.target * tf), 0.0, 0.0, 'mean_speed')

    def _cost(self, phases: list[_Phase], target, extra=None):
        """eq. (21): fuel by LGL quadrature, per distance, in l/100 km.

        Closed loop: (fuel - r_ref T + starts x penalty) per the nominal distance v_e t_f, in l/100 km: the
        fuel spent beyond what the periodic optimum spends in the same time (docs/closed_loop.md).
        """
        fuel_l = 0
        for phase in phases:
            wq = ca.DM(lgl_weights(phase.spec.n_points))
            fuel_l = fuel_l + phase.half_dt_s * ca.dot(wq, model.fuel_rate_l_per_s(self.params, phase.engine_power_w))
        if extra is not None:
            cl, tf = self.spec.closed_loop, self.spec.horizon_s
            horizon_s = tf * sum(phase.theta for phase in phases)
            excess = (fuel_l - extra['ref_rate_l_per_s'] * horizon_s
                      + cl.start_penalty_l * cl.engine_starts(self.spec))
            cost = 1.0e5 * excess / (target * tf)
            regen = [phase for phase in phases if phase.spec.regenerating]
            if regen:
                # a regenerating phase that shrinks to (almost) nothing leaves its motor power undetermined; a
                # tiny weight on it (1e-6 of the cost per (10 kW)^2 and point) makes it 0 there
                cost = cost + REGEN_POWER_WEIGHT * sum(ca.sumsqr(phase.pm) for phase in regen)
            return cost
        distance_m = phases[-1].s[-1] * target * self.spec.horizon_s
        return 1.0e5 * fuel_l / distance_m

    def _make_solvers(self, nlp: _NLP, objective, parameters, print_level: int) -> None:
        w, g = ca.vertcat(*nlp.w), ca.vertcat(*nlp.g)
        self.n_w, self.n_g = int(w.numel()), int(g.numel())
        self._lbw, self._ubw = np.array(nlp.lbw), np.array(nlp.ubw)
        self._lbg, self._ubg = np.array(nlp.lbg), np.array(nlp.ubg)
        with CASADI_BUILD_LOCK:
            self._deadline = _Deadline(self.n_w, self.n_g, int(parameters.numel()))
        self._opts = {
            'print_time': False,
            'iteration_callback': self._deadline,
            'iteration_callback_step': DEADLINE_CHECK_EVERY,
            'ipopt.print_level': print_level,
            'ipopt.sb': 'yes',
            'ipopt.max_iter': self.max_iter,
            'ipopt.max_wall_time': self.max_wall_time_s,
            'ipopt.tol': self.tol,
            # stop at an "acceptable" point if progress stalls there: every point is checked by forward
            # simulation afterwards, and the objective is then within ~1e-7 of the optimum
            'ipopt.acceptable_tol': 1e-7,
            'ipopt.acceptable_iter': 5,
            'ipopt.acceptable_constr_viol_tol': 1e-9,
            'ipopt.acceptable_compl_inf_tol': 1e-7,
            'ipopt.acceptable_dual_inf_tol': 1e-5,
            'ipopt.mu_strategy': 'adaptive',
            'ipopt.bound_relax_factor': 0.0,     # engine-off nodes exactly at P_e = 0, not slightly below
            'ipopt.linear_solver': 'mumps',
        }
        if self.spec.closed_loop is not None:
            # closed loop: a plan is re-made a second later and every point is forward-simulated; accept a
            # point whose constraints hold to 1e-7 (the free horizon can stall IPOPT at ~4e-9)
            self._opts['ipopt.acceptable_constr_viol_tol'] = 1e-7
        self._nlp = {'x': w, 'f': objective, 'g': g, 'p': parameters}
        with CASADI_BUILD_LOCK:
            self.solver = ca.nlpsol('hev_lgl', 'ipopt', self._nlp, self._opts)
        self._warm_solver = None
        self._newton = None
        self._barrier = None

    @property
    def warm_solver(self):
        """IPOPT set up for a warm start from a previous primal-dual point (built on first use)."""
        if self._warm_solver is None:
            opts = dict(self._opts)
            # monotone barrier from a small mu: from a nearby optimum this takes 5-7 iterations, where the
            # adaptive strategy sometimes wanders for 10 or more (bench/bench_solve.py, 2 km/h steps)
            opts.update({'ipopt.warm_start_init_point': 'yes', 'ipopt.mu_init': 1e-8,
                         'ipopt.mu_strategy': 'monotone',
                         'ipopt.warm_start_bound_push': 1e-9, 'ipopt.warm_start_mult_bound_push': 1e-9,
                         'ipopt.warm_start_slack_bound_push': 1e-9})
            with CASADI_BUILD_LOCK:
                self._warm_solver = ca.nlpsol('hev_lgl_warm', 'ipopt', self._nlp, opts)
        return self._warm_solver

    @property
    def barrier_newton(self) -> BarrierNewton:
        """Newton's method on this NLP's barrier problem (:mod:`.interior`), built on first use (~0.2 s);
        for a closed-loop NLP with the grade preview as the parameters often all zero (a flat road)."""
        if self._barrier is None:
            cl = self.spec.closed_loop
            n_p = int(self._nlp['p'].numel())
            often_zero = np.arange(n_p - cl.preview_samples, n_p) if cl is not None else None
            with CASADI_BUILD_LOCK:
                self._barrier = BarrierNewton(self._nlp, self._lbw, self._ubw, self._lbg, self._ubg, often_zero)
        return self._barrier

    @property
    def newton(self) -> KKTNewton:
        """Newton's method on this NLP's KKT system (:mod:`.newton`), built on first use (~0.1 s)."""
        if self._newton is None:
            with CASADI_BUILD_LOCK:
                self._newton = KKTNewton(self._nlp, self._lbw, self._ubw, self._lbg, self._ubg)
        return self._newton

    def for_spec(self, spec: ProblemSpec) -> 'Transcription':
        """This NLP for ``spec``, which may differ from this transcription's spec only in the values of its
        acceleration caps: a cap is a bound on rows of g, not part of the NLP's structure, so the built
        solvers are shared and nothing is built (a copy with its own spec and upper bounds of g). Raises
        ValueError for any other difference."""
        if spec == self.spec:
            return self
        if cap_structure(spec) != cap_structure(self.spec):
            raise ValueError('the specs differ in more than their acceleration caps')
        other = copy.copy(self)
        other.spec = spec
        other._ubg = self._ubg.copy()
        caps = [ph.max_accel_mps2 for ph in spec.phases if ph.max_accel_mps2 is not None]
        for rows, cap in zip(self._accel_rows, caps):
            other._ubg[rows] = cap
        other._newton = None          # Newton's method keeps its own bounds: built for the copy on first use
        return other

    # --- packing -------------------------------------------------------------------------------------

    def phase_fractions(self, x: np.ndarray) -> list[float]:
        out = []
        for sl, ph in zip(self._slices, self.spec.phases):
            out.append(float(x[sl['theta']][0]) if sl['theta'] is not None else ph.duration_fraction)
        return out

    def pack(self, guess: list[PhaseTrajectory], target_speed_mps: float, soc0: float) -> np.ndarray:
        """Decision vector from SI trajectories at each phase's LGL points (absolute times)."""
        x = np.zeros(self.n_w)
        tf = self.spec.horizon_s
        scale = target_speed_mps * tf
        for sl, ph, tr in zip(self._slices, self.spec.phases, guess):
            x[sl['s']] = tr.distance_m / scale
            x[sl['v']] = tr.speed_mps / (target_speed_mps if self.spec.mode == 'fixed' else SPEED_REF_MPS)
            x[sl['soc']] = tr.soc * SOC_SCALE
            x[sl['pe']] = tr.engine_power_w / POWER_SCALE_W
            x[sl['pm']] = tr.motor_power_w / POWER_SCALE_W
            if sl['theta'] is not None:
                x[sl['theta']] = (tr.t_s[-1] - tr.t_s[0]) / tf
        return np.clip(x, self._lbw, self._ubw)

    def carry_multipliers(self, other: 'Transcription', lam_x, lam_g, sources) -> tuple[np.ndarray, np.ndarray]:
        """The multipliers (lam_x, lam_g) of an optimum of ``other`` (another structure), carried onto this
        NLP as a start: phase q's blocks from phase ``sources[q]`` of ``other`` (None: zeros), the knot after q
        from the knot after sources[q] where sources[q + 1] follows it there, the boundary's rows by name;
        blocks of another size are zeros."""
        def origin(part):
            if part[0] == 'phase':
                return None if sources[part[1]] is None else ('phase', sources[part[1]])
            if part[0] == 'knot':
                a, b = sources[part[1]], sources[part[1] + 1]
                return ('knot', a) if a is not None and b == a + 1 else None
            return part
        carried = []
        for blocks, theirs, lam, size in ((self._w_blocks, other._w_blocks, lam_x, len(self._lbw)),
                                          (self._g_blocks, other._g_blocks, lam_g, len(self._lbg))):
            out = np.zeros(size)
            for (part, name), sl in blocks.items():
                src = theirs.get((origin(part), name))
                if src is not None and src.stop - src.start == sl.stop - sl.start:
                    out[sl] = lam[src]
            carried.append(out)
        return carried[0], carried[1]

    def shift_soc(self, x: np.ndarray, dsoc: float) -> np.ndarray:
        """Copy of a decision vector with every SOC value moved by dsoc (a fraction)."""
        x = np.array(x, dtype=float)
        for sl in self._slices:
            x[sl['soc']] += dsoc * SOC_SCALE
        return x

    def unpack(self, x: np.ndarray, target_speed_mps: float, soc0: float) -> list[PhaseTrajectory]:
        tf = self.spec.horizon_s
        scale = target_speed_mps * tf
        out, t0 = [], 0.0
        for sl, ph, frac in zip(self._slices, self.spec.phases, self.phase_fractions(x)):
            tau = lgl_nodes(ph.n_points)
            dur = frac * tf
            out.append(PhaseTrajectory(
                t_s=t0 + (tau + 1.0) * dur / 2.0,                        # inverse of eq. (16)
                distance_m=x[sl['s']] * scale,
                speed_mps=x[sl['v']] * (target_speed_mps if self.spec.mode == 'fixed' else SPEED_REF_MPS),
                soc=x[sl['soc']] / SOC_SCALE,
                engine_power_w=x[sl['pe']] * POWER_SCALE_W,
                motor_power_w=x[sl['pm']] * POWER_SCALE_W,
            ))
            t0 += dur
        return out

    # --- solving -------------------------------------------------------------------------------------

    def solve(self, target_speed_mps: float, soc0: float, guess: list[PhaseTrajectory] | None = None,
              x0: np.ndarray | None = None, lam_x0=None, lam_g0=None,
              deadline: float = float('inf'), parameters=None, max_iter: int | None = None) -> NLPSolution:
        """Solve from a guess (SI trajectories), or from a scaled point x0; with both multipliers given,
        the warm-start solver is used. Target speed in m/s, SOC as a fraction. ``deadline``: a
        ``time.perf_counter()`` value after which IPOPT stops (status ``DEADLINE_STATUS``); ``max_iter``: this
        call's iteration limit below the solver's own (:class:`_Deadline`; the same status).
        ``parameters``: closed-loop family only, the values of CLOSED_LOOP_PARAMETERS then the grade
        preview (per cent)."""
        if x0 is None:
            x0 = self.pack(guess, target_speed_mps, soc0)
        p = self.parameter_vector(target_speed_mps, soc0, parameters)
        args = dict(x0=x0, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg, p=p)
        if lam_x0 is not None:
            args['lam_x0'] = lam_x0
        if lam_g0 is not None:
            args['lam_g0'] = lam_g0
        solver = self.warm_solver if (lam_x0 is not None and lam_g0 is not None) else self.solver
        self._deadline.deadline, self._deadline.max_iter, self._deadline.calls = deadline, max_iter, 0
        start = time.perf_counter()
        res = solver(**args)
        elapsed = time.perf_counter() - start
        stats = solver.stats()
        return self._solution(np.asarray(res['x']).ravel(), float(res['f']), bool(stats.get('success', False)),
                              str(stats.get('return_status', '')), int(stats.get('iter_count', -1)), elapsed,
                              np.asarray(res['lam_x']).ravel(), np.asarray(res['lam_g']).ravel(),
                              target_speed_mps, soc0, p)

    def solve_barrier(self, target_speed_mps: float, soc0: float, guess: list[PhaseTrajectory], lam_x0, lam_g0,
                      deadline: float = float('inf'), parameters=None) -> NLPSolution | None:
        """A warm re-plan by Newton's method on the barrier problem (:mod:`.interior`) from a guess near the
        optimum and the multipliers of a previous optimum, to this transcription's tolerance; None if it
        does not converge (``barrier_newton.last_failure`` says why: then solve with IPOPT)."""
        start = time.perf_counter()
        x0 = self.pack(guess, target_speed_mps, soc0)
        p = self.parameter_vector(target_speed_mps, soc0, parameters)
        result = self.barrier_newton.solve(x0, lam_x0, lam_g0, np.asarray(p, float), tol=self.tol, deadline=deadline)
        if result is None:
            return None
        return self._solution(result.x, result.f, True, BARRIER_STATUS, result.steps, time.perf_counter() - start,
                              result.lam_x, result.lam_g, target_speed_mps, soc0, p)

    def parameter_vector(self, target_speed_mps: float, soc0: float, parameters=None) -> list[float]:
        """The NLP's parameter values: target speed, SOC_0 and (closed loop) CLOSED_LOOP_PARAMETERS then
        the grade preview."""
        p = [float(target_speed_mps), float(soc0)]
        if self.spec.closed_loop is not None:
            extra = np.asarray(parameters, dtype=float).ravel()
            if extra.size != self.spec.closed_loop.n_parameters:
                raise ValueError(f'closed-loop NLP needs {self.spec.closed_loop.n_parameters} parameters, '
                                 f'got {extra.size}')
            p = p + extra.tolist()
        return p

    def linearize(self, sol: NLPSolution) -> Linearization | None:
        """The factorised KKT matrix at an optimum ``sol`` of this NLP, at the parameters it was solved for
        (:meth:`KKTNewton.linearize`)."""
        return self.newton.linearize(sol.x, sol.lam_x, sol.lam_g, sol.parameters)

    def linearization(self, sol: NLPSolution) -> Linearization | None:
        """``sol.linearization``, made by :meth:`linearize` on first use and kept on ``sol`` (False there
        if it cannot be made, so that it is tried once); None if there is none."""
        if sol.linearization is None:
            sol.linearization = self.linearize(sol) or False
        return sol.linearization or None

    def solve_newton(self, lin: Linearization, target_speed_mps: float, soc0: float, x0: np.ndarray,
                     lam_g0=None, lam_x0=None, deadline: float = float('inf'),
                     parameters=None) -> NLPSolution | None:
        """Newton's method from a nearby optimum's point ``x0`` on its linearisation ``lin``
        (:meth:`KKTNewton.solve`): the optimum as an NLPSolution, or None (then solve with IPOPT)."""
        start = time.perf_counter()
        p = self.parameter_vector(target_speed_mps, soc0, parameters)
        res = self.newton.solve(lin, x0, p, lam_g0=lam_g0, lam_x0=lam_x0, deadline=deadline)
        if res is None:
            return None
        return self._solution(res.x, res.f, True, NEWTON_STATUS, res.steps, time.perf_counter() - start,
                              res.lam_x, res.lam_g, target_speed_mps, soc0, p)

    def solve_newton_from(self, guess: list[PhaseTrajectory], target_speed_mps: float, soc0: float,
                          deadline: float = float('inf')) -> NLPSolution | None:
        """Newton's method on the KKT system from a start that is not an NLP solution but may be (nearly)
        one, e.g. an exact plan: its multipliers estimated by least squares
        (:meth:`KKTNewton.estimate_multipliers`), the KKT matrix factorised there, then the chord steps of
        :meth:`solve_newton`. The optimum (with that linearisation kept for later re-plans), or None (then
        solve with IPOPT)."""
        start = time.perf_counter()
        x = self.pack(guess, target_speed_mps, soc0)
        p = self.parameter_vector(target_speed_mps, soc0)
        lam = self.newton.estimate_multipliers(x, p)
        # not inverted: this linearisation serves 0-1 steps here, and the warm re-plans after it take its
        # triangular solves (16 us a step against 8) rather than this request the inverse (about 1.5 ms)
        lin = self.newton.linearize(x, lam[0], lam[1], p, invert=False) if lam is not None else None
        if lin is None:
            self.newton.last_failure = ('the start is not feasible' if lam is None
                                        else 'the KKT matrix at the start is singular')
            return None
        sol = self.solve_newton(lin, target_speed_mps, soc0, x, deadline=deadline)
        if sol is not None:
            sol.solve_time_s = time.perf_counter() - start        # with the estimate and the factorisation
            sol.linearization = lin
        return sol

    def _solution(self, x, f, success, status, iterations, elapsed, lam_x, lam_g, target_speed_mps, soc0, p):
        phases = self.unpack(x, target_speed_mps, soc0)
        knots = [ph.t_s[-1] for ph in phases[:-1]]
        return NLPSolution(
            phases=phases, knot_times_s=knots, fuel_l_per_100km=float(f), success=success, status=status,
            iterations=iterations, solve_time_s=elapsed, x=x, lam_x=lam_x, lam_g=lam_g,
            charging_modes=[ph.charging for ph in self.spec.phases], parameters=np.asarray(p, float))
