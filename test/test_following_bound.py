"""The fuel-optimal follower with perfect preview (traffic.following_bound, traffic.bound_split): a lower bound.

What is asserted is the method's: the pointwise split is the least cost a brute-force search over the engine power
finds (to that search's own grid error), its envelope is convex and below it; behind a short lead with stops, on the
real plant, the bound is below the corrected fuel of every real follower (the ACC, the fixed-mode follower, the
pulse-and-glide follower), its optimum keeps the band at every node and costs what the DP says; the optimum replayed
on the plant (through the safety filter) costs what the DP says to within the DP's discretisation spread measured
in the same test (two speed grids); bad command-line input exits 2 with one line.
"""

import json

import numpy as np
import pytest

from hev_cruise_planner.cli import main
from hev_cruise_planner.sim.plant import engine_power_limit_w, motor_power_limits_w
from hev_cruise_planner.traffic.acc import AccController
from hev_cruise_planner.traffic.bound_split import (
    ENVELOPE_POWER_POINTS,
    EnvelopeRow,
    charge_price_l_per_coulomb,
    split_costs,
)
from hev_cruise_planner.traffic.cycles import SpeedTrace
from hev_cruise_planner.traffic.fixed_follow import FixedModeFollower
from hev_cruise_planner.traffic.following import follow
from hev_cruise_planner.traffic.following_bound import BoundGrid, dual_bound, playback, playback_agreement, solve_bound
from hev_cruise_planner.traffic.lead import LeadVehicle
from hev_cruise_planner.traffic.pg_follower import PulseGlideFollower
from hev_cruise_planner.traffic.safety import GapBand
from hev_cruise_planner.vehicle import model

KMH = 1 / 3.6
BRUTE_POINTS = 200001
COARSE = BoundGrid(0.5, 1.0)
FINER = BoundGrid(0.25, 1.0)
DUAL_STEPS = 8


@pytest.fixture(scope='module')
def lead():
    """150 s: from rest to 54 km/h, 79 km/h, down to 36 km/h and to a stop."""
    t = [0.0, 15.0, 50.0, 60.0, 100.0, 112.0, 130.0, 140.0, 150.0]
    v = [0.0, 15.0, 15.0, 22.0, 22.0, 10.0, 10.0, 0.0, 0.0]
    return SpeedTrace('short synthetic lead', np.array(t), np.array(v))


def _brute(p, v, wheel, price):
    pe = np.linspace(0.0, float(engine_power_limit_w(p, v)), BRUTE_POINTS)
    lo, hi = motor_power_limits_w(p, v, 0.55)
    raw = wheel - p.vehicle.cvt_efficiency * pe
    pm = np.maximum(raw, lo)
    with np.errstate(invalid='ignore'):
        c = model.fuel_rate_l_per_s(p, pe) + price * model.battery_current_a(p, model.battery_power_any_sign(p, v, pm))
    c = np.where((raw <= hi) & np.isfinite(c), c, np.inf)
    k = int(np.argmin(c))
    # the brute grid's own error: at most the cost's change over one of its steps beside its best point
    nb = c[max(k - 1, 0):k + 2]
    return c[k], float(np.max(np.abs(np.diff(nb[np.isfinite(nb)])))) if np.sum(np.isfinite(nb)) > 1 else 0.0


@pytest.mark.parametrize('v', [3.0, 12.0, 22.0, 30.0])
def test_the_split_is_the_least_cost_a_brute_force_search_finds(params, v):
    price = charge_price_l_per_coulomb(params, 20.0)
    wheel = np.array([-15000.0, -2000.0, 0.0, 3000.0, 9000.0, 16000.0, 25000.0])
    cost, pe, pm = split_costs(params, v, wheel, price)
    for w, c in zip(wheel, cost):
        best, err = _brute(params, v, w, price)
        if not np.isfinite(best):
            assert not np.isfinite(c)
            continue
        assert c <= best + 1e-12 * abs(best)          # never worse than the brute search
        assert c >= best - err - 1e-12 * abs(best)    # nor better than its grid error allows


def test_the_envelope_is_convex_and_below_the_split(params):
    price = charge_price_l_per_coulomb(params, 20.0)
    row = EnvelopeRow(params, 20.0, price)
    # at the row's own wheel powers (between them the chords of a sampled curve lie above the curve by its
    # interpolation error, a few 1e-6 of the cost: part of the discretisation the ladder of grids measures)
    w = np.linspace(row.w_lo, row.w_hi, ENVELOPE_POWER_POINTS)
    env = row.cost(w)
    split, _, _ = split_costs(params, 20.0, w, price)
    ok = np.isfinite(split)
    assert np.all(env[ok] <= split[ok] + 1e-12)
    slopes = np.diff(row.hull_cost) / np.diff(row.hull_w)
    assert np.all(np.diff(slopes) >= -1e-15)
    # the fuel and the current of the chord's ends give its cost back
    fuel, current = row.parts(w)
    assert np.allclose(fuel + price * current, env, rtol=1e-12, atol=1e-15)


@pytest.fixture(scope='module')
def coarse_bound(params, lead):
    return dual_bound(params, lead, grid=COARSE, soc_end='limits', iterations=DUAL_STEPS)[0]


def test_the_bound_is_below_every_real_follower(params, lead, coarse_bound):
    b = coarse_bound.bound_l_per_100km
    drives = [follow(params, f, LeadVehicle(lead), duration_s=150.0)
              for f in (AccController(params, 130 * KMH), FixedModeFollower(params, 130 * KMH),
                        PulseGlideFollower(params, 130 * KMH))]
    for r in drives:
        assert r.collisions == 0
        assert b < r.corrected_fuel_l_per_100km, r.controller


def test_the_optimum_keeps_the_band_and_costs_what_the_dp_says(params, lead, coarse_bound):
    tj = coarse_bound.trajectory
    band = GapBand()
    v, gap = tj['speed_mps'], tj['gap_m']
    moving = v >= 2.0
    tol = 1e-9
    assert np.all(gap >= band.standstill_gap_m - tol)
    assert np.all(gap[moving] >= band.min_gap_m(v[moving]) - tol)
    assert np.all(gap[moving] <= band.max_gap_m(v[moving]) + tol)
    # the gap is the lead's position less the ego's, exactly (nothing interpolated)
    x_lead = np.array([LeadVehicle(lead, coarse_bound.trajectory['gap_m'][0]).position_m(t) for t in tj['t_s']])
    assert np.allclose(x_lead - tj['distance_m'], gap, rtol=0, atol=1e-9)
    steps = np.diff(tj['distance_m'])
    assert np.allclose(steps, 0.5 * COARSE.step_s * (v[1:] + v[:-1]), rtol=0, atol=1e-9)
    price = coarse_bound.price_l_per_coulomb
    assert np.isclose(np.sum(tj['step_cost_l']), coarse_bound.fuel_burnt_l + price * np.sum(tj['step_charge_c']),
                      rtol=1e-12)


def test_the_playback_on_the_plant_costs_what_the_dp_says(params, lead):
    coarse = dual_bound(params, lead, grid=COARSE, soc_end='sustaining', iterations=DUAL_STEPS)[0]
    finer = solve_bound(params, lead, grid=FINER, soc_end='sustaining', price_factor=coarse.price_factor)
    spread_percent = 100.0 * abs(finer.bound_l_per_100km / coarse.bound_l_per_100km - 1.0)
    agreement = playback_agreement(params, coarse, playback(params, coarse, lead))
    assert agreement['collisions'] == 0
    assert abs(agreement['difference_percent']) <= spread_percent


def test_the_command_refuses_bad_input_with_one_line(capsys, tmp_path):
    bad = tmp_path / 'bad.csv'
    bad.write_text('time_s,speed_mps\n0,1\n0,2\n')
    for argv in (['following-bound', '--lead-cycle', str(bad)],
                 ['following-bound', '--lead-cycle', str(tmp_path / 'absent.csv')],
                 ['following-bound', '--lead-cycle', 'hwfet', '--lead-initial-gap-m', '2']):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith('error: ') and err.count('\n') == 1


def test_the_command_reports_the_bound_beside_the_acc(capsys, tmp_path, lead):
    path = tmp_path / 'lead.csv'
    path.write_text('time_s,speed_mps\n' + ''.join(f'{t:g},{v:g}\n' for t, v in zip(lead.t_s, lead.speed_mps)))
    assert main(['following-bound', '--lead-cycle', str(path), '--quick', '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    assert d['bound_l_per_100km'] < d['acc_l_per_100km']
    assert np.isclose(d['largest_saving_percent'], 100.0 * (1.0 - d['bound_l_per_100km'] / d['acc_l_per_100km']))
    assert d['spread_l_per_100km'] == 0.0 and len(d['runs']) == 1
