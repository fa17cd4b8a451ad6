"""The compiled hold candidate (hev_cruise_planner.planning.hold): the Python path's numbers to the last bit, the
checks that send a call back to the Python path, and the limits of where it applies. Real gcc and CasADi."""

import shutil
import threading

import casadi as ca
import numpy as np
import pytest

from hev_cruise_planner.planning import hold
from hev_cruise_planner.planning.plan import ENGINE_ON_THRESHOLD_W
from hev_cruise_planner.vehicle.road import GradePreview
from hev_cruise_planner.vehicle.scalar import FLOAT, SXOps

pytestmark = pytest.mark.skipif(shutil.which('gcc') is None, reason='no C compiler')
KMH = 1 / 3.6
FIELDS = ('engine_power_w', 'motor_power_w', 'speed_mps', 'soc')
SCALARS = ('fuel_l', 'distance_m', 'final_speed_mps', 'final_soc', 'starts')


@pytest.fixture(scope='module')
def compiled(params):
    """This vehicle's compiled hold, waited for (built and compiled in the background on first use)."""
    key = (params, hold.HOLD_STEP_S, ENGINE_ON_THRESHOLD_W)
    for _ in range(600):
        ready = hold.compiled_hold(*key)
        if ready is not None:
            return ready
        threading.Event().wait(0.5)
    pytest.fail('the hold candidate was not compiled within 300 s')


def _python_path(monkeypatch, *args):
    with monkeypatch.context() as m:
        m.setattr(hold, 'compiled_hold', lambda *a: None)
        return hold.hold_candidate(*args)


def _cases(params, n, seed):
    rng = np.random.default_rng(seed)
    b = params.battery
    for _ in range(n):
        target = rng.uniform(15, 120) * KMH
        v0 = float(np.clip(target + rng.uniform(-10, 10) * KMH, 2 * params.vehicle.min_speed, params.max_speed))
        soc0 = float(rng.choice([rng.uniform(b.soc_min, b.soc_max), b.soc_min, b.soc_max, b.soc_min + 5e-4,
                                 b.soc_max - 5e-4, b.soc_min - 0.05]))
        yield (params, v0, soc0, target, float(rng.uniform(b.soc_min + 0.05, b.soc_max - 0.05)),
               float(rng.uniform(3, hold.STEPS)), None, bool(rng.integers(2)))


def test_compiled_hold_gives_the_python_paths_numbers_to_the_last_bit(params, compiled, monkeypatch):
    """Speeds from 15 to 120 km/h, started up to 10 km/h away, the SOC inside, on and just inside its limits
    (where the limits of the current and the battery bind), either engine state, up to STEPS steps."""
    runs = []
    real_run = hold.run
    monkeypatch.setattr(hold, 'run', lambda *a: runs.append(real_run(*a)) or runs[-1])
    for args in _cases(params, 120, seed=3):
        fast = hold.hold_candidate(*args)
        assert runs and runs[-1] is not None, args              # the compiled path gave it
        slow = _python_path(monkeypatch, *args)
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=f'{name} {args[1:]}')
        assert [getattr(fast, name) for name in SCALARS] == [getattr(slow, name) for name in SCALARS], args[1:]
    assert len(runs) == 120


def _road(rng, n):
    """A preview of n samples 10 m apart: rolling hills of up to +-4 %, or a flat stretch with one ramp."""
    if rng.integers(2):
        values = rng.uniform(1, 4) * np.sin(np.arange(n) * rng.uniform(0.05, 0.4) + rng.uniform(0, 6))
    else:
        values = np.zeros(n)
        values[n // 3:] = rng.uniform(-4, 4)
    return GradePreview(10.0, 0.0, values)


def test_on_a_grade_too(params, monkeypatch):
    """On the road ahead (a preview of 60 or 130 samples): the Python path's numbers to the last bit."""
    runs = []
    real_run = hold.run
    monkeypatch.setattr(hold, 'run', lambda *a: runs.append(real_run(*a)) or runs[-1])
    rng = np.random.default_rng(11)
    for n in (60, 130):
        key = (params, hold.HOLD_STEP_S, ENGINE_ON_THRESHOLD_W, n)
        for _ in range(600):
            if hold.compiled_hold(*key) is not None:
                break
            threading.Event().wait(0.5)
        assert hold.compiled_hold(*key) is not None
        for case in _cases(params, 30, seed=n):
            args = case[:6] + (_road(rng, n),) + case[7:]
            fast = hold.hold_candidate(*args)
            assert runs and runs[-1] is not None, args[1:6]
            slow = _python_path(monkeypatch, *args)
            for name in FIELDS:
                np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
            assert [getattr(fast, name) for name in SCALARS] == [getattr(slow, name) for name in SCALARS]
    assert len(runs) == 60


def test_longer_than_its_steps_runs_in_python(params, compiled, monkeypatch):
    runs = []
    monkeypatch.setattr(hold, 'run', lambda *a: runs.append(1))
    long = (params, 60 * KMH, 0.5, 60 * KMH, 0.5, hold.STEPS + 0.5, None, True)
    assert hold.hold_candidate(*long).engine_power_w.size == hold.STEPS + 1
    assert runs == []
    flat = GradePreview(10.0, 0.0, np.zeros(50))                 # a flat preview is a flat road
    hold.hold_candidate(params, 60 * KMH, 0.5, 60 * KMH, 0.5, 30.0, flat, True)
    assert runs == [1]


def test_a_speed_at_the_models_minimum_sends_a_call_back(params, compiled):
    """A speed at or below the model's minimum at any stage (where the plant in Python raises): None, and
    the Python path then runs (here: refuses the start, as before)."""
    assert hold.run(compiled, params, 60 * KMH, 0.5, 60 * KMH, 0.5, 30, True) is not None
    assert np.all(compiled.outputs.reshape((hold.STEPS, -1))[:30, 5] == 1.0)    # every inverse converged
    assert hold.run(compiled, params, params.vehicle.min_speed, 0.5, 60 * KMH, 0.5, 30, True) is None
    with pytest.raises(ValueError, match='initial speed'):
        hold.hold_candidate(params, params.vehicle.min_speed, 0.5, 60 * KMH, 0.5, 30.0, None, True)


def test_sx_iterations_and_branches_keep_their_guards():
    """SXOps.iterate: the float loop's result where it converged within the unrolled iterations, and a guard
    of 0 where it had not; a guard from the branch that select does not take counts as met."""
    def halve(x):
        x = x / 2.0
        return x, x < 1e-3
    want = FLOAT.iterate(1.0, halve, 60)                        # 10 halvings
    for unrolled, converged in ((12, 1.0), (9, 0.0)):
        ops = SXOps(unrolled)
        x = ca.SX.sym('x')
        got = ops.iterate(x, halve, 60)
        value, guard = (float(v) for v in ca.Function('f', [x], [got, ops.guards[0]])(1.0))
        assert guard == converged and (value == want if converged else value > want)
    ops = SXOps(9)
    c = ca.SX.sym('c')
    ops.select(c > 0, lambda: ops.iterate(c, halve, 60), lambda: c)     # too few iterations, in the true branch
    guard = ca.Function('g', [c], [ops.guards[0]])
    assert float(guard(1.0)) == 0.0 and float(guard(-1.0)) == 1.0


def test_a_horizon_summed_from_phases_is_not_a_step_longer(params):
    """The NLP plan's horizon is the sum of its phases' durations: 100 s give 100.00000000000001 s in one plan,
    99.99999999999969 in another (issue 27, fixed mode at 40 km/h on rolling_1). The hold candidate it is
    compared with spans as many whole steps as the horizon (rounded up only by more than a rounding): a step
    longer, it covered 11 m more of the road than the plan."""
    for horizon in (100.0, 100.00000000000001, 100.00000000000193, 99.99999999999969):
        candidate = hold.hold_candidate(params, 40 * KMH, 0.5, 40 * KMH, 0.5, horizon, None, True)
        assert candidate.engine_power_w.size == 100, horizon
    longer = hold.hold_candidate(params, 40 * KMH, 0.5, 40 * KMH, 0.5, 92.88380492536861, None, True)
    assert longer.engine_power_w.size == 93                  # at least the horizon
