"""The periodic orbit that every closed-loop plan ends on, and the reference fuel rate of its cost (Section V).

:func:`reference_cycle` finds, from the Section V mechanism, the cycle that minimises fuel plus engine-start
penalties per distance at a target speed: in free mode the engine-on/off cycle at the sweet spot
(:class:`~hev_cruise_planner.vehicle.pulse_cycles.OnOffCycle`), its period searched in PERIOD_RANGE_S; in fixed
mode the best two-level SOC cycle over the paper's fixed-mode horizon. The start penalty and the minimum
engine-on/off durations (defaults below, documented in docs/closed_loop.md) shape it; its period sets the
number of cycles in a plan's horizon. Pure Python, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.integrate import solve_ivp

from ..kinds import Mode
from ..vehicle import model, pulse_cycles
from ..vehicle.params import HEVParams
from .periodic import PERIODIC_HORIZON_S

# Engine starts (docs/closed_loop.md): a warm restart of a conventional car with its starter costs about
# the fuel of 10 s of idling (US DOE Vehicle Technologies Office, Fact of the Week #1239, 2022, after
# Argonne National Laboratory 2013). An HEV spins its warm engine up with the motor-generator in a
# fraction of a second and has no idle phase; we charge a third of that: 3 s at an assumed warm idle rate
# of 0.6 l/h = 0.5 ml per start (a chosen value, not a measurement; the model itself has no idle).
DEFAULT_START_PENALTY_L = 0.5e-3
# Minimum engine-on and engine-off times, s: a start or stop takes a few hundred milliseconds in which the
# quasi-static model does not hold; below a couple of seconds a pulse is an artefact of the model, not a
# drivable command (a chosen value).
DEFAULT_MIN_ON_S = 2.0
DEFAULT_MIN_OFF_S = 2.0
PERIOD_RANGE_S = (6.0, 120.0)        # periods searched for the reference cycle (free mode)
# Fixed mode: the SOC a drive ends with must be within +-1 point of its start (charge-sustaining) whenever the
# drive ends, and a drive may end anywhere in a cycle. The plans centre the cycle's SOC on the reference
# (receding.HorizonPlanner.request), keep their SOC within horizon_defaults.SOC_SUSTAIN_BAND (1 point) of it, and
# the cycle's swing is at most this, which leaves 0.2 points either side for the band's margin. Over the paper's
# 100 s the swing was 3.0, 4.2 and 5.2 points at 20, 30 and 40 km/h (a drive at 30 km/h ended 4.1 points up);
# the shorter period costs one start penalty more per cycle (the orbit at 40 km/h: 31 s, its rate with the
# penalty 0.9 % below constant speed; with a 1.3-point swing it would no longer pay).
FIXED_MAX_SOC_SWING = 0.016


@dataclass(frozen=True)
class ReferenceCycle:
    """The periodic orbit at a target speed (SI units): what every plan ends on, and the cost's reference.

    ``rate_l_per_s`` is the orbit's fuel per second with the start penalty spread over its period; the
    closed-loop cost is fuel - rate x T. ``pays`` says whether the orbit beats holding the target (CS).
    """

    mode: str
    target_speed_mps: float
    period_s: float
    pulse_s: float
    v_low_mps: float
    v_high_mps: float
    pulse_power_w: float
    fuel_l_per_100km: float              # the orbit's own fuel, without start penalties
    rate_l_per_s: float                  # with the start penalty, l/s
    cs_rate_l_per_s: float
    pays: bool
    soc_swing: float = 0.0               # fixed mode: SOC gained in the pulse (and spent in the glide)
    excursion_m: float = 0.0             # free mode: how far the orbit swings about the virtual vehicle, m


def plan_cycles(mode: str, horizon_s: float, period_s: float, one_cycle: bool = False) -> int:
    """The number of cycles of a closed-loop plan: round(horizon / period), at least 1; in fixed mode, whose
    period is short (FIXED_MAX_SOC_SWING), the paper's 100 s at least in whole cycles, and one with
    ``one_cycle`` (the structures with regenerating phases know one pulse)."""
    if mode == Mode.FIXED:
        if one_cycle:
            return 1
        horizon_s = max(horizon_s, float(PERIODIC_HORIZON_S[Mode.FIXED]))
    return max(1, int(round(horizon_s / period_s)))


def plan_horizon_s(mode: str, cycles: int, period_s: float, one_cycle: bool = False) -> float:
    """A closed-loop plan's nominal length: its cycles x the period; a fixed-mode plan of ``one_cycle`` (on a
    road with descents, :meth:`~.receding.HorizonPlanner.regeneration`) the paper's 100 s at least, so that it
    sees a descent whole (its SOC band keeps it charge-sustaining: the descent pays for part of the charge)."""
    if mode == Mode.FIXED and one_cycle:
        return max(period_s, float(PERIODIC_HORIZON_S[Mode.FIXED]))
    return cycles * period_s


def orbit_excursion_m(p: HEVParams, pulse_power_w: float, pulse_s: float, period_s: float, v_low_mps: float,
                      target_speed_mps: float) -> float:
    """How far the engine-on/off orbit swings about a virtual vehicle at its mean speed, peak to peak, m: the
    cycle simulated from v_low (:func:`~hev_cruise_planner.vehicle.pulse_cycles.on_off_rhs`, DOP853, 1e-9), its
    s(t) - v_e t sampled every period / 2000 (sampling error below 1e-3 m). A plan that enters the orbit and ends
    on the virtual vehicle stays within this of it (28.2, 31.6 and 41.4 m at 80, 60 and 40 km/h)."""
    rhs = pulse_cycles.on_off_rhs(p, pulse_power_w, pulse_s)
    sol = solve_ivp(rhs, (0.0, period_s), [0.0, v_low_mps], method='DOP853', rtol=1e-9, atol=1e-9,
                    dense_output=True, max_step=0.5)
    t = np.linspace(0.0, period_s, 2001)
    offset = sol.sol(t)[0] - target_speed_mps * t
    return float(offset.max() - offset.min())


@lru_cache(maxsize=64)
def reference_cycle(p: HEVParams, mode: str, target_speed_mps: float, start_penalty_l: float = DEFAULT_START_PENALTY_L,
                    min_on_s: float = DEFAULT_MIN_ON_S, min_off_s: float = DEFAULT_MIN_OFF_S) -> ReferenceCycle:
    """The periodic cycle that minimises fuel plus start penalties per distance (Section V mechanism).

    Free mode: the engine-on/off cycle at the sweet spot
    (:class:`~hev_cruise_planner.vehicle.pulse_cycles.OnOffCycle`), its period chosen in PERIOD_RANGE_S: a
    longer cycle swings the speed more (more drag), a shorter one starts the engine more often; pulse >=
    min_on_s, glide >= min_off_s. Fixed mode: the best two-level SOC cycle, whose fuel per distance does not
    depend on the period, over the paper's 100 s or the shorter period whose SOC swing is FIXED_MAX_SOC_SWING
    (longer only if the minimum durations ask for it).
    """
    v = float(target_speed_mps)
    cs_power, cs_fuel = model.constant_speed_fuel(p, v)
    cs_rate = float(cs_fuel) * v / 1e5
    none = ReferenceCycle(mode, v, math.nan, 0.0, v, v, float(cs_power), float(cs_fuel), cs_rate, cs_rate, False)
    if mode == Mode.FIXED:
        best = pulse_cycles.best_two_level_soc_cycle(p, v)
        if best is None:
            return none
        power, fuel, fraction = best
        pm_charge = float(model.cruise_wheel_power(p, v)) - p.vehicle.cvt_efficiency * power
        swing_per_s = float(model.soc_rate(p, model.battery_power_w(p, v, pm_charge, True))) * fraction
        period = max(min(float(PERIODIC_HORIZON_S[Mode.FIXED]), FIXED_MAX_SOC_SWING / swing_per_s),
                     min_on_s / fraction, min_off_s / max(1.0 - fraction, 1e-9))
        rate = fuel * v / 1e5 + start_penalty_l / period
        swing = swing_per_s * period
        return ReferenceCycle(mode, v, period, fraction * period, v, v, float(power), float(fuel), float(rate),
                              cs_rate, rate < cs_rate, swing)
    sweet = model.best_efficiency_point(p)[0]
    best = None
    for period in np.arange(PERIOD_RANGE_S[0], PERIOD_RANGE_S[1] + 1e-9, 1.0):
        cycle = pulse_cycles.on_off_cycle_solution(p, sweet, v, float(period))
        if cycle is None:
            continue
        v_low, v_high, t_pulse, fuel = cycle
        if t_pulse < min_on_s or period - t_pulse < min_off_s:
            continue
        rate = fuel * v / 1e5 + start_penalty_l / period
        if best is None or rate < best[0]:
            best = (rate, float(period), cycle)
    if best is None:
        return none
    rate, period, (v_low, v_high, t_pulse, fuel) = best
    return ReferenceCycle(mode, v, period, float(t_pulse), float(v_low), float(v_high), float(sweet), float(fuel),
                          float(rate), cs_rate, rate < cs_rate,
                          excursion_m=orbit_excursion_m(p, sweet, float(t_pulse), period, float(v_low), v))
