"""The paper's anchors (docs/model.md), reproduced by the full knotted LGL optimisation (paper settings:
2 phases x 15 LGL points, SOC 50 %, t_f = 20 s free / 100 s fixed).

Tolerances, and why:
* The paper prints fuel to 0.01 l/100 km, savings to 0.1 %, swings to 1 %: a value it prints is matched to
  within half its last digit where our model is calibrated to it (CS 4.30, SOC-PnG 3.22 and 12.65 kW).
* Speed-PnG is not fitted: its fuel scales with the sweet-spot efficiency, which the corrected eq. (2) puts
  at 37.71 % against the 38.3 % the paper states (1.6 % lower). So Speed-PnG fuel is allowed 2 % relative,
  its saving 1 percentage point, its speed swing 1 point (the paper's +-26 % is rounded to 1 %), and the
  pulse power is compared with the model's own sweet spot (2 %), since the paper says "approximately".
"""

import pytest

from hev_cruise_planner.vehicle import model


def test_cs_at_20_kmh(solved):
    plan = solved('free', 20)
    assert plan.cs_fuel_l_per_100km == pytest.approx(4.30, abs=0.005)


def test_speed_png_at_20_kmh(solved, params):
    plan = solved('free', 20)
    assert plan.strategy == 'speed_png'
    assert plan.fuel_l_per_100km == pytest.approx(2.03, rel=0.02)
    assert plan.fuel_saving_percent == pytest.approx(52.7, abs=1.0)
    assert plan.speed_swing_percent == pytest.approx(26.0, abs=1.0)
    assert plan.soc_swing_percent < 1e-6                    # battery unused
    assert max(abs(ph.motor_power_w).max() for ph in plan.phases) < 1.0   # W: motor idle
    sweet, _ = model.best_efficiency_point(params)
    assert plan.pulse_engine_power_kw * 1e3 == pytest.approx(sweet, rel=0.02)   # engine ~ sweet spot ...
    assert max(plan.phases[1].engine_power_w) < 1.0                              # ... then off
    assert len(plan.knot_times_s) == 1 and 0 < plan.knot_times_s[0] < plan.horizon_s


def test_cs_optimal_at_120_kmh_free(solved):
    plan = solved('free', 120)
    assert plan.strategy == 'cs'
    assert plan.fuel_saving_percent == pytest.approx(0.0, abs=1e-9)


def test_soc_png_at_20_kmh(solved):
    plan = solved('fixed', 20)
    assert plan.strategy == 'soc_png'
    assert plan.fuel_l_per_100km == pytest.approx(3.22, abs=0.005)
    assert plan.fuel_saving_percent == pytest.approx(25.1, abs=0.05)
    assert plan.pulse_engine_power_kw == pytest.approx(12.65, abs=0.05)
    assert plan.speed_swing_percent == pytest.approx(0.0, abs=1e-9)     # fixed speed
    assert plan.soc_swing_percent > 1.0                                 # SOC pulses, then glides


def test_cs_optimal_at_60_kmh_fixed(solved):
    plan = solved('fixed', 60)
    assert plan.strategy == 'cs'
    assert plan.soc_swing_percent == pytest.approx(0.0, abs=1e-9)
    # engine-only at the road-load power; Table I's road load gives 6.27 kW where the paper prints 6.13 kW
    # (2.3 % apart: the paper's own parameters must differ slightly; not fitted, see docs)
    assert plan.pulse_engine_power_kw == pytest.approx(6.13, rel=0.03)


@pytest.mark.parametrize('mode, speed_kmh', [('free', 20), ('free', 60), ('free', 120), ('fixed', 20),
                                             ('fixed', 40), ('fixed', 60)])
def test_forward_simulation_confirms_plans_at_paper_settings(solved, mode, speed_kmh):
    fs = solved(mode, speed_kmh).forward_sim
    assert abs(fs.fuel_rel_error) < 1e-6
    assert abs(fs.terminal_speed_error_mps) < 1e-6
    assert abs(fs.terminal_soc_error) < 1e-8
