"""The NLP of one problem spec, assembled in named steps (paper Section III, eqs. 16-24), in CasADi.

The horizon [0, t_f] is split into phases q = 1..Q (a :class:`~.problem.ProblemSpec`). Each phase is mapped
to tau in [-1, 1] (eq. 16), has its own number of LGL points, a mode (charging: P_m <= 0, or discharging:
P_m >= 0) and a free or fixed duration. States s, v, SOC and controls P_e, P_m are decision variables at the
LGL points (eq. 17); the dynamics are collocated with the differentiation matrix (eq. 20), the fuel is
integrated by LGL quadrature (eq. 21) and consecutive phases are joined by continuity of s, v and SOC at the
knots (eq. 23).

:func:`assemble` builds the NLP in named steps over one record per phase (parameters, variables, dynamics
defects, path constraints, boundary and knot conditions, cost), with the target speed and the initial SOC as
CasADi parameters, so one solver object serves every request. Internally the variables are scaled:
s / (v_e t_f), v / 10 m/s (free mode; v / v_e in fixed mode), SOC in per cent and powers / 10 kW.

The closed-loop family (:func:`~.problem.horizon_spec`, a spec with ``closed_loop`` set) is built by the
same steps with options, its run-time data being further CasADi parameters (:mod:`.closed_loop_parameters`:
``CLOSED_LOOP_PARAMETERS`` and the grade preview): v(0) = v0 (measured), the grade of the distance travelled
in the dynamics (:func:`~.road.preview_grade`), the speed band, a free horizon T whose end is the terminal set
(s(T) = v_e T + gap, v_end <= v(T) <= v_end_max in free mode, SOC(T) = SOC_end), the current phase's remaining
minimum duration, and the cost fuel - r_ref T (+ the start penalties), r_ref being the periodic optimum's fuel
rate (docs/closed_loop.md), less in free mode on a grade the road ahead's terminal value (:mod:`.terminal_value`). In
fixed mode on a road with descents, regenerating phases (engine off, charge
mode) and engine-off phases whose speed moves within a narrow band (``PhaseSpec.speed_band``; the plan then
covers the distance at the target) join them. A spec without ``closed_loop`` builds exactly the NLP it always
did. Nothing here imports ROS.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..kinds import Mode
from ..vehicle import model
from ..vehicle.params import HEVParams
from ..vehicle.road import preview_grade
from .closed_loop_parameters import ClosedLoopParameters
from .lgl import lgl_diff_matrix, lgl_weights
from .problem import TRANSIENT_MIN_ACCEL_MPS2, PhaseSpec, ProblemSpec
from .terminal_value import reference_rates_l_per_s, road_ahead_credit_l

POWER_SCALE_W = 1.0e4      # decision variables hold power / 10 kW
SOC_SCALE = 100.0          # decision variables hold the SOC in per cent
SPEED_REF_MPS = 10.0       # free mode: decision variables hold v / 10 m/s (fixed mode: v / v_e = 1)
MIN_PHASE_FRACTION = 0.005  # a free phase lasts at least 0.5 % of the horizon
REGEN_POWER_WEIGHT = 1e-6   # closed loop, regenerating phases: cost weight on (P_m / 10 kW)^2 (see _cost)


class _NLP:
    """The decision vector and the constraints as they are built, with their bounds. Each block is filed
    under (the part being built, its name), e.g. (('phase', 1), 'defect_v'), so that the multipliers of
    one structure can be carried onto another (:meth:`~.transcription.Transcription.carry_multipliers`)."""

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



@dataclass
class AssembledNLP:
    """An NLP as the solvers take it, with what the transcription needs to pack, unpack and re-bound it."""

    problem: dict             # {'x': w, 'f': objective, 'g': g, 'p': parameters}, CasADi SX
    lbw: np.ndarray           # bounds of the (scaled) decision variables w
    ubw: np.ndarray
    lbg: np.ndarray           # bounds of the constraints g
    ubg: np.ndarray
    slices: list[dict]        # per phase: its variables' slices into w ('s', 'v', 'soc', 'pe', 'pm', 'theta')
    w_blocks: dict            # (part, name) -> slice into w (see _NLP)
    g_blocks: dict            # (part, name) -> slice into g
    accel_rows: list[slice]   # the rows of g of each acceleration cap, in the order of the phases

    @property
    def n_w(self) -> int:
        return int(self.problem['x'].numel())

    @property
    def n_g(self) -> int:
        return int(self.problem['g'].numel())


def assemble(params: HEVParams, spec: ProblemSpec) -> AssembledNLP:
    """The NLP of ``spec`` for the vehicle ``params``."""
    return _Assembly(params, spec).build()


class _Assembly:
    """The named steps of :func:`assemble`, over one :class:`_Phase` record per phase."""

    def __init__(self, params: HEVParams, spec: ProblemSpec):
        self.params = params
        self.spec = spec
        self._accel_rows = []       # the rows of g of each acceleration cap, in the order of the phases

    def build(self) -> AssembledNLP:
        nlp = _NLP()
        target, soc0 = ca.SX.sym('target_speed_mps'), ca.SX.sym('soc0')
        cl = self.spec.closed_loop
        extra = ClosedLoopParameters.make(target, cl.preview_samples) if cl is not None else None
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
        parameters = ca.vertcat(target, soc0) if extra is None else ca.vertcat(target, soc0, extra.vector())
        w, g = ca.vertcat(*nlp.w), ca.vertcat(*nlp.g)
        return AssembledNLP(problem={'x': w, 'f': objective, 'g': g, 'p': parameters},
                            lbw=np.array(nlp.lbw), ubw=np.array(nlp.ubw), lbg=np.array(nlp.lbg), ubg=np.array(nlp.ubg),
                            slices=[phase.slices for phase in phases], w_blocks=nlp.w_blocks, g_blocks=nlp.g_blocks,
                            accel_rows=self._accel_rows)

    def _free_fraction_total(self) -> float:
        return 1.0 - sum(ph.duration_fraction or 0.0 for ph in self.spec.phases)

    def _phase_variables(self, nlp: _NLP, q: int, ph: PhaseSpec, target, extra=None) -> _Phase:
        """States and controls at the LGL points (eq. 17) with their bounds, and the phase's duration."""
        p, mode = self.params, self.spec.mode
        n = ph.n_points
        sl = {}
        s, sl['s'] = nlp.variable(f's_{q}', n, -np.inf, np.inf)
        if mode is Mode.FIXED and ph.free_speed:   # closed loop: v / v_e free (the band is a constraint)
            v, sl['v'] = nlp.variable(f'v_{q}', n, 0.1, 3.0)
        elif mode is Mode.FIXED and ph.speed_band > 0:
            # closed loop on a grade: v / v_e within 1 +- band inside, the target at its ends (where it meets
            # the phases that hold the speed, and at the plan's start and end)
            lo, hi = np.full(n, 1.0 - ph.speed_band), np.full(n, 1.0 + ph.speed_band)
            lo[[0, -1]] = hi[[0, -1]] = 1.0
            v, sl['v'] = nlp.variable(f'v_{q}', n, lo, hi)
        elif mode is Mode.FIXED:     # v / v_e, fixed at 1 (IPOPT removes fixed variables)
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
        phase.speed_mps = v * (target if mode is Mode.FIXED else SPEED_REF_MPS)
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
        if self.spec.mode is Mode.FREE:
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
        if extra is not None and (self.spec.mode is Mode.FREE or ph.free_speed):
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
        if self.spec.mode is Mode.FREE:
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

    def _closed_loop_boundary(self, nlp: _NLP, phases: list[_Phase], extra: ClosedLoopParameters) -> None:
        """Closed loop: v(0) = v0; the terminal set SOC(T) = SOC_end and (free mode) v(T) in [v_end, v_end_max] with
        s(T) = v_e T + gap (the mean-speed condition); the horizon T = sum of the durations within its
        range (``held_end``: T = end_s); the current phase (``current_group``: its engine-off block) lasts at
        least ``first_min_s``, and each of ``min_groups`` its minimum."""
        cl, tf = self.spec.closed_loop, self.spec.horizon_s
        first, last = phases[0], phases[-1]
        horizon_fraction = sum(phase.theta for phase in phases)
        if cl.held_end:             # the previous plan's end kept: T = end_s
            nlp.constraint(horizon_fraction - extra['end_s'] / tf, 0.0, 0.0, 'horizon')
        else:
            nlp.constraint(horizon_fraction, cl.min_horizon_fraction, cl.max_horizon_fraction, 'horizon')
        if not all(phase.spec.motor_power_w == (0.0, 0.0) for phase in phases):   # battery unused: SOC constant
            nlp.constraint(last.soc[-1] - SOC_SCALE * extra['soc_end'], 0.0, 0.0, 'soc_end')
        # the current phase (or engine-off block) lasts at least first_min_s
        current = (sum(phases[q].theta for q in cl.current_group) if cl.current_group
                   else phases[cl.current_phase].theta)
        nlp.constraint(current * tf - extra['first_min_s'], 0.0, np.inf, 'first_min')
        for group, min_s in cl.min_groups:             # an engine-off block lasts its minimum in all
            nlp.constraint(sum(phases[q].theta for q in group) * tf - min_s, 0.0, np.inf)
        if self.spec.mode is Mode.FREE or first.spec.free_speed:
            nlp.constraint((first.speed_mps[0] - extra['v0_mps']) / SPEED_REF_MPS, 0.0, 0.0, 'v0')
        banded = [q for q, phase in enumerate(phases) if phase.spec.speed_band > 0]
        if self.spec.mode is Mode.FIXED and banded:
            # the speed moves within a band in some phases: the phases after the transient (if any) cover the
            # distance at the target in their time, so that the plan gains nothing by running below it
            held = [phase for phase in phases if not phase.spec.free_speed]
            nlp.constraint(held[-1].s[-1] - held[0].s[0] - sum(phase.theta for phase in held), 0.0, 0.0,
                           'held_distance')
        if self.spec.mode is Mode.FREE:
            nlp.constraint((last.speed_mps[-1] - extra['v_end_mps']) / SPEED_REF_MPS, 0.0, np.inf, 'v_end_min')
            nlp.constraint((extra['v_end_max_mps'] - last.speed_mps[-1]) / SPEED_REF_MPS, 0.0, np.inf, 'v_end_max')
            # s / (v_e t_f) at T equals T / t_f + gap / (v_e t_f)
            nlp.constraint(last.s[-1] - horizon_fraction - extra['gap_m'] / (extra.target * tf), 0.0, 0.0, 'mean_speed')

    def _cost(self, phases: list[_Phase], target, extra=None):
        """eq. (21): fuel by LGL quadrature, per distance, in l/100 km.

        Closed loop: (fuel - r_ref T + starts x penalty) per the nominal distance v_e t_f, in l/100 km: the
        fuel spent beyond what the periodic optimum spends in the same time (docs/closed_loop.md); in free mode with a
        grade preview less :func:`~.terminal_value.road_ahead_credit_l`, the road beyond the plan's end by its grade.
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
            if self.spec.mode is Mode.FREE and cl.preview_samples > 0:   # the road beyond the end (.terminal_value)
                excess = excess - extra['terminal_weight'] * road_ahead_credit_l(
                    reference_rates_l_per_s(self.params, extra.grade, target, extra['ref_rate_l_per_s']),
                    cl.preview_step_m, phases[-1].s[-1] * target * tf, target)
            cost = 1.0e5 * excess / (target * tf)
            regen = [phase for phase in phases if phase.spec.regenerating]
            if regen:
                # a regenerating phase that shrinks to (almost) nothing leaves its motor power undetermined; a
                # tiny weight on it (1e-6 of the cost per (10 kW)^2 and point) makes it 0 there
                cost = cost + REGEN_POWER_WEIGHT * sum(ca.sumsqr(phase.pm) for phase in regen)
            return cost
        distance_m = phases[-1].s[-1] * target * self.spec.horizon_s
        return 1.0e5 * fuel_l / distance_m
