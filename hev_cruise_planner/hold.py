"""The closed loop's hold candidate on a flat road, compiled: the same plant and cruise control, traced.

:func:`.horizon.hold_candidate` drives the model under the baseline cruise control for the plan's horizon,
48-100 steps of :data:`~.horizon.HOLD_STEP_S`, in Python: 2.3-7.5 ms of every re-plan. The plant's limits
and step and the controller's command are written once for floats and for CasADi SX (:mod:`.scalar`), so
the same code traces into a CasADi function of one step, run ``STEPS`` times (``mapaccum``) and compiled by
:mod:`.codegen` in the background on first use; until it is ready, or where it does not apply, the Python
path runs. What it gives is the Python path's to the last bit (``test/test_hold.py``), with two checks
that send a call back to the Python path: the speed stays above the model's minimum at every stage of every
step (else the Python path raises the plant's error), and the inverse of the battery power converged within
the iterations unrolled (:class:`~.scalar.SXOps`).

Only on a flat road (the grade preview all zero): on a grade the road is a lookup in the preview, which the
traced step does not have. Pure CasADi/NumPy, no ROS.
"""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np

from . import codegen, model
from .build_lock import CASADI_BUILD_LOCK
from .drive import BaselineCruiseController, baseline_command
from .newton import _bind
from .params import HEVParams
from .plant import (applied_powers, clamped_soc, derivatives, engine_power_limit_w, motor_power_limits, rk4,
                    substeps)
from .scalar import SXOps

STEPS = 128                  # steps of one call (holds up to this many steps; longer ones run in Python)
_STATE = 7                   # distance, speed, SOC, fuel, the controller's integral, engine on (0/1), starts
_OUTPUTS = 6                 # engine power, motor + brake power, speed and SOC at the step's start, checks


def step_function(p: HEVParams, step_s: float, engine_on_threshold_w: float) -> ca.Function:
    """One step of the hold candidate on a flat road: (state, (target m/s, SOC reference)) -> (next state,
    (P_e, P_m + brake, speed, SOC at the start, the lowest speed any stage saw, 1 if the inverses converged))."""
    ops = SXOps()
    state, par = ca.SX.sym('state', _STATE), ca.SX.sym('par', 2)
    s, v, soc, fuel, integral, on, starts = (state[i] for i in range(_STATE))
    gains = BaselineCruiseController(p, p.max_speed)         # its default gains
    limits = (engine_power_limit_w(p, v, ops), *motor_power_limits(p, v, soc, step_s, ops))
    pe_cmd, pm_cmd, integral_next = baseline_command(p, (gains.kp, gains.ki, gains.k_soc), par[0], par[1], v, soc,
                                                     integral, None, step_s, limits, ops)
    pe, pm, brake = applied_powers(pe_cmd, pm_cmd, *limits, ops)
    speeds = []

    def rhs(y):
        speeds.append(y[1])
        return derivatives(p, y, pe, pm, brake, None, ops)
    n = substeps(step_s, step_s)
    y = rk4(rhs, (s, v, soc), step_s / n, n)
    speeds.append(y[1])
    now_on = pe > engine_on_threshold_w
    following = ca.vertcat(y[0], y[1], clamped_soc(p, y[2], ops), fuel + model.fuel_rate_l_per_s(p, pe) * step_s,
                           integral_next, now_on, starts + ca.logic_and(now_on, ca.logic_not(on)))
    checks = ca.vertcat(ca.mmin(ca.vertcat(*speeds)), ca.mmin(ca.vertcat(*ops.guards)) if ops.guards else 1.0)
    return ca.Function('hold_step', [state, par], [following, ca.vertcat(pe, pm + brake, v, soc, checks)])


class _Compiled:
    """The compiled STEPS-step function of one vehicle, and its buffers (one call at a time: a lock)."""

    def __init__(self, function: ca.Function):
        self.function = function
        self.initial, self.par = np.zeros(_STATE), np.zeros(2 * STEPS)
        self.states, self.outputs = np.zeros(_STATE * STEPS), np.zeros(_OUTPUTS * STEPS)
        self.call = _bind(function, (self.initial, self.par), (self.states, self.outputs))
        self.lock = threading.Lock()


_READY: dict = {}            # HEVParams -> _Compiled, or None while it is being built or compiled


def compiled_hold(p: HEVParams, step_s: float, engine_on_threshold_w: float) -> _Compiled | None:
    """The compiled hold of this vehicle, or None (then it is built and compiled in the background)."""
    key = (p, step_s, engine_on_threshold_w)
    if key in _READY:
        return _READY[key]
    _READY[key] = None
    if not codegen.enabled():
        return None

    def build():
        with CASADI_BUILD_LOCK:
            function = step_function(p, step_s, engine_on_threshold_w).mapaccum('hold_candidate', STEPS)
        codegen.compiled_later(function, lambda compiled: _READY.__setitem__(key, _Compiled(compiled)))
    threading.Thread(target=build, name='hold-candidate-build', daemon=True).start()
    return None


def run(compiled: _Compiled, p: HEVParams, v0: float, soc0: float, target_speed_mps: float, soc_reference: float,
        steps: int, engine_on: bool):
    """(per-step engine power, motor + brake power, speed, SOC; final distance, speed, SOC, fuel, starts) of
    ``steps`` <= STEPS steps from (v0, soc0), or None where a check sends the call to the Python path."""
    with compiled.lock:
        compiled.initial[:] = (0.0, v0, soc0, 0.0, 0.0, float(engine_on), 0.0)
        compiled.par[0::2], compiled.par[1::2] = target_speed_mps, soc_reference
        compiled.call()
        states = compiled.states.reshape((STEPS, _STATE))[:steps]
        out = compiled.outputs.reshape((STEPS, _OUTPUTS))[:steps]
        if not (np.all(out[:, 4] > p.vehicle.min_speed) and np.all(out[:, 5] == 1.0)):
            return None
        last = states[-1]
        return (out[:, 0].copy(), out[:, 1].copy(), out[:, 2].copy(), out[:, 3].copy(),
                float(last[0]), float(last[1]), float(last[2]), float(last[3]), int(round(last[6])))
