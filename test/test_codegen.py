"""Compiled copies of CasADi functions (hev_cruise_planner.solvers.codegen): the same numbers as CasADi's virtual
machine, a disk cache, and nothing at all when compiling is off. Real gcc and CasADi."""

import shutil
import subprocess
import sys
import threading
import time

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


# --- the compiler's bounds: a compile never outlives its bounds, its caller or its process -----------------------

_FAKE_COMPILER = '''
import subprocess, sys, time
child = subprocess.Popen([sys.executable, '-c', {child!r}])
with open({pid_file!r}, 'w') as fh:
    fh.write(str(child.pid))
sys.exit(1 if child.wait() else 0)      # as gcc fails when cc1 does
'''


def _fake_compiler(tmp_path, child_code):
    """A stand-in for gcc that, like gcc with cc1, does its work in a child process whose pid it writes down."""
    pid_file = tmp_path / 'child.pid'
    script = tmp_path / 'fake_cc.py'
    script.write_text(_FAKE_COMPILER.format(child=child_code, pid_file=str(pid_file)))
    return script, pid_file


def _child_pid(pid_file, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pid_file.exists() and pid_file.read_text():
            return int(pid_file.read_text())
        time.sleep(0.05)
    raise AssertionError('the fake compiler did not start its child')


def _gone(pid, timeout_s=10.0):
    """True once ``pid`` has ended (no process, or a zombie nobody has reaped yet)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with open(f'/proc/{pid}/stat') as fh:
                state = fh.read().rsplit(')', 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state in ('Z', 'X'):
            return True
        time.sleep(0.05)
    return False


def test_a_compile_past_its_time_is_killed_with_its_children(tmp_path, monkeypatch):
    monkeypatch.setattr(codegen, 'COMPILE_TIMEOUT_S', 2.0)
    script, pid_file = _fake_compiler(tmp_path, 'import time; time.sleep(120)')
    started = time.monotonic()
    assert codegen.run_compiler([sys.executable, str(script)]) is None
    assert time.monotonic() - started < 60.0
    assert _gone(_child_pid(pid_file)), "the compiler's child outlived the timeout"


def test_the_cpu_limit_reaches_the_compilers_children(tmp_path, monkeypatch):
    """The child of the compiler spins; the inherited CPU-time limit ends it long before the wall-time kill."""
    monkeypatch.setattr(codegen, 'COMPILE_CPU_S', 1)
    monkeypatch.setattr(codegen, 'COMPILE_TIMEOUT_S', 300.0)
    script, pid_file = _fake_compiler(tmp_path, 'while True: pass')
    monkeypatch.setattr(codegen, 'COMPILER', (sys.executable, str(script)))
    started = time.monotonic()
    status = codegen.run_compiler(codegen.compile_command(str(tmp_path / 'x.c'), str(tmp_path / 'x.so')))
    assert status is not None and status != 0
    assert time.monotonic() - started < 250.0
    assert _gone(_child_pid(pid_file))


def test_a_process_that_exits_takes_its_compilers_along(tmp_path):
    script, pid_file = _fake_compiler(tmp_path, 'import time; time.sleep(120)')
    program = (
        'import sys, threading, time\n'
        'from hev_cruise_planner.solvers import codegen\n'
        f'command = [sys.executable, {str(script)!r}]\n'
        'threading.Thread(target=codegen.run_compiler, args=(command,), daemon=True).start()\n'
        f'while not __import__("os").path.exists({str(pid_file)!r}): time.sleep(0.05)\n'
        'time.sleep(0.2)\n')
    subprocess.run([sys.executable, '-c', program], check=True, timeout=120)
    assert _gone(_child_pid(pid_file)), "the compiler's child outlived the process that started it"


def test_a_source_over_the_bound_is_not_compiled(tmp_path, monkeypatch):
    monkeypatch.setenv('HEV_CRUISE_PLANNER_CACHE', str(tmp_path))
    monkeypatch.setattr(codegen, 'MAX_SOURCE_BYTES', 100)
    assert codegen.compiled(_function('cg_too_large')) is None
    assert not any(t.name == 'codegen-cg_too_large' for t in threading.enumerate())
    assert list(tmp_path.iterdir()) == []
