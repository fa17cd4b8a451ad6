"""SOC-PnG variants of Fig. 7(b): the pulse engine power pinned at a given value (sweet spot, 12 kW).

Fixed-speed cruising (v = target, t_f = 100 s as in paper IV-B), phase 1 charge mode with
P_e = P_pulse exactly, phase 2 engine off with the motor driving. The result is the variant's own fuel,
without falling back to CS, so its saving can be negative (the pinned cycle costs more than CS); that is
what shows where each variant stops paying. Where the pinned power cannot even hold the speed
(P_pulse <= CS demand) the case has no solution (``success`` False).
"""

from __future__ import annotations

import math

from ..ocp import guesses
from ..ocp.problem import fixed_power_spec
from ..vehicle import model
from ..vehicle.params import HEVParams
from ..vehicle.pulse_cycles import PULSE_MARGIN
from .common import StrategyResult, solve_spec

FIXED_HORIZON_S = 100.0


def solve_soc_png_fixed_power(params: HEVParams, v_mps: float, pulse_power_w: float, soc0: float = 0.5,
                              horizon_s: float = FIXED_HORIZON_S, n_points: int = 15,
                              keep_phases: bool = True) -> StrategyResult:
    """SOC-PnG at fixed speed with the engine pinned at ``pulse_power_w`` while on."""
    p = params
    settings = {'pulse_power_w': float(pulse_power_w), 'horizon_s': horizon_s}
    cs_power, cs_fuel = model.constant_speed_fuel(p, v_mps)
    if pulse_power_w <= cs_power * PULSE_MARGIN:
        return StrategyResult('soc_png_fixed_power', v_mps, False, math.nan, float(cs_fuel),
                              status='pulse power does not exceed the constant-speed demand', settings=settings)
    spec = fixed_power_spec(pulse_power_w, horizon_s, n_points)
    try:
        start = guesses.soc_pulse_and_glide(p, spec, v_mps, soc0, pulse_power_w)
    except (ValueError, RuntimeError, ArithmeticError):
        start = None
    return solve_spec(p, spec, 'soc_png_fixed_power', v_mps, soc0, [('two_level', start)], settings, keep_phases)
