"""CasADi's other NLP solvers on the low-speed region's warm re-plans and first requests (not a test).

    python bench/bench_lowspeed_solvers.py [--speeds-kmh 10 12 14 17] [--max-iter 50] [--only NAME ...] \
        | grep -E '^(re-plan|---|first|[0-9])'

(qpOASES prints its licence banner at each QP set-up, and CasADi its warnings; the grep keeps the table.)

For each free-mode target v: today's optimum at v (a first request, ``solve(warm_start=False)``) and, from it
and its multipliers, each re-plan of ``bench_solve.py``'s warm columns: v -> v+2 km/h, v+2 -> v, SOC 0.50 ->
0.52 and 0.52 -> 0.50 (the source of each re-plan is today's optimum at its request). Each solver starts from
the source's point (its SOC moved as the planner moves it) and both multipliers, on the source's NLP (the
split-pulse problem where the CVT-ratio cap binds), at the new request's parameters; ``today`` is the planner's
warm re-plan from the same source (its time, fuel and start). The first request: each solver from the capped
cycle at 1 and 0.65 of the sweet-spot power (the planner's capped starts, zero multipliers) and from the seed
at 20 km/h where it serves (within 6 km/h), against today's first request. ``plain``: one plain IPOPT solve of
the target (``bench_solve.py``'s yardstick: the planner's own two-phase problem, tolerance 1e-10, from the
mechanism's start). A solver reaches today's optimum if its point's fuel is within 1e-9 (relative) of today's
plan, or lower and confirmed by the forward simulation (``confirm``), and it violates no bound or constraint by
more than 1e-8 (scaled; ``viol``); ``x``: it did not. Columns: iterations, ms (one call; the median of REPEATS
calls for today's path and for a solver that reaches today's optimum), the ratio to plain, the fuel relative to
today's plan, the violation. The machine is shared, so compare times within one run. Solvers: CasADi's
sqpmethod with the QP solvers named (exact Hessian, convexified by ``regularize``; ``lbfgs``: limited-memory
Hessian) and IPOPT warm (the planner's own warm attempt); ``blocksqp`` with CasADi's LDL (the wheel has no MA27).
``--only`` picks some (OSQP takes 2-25 s a call: leave it out for a quick run). Before the first target one cold
request is solved untimed, so that no row includes the build of the split-pulse problem's solvers; the mechanism's
memoised cycles are forgotten before each first request (as ``bench_solve.py`` does).
"""

import argparse
import os
import statistics
import sys
import time

import casadi as ca
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from hev_cruise_planner.kinds import Mode  # noqa: E402
from hev_cruise_planner.ocp import guesses  # noqa: E402
from hev_cruise_planner.ocp.forward_sim import confirm  # noqa: E402
from hev_cruise_planner.ocp.problem import pulse_glide_spec  # noqa: E402
from hev_cruise_planner.ocp.transcription import Transcription  # noqa: E402
from hev_cruise_planner.planning.periodic import CAPPED_START_FRACTIONS, CruisePlanner, Optimum  # noqa: E402
from hev_cruise_planner.solvers.backend import Start  # noqa: E402
from hev_cruise_planner.vehicle import pulse_cycles  # noqa: E402
from hev_cruise_planner.vehicle.loader import load_params  # noqa: E402

SAME_REL = 1e-9
FEASIBLE = 1e-8        # a point counts only if it violates no bound or constraint by more than this (scaled)
REPEATS = 3            # calls timed (median) for today's path and for a solver that reaches today's optimum
QUIET_QP = {'qpoases': {'printLevel': 'none', 'error_on_fail': False},
            'osqp': {'error_on_fail': False, 'osqp': {'verbose': False, 'eps_abs': 1e-12, 'eps_rel': 1e-12,
                                                      'max_iter': 20000}}}


def solver_options(max_iter):
    """name -> (plugin, options) of every solver measured."""
    sqp = {'print_header': False, 'print_iteration': False, 'print_status': False, 'max_iter': max_iter,
           'tol_pr': 1e-9, 'tol_du': 1e-9}
    out = {}
    for qp in ('qpoases', 'osqp', 'daqp', 'proxqp', 'piqp'):
        out[f'sqp_{qp}'] = ('sqpmethod', {**sqp, 'qpsol': qp, 'convexify_strategy': 'regularize',
                                          'qpsol_options': QUIET_QP.get(qp, {'error_on_fail': False})})
    out['sqp_qpoases_lbfgs'] = ('sqpmethod', {**sqp, 'qpsol': 'qpoases', 'hessian_approximation': 'limited-memory',
                                              'qpsol_options': QUIET_QP['qpoases']})
    out['blocksqp'] = ('blocksqp', {'linsol': 'ldl', 'print_header': False, 'print_iteration': False,
                                    'max_iter': max_iter, 'opttol': 1e-9, 'nlinfeastol': 1e-9, 'warmstart': True})
    return out


class Solvers:
    """The solvers built once per transcription (name -> nlpsol), IPOPT warm being the transcription's own."""

    def __init__(self, max_iter, only):
        self.options = {k: v for k, v in solver_options(max_iter).items() if not only or k in only}
        self.built = {}

    def names(self):
        return list(self.options) + ['ipopt_warm']

    def solve(self, name, tr, x0, lam_x, lam_g, p):
        """(status, iterations, seconds, fuel, x) of one call."""
        if name == 'ipopt_warm':
            start = Start(x0=x0, p=np.asarray(p, float), lam_x0=lam_x, lam_g0=lam_g)
            res = tr.backend('ipopt_warm').solve(start)
            return res.status, res.iterations, res.solve_time_s, res.f, res.x
        key = (id(tr), name)
        if key not in self.built:
            plugin, opts = self.options[name]
            self.built[key] = ca.nlpsol(name, plugin, tr.nlp.problem, {'print_time': False, 'error_on_fail': False,
                                                                          **opts})
        solver = self.built[key]
        nlp = tr.nlp
        t0 = time.perf_counter()
        try:
            r = solver(x0=x0, lam_x0=lam_x, lam_g0=lam_g, p=p, lbx=nlp.lbx, ubx=nlp.ubx, lbg=nlp.lbg, ubg=nlp.ubg)
        except RuntimeError as exc:
            return f'error: {str(exc).splitlines()[-1][:40]}', 0, time.perf_counter() - t0, float('nan'), None
        dt = time.perf_counter() - t0
        try:
            st = solver.stats()
        except RuntimeError:
            st = {}
        return (str(st.get('return_status', 'no status')), int(st.get('iter_count', -1)), dt, float(r['f']),
                np.asarray(r['x']).ravel())


_G = {}


def forget_cycles():
    """Forget the memoised mechanism cycles, so that a repeated target costs what a new one would (as in
    bench_solve.py)."""
    pulse_cycles.on_off_cycle_solution.cache_clear()
    pulse_cycles.best_two_level_soc_cycle.cache_clear()
    pulse_cycles.soc_cycle_pulse_limit_w.cache_clear()


def violation(tr, x, p):
    """The point's largest violation of a bound or a constraint of ``tr``'s NLP at ``p`` (scaled units)."""
    nlp = tr.nlp
    if id(tr) not in _G:
        _G[id(tr)] = ca.Function('g', [nlp.problem['x'], nlp.problem['p']], [nlp.problem['g']])
    g = np.asarray(_G[id(tr)](x, p)).ravel()
    return float(max(0.0, np.max(nlp.lbg - g), np.max(g - nlp.ubg), np.max(nlp.lbx - x), np.max(x - nlp.ubx)))


def verdict(params, tr, x, f, today, v, p):
    """('' if the point reaches today's optimum (feasible, within SAME_REL, or cheaper and confirmed), else why
    not; its violation)."""
    if x is None or not np.isfinite(f):
        return 'x', float('nan')
    viol = violation(tr, x, p)
    if not viol <= FEASIBLE:
        return 'x (infeasible)', viol
    rel = (f - today) / today
    if abs(rel) <= SAME_REL:
        return '', viol
    if rel > 0:
        return 'x', viol
    check, why = confirm(params, tr.unpack(x, v), v)
    return ('cheaper, confirmed' if why is None else 'x (refused)'), viol


def row(label, name, status, iters, seconds, f, today, mark, plain_ms, viol=float('nan')):
    rel = (f - today) / today if np.isfinite(f) else float('nan')
    print(f'{label:22s} {name:18s} {iters:5d} {seconds * 1e3:9.2f} {seconds * 1e3 / plain_ms:7.3f} {rel:+10.2e} '
          f'{viol:8.1e}  {mark or "same":20s} {status}', flush=True)


def measure(solvers, name, tr, x0, lx, lg, p, params, today, v, plain_ms, label):
    status, iters, sec, f, x = solvers.solve(name, tr, x0, lx, lg, p)
    mark, viol = verdict(params, tr, x, f, today, v, p)
    if mark in ('', 'cheaper, confirmed'):
        sec = statistics.median([sec] + [solvers.solve(name, tr, x0, lx, lg, p)[2] for _ in range(REPEATS - 1)])
    row(label, name, status, iters, sec, f, today, mark, plain_ms, viol)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--speeds-kmh', type=float, nargs='+', default=[10.0, 12.0, 14.0, 17.0])
    ap.add_argument('--max-iter', type=int, default=50, help='SQP iteration limit (default: %(default)s)')
    ap.add_argument('--only', nargs='*', default=[], help='only these solvers (and IPOPT warm)')
    args = ap.parse_args()
    params = load_params()
    planner = CruisePlanner(params, mode='free')
    plain_tr = Transcription(params, planner.spec, tol=1e-10)
    solvers = Solvers(args.max_iter, args.only)
    planner.solve(args.speeds_kmh[0] / 3.6, 0.5, warm_start=False)     # builds what the low-speed requests use
    print(f'{"re-plan":22s} {"solver":18s} {"iter":>5s} {"ms":>9s} {"/plain":>7s} {"fuel rel":>10s} {"viol":>8s}  '
          f'{"same optimum?":20s} status')
    for vk in args.speeds_kmh:
        v = vk / 3.6
        guess = guesses.all_guesses(params, plain_tr.spec, v, 0.5)[0][1]
        plains = [plain_tr.solve(v, 0.5, guess) for _ in range(REPEATS)]
        plain = plains[-1]
        plain_ms = statistics.median(sol.solve_time_s for sol in plains) * 1e3
        print(f'--- {vk:g} km/h: plain IPOPT {plain_ms:.2f} ms, {plain.iterations} iterations, '
              f'{plain.fuel_l_per_100km:.10f} l/100 km', flush=True)
        optima = {}
        for req in ((vk, 0.5), (vk + 2, 0.5), (vk, 0.52)):
            forget_cycles()
            t0 = time.perf_counter()
            first = planner.solve(req[0] / 3.6, req[1], warm_start=False)
            optima[req] = (planner._last, first, time.perf_counter() - t0)
        _, first, first_s = optima[(vk, 0.5)]
        row(f'first {vk:g}', 'today', first.start, first.iterations, first_s, first.fuel_l_per_100km,
            first.fuel_l_per_100km, '', plain_ms)
        capped_spec = pulse_glide_spec(Mode.FREE, planner.horizon_s, 15, pulse_phases=2)
        tr_c = planner._transcription(capped_spec)
        sweet = float(guess[0].engine_power_w.max())
        starts = []
        for fraction in CAPPED_START_FRACTIONS:
            cyc = guesses.speed_pulse_and_glide(params, capped_spec, v, 0.5, fraction * sweet)
            if cyc is not None:
                starts.append((f'first {vk:g} capped@{fraction:g}', tr_c, tr_c.pack(cyc, v),
                               np.zeros(tr_c.n_w), np.zeros(tr_c.n_g)))
        seed = min(planner._seeds, key=lambda s: abs(s.target_speed_mps - v))
        if abs(seed.target_speed_mps - v) <= 6.0 / 3.6:
            tr_s = planner._transcription(seed.spec)
            sol = seed.solution
            starts.append((f'first {vk:g} seed@20', tr_s, sol.x, sol.lam_x, sol.lam_g))
        for label, tr, x0, lx, lg in starts:
            p = tr.parameter_vector(v, 0.5)
            for name in solvers.names():
                measure(solvers, name, tr, x0, lx, lg, p, params, first.fuel_l_per_100km, v, plain_ms, label)
        for src_req, req in (((vk, 0.5), (vk + 2, 0.5)), ((vk + 2, 0.5), (vk, 0.5)),
                             ((vk, 0.5), (vk, 0.52)), ((vk, 0.52), (vk, 0.5))):
            source = optima[src_req][0]
            label = f'{src_req[0]:g}/{src_req[1]:g} -> {req[0]:g}/{req[1]:g}'
            times = []
            for _ in range(REPEATS):
                planner._last = Optimum(source.spec, source.target_speed_mps, source.soc0, source.solution)
                t0 = time.perf_counter()
                today = planner.solve(req[0] / 3.6, req[1])
                times.append(time.perf_counter() - t0)
            today_s = statistics.median(times)
            row(label, 'today', today.start, today.iterations, today_s, today.fuel_l_per_100km,
                today.fuel_l_per_100km, '', plain_ms)
            tr = planner._transcription(source.spec)
            sol = source.solution
            x0 = tr.shift_soc(sol.x, req[1] - source.soc0)
            p = tr.parameter_vector(req[0] / 3.6, req[1])
            for name in solvers.names():
                measure(solvers, name, tr, x0, sol.lam_x, sol.lam_g, p, params, today.fuel_l_per_100km, req[0] / 3.6,
                        plain_ms, label)


if __name__ == '__main__':
    main()
