"""Free mode's terminal value in closed loop: the road beyond a plan's end, priced by its grade (issue 27).

A closed-loop plan ends on the virtual vehicle, s(T) = v_e T + gap, and its cost is fuel - r_ref T: the fuel beyond
what the periodic optimum burns in the same time. That prices every second after the plan's end at the flat orbit's
rate r_ref, whatever the road there. Where the road ahead costs more than r_ref per second (a climb), each second
of horizon then costs the plan more than it is credited with, the free horizon T goes to its lower bound, the glide
planned at its end is never driven (the next plan moves it on), and the drive loses against the baseline
(docs/closed_loop.md, "Limits").

The cost-to-go of the road beyond s(T), driven at the target, is the fuel of some reference policy over it. With
``r(g)`` that reference's fuel rate on the grade g, the plan's cost becomes

    fuel - r_ref T - (1 / v_e) integral_0^s(T) (r(g(s)) - r_ref) ds,

which is fuel + V(s(T)) up to a constant (the time to cover ds at the target is ds / v_e, and s(T) - gap = v_e T),
and exactly the old cost where the road is flat. :func:`reference_rates_l_per_s` gives r at the preview's grade
samples: the periodic orbit's rate plus the grade's extra road load at the engine's best efficiency,
``r(g) = clip(r_ref + (max(F_r(g) v_e, 0) - F_r(0) v_e) / (eta_C eta* E), 0, max(F_cs(g), r_ref))`` (eta*: the
sweet spot's efficiency, E the fuel's energy per litre, F_cs the constant-speed baseline's fuel rate on the grade):
a cycle covers more road load by pulsing longer at the sweet spot, and never costs more than holding the target.
:func:`road_ahead_credit_l` integrates r - r_ref over the distance a plan covers, r linear between the samples (the
integral of a hat function per sample: C^1 in s(T), no kink for IPOPT); beyond the preview the road counts as flat.

Measured (docs/closed_loop.md, "The road ahead's terminal value"): on a constant 2 % climb at 60 km/h a plan
from the target stopped at its shortest horizon (20.5 s) with the old cost; with this one its horizon is 64.9 s.
Nothing here imports ROS.
"""

from __future__ import annotations

import casadi as ca

from ..vehicle import model
from ..vehicle.params import HEVParams


def baseline_fuel_rate_l_per_s(params: HEVParams, speed_mps, grade_percent):
    """The constant-speed baseline's fuel rate on a grade, l/s: the engine supplies the road load F_r v
    (through the CVT) where it is positive, nothing where it is not. Floats or CasADi expressions."""
    wheel_w = model.cruise_wheel_power(params, speed_mps, grade_percent)
    engine_w = ca.fmax(wheel_w, 0.0) / params.vehicle.cvt_efficiency
    return model.fuel_rate_l_per_s(params, engine_w)


def reference_rates_l_per_s(params: HEVParams, grade_percent, speed_mps, ref_rate_l_per_s):
    """r(g) - r_ref at each preview sample (``grade_percent``, a vector), l/s; exactly 0 on a flat sample.

    r(g): the orbit's rate ``ref_rate_l_per_s`` plus the grade's extra road load at the target supplied at the
    engine's best efficiency (a pulse-and-glide cycle covers a higher mean power by a longer pulse at the sweet
    spot), at most the constant-speed baseline's rate on the grade (holding the target is always there), at
    least 0 (down a grade whose road load is negative the engine is off)."""
    _, best_efficiency = model.best_efficiency_point(params)
    flat_w = model.cruise_wheel_power(params, speed_mps, 0.0 * grade_percent)
    extra_w = (ca.fmax(model.cruise_wheel_power(params, speed_mps, grade_percent), 0.0) - flat_w) \
        / params.vehicle.cvt_efficiency
    pulsed = ref_rate_l_per_s + extra_w / (best_efficiency * params.fuel.energy_per_litre)
    held = ca.fmax(baseline_fuel_rate_l_per_s(params, speed_mps, grade_percent), ref_rate_l_per_s)
    return ca.fmax(ca.fmin(pulsed, held), 0.0) - ref_rate_l_per_s


def _hat_integral(x):
    """integral_-inf^x max(0, 1 - |y|) dy: 0 below -1, 1 above 1, C^1 in between."""
    a = ca.fmin(ca.fmax(x + 1.0, 0.0), 1.0)
    b = ca.fmin(ca.fmax(x, 0.0), 1.0)
    return 0.5 * a * a + b - 0.5 * b * b


def road_ahead_credit_l(rate_excess_l_per_s, step_m: float, distance_m, speed_mps):
    """(1 / v_e) integral_0^distance (r(s) - r_ref) ds, l, with r - r_ref linear between the samples
    ``rate_excess_l_per_s`` (at k * step_m ahead; :func:`reference_rates_l_per_s`) and zero beyond the last
    one. ``distance_m`` >= 0 is what the plan covers (a CasADi expression of the decision variables)."""
    n = rate_excess_l_per_s.numel() if hasattr(rate_excess_l_per_s, 'numel') else len(rate_excess_l_per_s)
    u = distance_m / step_m
    total = 0
    for k in range(n):
        # the part of hat k on [0, distance]: its integral up to u, less its half before the vehicle (k = 0)
        weight = _hat_integral(u - k) - (0.5 if k == 0 else 0.0)
        total = total + rate_excess_l_per_s[k] * weight
    return total * step_m / speed_mps
