"""Peer benchmark: our knotted LGL planner next to dymos (Gauss-Lobatto) on the same problems (not a test).

    python3 -m venv /tmp/peer-venv
    /tmp/peer-venv/bin/pip install -r bench/requirements-peer.txt
    /tmp/peer-venv/bin/python bench/bench_peer.py [--repeats-ours 5] [--repeats-dymos 3] [--segments 7]

Cases: free-speed 20 and 60 km/h (Speed-PnG, t_f = 20 s) and fixed-speed 20 km/h (SOC-PnG, t_f = 100 s),
SOC(0) = SOC(t_f) = 0.5. Both tools solve the same equations: the dymos ODE component calls the very
functions of ``hev_cruise_planner.vehicle.model`` (derivatives by complex step), and both get the same phase
structure (phase 1 pulse: charge mode P_m <= 0; phase 2 glide: engine off, P_m >= 0; free knot time,
fixed horizon), the same bounds and path constraints and the same initial guess (the planner's own
mechanism start, ``hev_cruise_planner.ocp.guesses.all_guesses``). See docs/peer_benchmark.md.

dymos is optional: it is not a runtime dependency of the package (bench/requirements-peer.txt).
"""

import argparse
import contextlib
import io
import os
import statistics
import sys
import tempfile
import time
import warnings

# single-threaded BLAS for both tools: on the shared 2-core machine a multithreaded OpenBLAS under SLSQP
# slowed some dymos solves 10-25x (same iterations, wall time erratic); must be set before numpy loads
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import numpy as np  # noqa: E402

REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
sys.path.insert(0, REPO)

from hev_cruise_planner.ocp import guesses  # noqa: E402
from hev_cruise_planner.ocp.problem import pulse_glide_spec  # noqa: E402
from hev_cruise_planner.planning.periodic import CruisePlanner  # noqa: E402
from hev_cruise_planner.vehicle import model, pulse_cycles  # noqa: E402
from hev_cruise_planner.vehicle.loader import load_params  # noqa: E402

# OpenMDAO writes a <problem>_out/ folder (coloring files) per problem into its work dir: keep it out of the tree
os.environ.setdefault('OPENMDAO_WORKDIR', tempfile.mkdtemp(prefix='bench_peer_openmdao_'))

CASES = (('free', 20.0), ('free', 60.0), ('fixed', 20.0))
# guess: the planner's mechanism start with its pulse power times this factor (1.0: the planner's own start,
# already close to the optimum; 1.3: a start 30 % off in pulse power, so that both solvers have to work)
GUESS_FACTORS = (1.0, 1.3)
HORIZON_S = {'free': 20.0, 'fixed': 100.0}
SOC0 = 0.5


# --- the dymos model ---------------------------------------------------------------------------------------

def make_ode_class():
    import openmdao.api as om

    class HEVODE(om.ExplicitComponent):
        """Our plant (hev_cruise_planner.vehicle.model) at the nodes of one phase, partials by complex step.

        free speed:  inputs v, P_e, P_m -> s_dot, v_dot, soc_dot, fuel_dot and the path-constraint values.
        fixed speed: inputs v (a parameter), P_e -> P_m = F_r(v) v - eta_C P_e (dv/dt = 0 exactly),
                     soc_dot, fuel_dot and the path-constraint values.
        """

        def initialize(self):
            self.options.declare('num_nodes', types=int)
            self.options.declare('params')
            self.options.declare('charging', types=bool)
            self.options.declare('fixed_speed', types=bool, default=False)

        def setup(self):
            nn = self.options['num_nodes']
            fixed = self.options['fixed_speed']
            ins = ['v', 'P_e'] + ([] if fixed else ['P_m'])
            self.add_input('v', np.full(nn, 10.0), units='m/s')
            self.add_input('P_e', np.zeros(nn), units='W')
            if not fixed:
                self.add_input('P_m', np.zeros(nn), units='W')
            outs = {'s_dot': 'm/s', 'soc_dot': '1/s', 'fuel_dot': 'L/s', 'pe_margin': 'W',
                    'torque_margin': 'W', 'pb_ratio': None}
            if fixed:
                outs['P_m'] = 'W'
            else:
                outs['v_dot'] = 'm/s**2'
            for name, units in outs.items():
                self.add_output(name, np.zeros(nn), units=units)
            # partials by complex step; OpenMDAO's partial coloring finds the diagonal sparsity (every
            # output at node i depends only on the inputs at node i) and needs one complex evaluation
            # per input instead of one per node and input
            self.declare_partials(list(outs), ins, method='cs')
            self.declare_coloring(wrt=ins, method='cs', show_summary=False)

        def compute(self, inputs, outputs):
            p = self.options['params']
            charging = self.options['charging']
            v, pe = inputs['v'], inputs['P_e']
            if self.options['fixed_speed']:
                pm = model.cruise_wheel_power(p, v) - p.vehicle.cvt_efficiency * pe
                outputs['P_m'] = pm
            else:
                pm = inputs['P_m']
                outputs['v_dot'] = model.acceleration(p, v, pe, pm)
            pb = model.battery_power_w(p, v, pm, charging)
            outputs['s_dot'] = v
            outputs['soc_dot'] = model.soc_rate(p, pb)
            outputs['fuel_dot'] = model.fuel_rate_l_per_s(p, pe)
            outputs['pe_margin'] = pe - model.engine_power_cap_w(p, v)            # <= 0: i_C <= i_C,max
            room = model.motor_power_limit_w(p, v)                                 # |T_m| <= T_max
            outputs['torque_margin'] = (-pm if charging else pm) - room            # <= 0
            outputs['pb_ratio'] = pb / model.battery_power_limit_w(p)              # in [-1, 1]

    return HEVODE


def build_dymos(p, mode, v_e, segments, order):
    """The two-phase problem in dymos; returns (problem, trajectory, phases)."""
    import dymos as dm
    import openmdao.api as om

    HEVODE = make_ode_class()
    tf = HORIZON_S[mode]
    fixed = mode == 'fixed'
    prob = om.Problem(reports=False)
    traj = prob.model.add_subsystem('traj', dm.Trajectory())
    pe_max = p.engine.power_max
    pm_max = p.motor.power_max
    fuel_ref = 1e-3 if not fixed else 1e-2
    phases = []
    for q, charging in enumerate((True, False)):
        tx = dm.GaussLobatto(num_segments=segments, order=order, compressed=True)
        ph = dm.Phase(ode_class=HEVODE, transcription=tx,
                      ode_init_kwargs={'params': p, 'charging': charging, 'fixed_speed': fixed})
        traj.add_phase(f'phase{q + 1}', ph)
        if q == 0:
            ph.set_time_options(fix_initial=True, duration_bounds=(0.005 * tf, tf), duration_ref=tf, units='s')
        else:
            ph.set_time_options(initial_bounds=(0.0, tf), duration_bounds=(0.005 * tf, tf),
                                initial_ref=tf, duration_ref=tf, units='s')
        if not fixed:
            ph.add_state('s', rate_source='s_dot', units='m', fix_initial=(q == 0),
                         ref=v_e * tf, defect_ref=v_e * tf)
            ph.add_state('v', rate_source='v_dot', units='m/s', lower=p.vehicle.min_speed, upper=p.max_speed,
                         ref=10.0, defect_ref=10.0)
        ph.add_state('soc', rate_source='soc_dot', fix_initial=(q == 0),
                     lower=p.battery.soc_min, upper=p.battery.soc_max, ref=0.01, defect_ref=0.01)
        ph.add_state('fuel', rate_source='fuel_dot', units='L', fix_initial=(q == 0),
                     ref=fuel_ref, defect_ref=fuel_ref)
        if q == 0:
            ph.add_control('P_e', units='W', lower=0.0, upper=pe_max, ref=1e4, continuity=False,
                           rate_continuity=False)
        else:
            ph.add_parameter('P_e', units='W', val=0.0, opt=False)                 # engine off
        if fixed:
            ph.add_parameter('v', units='m/s', val=v_e, opt=False)
            if charging:
                ph.add_path_constraint('P_m', upper=0.0, ref=1e4)                 # charge mode
        else:
            lo, hi = (-pm_max, 0.0) if charging else (0.0, pm_max)
            ph.add_control('P_m', units='W', lower=lo, upper=hi, ref=1e4, continuity=False,
                           rate_continuity=False)
        ph.add_path_constraint('pe_margin', upper=0.0, ref=1e4)
        ph.add_path_constraint('torque_margin', upper=0.0, ref=1e4)
        ph.add_path_constraint('pb_ratio', lower=-1.0, upper=1.0)
        phases.append(ph)
    ph1, ph2 = phases
    ph2.add_boundary_constraint('time', loc='final', equals=tf, ref=tf)          # phases fill the horizon
    ph2.add_boundary_constraint('soc', loc='final', equals=SOC0, ref=0.01)        # SOC(t_f) = SOC(0)
    link = ['time', 'soc', 'fuel'] if fixed else ['time', 's', 'v', 'soc', 'fuel']
    traj.link_phases(['phase1', 'phase2'], vars=link)                          # knot continuity
    if not fixed:
        # v(t_f) = v(0); registered as the pair (phase2, phase1): dymos keys linkages by phase pair and
        # variable names, so (phase1, phase2, 'v', 'v') would replace the knot continuity of v
        traj.add_linkage_constraint('phase2', 'phase1', 'v', 'v', loc_a='final', loc_b='initial', ref=10.0)
        ph2.add_boundary_constraint('s', loc='final', equals=v_e * tf, ref=v_e * tf)   # mean speed = v_e
    # distance is fixed (free mode by the constraint above, fixed mode by v = v_e), so min fuel(t_f) is
    # min fuel / distance
    ph2.add_objective('fuel', loc='final', ref=fuel_ref)
    prob.driver = om.ScipyOptimizeDriver(optimizer='SLSQP', tol=1e-10, maxiter=500, disp=False)
    prob.driver.declare_coloring()
    prob.setup(force_alloc_complex=True)
    return prob, traj, phases


def set_dymos_guess(prob, phases, guess, mode, v_e):
    prev_fuel = 0.0
    for ph, g in zip(phases, guess):
        ph.set_time_val(initial=g.t_s[0], duration=g.t_s[-1] - g.t_s[0])
        t = g.t_s
        if mode == 'free':
            ph.set_state_val('s', g.distance_m, time_vals=t)
            ph.set_state_val('v', g.speed_mps, time_vals=t)
            ph.set_control_val('P_m', g.motor_power_w, time_vals=t)
        ph.set_state_val('soc', g.soc, time_vals=t)
        fuel0 = prev_fuel
        rate = model.fuel_rate_l_per_s(prob._peer_params, g.engine_power_w)
        fuel = fuel0 + np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))))
        prev_fuel = fuel[-1]
        ph.set_state_val('fuel', fuel, time_vals=t)
        if ph is phases[0]:
            ph.set_control_val('P_e', g.engine_power_w, time_vals=t)


def dymos_check(prob, traj, phases, mode, v_e):
    """Fuel, constraint violation and the gap to dymos's own forward simulation (solve_ivp)."""
    tf = HORIZON_S[mode]
    ph2 = 'traj.phase2.timeseries.'
    fuel = float(prob.get_val(ph2 + 'fuel')[-1, 0])
    dist = v_e * tf if mode == 'fixed' else float(prob.get_val(ph2 + 's')[-1, 0])
    # constraint satisfaction from the driver's own view, in physical units
    worst = 0.0
    for name, meta in prob.driver._cons.items():
        val = prob.driver.get_constraint_values(driver_scaling=False)[name]
        lo, hi, eq = meta['lower'], meta['upper'], meta['equals']
        if eq is not None:
            viol = np.max(np.abs(val - eq)) / max(1.0, np.max(np.abs(eq)))
        else:
            viol = max(np.max(lo - val, initial=0.0) if lo is not None and np.all(np.isfinite(lo)) else 0.0,
                       np.max(val - hi, initial=0.0) if hi is not None and np.all(np.isfinite(hi)) else 0.0)
            viol /= max(1.0, np.max(np.abs(val)))
        worst = max(worst, float(viol))
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter('ignore')
        sim = traj.simulate(times_per_seg=None, method='DOP853', atol=1e-10, rtol=1e-10)
    # dymos simulates each phase from that phase's own collocated initial state, so compare at the end of
    # every phase (the pulse's fuel error shows at the knot; the glide burns none)
    errs = {}
    for q in (1, 2):
        for name in (('s', 'v', 'soc', 'fuel') if mode == 'free' else ('soc', 'fuel')):
            key = f'traj.phase{q}.timeseries.{name}'
            errs[name, q] = float(sim.get_val(key)[-1, 0] - prob.get_val(key)[-1, 0])
    fuel_knot = float(prob.get_val('traj.phase1.timeseries.fuel')[-1, 0])
    out = {'fuel_l': fuel, 'l100': model.l_per_100km(fuel, dist), 'max_con_viol_rel': worst,
           'sim_fuel_rel_err': (errs['fuel', 1] + errs['fuel', 2]) / fuel,
           'sim_fuel_knot_rel_err': errs['fuel', 1] / fuel_knot,
           'sim_soc_err': max(abs(errs['soc', 1]), abs(errs['soc', 2])),
           'sim_v_err': max(abs(errs.get(('v', 1), 0.0)), abs(errs.get(('v', 2), 0.0))),
           'sim_s_err': max(abs(errs.get(('s', 1), 0.0)), abs(errs.get(('s', 2), 0.0))),
           'knot_s': float(prob.get_val('traj.phase1.timeseries.time')[-1, 0])}
    if mode == 'free':
        v = prob.get_val(ph2 + 'v')
        pe = prob.get_val('traj.phase1.timeseries.P_e')[:, 0]
        out['pulse_kw'] = float(np.median(pe)) / 1e3
        v1 = prob.get_val('traj.phase1.timeseries.v')[:, 0]
        vall = np.concatenate((v1, v[:, 0]))
        out['v_range_kmh'] = (vall.min() * 3.6, vall.max() * 3.6)
        out['soc_swing_pts'] = 0.0
    else:
        soc = np.concatenate((prob.get_val('traj.phase1.timeseries.soc')[:, 0], prob.get_val(ph2 + 'soc')[:, 0]))
        out['soc_swing_pts'] = float(soc.max() - soc.min()) * 100
        out['pulse_kw'] = float(np.median(prob.get_val('traj.phase1.timeseries.P_e')[:, 0])) / 1e3
    return out


# --- driver ---------------------------------------------------------------------------------------------

def timed(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeats-ours', type=int, default=5)
    ap.add_argument('--repeats-dymos', type=int, default=3)
    ap.add_argument('--segments', type=int, default=7, help='dymos GaussLobatto segments per phase')
    ap.add_argument('--order', type=int, default=3, help='dymos GaussLobatto order (odd)')
    args = ap.parse_args()
    try:
        import dymos  # noqa: F401
        import openmdao  # noqa: F401
    except ImportError as exc:
        sys.exit(f'bench_peer.py needs its own environment with dymos ({exc.name} is missing here): '
                 'python3 -m venv /tmp/peer-venv && /tmp/peer-venv/bin/pip install -r bench/requirements-peer.txt '
                 '&& /tmp/peer-venv/bin/python bench/bench_peer.py')

    import casadi
    import dymos
    import openmdao
    import scipy
    p = load_params()
    nodes = args.segments * (args.order - 1) + 1
    print(f'versions: dymos {dymos.__version__}, openmdao {openmdao.__version__}, scipy {scipy.__version__}, '
          f'numpy {np.__version__}, casadi {casadi.__version__}, python {sys.version.split()[0]}')
    print(f'grids: ours 2 phases x 15 LGL points (one global polynomial per phase, IPOPT, exact derivatives '
          f'by CasADi AD); dymos 2 phases x GaussLobatto({args.segments} segments, order {args.order}) = '
          f'{nodes} nodes per phase (ScipyOptimizeDriver SLSQP, complex-step partials, total coloring)\n')

    rows = []
    for (mode, kmh), factor in ((c, f) for f in GUESS_FACTORS for c in CASES):
        v_e = kmh / 3.6
        spec = pulse_glide_spec(mode, HORIZON_S[mode])
        if mode == 'free':
            guess = guesses.speed_pulse_and_glide(p, spec, v_e, SOC0, factor * model.best_efficiency_point(p)[0])
        else:
            power = pulse_cycles.best_two_level_soc_cycle(p, v_e)[0]
            guess = guesses.soc_pulse_and_glide(p, spec, v_e, SOC0, factor * power)
        assert guess is not None

        # ours, full planner (every start, checks, forward simulation), cold
        planner = CruisePlanner(p, mode=mode)
        t_plan, plan = timed(lambda: planner.solve(v_e, SOC0, warm_start=False), args.repeats_ours)
        # ours, the one NLP from the shared guess (like for like with the dymos solve)
        tr = planner.transcription
        t_nlp, sol = timed(lambda: tr.solve(v_e, SOC0, guess), args.repeats_ours)

        # dymos
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter('ignore')
            prob, traj, phases = build_dymos(p, mode, v_e, args.segments, args.order)
            prob._peer_params = p
            set_dymos_guess(prob, phases, guess, mode, v_e)
            prob.final_setup()
            # total-derivative coloring once, as part of the setup (dynamic coloring would redo it in
            # every run_driver)
            prob.driver.use_fixed_coloring(prob.get_total_coloring(run_model=True))
        t_setup = time.perf_counter() - t0

        dtimes, fails = [], []
        for _ in range(args.repeats_dymos):
            with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
                warnings.simplefilter('ignore')
                set_dymos_guess(prob, phases, guess, mode, v_e)     # same start every repeat (not timed)
                t0 = time.perf_counter()
                failed = prob.run_driver()
                dtimes.append(time.perf_counter() - t0)
            fails.append(not bool(getattr(failed, 'success', not failed)))
        t_dymos = statistics.median(dtimes)
        n_iter = prob.driver.iter_count
        res = prob.driver._scipy_optimize_result
        chk = dymos_check(prob, traj, phases, mode, v_e)
        rows.append((mode, kmh, factor, plan, sol, t_plan, t_nlp, chk, t_dymos, t_setup, dtimes, fails, res, n_iter))

        print(f'== {mode} {kmh:.0f} km/h ({plan.strategy}), guess pulse power x {factor} ==')
        print(f'  ours  planner  {plan.fuel_l_per_100km:.4f} l/100km  knot {plan.knot_times_s[0]:.2f} s  '
              f'median {t_plan * 1e3:.1f} ms (cold, all starts + checks)')
        print(f'  ours  one NLP  {sol.fuel_l_per_100km:.4f} l/100km  {sol.iterations} IPOPT iter  '
              f'median {t_nlp * 1e3:.1f} ms  ({sol.status})')
        msg = res.message if res is not None else '?'
        nit = getattr(res, 'nit', '?') if res is not None else '?'
        print(f'  dymos          {chk["l100"]:.4f} l/100km  knot {chk["knot_s"]:.2f} s  '
              f'pulse {chk["pulse_kw"]:.2f} kW  SLSQP nit {nit}  median {t_dymos * 1e3:.0f} ms (runs: '
              f'{", ".join(f"{x:.2f}" for x in dtimes)} s)  setup {t_setup:.2f} s  ({msg})')
        extra = (f'v {chk["v_range_kmh"][0]:.1f}-{chk["v_range_kmh"][1]:.1f} km/h; |sim - colloc| at phase ends: '
                 f'v {chk["sim_v_err"]:.1e} m/s, s {chk["sim_s_err"]:.1e} m, ' if mode == 'free'
                 else f'SOC swing {chk["soc_swing_pts"]:.2f} pts; |sim - colloc| at phase ends: ')
        print(f'  dymos check    {extra}SOC {chk["sim_soc_err"]:.1e}, fuel {chk["sim_fuel_rel_err"]:+.1e} (rel; '
              f'{chk["sim_fuel_knot_rel_err"]:+.1e} of the pulse fuel); max constraint violation (rel) '
              f'{chk["max_con_viol_rel"]:.1e}; {n_iter} driver iterations, '
              f'{sum(fails)} of {len(fails)} runs failed')

    print('\n| case | guess | ours l/100 km (planner) | ours l/100 km (one NLP) | dymos l/100 km | dymos vs planner '
          '| ours median (planner) | ours median (one NLP) | dymos median solve | dymos setup '
          '| dymos / ours (one NLP) | dymos / ours (planner) |')
    print('|---|---|---|---|---|---|---|---|---|---|---|---|')
    for mode, kmh, factor, plan, sol, t_plan, t_nlp, chk, t_dymos, t_setup, *_ in rows:
        name = f'{"Speed-PnG" if mode == "free" else "SOC-PnG"} {mode} {kmh:.0f} km/h'
        rel = (chk['l100'] - plan.fuel_l_per_100km) / plan.fuel_l_per_100km
        print(f'| {name} | P x {factor} | {plan.fuel_l_per_100km:.5f} | {sol.fuel_l_per_100km:.5f} '
              f'| {chk["l100"]:.5f} | {rel:+.1e} | {t_plan * 1e3:.1f} ms | {t_nlp * 1e3:.1f} ms '
              f'| {t_dymos * 1e3:.0f} ms | {t_setup:.2f} s | '
              f'{t_dymos / t_nlp:.0f}x | {t_dymos / t_plan:.0f}x |')


if __name__ == '__main__':
    main()
