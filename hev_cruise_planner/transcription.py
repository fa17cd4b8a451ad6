"""Knotted multi-phase LGL transcription of the cruising OCP (paper Section III, eqs. 16-24), in CasADi.

The horizon [0, t_f] is split into phases q = 1..Q. Each phase is mapped to tau in [-1, 1] (eq. 16), has
its own number of LGL points, a mode (charging: P_m <= 0, or discharging: P_m >= 0) and a free or fixed
duration. States s, v, SOC and controls P_e, P_m are decision variables at the LGL points (eq. 17); the
dynamics are collocated with the differentiation matrix (eq. 20), the fuel is integrated by LGL quadrature
(eq. 21) and consecutive phases are joined by continuity of s, v and SOC at the knots (eq. 23).

The NLP is built once per (problem structure, vehicle) with the target speed and the initial SOC as
CasADi parameters, so one solver object serves every request. Internally the variables are scaled:
s / (v_e t_f), v / 10 m/s (free mode; v / v_e in fixed mode), SOC in per cent and powers / 10 kW, with the
t_f. Nothing here imports ROS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import model
from .lgl import lgl_diff_matrix, lgl_nodes, lgl_weights
from .params import HEVParams

POWER_SCALE_W = 1.0e4      # decision variables hold power / 10 kW
SOC_SCALE = 100.0          # decision variables hold the SOC in per cent
SPEED_REF_MPS = 10.0       # free mode: decision variables hold v / 10 m/s (fixed mode: v / v_e = 1)
MIN_PHASE_FRACTION = 0.005  # a free phase lasts at least 0.5 % of the horizon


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
    """

    n_points: int = 15
    charging: bool = True
    duration_fraction: float | None = None
    engine_power_w: tuple[float, float] | None = None
    motor_power_w: tuple[float, float] | None = None
    max_accel_mps2: float | None = None


@dataclass(frozen=True)
class ProblemSpec:
    """What to optimise: speed mode, horizon and the phases.

    mode 'free': v(0) = v(t_f) and s(t_f) / t_f = target (eq. 25); mode 'fixed': v = target throughout
    (eq. 27). Both: SOC(0) = SOC(t_f) = SOC_0 (eqs. 13, 14).
    """

    mode: str
    horizon_s: float
    phases: tuple[PhaseSpec, ...]

    def __post_init__(self):
        if self.mode not in ('free', 'fixed'):
            raise ValueError(f"mode must be 'free' or 'fixed', got {self.mode!r}")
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


@dataclass
class PhaseTrajectory:
    """Values of one phase at its LGL points, SI units; t_s are absolute times."""

    t_s: np.ndarray
    distance_m: np.ndarray
    speed_mps: np.ndarray
    soc: np.ndarray
    engine_power_w: np.ndarray
    motor_power_w: np.ndarray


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

    # --- construction --------------------------------------------------------------------------------

    def _build(self, print_level: int) -> None:
        p, spec = self.params, self.spec
        tf = spec.horizon_s
        target = ca.SX.sym('target_speed_mps')
        soc0 = ca.SX.sym('soc0')
        self._param_names = ('target_speed_mps', 'soc0')

        w_blocks, lbw, ubw = [], [], []
        g_blocks, lbg, ubg = [], [], []
        self._slices = []  # per phase: dict name -> slice into w
        offset = 0

        def add_var(name, size, lo, hi):
            nonlocal offset
            sym = ca.SX.sym(name, size)
            w_blocks.append(sym)
            lbw.extend(np.broadcast_to(lo, size).tolist())
            ubw.extend(np.broadcast_to(hi, size).tolist())
            sl = slice(offset, offset + size)
            offset += size
            return sym, sl

        def add_con(expr, lo, hi):
            expr = ca.vec(expr)
            g_blocks.append(expr)
            lbg.extend(np.broadcast_to(lo, expr.numel()).tolist())
            ubg.extend(np.broadcast_to(hi, expr.numel()).tolist())

        free_fraction_total = 1.0 - sum(ph.duration_fraction or 0.0 for ph in spec.phases)
        pe_hi = p.engine.power_max / POWER_SCALE_W
        motor_abs_max = p.motor.power_max / POWER_SCALE_W
        fuel_l = 0
        phase_vars = []
        fractions = []
        for q, ph in enumerate(spec.phases):
            n = ph.n_points
            sl = {}
            s_q, sl['s'] = add_var(f's_{q}', n, -np.inf, np.inf)
            if spec.mode == 'fixed':      # v / v_e, fixed at 1 (IPOPT removes fixed variables)
                v_q, sl['v'] = add_var(f'v_{q}', n, 1.0, 1.0)
            else:                         # v / V_REF, with the speed limits as plain bounds
                v_q, sl['v'] = add_var(f'v_{q}', n, p.vehicle.min_speed / SPEED_REF_MPS,
                                       p.max_speed / SPEED_REF_MPS)
            d_q, sl['soc'] = add_var(f'soc_{q}', n, p.battery.soc_min * SOC_SCALE, p.battery.soc_max * SOC_SCALE)
            pe_lo_q, pe_hi_q = 0.0, pe_hi
            if ph.engine_power_w is not None:
                pe_lo_q = max(pe_lo_q, ph.engine_power_w[0] / POWER_SCALE_W)
                pe_hi_q = min(pe_hi_q, ph.engine_power_w[1] / POWER_SCALE_W)
            pe_q, sl['pe'] = add_var(f'pe_{q}', n, pe_lo_q, pe_hi_q)
            pm_lo_q, pm_hi_q = (-motor_abs_max, 0.0) if ph.charging else (0.0, motor_abs_max)
            if ph.motor_power_w is not None:
                pm_lo_q = max(pm_lo_q, ph.motor_power_w[0] / POWER_SCALE_W)
                pm_hi_q = min(pm_hi_q, ph.motor_power_w[1] / POWER_SCALE_W)
            pm_q, sl['pm'] = add_var(f'pm_{q}', n, pm_lo_q, pm_hi_q)
            if ph.duration_fraction is None:
                th_q, sl['theta'] = add_var(f'theta_{q}', 1, MIN_PHASE_FRACTION, free_fraction_total)
            else:
                th_q, sl['theta'] = ph.duration_fraction, None
            fractions.append(th_q)
            self._slices.append(sl)
            phase_vars.append((s_q, v_q, d_q, pe_q, pm_q, th_q))

            # physical values
            speed = v_q * (target if spec.mode == 'fixed' else SPEED_REF_MPS)
            pe = pe_q * POWER_SCALE_W
            pm = pm_q * POWER_SCALE_W
            half_dt = th_q * tf / 2.0                                   # Delta T_q of eq. (20)
            D = ca.DM(lgl_diff_matrix(n))
            acc = model.acceleration(p, speed, pe, pm)
            pb = model.battery_power_w(p, speed, pm, ph.charging)
            # eq. (20), scaled
            add_con(ca.mtimes(D, s_q) - half_dt / tf * speed / target, 0.0, 0.0)
            if spec.mode == 'free':
                add_con(ca.mtimes(D, v_q) - half_dt * acc / SPEED_REF_MPS, 0.0, 0.0)
            else:
                add_con(acc, 0.0, 0.0)                                 # v = v_e: wheel power = road load
            add_con(ca.mtimes(D, d_q) - half_dt * SOC_SCALE * model.soc_rate(p, pb), 0.0, 0.0)
            # path constraints (eq. 12); SOC and (free mode) speed limits are variable bounds
            add_con(pe - model.engine_power_cap_w(p, speed), -np.inf, 0.0)     # i_C <= i_C,max
            torque_room = model.motor_power_limit_w(p, speed) / POWER_SCALE_W
            add_con(pm_q + torque_room if ph.charging else pm_q - torque_room,
                    *((0.0, np.inf) if ph.charging else (-np.inf, 0.0)))       # |T_m| <= T_max
            add_con(pb / model.battery_power_limit_w(p), -1.0, 1.0)
            if ph.max_accel_mps2 is not None:
                add_con(acc, -np.inf, ph.max_accel_mps2)
            # eq. (21): fuel by LGL quadrature
            wq = ca.DM(lgl_weights(n))
            fuel_l = fuel_l + half_dt * ca.dot(wq, model.fuel_rate_l_per_s(p, pe))

        # boundary and knot conditions
        s_first, v_first, d_first = phase_vars[0][0], phase_vars[0][1], phase_vars[0][2]
        s_last, v_last, d_last = phase_vars[-1][0], phase_vars[-1][1], phase_vars[-1][2]
        add_con(s_first[0], 0.0, 0.0)
        add_con(d_first[0] - SOC_SCALE * soc0, 0.0, 0.0)               # SOC(0) = SOC_0
        add_con(d_last[-1] - SOC_SCALE * soc0, 0.0, 0.0)               # SOC(t_f) = SOC(0), eq. (14)
        if spec.mode == 'free':
            add_con(v_first[0] - v_last[-1], 0.0, 0.0)                 # eq. (13)
            add_con(s_last[-1], 1.0, 1.0)                              # s_f / t_f = v_e, eq. (25)
        for q in range(len(spec.phases) - 1):                          # eq. (23)
            a, b = phase_vars[q], phase_vars[q + 1]
            add_con(a[0][-1] - b[0][0], 0.0, 0.0)
            add_con(a[1][-1] - b[1][0], 0.0, 0.0)
            add_con(a[2][-1] - b[2][0], 0.0, 0.0)
        free = [th for th, ph in zip(fractions, spec.phases) if ph.duration_fraction is None]
        if free:
            add_con(sum(free) - free_fraction_total, 0.0, 0.0)        # phases fill the horizon

        distance = s_last[-1] * target * tf
        objective = 1.0e5 * fuel_l / distance                          # l/100 km, eq. (21)
        w = ca.vertcat(*w_blocks)
        g = ca.vertcat(*g_blocks)
        par = ca.vertcat(target, soc0)
        self.n_w, self.n_g = int(w.numel()), int(g.numel())
        self._lbw, self._ubw = np.array(lbw), np.array(ubw)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        opts = {
            'print_time': False,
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
        self._nlp = {'x': w, 'f': objective, 'g': g, 'p': par}
        self._opts = opts
        self.solver = ca.nlpsol('hev_lgl', 'ipopt', self._nlp, opts)
        self._warm_solver = None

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
            self._warm_solver = ca.nlpsol('hev_lgl_warm', 'ipopt', self._nlp, opts)
        return self._warm_solver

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
              x0: np.ndarray | None = None, lam_x0=None, lam_g0=None) -> NLPSolution:
        """Solve from a guess (SI trajectories), or from a scaled point x0; with both multipliers given,
        the warm-start solver is used. Target speed in m/s, SOC as a fraction."""
        if x0 is None:
            x0 = self.pack(guess, target_speed_mps, soc0)
        args = dict(x0=x0, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg,
                    p=[target_speed_mps, soc0])
        if lam_x0 is not None:
            args['lam_x0'] = lam_x0
        if lam_g0 is not None:
            args['lam_g0'] = lam_g0
        solver = self.warm_solver if (lam_x0 is not None and lam_g0 is not None) else self.solver
        start = time.perf_counter()
        res = solver(**args)
        elapsed = time.perf_counter() - start
        stats = solver.stats()
        x = np.asarray(res['x']).ravel()
        phases = self.unpack(x, target_speed_mps, soc0)
        knots = [ph.t_s[-1] for ph in phases[:-1]]
        return NLPSolution(
            phases=phases, knot_times_s=knots, fuel_l_per_100km=float(res['f']),
            success=bool(stats.get('success', False)), status=str(stats.get('return_status', '')),
            iterations=int(stats.get('iter_count', -1)), solve_time_s=elapsed, x=x,
            lam_x=np.asarray(res['lam_x']).ravel(), lam_g=np.asarray(res['lam_g']).ravel(),
            charging_modes=[ph.charging for ph in self.spec.phases])
