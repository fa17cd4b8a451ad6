"""Every tolerance and solver option of the project, each with the reason for its value.

One home for them, so that a tolerance is found, and changed, in one place: IPOPT's options (cold and warm),
Newton's method on the KKT system (:mod:`.kkt_newton`) and on the barrier problem (:mod:`.barrier_newton`),
the forward simulation that checks every solved point and the limits of that check
(:mod:`~hev_cruise_planner.ocp.forward_sim`), and the closed-loop planner's own tolerances
(:mod:`~hev_cruise_planner.planning.receding`). Values only: this module imports nothing.
"""

# --- IPOPT (:mod:`.ipopt`) ----------------------------------------------------------------------------------

# The defaults of a Transcription; every planner passes its own iteration and time limits (and the closed
# loop its tolerance, NLP_TOL): these serve the tests and the benchmarks' plain solves.
IPOPT_MAX_ITER = 500
IPOPT_MAX_WALL_TIME_S = 10.0
# the periodic plans' IPOPT tolerance: their forward simulation then reproduces them to ~1e-11 (paper settings)
IPOPT_TOL = 1e-9
# The deadline is checked every this many IPOPT iterations (~1 ms each), so a start overruns what is left of
# its budget by at most ~10 ms. Each check re-enters Python and needs the GIL: checked at every iteration, a
# node whose executor thread is busy with a flood of input messages made solves 6x slower (1.3x this way).
DEADLINE_CHECK_EVERY = 10
# Stop at an "acceptable" point if progress stalls there: every point is checked by forward simulation
# afterwards, and the objective is then within ~1e-7 of the optimum. Five iterations at that level (IPOPT's
# default: 15) before it stops.
IPOPT_ACCEPTABLE = {
    'ipopt.acceptable_tol': 1e-7,
    'ipopt.acceptable_iter': 5,
    'ipopt.acceptable_compl_inf_tol': 1e-7,
    'ipopt.acceptable_dual_inf_tol': 1e-5,
}
# The constraint violation of an acceptable point: the periodic plans' constraints hold to 1e-9 ...
IPOPT_ACCEPTABLE_CONSTR_VIOL_TOL = 1e-9
# ... the closed loop's to 1e-7: a plan is re-made a second later and every point is forward-simulated, and
# the free horizon can stall IPOPT at ~4e-9
CLOSED_LOOP_ACCEPTABLE_CONSTR_VIOL_TOL = 1e-7
IPOPT_OPTIONS = {
    'ipopt.mu_strategy': 'adaptive',
    'ipopt.bound_relax_factor': 0.0,     # engine-off nodes exactly at P_e = 0, not slightly below
    'ipopt.linear_solver': 'mumps',      # the sparse direct solver that ships with CasADi's IPOPT
}
# IPOPT set up for a warm start from a previous primal-dual point: a monotone barrier from a small mu. From a
# nearby optimum this takes 5-7 iterations, where the adaptive strategy sometimes wanders for 10 or more
# (bench/bench_solve.py, 2 km/h steps); the start is pushed off its bounds by no more than 1e-9, so that the
# previous optimum's active bounds stay where they are.
IPOPT_WARM_OPTIONS = {
    'ipopt.warm_start_init_point': 'yes', 'ipopt.mu_init': 1e-8, 'ipopt.mu_strategy': 'monotone',
    'ipopt.warm_start_bound_push': 1e-9, 'ipopt.warm_start_mult_bound_push': 1e-9,
    'ipopt.warm_start_slack_bound_push': 1e-9,
}

# --- Newton's method on the KKT system (:mod:`.kkt_newton`) -------------------------------------------------

# Convergence: max |residual| of stationarity and the active constraints (scaled units), IPOPT_TOL, so that a
# point found here is as good as IPOPT's; the stationarity rows, as IPOPT's dual infeasibility, over IPOPT's
# s_d = max(1, mean |multiplier| / DUAL_SCALE_MAX) (IPOPT's s_max, 100): where the multipliers are large the
# stationarity rows are sums of large terms (free 95 km/h: mean |multiplier| 1.7e3, the largest 4.7e4, rows of
# terms up to 1.3e5) and their rounding, amplified by the chord steps, sets a floor of 4e-9..4.5e-8 (see
# KKT_STALL_RATIO); IPOPT accepts 1.7e-8 there
KKT_TOL = 1e-9
DUAL_SCALE_MAX = 100.0
FEASIBILITY_TOL = 1e-9      # inactive bounds and constraints must hold to this (scaled units): as KKT_TOL
# At the linearisation point, |multiplier| above this marks a bound or constraint as active. At IPOPT's
# periodic optima (free mode 20-80 km/h, fixed 20-40, cold starts) the active ones' are at least 2.4e-5 and the
# inactive ones' (about mu / slack) at most 1.3e-10: this sits between the two
MULTIPLIER_ACTIVE = 1e-8
MULTIPLIER_SIGN_TOL = 1e-9  # an active multiplier may have the wrong sign by at most this (KKT_TOL)
# The margins (scaled units) the linearisation's least-norm multipliers keep on every sign, the first that some
# representative meets (multipliers.least_norm_shift): IPOPT's active multipliers at the periodic optima are at
# least 2.4e-5 (above), most above 1e-3; the non-unique ones the least norm would set to 0 get the margin instead
SIGN_MARGINS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
# The least-norm shift is taken only where it keeps stationarity to rounding: |J_A^T shift| <= this x |shift|
# (max norms). Measured: 8.7e-15 at free 60 km/h, 2.4e-14 at 95 km/h; 7e-9 and 1.3e-7 at 10 and 12 km/h, where the
# dependent rows are so only to 1e-6-8e-6 and the shift (1.5e3, 657) would break stationarity by 1e-5
NULL_SHIFT_REL_TOL = 1e-12
# An active constraint row whose QR pivot is below this x the largest is dependent (a phase whose battery is
# unused has its SOC fixed by both the defects and the boundary conditions). At the same optima as above the
# independent rows' pivots are at least 7.8e-6 x the largest and the dependent rows' at most 1.6e-12
DEPENDENT_REL_TOL = 1e-9
# Chord steps before giving up: from a nearby optimum the chord method takes 6-13 steps (+-2 km/h), from a
# seed 12-20 (docs/performance.md); a slower contraction would cost more than IPOPT's warm start
KKT_MAX_STEPS = 20
KKT_MAX_GROWTH = 2.0        # give up when a step multiplies the residual by more than this (divergence)
# A chord step that does not halve the residual once it is below KKT_REFACTOR_RESIDUAL has stalled: the
# matrix is factorised once more at that iterate (same active set) and the steps go on with it. Why: the chord
# map of the residual is (K - K0) K0^-1, whose eigenvalues are small (0.036 at free 95 -> 97 km/h on the 95
# km/h matrix) but whose norm is not (the KKT matrix's condition number is about 2.5e10, multipliers up to 5e4):
# it amplifies the residual's rounding (about 5e-11 there) to a floor of 4e-9..4.5e-8, above KKT_TOL, where the
# steps wander. One step on a matrix factorised at that iterate reaches 1.2e-10..2e-10 (the floor of a fresh
# matrix). 1e-6: where Newton's full steps converge in one or two (1e3 x KKT_TOL).
KKT_STALL_RATIO = 0.5
KKT_REFACTOR_RESIDUAL = 1e-6

# --- Newton's method on the barrier problem (:mod:`.barrier_newton`) --------------------------------------

BARRIER_MU = 1e-9           # the barrier parameter held (IPOPT's warm solver starts at 1e-8, ends near 1e-9)
FRACTION_TO_BOUNDARY = 0.99  # slacks and bound multipliers keep at least 1 % of their value (IPOPT's tau_min)
BOUND_PUSH = 1e-9           # a start on a bound is moved this far inside (x max(1, |bound|)), as IPOPT's warm start
BARRIER_MAX_STEPS = 8       # IPOPT's warm start takes 2-4 iterations from these starts; more: a far start
# -delta on the equality rows' diagonal, in turn, until the matrix is nonsingular with the inertia of a
# minimum (IPOPT's regularisation of dependent constraints; it limits a step's accuracy on those rows to about
# delta times the multipliers' change, so none first)
JACOBIAN_REGULARISATIONS = (0.0, 1e-10, 1e-8)
BARRIER_MAX_GROWTH = 1e3    # give up when a step multiplies the optimality error by more than this
# the solve of one parameter set-up at which its two large functions are compiled (:mod:`.codegen`, in the
# background: 5 s each; then 8x faster): a planner that re-plans for a while, not every short-lived one
COMPILE_AFTER_SOLVES = 20

# --- forward simulation (:mod:`~hev_cruise_planner.ocp.forward_sim`) ------------------------------------------

FAST_SIM_STEPS = 12             # Dormand-Prince steps per phase of the fast path of forward_simulate
# The fast path's result is used only if its error estimate is below these (else CVODES): fuel relative,
# SOC absolute, speed relative to the start speed. Measured at 20-95 km/h (both modes): the estimate is
# 1e-12..1e-10 and bounds the difference from CVODES at rtol 1e-11 (1e-14..5e-11); at 10-17 km/h in free
# mode it is larger (below), and the phases that need it are refined. These are for FAST_SIM_RTOL; a looser rtol
# scales them with it.
FAST_SIM_TOL = {'fuel': 1e-9, 'soc': 1e-9, 'speed': 1e-8}
# Where the estimate exceeds them, the phases whose own estimate takes more than their share (the tolerance over
# the number of phases) are integrated again in FAST_SIM_STEPS x 2^k steps (at most this many) before CVODES is
# tried, k from the 4th power of the step by which the estimate falls (DP's 4th-order solution; measured 12 -> 24
# -> 48 steps: 14-16x each). Measured on the free-mode optima at 10-17 km/h (the capped pulse, a 15-degree
# polynomial through a kinked engine power): the estimate at 12 steps is up to 4.4e3 times the tolerance (fuel,
# 17 km/h: 20 s at low power burn 1.9 ml, so the fuel's 1e-9 is 1.9e-12 l), in the capped phase; the phases are
# then refined to 24-192 steps.
FAST_SIM_MAX_STEPS = 384
# forward_simulate's default tolerance (the periodic plans' check): its error, ~1e-11, is far below the
# mismatch it looks for; the fast path serves rtol >= this
FAST_SIM_RTOL = 1e-11

# A converged point is accepted only if forward simulation reproduces it this closely (confirm's defaults, the
# periodic plans' limits). At the paper's settings the mismatch is ~1e-11; a point that exploits
# discretisation error misses by 1e-3 or more: these sit between the two, far from both.
VERIFY_FUEL_REL_TOL = 1e-5
VERIFY_SPEED_REL_TOL = 1e-4           # terminal speed error relative to the target speed
VERIFY_SOC_TOL = 1e-5

# --- the closed-loop planner (:mod:`~hev_cruise_planner.planning.receding`) ----------------------------------

NLP_TOL = 1e-7                       # IPOPT tolerance (each plan is re-made a second later; confirm checks it)
# Tolerance of a plan's forward simulation (confirm's rtol; the periodic plans' is FAST_SIM_RTOL). Measured
# over 991 closed-loop plans (757 flat, 234 on the 3 % hills; both modes) against rtol 1e-13: at 1e-9 it errs
# by at most 1.3e-7 in fuel (relative), 3.1e-7 in SOC and 1.2e-7 in speed (relative), 77 times below the
# tightest tolerance it checks (fuel, 1e-5). On the hills CVODES then takes 6-9 ms instead of 12-14; on a
# flat road the fixed-step integration (its bound scaled with rtol) serves 87 % of the plans instead of 44 %:
# median 0.11 ms against 2.9 ms
PLAN_SIM_RTOL = 1e-9
# SOC tolerance of a plan's forward simulation (confirm; fuel and speed keep theirs): on hills the motor
# regenerates and drives by turns, and between LGL points an interpolated P_m near zero crosses its sign,
# which moves the simulated SOC by up to a few 1e-4 over a plan; a plan is followed for one re-plan period and
# the SOC it leaves is measured, so 1e-3 (0.1 point) is what matters here
PLAN_SOC_TOL = 1e-3
# Speed tolerance of a plan's forward simulation on a grade, relative to the target (flat: VERIFY_SPEED_REL_TOL,
# 1e-4): a grade that changes within a phase (a kink of the piecewise-linear preview, the crest of a hill) is
# not a polynomial, and the LGL solution then misses the simulated speed at the end of a long plan by up to a
# few 1e-3 of the target; the first seconds, the part that is driven, are much closer
PLAN_GRADE_SPEED_REL_TOL = 5e-3

# IPOPT's own default max_wall_time, i.e. no limit: a planner budgeted in iterations gives IPOPT no wall-time limit
IPOPT_NO_WALL_TIME_S = 1e20
