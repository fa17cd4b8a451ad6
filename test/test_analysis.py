"""The study of paper Sections IV-VI (hev_cruise_planner.analysis), checked with the real solver.

Every tolerance below says why it is what it is. The numbers compared are our own model's (mechanism
against full optimisation, rule limits against the strategies they tend to), never held-out paper values.
"""

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from hev_cruise_planner.analysis import (
    RULE_HORIZON_S,
    Task,
    bisect_break_even,
    bracket,
    eta_soc,
    mechanism,
    optimal_pulse_power,
    planner_for,
    round_trip,
    rule_b_spec,
    run_tasks,
    soc_png_break_even_eq31_kmh,
    soc_png_break_even_eq32_kmh,
    solve_rule_a,
    solve_rule_b,
    solve_rule_over_caps,
    solve_soc_png_fixed_power,
    solve_spec,
    speed_png_break_even_kmh,
    sweep,
)
from hev_cruise_planner.analysis.rules import peak_capped_accel_mps2
from hev_cruise_planner.vehicle import model, pulse_cycles

# The vehicle, the planners and memoised plans are conftest's session fixtures: params, free_planner,
# fixed_planner, solved.


def _saving(planner, kmh):
    return planner.solve(kmh / 3.6).fuel_saving_percent


# --- break-even helpers (pure functions) --------------------------------------------------------------

def test_bracket_and_bisection_find_a_known_zero():
    # saving(v) = max(0, 100 - v)^2 / 100 reaches 1e-3 % at v = 100 - sqrt(0.1)
    def f(v):
        return max(0.0, 100.0 - v) ** 2 / 100.0
    grid = np.arange(60.0, 121.0, 10.0)
    br = bracket(grid, [f(v) for v in grid])
    assert br == (90.0, 100.0)
    out = bisect_break_even(f, *br, xtol_kmh=1e-4)
    assert out['speed_kmh'] == pytest.approx(100.0 - math.sqrt(0.1), abs=1e-4)
    assert bracket(grid, [5.0] * len(grid)) is None           # no crossing on the grid
    assert bracket([10, 20], [1.0, float('nan')]) == (10, 20)  # a failed case counts as no saving


# --- mechanism (Section V) ----------------------------------------------------------------------------

def test_eq32_with_operating_point_losses_is_the_two_level_cycle(params):
    # eq. (32) with beta_1 evaluated at the operating points is algebraically the charge-balanced
    # two-level cycle: equal to rounding error (1e-12 relative).
    for kmh, pulse in ((20, 12650.0), (20, 18513.0), (40, 13000.0), (45, 16000.0)):
        v = kmh / 3.6
        fuel, _ = pulse_cycles.two_level_soc_cycle(params, v, pulse)
        eff_cycle = mechanism.demand_power_w(params, v) / (fuel * v / 1e5 * params.fuel.energy_per_litre)
        assert eta_soc(params, v, pulse) == pytest.approx(eff_cycle, rel=1e-12)
    ideal = params.ideal_conversion()
    assert round_trip(ideal, 20 / 3.6, 18513.0)['beta1'] == pytest.approx(1.0, abs=1e-12)
    # with ideal conversion, eq. (32) is maximised at the sweet spot (Section V, Q4); 50 W = search tolerance
    sweet_w = model.best_efficiency_point(params)[0]
    assert optimal_pulse_power(ideal, 40 / 3.6)[0] == pytest.approx(sweet_w, abs=50.0)


def test_bounded_minimum_agrees_with_scipy_and_finds_the_best_two_level_cycle(params):
    # pulse_cycles.minimize_bounded is Brent's bounded method, written out for the hot path: the same minima as
    # SciPy's on smooth, kinked and boundary cases (within the tolerance asked), and the best two-level cycle
    # is no dearer than a 20,001-point scan of the pulse power at any of these speeds
    from scipy.optimize import minimize_scalar
    cases = [(lambda x: (x - 1.3) ** 2, 0.0, 4.0), (lambda x: abs(x - 0.7) + 0.1 * x, -2.0, 3.0),
             (lambda x: math.exp(x), -1.0, 2.0), (lambda x: -x * math.exp(-x), 0.0, 6.0)]
    for f, lo, hi in cases:
        x, fx = pulse_cycles.minimize_bounded(f, lo, hi, xatol=1e-6)
        ref = minimize_scalar(f, bounds=(lo, hi), method='bounded', options={'xatol': 1e-6})
        assert x == pytest.approx(ref.x, abs=2e-6) and fx == f(x)
        assert lo <= x <= hi
    for kmh in (15, 25, 35, 45):
        v = kmh / 3.6
        power, fuel, _ = pulse_cycles.best_two_level_soc_cycle(params, v)
        cs_power = model.constant_speed_fuel(params, v)[0]
        grid = np.linspace(cs_power * pulse_cycles.PULSE_MARGIN, pulse_cycles.soc_cycle_pulse_limit_w(params, v), 20001)
        scan = min(pulse_cycles.two_level_soc_cycle(params, v, x)[0] for x in grid)
        assert fuel <= scan * (1 + 1e-12), (kmh, fuel, scan)


def test_speed_png_break_even_is_where_cs_power_equals_sweet_spot(params, free_planner):
    # The mechanism (line G-S meets E_CS at P_d = P_S) predicts the break-even; the optimum keeps a tiny
    # saving just below it and reaches the 1e-3 % threshold a few tenths of a km/h earlier (the saving
    # vanishes quadratically). Tolerance 1 km/h (the issue's), bisection to 0.05 km/h.
    predicted = speed_png_break_even_kmh(params)
    assert _saving(free_planner, 100.0) > 1e-3 and _saving(free_planner, 106.0) <= 1e-3
    found = bisect_break_even(lambda v: _saving(free_planner, v), 100.0, 106.0, xtol_kmh=0.05)['speed_kmh']
    assert abs(found - predicted) < 1.0, (found, predicted)


def test_soc_png_break_even_matches_the_eq31_line_crossing(params, fixed_planner):
    # The full optimisation's SOC-PnG break-even against the crossing of the E-S line with E_CS.
    # With the engine at its eq. (32)-(33) optimal power (the line from E through the actual pulse point):
    # within 2 km/h (the tolerance; the two-level cycle and the LGL optimum coincide to ~0.1 km/h).
    # With the line drawn to the sweet spot S itself (eq. 31 as printed) the crossing T is lower, because
    # optimising the pulse power (Q4) can only widen the saving region; the SOC-PnG variant pinned at P_S
    # has exactly that break-even (within 2 km/h, same reason as above).
    found = bisect_break_even(lambda v: _saving(fixed_planner, v), 44.0, 50.0, xtol_kmh=0.05)['speed_kmh']
    eq32 = soc_png_break_even_eq32_kmh(params)
    t_point = soc_png_break_even_eq31_kmh(params)
    assert abs(found - eq32) < 2.0, (found, eq32)
    assert t_point <= eq32 + 1e-6
    ps = model.best_efficiency_point(params)[0]
    pinned = bisect_break_even(
        lambda v: solve_soc_png_fixed_power(params, v / 3.6, ps, keep_phases=False).fuel_saving_percent,
        40.0, 50.0, xtol_kmh=0.05)['speed_kmh']
    assert abs(pinned - t_point) < 2.0, (pinned, t_point)


def test_ideal_soc_png_is_within_2_percent_of_speed_png(params, solved):
    # Section IV-C: with a 100 % efficient battery and motor, SOC-PnG buffers energy as losslessly as the
    # vehicle body. What remains is the extra drag of the speed swing (against Speed-PnG) and the LGL
    # fit: 2 % of the fuel covers both (observed: 0.4 % at 20 km/h, 0.3 % at 60 km/h).
    ideal = planner_for(params.ideal_conversion(), 'fixed')
    for kmh in (20.0, 60.0):
        j_speed = solved('free', kmh).fuel_l_per_100km
        plan = ideal.solve(kmh / 3.6)
        assert plan.strategy == 'soc_png'
        assert abs(plan.fuel_l_per_100km / j_speed - 1.0) < 0.02, (kmh, plan.fuel_l_per_100km, j_speed)


# --- compromise rules (Section VI) --------------------------------------------------------------------

@pytest.fixture(scope='module')
def rule_cases(params):
    v = 20 / 3.6
    return {(rule, a): f(params, v, a) for rule, f in (('A', solve_rule_a), ('B', solve_rule_b))
            for a in (0.002, 0.02, 3.0)}


def test_rules_are_verified_by_forward_simulation(rule_cases):
    # solve_spec accepts a point only if forward simulation reproduces it (planner tolerances); check
    # the reported mismatch and the cap itself (1e-6 m/s^2: IPOPT's constraint tolerance, scaled).
    for (rule, a), res in rule_cases.items():
        assert res.success, (rule, a, res.status)
        assert abs(res.forward_sim['terminal_soc_error']) <= 1e-5
        assert res.peak_pulse_accel_mps2 <= a + 1e-6
        if rule == 'B':
            assert res.soc_swing_percent < 1e-6          # battery unused


def test_rule_a_spans_speed_png_to_soc_png(params, solved, rule_cases):
    speed_png = solved('free', 20).fuel_saving_percent
    # Highest cap (3 m/s^2, above Speed-PnG's own peak of ~2.6 m/s^2): Rule A is Speed-PnG. It pins the
    # engine at exactly P_S where the optimum may vary the power slightly: 0.05 percentage points.
    assert rule_cases['A', 3.0].fuel_saving_percent == pytest.approx(speed_png, abs=0.05)
    # Lowest cap: the speed can hardly swing, so the surplus goes through the battery and Rule A tends to
    # SOC-PnG with the engine at the sweet spot. At 0.002 m/s^2 a 0.4 % speed swing is left, worth ~0.2
    # points: tolerance 0.5 points, and the gap must shrink as the cap falls.
    sweet_w = model.best_efficiency_point(params)[0]
    soc_sweet = solve_soc_png_fixed_power(params, 20 / 3.6, sweet_w).fuel_saving_percent
    gap_low = rule_cases['A', 0.002].fuel_saving_percent - soc_sweet
    gap_mid = rule_cases['A', 0.02].fuel_saving_percent - soc_sweet
    assert abs(gap_low) < 0.5, (rule_cases['A', 0.002].fuel_saving_percent, soc_sweet)
    assert abs(gap_low) < abs(gap_mid)
    assert rule_cases['A', 0.002].soc_swing_percent > 0.1    # the battery does swing


def test_rule_b_spans_speed_png_to_cs(params, solved, rule_cases):
    speed_png = solved('free', 20).fuel_saving_percent
    # Highest cap: Rule B is Speed-PnG (same problem once the cap is inactive): 0.05 points.
    assert rule_cases['B', 3.0].fuel_saving_percent == pytest.approx(speed_png, abs=0.05)
    # Lowest cap: the swing shrinks to nothing and Rule B tends to CS (saving 0). At 0.002 m/s^2 the
    # saving left is ~0.6 %: tolerance 1 point, and it must fall with the cap.
    low, mid = rule_cases['B', 0.002].fuel_saving_percent, rule_cases['B', 0.02].fuel_saving_percent
    assert 0.0 <= low < 1.0
    assert low < mid
    assert rule_cases['B', 0.002].pulse_engine_power_kw < 1.1 * model.constant_speed_fuel(
        params, 20 / 3.6)[0] / 1e3                      # engine just above the CS power


def test_rule_a_above_speed_png_break_even_has_no_solution(params):
    res = solve_rule_a(params, 120 / 3.6, 0.5)
    assert not res.success and 'sweet-spot' in res.status
    assert math.isnan(res.fuel_saving_percent)


@pytest.mark.parametrize('rule, per_point, kmh, caps', [
    ('rule_b', solve_rule_b, 40, (3.0, 0.3, 2.0)),
    ('rule_a', solve_rule_a, 60, (3.0, 0.2, 0.5, 0.3)),
])
def test_continuation_over_caps_is_verified_monotone_and_never_dearer(params, rule, per_point, kmh, caps):
    # Fig. 10's way of solving a rule: continuation along the caps (given out of order on purpose).
    v = kmh / 3.6
    chain = solve_rule_over_caps(params, rule, v, caps)
    assert [r.settings['max_accel_mps2'] for r in chain] == list(caps)
    fuel = {}
    for a, res in zip(caps, chain):
        assert res.success, (a, res.status)
        assert abs(res.forward_sim['terminal_soc_error']) <= 1e-5          # verified like every point
        assert res.peak_pulse_accel_mps2 <= a + 1e-6
        alone = per_point(params, v, a)
        # never dearer than the rule's own starts at that cap (those run below the sweet spot's full
        # acceleration; above it, within IPOPT's tolerance of 1e-9 on the scaled cost: 1e-7 relative)
        assert res.fuel_l_per_100km <= alone.fuel_l_per_100km * (1 + 1e-7), (a, res.start, alone.start)
        fuel[a] = res.fuel_l_per_100km
    # a larger cap only relaxes a bound: the fuel cannot rise with it (1e-8 relative: solver tolerance)
    ordered = [fuel[a] for a in sorted(caps)]
    assert all(hi <= lo * (1 + 1e-8) for lo, hi in zip(ordered, ordered[1:])), ordered


def test_continuation_takes_the_neighbours_point_where_the_cap_is_inactive(params):
    # Rule B at 40 km/h: the pulse stays below 2 m/s^2 (the whole sweet-spot power gives 0.83 m/s^2 there), so
    # the point of the cap 2 is a KKT point of the cap 3 as well and is taken without a solve; IPOPT started
    # there at the cap 3 returns the same cost (1e-8 relative; measured 1.5e-9: IPOPT moves off the point into the
    # interior of its bounds and back, to its tolerance)
    v = 40 / 3.6
    low, high = solve_rule_over_caps(params, 'rule_b', v, (2.0, 3.0))
    assert high.start.endswith('(cap inactive)'), high.start
    assert high.fuel_l_per_100km == low.fuel_l_per_100km
    assert high.settings['max_accel_mps2'] == 3.0 and high.success
    assert peak_capped_accel_mps2(params, rule_b_spec(3.0, RULE_HORIZON_S), high.phases) < 0.9 * 2.0
    spec = rule_b_spec(3.0, RULE_HORIZON_S)
    again = solve_spec(params, spec, 'rule_b', v, 0.5, [('from the cap 2', low.phases)])
    assert again.success
    assert again.fuel_l_per_100km == pytest.approx(high.fuel_l_per_100km, rel=1e-8)


def test_continuation_over_caps_refuses_an_unknown_rule(params):
    with pytest.raises(ValueError, match='rule must be'):
        solve_rule_over_caps(params, 'rule_c', 20.0, (0.5,))


# --- sweeps and executors -----------------------------------------------------------------------------

def test_sweep_on_any_executor_matches_serial(params):
    speeds = [20.0, 60.0]
    serial = sweep(params, 'fixed', speeds, workers=1, progress=False)
    with ThreadPoolExecutor(max_workers=2) as ex:
        threaded = sweep(params, 'fixed', speeds, executor=ex, progress=False)
    for a, b in zip(serial, threaded):
        assert a['v_kmh'] == b['v_kmh']
        assert a['fuel_l_per_100km'] == pytest.approx(b['fuel_l_per_100km'], rel=1e-9)
    assert serial[0]['strategy'] == 'soc_png' and serial[1]['strategy'] == 'cs'
    # a request outside the planner's range is reported, not raised
    bad = run_tasks([Task('plan', params, 200.0, mode='free')], workers=1, progress=False)[0]
    assert bad['success'] is False and 'InvalidRequest' in bad['status']


# --- structure ------------------------------------------------------------------------------------------

def _package_imports():
    """{module: modules of the package it imports}, from every import statement (also inside functions),
    except those under ``if TYPE_CHECKING:``, which never run (annotations only)."""
    import ast
    import pathlib
    root = pathlib.Path(__file__).resolve().parent.parent / 'hev_cruise_planner'
    files = {}
    for path in root.rglob('*.py'):
        parts = path.relative_to(root.parent).with_suffix('').parts
        files['.'.join(parts[:-1] if parts[-1] == '__init__' else parts)] = path
    graph = {}
    for name, path in files.items():
        package = name if path.name == '__init__.py' else name.rpartition('.')[0]
        targets = set()
        tree = ast.parse(path.read_text(encoding='utf-8'))
        annotations_only = {id(n) for block in ast.walk(tree)
                            if isinstance(block, ast.If) and isinstance(block.test, ast.Name)
                            and block.test.id == 'TYPE_CHECKING' for n in ast.walk(block)}
        for node in ast.walk(tree):
            if id(node) in annotations_only:
                continue
            if isinstance(node, ast.ImportFrom):
                base = package.split('.')[:len(package.split('.')) - node.level + 1] if node.level else []
                module = '.'.join(base + ([node.module] if node.module else []))
                for alias in node.names:
                    sub = f'{module}.{alias.name}'
                    targets.add(sub if sub in files else module)
            elif isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
        graph[name] = {t for t in targets if t in files and t != name}
    return graph


def test_import_graph_has_no_cycle():
    graph = _package_imports()
    assert 'hev_cruise_planner.analysis.sweeps' in graph['hev_cruise_planner.study.compute']   # the graph is read
    state, path = {}, []

    def visit(module):
        state[module] = 'open'
        path.append(module)
        for target in sorted(graph[module]):
            assert state.get(target) != 'open', 'import cycle: ' + ' -> '.join(path[path.index(target):] + [target])
            if target not in state:
                visit(target)
        path.pop()
        state[module] = 'done'
    for module in sorted(graph):
        if module not in state:
            visit(module)
