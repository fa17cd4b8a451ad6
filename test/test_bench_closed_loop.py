"""The closed-loop benchmark's yardstick (bench/bench_closed_loop.py --plain-every): real drives, real IPOPT."""

import os
import sys

import casadi as ca
import numpy as np
import pytest

from hev_cruise_planner.ocp.transcription import Transcription
from hev_cruise_planner.solvers.options import CLOSED_LOOP_ACCEPTABLE_CONSTR_VIOL_TOL, NLP_TOL
from hev_cruise_planner.study.closed_loop import ClosedLoopCase, drive_case

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'bench'))
import bench_closed_loop  # noqa: E402


def test_plain_yardstick_solves_the_recorded_nlps_after_the_drive_and_leaves_the_drive_alone(monkeypatch):
    """Every 3rd re-plan of a 12 s drive is recorded; its NLP is solved by plain IPOPT only when the report is
    made (after the drive, so that the drive does not time those solves as re-plans), from the planner's cold
    start; the report counts the solves that converged and compares only those; the drive itself is the one
    without the yardstick."""
    solves = []
    real = bench_closed_loop.PLAIN_SOLVE

    def counted(tr, *args, **kwargs):
        sol = real(tr, *args, **kwargs)
        solves.append(sol)
        return sol

    monkeypatch.setattr(bench_closed_loop, 'PLAIN_SOLVE', counted)
    case = ClosedLoopCase('free', 60.0, 12.0, replan_period_s=1.0)
    with bench_closed_loop.PlainYardstick(3) as yardstick:
        with_yardstick = drive_case(case)
    assert len(with_yardstick.controller.plans) == 12
    assert len(yardstick.recorded) == 4 and not solves
    text = yardstick.report()
    # plain IPOPT from the cold start is the yardstick, not the planner: nothing promises it converges (under
    # OPENBLAS_CORETYPE=SkylakeX the third of these four ends in Restoration_Failed after 63 iterations, under
    # Haswell and Zen it converges in 69). The report must say how many did, and compare only those.
    converged = sum(bool(sol.success) for sol in solves)
    assert len(solves) == 4 and converged >= 1
    assert f'4 solves ({converged} converged)' in text and 're-plan / plain (where it converged): median' in text
    # each plain solve is of the re-plan's own NLP (its structure, its measured speed): the re-plan's point is
    # feasible in it to the closed loop's constraint tolerance, 1e-7 (a wrong pairing would break its initial
    # speed by the re-plans' speed differences, below: > 1e-4 m/s, > 1e-5 scaled). The plain solve, from the
    # planner's cold start only, may end in another local optimum (with some of OpenBLAS's kernels one of these
    # four does, 0.4 % dearer in fuel): never in a better one than the re-plan's. Two points that both meet
    # IPOPT's tol = NLP_TOL (scaled KKT error) on one local optimum have objectives within a few tol (measured
    # here: 2e-8 to 4e-8): 10 tol.
    plans, transcriptions = with_yardstick.controller.plans, {}
    for (_, problem), sol, plan in zip(yardstick.recorded, solves, plans[2::3]):
        assert plan.kind == 'pulse_glide' and problem['spec'] == plan.spec
        v0 = plan.plan.phases[0].speed_mps[0]
        assert problem['req'].v0 == pytest.approx(v0, abs=1e-9)
        if plan.spec not in transcriptions:
            transcriptions[plan.spec] = Transcription(plan.params, plan.spec, tol=NLP_TOL)
        tr = transcriptions[plan.spec]
        nlp, req = tr.nlp, problem['req']
        p = tr.parameter_vector(req.target, req.soc_in, problem['parameters'])
        f = ca.Function('f', [nlp.problem['x'], nlp.problem['p']], [nlp.problem['f']])
        g = ca.Function('g', [nlp.problem['x'], nlp.problem['p']], [nlp.problem['g']])
        x_plan = tr.pack(plan.plan.phases, req.target)
        g_plan = np.asarray(g(x_plan, p)).ravel()
        assert max(np.max(nlp.lbg - g_plan), np.max(g_plan - nlp.ubg)) <= CLOSED_LOOP_ACCEPTABLE_CONSTR_VIOL_TOL
        if sol.success:
            assert sol.phases[0].speed_mps[0] == pytest.approx(v0, abs=1e-9)
            assert float(f(x_plan, p)) <= float(f(sol.x, p)) + 10 * NLP_TOL
    # the re-plans' measured speeds differ by more than that tolerance: the pairing above could fail
    speeds = [hp.plan.phases[0].speed_mps[0] for hp in plans]
    assert min(abs(a - b) for a, b in zip(speeds, speeds[1:])) > 1e-4
    without = drive_case(case)
    assert without.report['fuel_l_per_100km'] == with_yardstick.report['fuel_l_per_100km']
    assert [p.corrected_fuel_l for p in without.controller.plans] == [
        p.corrected_fuel_l for p in with_yardstick.controller.plans]
