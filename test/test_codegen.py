"""Compiled copies of CasADi functions (hev_cruise_planner.solvers.codegen): the same numbers as CasADi's virtual
machine, a disk cache, and nothing at all when compiling is off. Real gcc and CasADi."""

import shutil
import threading

import casadi as ca
import numpy as np
import pytest

from hev_cruise_planner.solvers import codegen
from hev_cruise_planner.solvers.kkt_newton import KKTNewton

pytestmark = pytest.mark.skipif(shutil.which('gcc') is None, reason='no C compiler')


def _function(name='cg_test'):
    x = ca.SX.sym('x', 3)
    p = ca.SX.sym('p')
    return ca.Function(name, [x, p], [ca.sin(x) * p + x ** 3, ca.sumsqr(x) / (1 + p)])


def _compile(function, timeout_s=180.0):
    done = threading.Event()
    got = []

    def ready(compiled):
        got.append(compiled)
        done.set()
    assert codegen.compiled(function, on_ready=ready) is None        # nothing cached yet: compiled later
    assert done.wait(timeout_s), 'the background compile did not finish'
    return got[0]


def test_compiled_copy_is_exact_and_cached(tmp_path, monkeypatch):
    monkeypatch.setenv('HEV_CRUISE_PLANNER_CACHE', str(tmp_path))
    f = _function()
    compiled = _compile(f)
    x, p = np.array([0.3, -1.2, 2.0]), 0.7
    for a, b in zip(f(x, p), compiled(x, p)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(list(tmp_path.glob('*.so'))) == 1
    again = codegen.compiled(f)                     # from the disk cache, at once
    assert again is not None
    np.testing.assert_array_equal(np.asarray(again(x, p)[0]), np.asarray(f(x, p)[0]))


def test_compiling_off(tmp_path, monkeypatch):
    monkeypatch.setenv('HEV_CRUISE_PLANNER_CACHE', str(tmp_path))
    monkeypatch.setenv('HEV_CRUISE_PLANNER_CODEGEN', '0')
    assert codegen.compiled(_function('cg_off')) is None
    assert list(tmp_path.iterdir()) == []


def test_newton_takes_the_compiled_residual(params, tmp_path, monkeypatch):
    """A solve after the compile has finished uses the compiled residual, and finds the same point."""
    monkeypatch.setenv('HEV_CRUISE_PLANNER_CACHE', str(tmp_path))
    from hev_cruise_planner.planning.periodic import CruisePlanner
    planner = CruisePlanner(params, mode='free', seed_speeds_kmh=())
    planner.solve(60 / 3.6, 0.5)
    tr = planner._transcription(planner._last.spec)
    sol = planner._last.solution
    vm = KKTNewton.__new__(KKTNewton)      # a second instance of the same NLP, on the virtual machine
    monkeypatch.setenv('HEV_CRUISE_PLANNER_CODEGEN', '0')
    nlp = tr.nlp
    vm.__init__(nlp.problem, nlp.lbx, nlp.ubx, nlp.lbg, nlp.ubg)
    monkeypatch.setenv('HEV_CRUISE_PLANNER_CODEGEN', '1')
    lin = vm.linearize(sol.x, sol.lam_x, sol.lam_g, sol.parameters)
    p = tr.parameter_vector(62 / 3.6, 0.5)
    reference = vm.solve(lin, sol.x, p)
    compiled_newton = KKTNewton(nlp.problem, nlp.lbx, nlp.ubx, nlp.lbg, nlp.ubg)
    for _ in range(360):                   # the compile runs in the background
        if compiled_newton._pending is not None:
            break
        threading.Event().wait(0.5)
    assert compiled_newton._pending is not None
    result = compiled_newton.solve(lin, sol.x, p)
    assert compiled_newton.residual_function.class_name() == 'External'
    assert vm.residual_function.class_name() != 'External'
    assert result is not None and reference is not None
    assert result.f == pytest.approx(reference.f, rel=1e-13)
    np.testing.assert_allclose(result.x, reference.x, rtol=0, atol=1e-12)


def test_cache_keeps_at_most_max_entries(tmp_path, monkeypatch):
    monkeypatch.setenv('HEV_CRUISE_PLANNER_CACHE', str(tmp_path))
    monkeypatch.setattr(codegen, 'MAX_ENTRIES', 3)
    for i in range(5):
        (tmp_path / f'old{i}.so').write_bytes(b'')
    _compile(_function('cg_prune'))
    assert len(list(tmp_path.glob('*.so'))) == 3


def test_barrier_newton_takes_its_compiled_functions(tmp_path, monkeypatch):
    """At the COMPILE_AFTER_SOLVES-th solve the barrier Newton's two large functions are compiled in the
    background; a later solve runs them compiled and finds the same point, to the last bit."""
    monkeypatch.setenv('HEV_CRUISE_PLANNER_CACHE', str(tmp_path))
    from hev_cruise_planner.solvers import barrier_newton
    monkeypatch.setattr(barrier_newton, 'COMPILE_AFTER_SOLVES', 1)
    x, p = ca.SX.sym('x', 3), ca.SX.sym('p', 2)
    nlp = {'x': x, 'p': p, 'f': (x[0] - 2) ** 2 + (x[1] - 1) ** 2 + (x[2] + 1) ** 2 + p[1] * ca.sin(x[0]),
           'g': ca.vertcat(x[0] + x[1] + x[2] - p[0], x[0] - x[1])}
    bounds = dict(lbx=[-np.inf, -np.inf, 0.0], ubx=[np.inf] * 3, lbg=[0.0, -0.5], ubg=[0.0, 0.5])
    newton = barrier_newton.BarrierNewton(nlp, **bounds)
    start = (np.array([1.7, 1.2, 0.1]), np.zeros(3), np.zeros(2), [3.1, 0.3])
    first = newton.solve(*start, tol=1e-8)                 # the virtual machine's; asks for the compiled copies
    ev = newton._full
    for _ in range(360):                                   # the compiles run in the background
        if len(ev._pending) == 2:
            break
        threading.Event().wait(0.5)
    assert len(ev._pending) == 2
    assert ev.measure_function.class_name() != 'External'
    second = newton.solve(*start, tol=1e-8)
    assert ev.measure_function.class_name() == 'External' and ev.step_function.class_name() == 'External'
    assert first is not None and second is not None and second.steps == first.steps
    np.testing.assert_array_equal(second.x, first.x)
    np.testing.assert_array_equal(second.lam_g, first.lam_g)
    np.testing.assert_array_equal(second.lam_x, first.lam_x)
