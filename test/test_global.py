"""Global optimality: independent checks find nothing better than the planner, at every target speed.

The cruising problem is non-convex, so a solver could stop in a local minimum. Two checks that do not use
the planner's LGL/IPOPT path:

1. A dense family of the strategies the mechanism allows, evaluated by adaptive Runge-Kutta shooting:
   free mode: periodic engine-on/engine-off cycles at 30 pulse powers from just above the CS power to
   40 kW (v(0) and pulse length solved by shooting so that v(0) = v(t_f) and s(t_f) = v_e t_f);
   fixed mode: the charge-balanced two-level SOC cycle at 60 pulse powers. Plus CS in both.
2. Random restarts (random knot, powers and speed) of the pulse/glide NLP and of the paper's general
   two-phase NLP (engine free in both phases), keeping only points that forward simulation confirms.

Tolerance: the planner may exceed the best check by 1e-6 relative (the shooting's own tolerance is 1e-10;
the checks evaluate the same physics, so anything beyond that would be a better plan the planner missed).
"""

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hev_cruise_planner.ocp.forward_sim import forward_simulate
from hev_cruise_planner.ocp.lgl import lgl_nodes
from hev_cruise_planner.ocp.problem import PhaseTrajectory, pulse_glide_spec, two_phase_spec
from hev_cruise_planner.ocp.transcription import Transcription
from hev_cruise_planner.vehicle import model, pulse_cycles

SPEEDS_KMH = list(range(10, 141, 10))
TOL = 1e-6


def on_off_cycle_fuel(p, v, horizon_s, pulse_power_w):
    # the shooting starts from the semi-analytic cycle where it has one: half the shooting's work, same root
    fast = pulse_cycles.on_off_cycle_solution(p, pulse_power_w, v, horizon_s)
    start = None if fast is None else (fast[0], fast[2])
    cycle = pulse_cycles.shoot_on_off_cycle(p, v, horizon_s, pulse_power_w, start=start)
    if cycle is None:
        return np.inf
    v0, t_pulse = cycle

    def rhs(t, y):
        pe = min(pulse_power_w, max(model.engine_power_cap_w(p, y[1]), 0.0)) if t < t_pulse else 0.0
        return [y[1], model.acceleration(p, y[1], pe, 0.0), model.fuel_rate_l_per_s(p, pe)]
    y = [0.0, v0, 0.0]
    for a, b in ((0.0, t_pulse), (t_pulse, horizon_s)):
        y = solve_ivp(rhs, (a, b), y, method='DOP853', rtol=1e-11, atol=1e-13).y[:, -1]
    return model.l_per_100km(y[2], y[0])


def best_dense_check(p, mode, v):
    best = model.constant_speed_fuel(p, v)[1]
    cs_power = model.constant_speed_fuel(p, v)[0]
    if mode == 'free':
        for power in np.linspace(1.05 * cs_power, 40e3, 30):
            best = min(best, on_off_cycle_fuel(p, v, 20.0, power))
    else:
        for power in np.linspace(1.001 * cs_power, 40e3, 60):
            best = min(best, pulse_cycles.two_level_soc_cycle(p, v, power)[0])
    return best


@pytest.mark.parametrize('mode', ['free', 'fixed'])
def test_dense_family_finds_nothing_better(solved, params, mode):
    # the checks run in two fresh processes (the free mode's shooting is a few seconds a speed) while this one
    # plans; each computes exactly what it would here
    with ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context('spawn')) as pool:
        checks = [pool.submit(best_dense_check, params, mode, speed_kmh / 3.6) for speed_kmh in SPEEDS_KMH]
        worse = []
        for speed_kmh, check in zip(SPEEDS_KMH, checks):
            plan = solved(mode, speed_kmh)
            check = check.result()
            if plan.fuel_l_per_100km > check * (1 + TOL):
                worse.append((speed_kmh, plan.fuel_l_per_100km, check))
    assert not worse, f'a dense check beat the planner (km/h, planner, check): {worse}'


def random_start(p, spec, v, soc0, rng):
    """A random two-level start: random pulse length, powers and speed swing (need not be feasible)."""
    knot = rng.uniform(0.1, 0.9) * spec.horizon_s
    cs_power = model.constant_speed_fuel(p, v)[0]
    out, t0 = [], 0.0
    for q, ph in enumerate(spec.phases):
        t1 = knot if q == 0 else spec.horizon_s
        t = t0 + (lgl_nodes(ph.n_points) + 1) * (t1 - t0) / 2
        n = t.size
        pe = np.full(n, rng.uniform(0, 2.5) * cs_power + rng.uniform(0, 5e3))
        pm = np.full(n, -rng.uniform(0, 5e3) if ph.charging else rng.uniform(0, 3e3))
        speed = v * (1 + (0.0 if spec.mode == 'fixed' else rng.uniform(-0.2, 0.2)))
        out.append(PhaseTrajectory(t, v * t, np.full(n, speed), np.full(n, soc0), pe, pm))
        t0 = t1
    return out


@pytest.mark.parametrize('mode, speed_kmh', [('free', 20), ('free', 60), ('fixed', 20), ('fixed', 40)])
def test_random_restarts_find_nothing_better(solved, params, mode, speed_kmh):
    plan = solved(mode, speed_kmh)
    v = speed_kmh / 3.6
    problems = [Transcription(params, pulse_glide_spec(mode, plan.horizon_s)),
                Transcription(params, two_phase_spec(mode, plan.horizon_s))]
    rng = np.random.default_rng(speed_kmh)
    confirmed = []
    for i in range(12):
        tr = problems[i % 2]
        sol = tr.solve(v, 0.5, random_start(params, tr.spec, v, 0.5, rng))
        if not sol.success:
            continue
        try:
            fs = forward_simulate(params, sol.phases)
        except RuntimeError:      # e.g. the speed collapses under a point that exploits discretisation
            continue
        if abs(fs.fuel_rel_error) < 1e-5 and abs(fs.terminal_soc_error) < 1e-5:
            confirmed.append(sol.fuel_l_per_100km)
    assert confirmed, 'no random restart converged to a confirmed point'
    assert plan.fuel_l_per_100km <= min(confirmed) * (1 + TOL), (plan.fuel_l_per_100km, sorted(confirmed))
