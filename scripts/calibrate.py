"""One-off calibration of the two unknowns that the paper does not give and that matter most.

Unknowns: the factor s on the motor's no-load losses (iron, windage, constant; their shape coefficients are
typical values of a 30 kW machine, kept in SHAPE below) and the battery internal resistance R_int.
Copper losses and R_int make the optimal pulse power fall as losses grow; the no-load losses, which dominate
the low-torque glide, lower the round-trip efficiency at almost fixed pulse power. Both are needed to meet
both anchors: with the copper and R_int alone the anchors are out of reach (3.22 l/100 km only below 9 kW).
Anchors (paper Section IV-B, docs/model.md): SOC-PnG at a fixed 20 km/h, t_f = 100 s, SOC 50 %, costs 3.22 l/100 km
with the engine pulsing at 12.65 kW. For the fit, the SOC-PnG cycle is the two-level cycle of Section V
(engine at P in the pulse, off in the glide, battery charge balanced), which the full LGL optimum
reproduces (checked in test/test_anchors.py). Run: python scripts/calibrate.py
"""
import os
import sys

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, os.path.join(os.path.dirname(__file__), '..'))
from hev_cruise_planner.vehicle import model, pulse_cycles  # noqa: E402
from hev_cruise_planner.vehicle.loader import load_params  # noqa: E402

TARGET_FUEL, TARGET_POWER = 3.22, 12650.0
SHAPE = {'iron_loss_coeff': 1.0, 'windage_loss_coeff': 5.0e-7, 'constant_loss': 200.0}


def optimum(p, speed_mps):
    """(l/100 km, pulse power W) of the best charge-balanced two-level cycle, within the real limits."""
    power, fuel, _ = pulse_cycles.best_two_level_soc_cycle(p, speed_mps)
    return fuel, power


def main():
    base = load_params()
    v = 20 / 3.6

    def variant(x):
        return base.replace(motor={k: SHAPE[k] * x[0] for k in SHAPE}, battery={'internal_resistance': x[1]})

    def residual(x):
        p = variant(x)
        fuel, power = optimum(p, v)
        return [(fuel - TARGET_FUEL) / TARGET_FUEL, (power - TARGET_POWER) / TARGET_POWER]

    sol = least_squares(residual, x0=[1.0, 0.3], bounds=([0.5, 0.0], [10.0, 3.0]), xtol=1e-10, ftol=1e-10,
                        diff_step=1e-4)
    scale, r_int = sol.x
    p = variant(sol.x)
    fuel, power = optimum(p, v)
    print(f'no-load loss factor s = {scale:.4f}  internal_resistance = {r_int:.4f} ohm')
    print('  ' + ', '.join(f'{k} = {SHAPE[k] * scale:.6g}' for k in SHAPE))
    print(f'two-level SOC-PnG at 20 km/h: {fuel:.4f} l/100 km at {power / 1e3:.3f} kW')
    w = model.motor_speed_radps(p, v)
    grid_t = np.linspace(1, 200, 400)
    grid_w = np.linspace(50, 1200, 400)
    W, T = np.meshgrid(grid_w, grid_t)
    ok = T * W <= p.motor.power_max
    eta = np.where(ok, model.motor_efficiency(p, W, T), np.nan)
    print(f'motor map peak efficiency {np.nanmax(eta):.4f}; at 20 km/h (w={w:.0f} rad/s): '
          f'eta(7.5 N m)={model.motor_efficiency(p, w, 7.5):.3f}, eta(60 N m)={model.motor_efficiency(p, w, 60):.3f}')


if __name__ == '__main__':
    main()
