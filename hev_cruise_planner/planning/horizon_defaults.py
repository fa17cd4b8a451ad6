"""The receding-horizon planner's defaults, each with the reason for its value (docs/closed_loop.md).

:class:`~.receding.HorizonPlanner` takes them as its defaults; the start penalty and the minimum engine-on/off
times are the reference orbit's (:mod:`.reference`).
"""

from ..kinds import Mode

CLOSED_LOOP_HORIZON_S = 60.0         # nominal plan length: the number of cycles is horizon / period
# the nominal horizons HorizonPlanner accepts, s: at least a short cycle, at most ten minutes of road ahead
CLOSED_LOOP_HORIZON_RANGE_S = (5.0, 600.0)
# a plan's horizon may be this share of the nominal one: free mode's is free (the cost's reference rate sets
# it), fixed mode's is held at the nominal length, since a two-level cycle's fuel per second does not depend on
# its period and a free horizon would only be stretched to its bound (postponing the glide, the SOC drifting)
HORIZON_FRACTION_RANGE = {Mode.FREE: (0.5, 2.0), Mode.FIXED: (1.0, 1.0)}
# the longest plan, as a share of the nominal horizon (free mode's): how far ahead a plan may reach
LONGEST_PLAN_FRACTION = max(hi for _, hi in HORIZON_FRACTION_RANGE.values())
DEFAULT_NODES = 8                    # LGL points per phase
DEFAULT_PREVIEW_STEP_M = 40.0        # grade samples of the NLP's preview
DEFAULT_MAX_WALL_TIME_S = 0.8        # per plan (all attempts), s: the budget of a host that plans in real time
# The budget of a simulated plan (HorizonPlanner(max_plan_iterations=...): the closed-loop study, the command line's
# closed-loop and closed-loop-study, bench_closed_loop): IPOPT iterations and Newton steps over all attempts of a
# plan, so that a simulated drive depends on nothing but its arguments (in wall time, the hill drives' fuel
# depended on the machine's load). Calibrated once to what DEFAULT_MAX_WALL_TIME_S allows a re-plan on a quiet
# machine: a 600 s free-mode drive on the 3 % hills at 60 km/h, re-planned every second without a binding
# budget, spent 2.30 ms of CPU time per iteration in its re-plans of 50 iterations or more (median of 31; the
# forward simulations, the hold candidate and the setpoints included), of which IPOPT's calls 2.03 ms, on the
# shared 2-core machine (load 12-25); on it quiet the plain IPOPT solves of the same NLP took 1.7-1.8 ms an
# iteration (docs/performance.md), so about 2.0 ms in all: 0.8 s is 400 iterations. Fixed mode's hill NLPs
# cost about 20 % more an iteration: there 400 iterations are about 1 s of a quiet machine.
DEFAULT_PLAN_ITERATIONS = 400
# HorizonPlanner(grade_rounding_steps=r): the NLP's grade joins its samples with the corners rounded over
# r steps (road.preview_grade, a softplus per corner; 0: piecewise linear). The kinks of the linear form make
# IPOPT cycle where collocation points cross them. r = 0.5 step: the curvature of the rounded corner peaks at
# 1 / (4 r) = 0.5 per step, as the square-root rounding over 1 step that was chosen for convergence before
# (60 cold re-plans of a 300 s drive on the 3 % hills at 60 km/h: starts stopped at 300 iterations 5 -> 0,
# iterations p90 184 -> 108), and the softplus keeps the road within 0.0035 points of the true one at the
# vehicle (0.024 anywhere). Free mode rounds: in the 600 s drives on the 3 % hills at 40, 60 and 80 km/h (400
# iterations a plan) the re-plans out of budget fall from 29-60 to 1-9, the saving moving by -0.3 to +1.0
# points (docs/closed_loop.md). Fixed mode keeps the linear grade: on the 20 generated roads at 40 km/h the
# rounding saves a little more (median +0.0051 -> +0.0078 l/100 km, 9 roads cheaper, 3 dearer) but runs 368
# re-plans out of budget against 267.
DEFAULT_GRADE_ROUNDING_STEPS = {Mode.FREE: 0.5, Mode.FIXED: 0.0}
PULSE_MIN_POWER_FRACTION = 0.5      # a pulse runs the engine at >= this x min(sweet spot, CVT cap at 0.7 v_low)
SOC_BAND_MARGIN = 0.25              # fixed mode: the plan's SOC band is the orbit's swing +- this share of it
# fixed mode: a plan's SOC band is also held within this of the SOC the drive sustains (charge-sustaining: a
# drive ends within +-1 point of its start wherever it ends; reference.FIXED_MAX_SOC_SWING)
SOC_SUSTAIN_BAND = 0.01
# ... and the plans' own SOC bounds keep this much inside it: the setpoints' hold (0.1 s) carries a pulse on past
# its planned end, by at most the orbits' fastest charge (1.75e-3 a second, fixed mode at 25 km/h) over one step;
# on the generated road climb_2 at 40 km/h a pulse planned to end at +1 point ended the drive at +1.0049 points
SOC_PLAN_BAND = SOC_SUSTAIN_BAND - 2e-4
SOC_END_STEP = 0.1                   # a plan ends at the SOC reference, at most this far from the measured SOC
SPEED_AT_TARGET_MPS = 0.05           # fixed mode: closer than this to the target needs no speed transient
# The phase the vehicle is in lasts at least this long in every plan (the NLP's first_min_s is at least this): where
# the optimum switches the engine now, a current phase of no length is degenerate (each of its collocation equations
# the same) and stalls IPOPT. On a constant 2 % grade at 60 km/h in free mode with the engine off, a cold plan
# ended at IPOPT's 300 iterations without a point (every re-plan held the target); with 0.1 s it converges in 73
# and pulses (5.73 l/100 km against 5.86 holding). 0.1 s is the setpoints' period of the drive harness and the
# node's default: no setpoint can switch sooner.
CURRENT_PHASE_MIN_S = 0.1
GAP_LIMIT_S = 10.0                   # the gap to the virtual vehicle is clipped to this many seconds at target
# On a grade, a cold start that IPOPT ends without a point (infeasible, or its own iteration limit; not the budget) is
# skipped in the next 1, 2, 4, ... re-plans, at most this many in a row, while no re-plan confirms a point: down a
# long descent the closed-loop problem has no point (the plan cannot end on the orbit's speeds and SOC), and IPOPT
# took 74-300 iterations to say so in every re-plan (on the generated road piecewise_4 at 60 km/h, 10,280 of the
# 14,001 of its first 120 s; 5,505 in all with the wait, the same fuel). A flat road ahead never skips.
# docs/closed_loop.md.
COLD_SKIP_MAX = 8
