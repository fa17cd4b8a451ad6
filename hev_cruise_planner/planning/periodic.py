"""The cruise planner: validated requests in, globally optimal verified plans out.

:class:`CruisePlanner` owns one knotted LGL transcription (built once per mode and node count) and answers
``solve(target_speed_mps, soc0)`` with a :class:`Plan`. It guards against the local minima of this
non-convex problem by solving from every mechanism-based start of :mod:`.guesses` and by comparing with the
exact constant-speed baseline, then checks the winner by forward simulation. Pure Python, no ROS.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidRequest, PlanningError
from ..kinds import Mode
from ..ocp import guesses
from ..ocp.forward_sim import confirm, forward_simulate
from ..ocp.lgl import lgl_nodes
from ..ocp.problem import PhaseTrajectory, ProblemSpec, battery_unused, pulse_glide_spec, two_phase_spec
from ..ocp.transcription import NLPSolution, Transcription
from ..solvers.kkt_newton import NEWTON_STATUS
from ..vehicle import model, pulse_cycles
from ..vehicle.loader import load_params
from ..vehicle.params import HEVParams
from .chain import Attempt, Candidate, Share, StartChain, Tally, WallClock, run_chain, run_chains
from .checks import finite_number, integer_in
from .factorisations import RecentFactorisations
from .outcomes import Rejection, RejectionKind
from .plan import Plan

PERIODIC_HORIZON_S = {Mode.FREE: 20.0, Mode.FIXED: 100.0}   # default plan length, paper Sections IV-A, IV-B
# Sensible problem sizes, enforced here and declared as the node's parameter ranges. Below 5 s a cycle is shorter
# than any engine start or pulse; above an hour two phases cannot resolve a cruise and IPOPT's iterations grow.
HORIZON_RANGE_S = (5.0, 3600.0)
NODES_PER_PHASE_RANGE = (3, 60)
CAPPED_START_FRACTIONS = (1.0, 0.65)  # pulse powers (x sweet spot) tried where i_C caps the pulse
FALLBACK = 'speed_png/fallback'       # the chain tried only if no other start was confirmed
WARM_START_SPEED_REL = 0.1    # re-plan from the last optimum if the target moved by at most 10 % ...
WARM_START_SPEED_ABS_MPS = 1.0  # ... or 1 m/s (3.6 km/h), whichever is larger, ...
WARM_START_SOC = 0.05         # ... and the SOC by at most 5 points
# Seed library: in free mode, where Speed-PnG pays (below the break-even speed), one optimum every 10 km/h (from
# 20 km/h: below it the CVT-ratio cap makes the optimum slow to compute, so to build at start-up). In fixed mode a
# seed lends only its KKT factorisation, every 2.5 km/h where SOC-PnG pays (to about 47 km/h): a first request
# still starts from its own two-level cycle, which is (to about 1e-12 in fuel) the NLP's optimum, and Newton's
# method confirms it on the factorisation of the nearest seed whose cycle is at the same bounds, instead of
# estimating the multipliers and factorising at the request (the SVD of the active constraints' Jacobian: about 5
# of the 6 ms of such a request). A seed's point is not used as a start there: one 5 km/h away sometimes lands in
# a worse local minimum (measured when fixed mode had no seeds).
DEFAULT_SEEDS_KMH = {Mode.FREE: (20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0),
                     Mode.FIXED: tuple(10.0 + 2.5 * k for k in range(17))}
SEED_RADIUS_MPS = 6.0 / 3.6   # a seed serves requests within 6 km/h of it
SEED_SOC = 0.5
# A plan whose fuel falls below pulse_cycles.fuel_lower_bound_l_per_100km by more than this is refused: it can only
# be an artefact (of a horizon too short for the SOC tolerance, or of a vehicle file without physical sense).
LOWER_BOUND_REL_TOL = 1e-6
# A warm or seeded re-plan first tries Newton's method on the KKT system from the previous optimum. In fixed mode
# (which factorises nothing at a request) a point it finds in more than this many steps on a seed's factorisation
# keeps none; free mode keeps it while the steps converge (:meth:`CruisePlanner._solve_newton`).
NEWTON_REFRESH_STEPS = 10


@dataclass(frozen=True)
class WarmPoint:
    """A previous NLP optimum (scaled primal point and multipliers), to start Newton's method or IPOPT
    warm from; ``source`` is that optimum's solution (it holds the linearisation Newton's method uses)."""

    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    source: NLPSolution | None = None


@dataclass(frozen=True)
class Optimum:
    """A confirmed NLP optimum and the request it answered (the last plan, or a seed)."""

    spec: ProblemSpec
    target_speed_mps: float
    soc0: float
    solution: NLPSolution


@dataclass(frozen=True)
class Factorisation:
    """A seed of the fixed-mode library: an NLP optimum that Newton's method found from the two-level cycle
    at a seed speed (``solution``, with its linearisation), and which bounds and constraints that cycle is at
    (:meth:`~.newton.KKTNewton.active_signature`): a request whose cycle has the same signature can take
    Newton's steps on this factorisation."""

    target_speed_mps: float
    signature: bytes
    solution: NLPSolution


@dataclass(frozen=True)
class _Request:
    """One ``solve``: the checked request, and the tally of its attempts (its clock: a strict WallClock)."""

    target_speed_mps: float
    soc0: float
    tally: Tally


class CruisePlanner:
    """Plans fuel-optimal cruising for one mode ('free' or 'fixed'); reuse it for many requests.

    Parameters
    ----------
    params : HEVParams, optional
        Vehicle; default: the bundled ``config/vehicle.yaml``.
    mode : {'free', 'fixed'}
        'free': mean speed = target, speed may pulse (Speed-PnG possible); 'fixed': v = target (SOC-PnG).
    horizon_s : float, optional
        Plan length t_f in s, within HORIZON_RANGE_S; default 20 s (free) or 100 s (fixed), as in the paper.
    nodes_per_phase : int
        LGL points in each of the two phases, within NODES_PER_PHASE_RANGE (the paper uses 15).
    max_iter : int
        IPOPT iteration limit per start.
    max_wall_time_s : float
        Wall-clock budget of one ``solve`` (all starts together), s; each IPOPT run gets what is left of it.
    verify : bool
        Forward-simulate the winning plan (adds a few ms to tens of ms).
    spec : ProblemSpec, optional
        A custom phase structure (e.g. the compromise rules); overrides mode/horizon/nodes.
    seed_speeds_kmh : tuple of float, optional
        Targets (km/h, at SOC 0.5) solved at construction, whose optima then serve requests within
        SEED_RADIUS_MPS: in free mode solved cold and fully guarded, as warm starts; in fixed mode by Newton's
        method from the two-level cycle, for their KKT factorisations (see DEFAULT_SEEDS_KMH); default
        DEFAULT_SEEDS_KMH of the mode (about 1 s of build time in free mode, 0.2 s in fixed mode); ``()`` for
        none.
    """

    def __init__(self, params: HEVParams | None = None, *, mode: Mode | str = Mode.FREE, horizon_s: float | None = None,
                 nodes_per_phase: int = 15, max_iter: int = 3000, max_wall_time_s: float = 30.0,
                 verify: bool = True, spec: ProblemSpec | None = None,
                 seed_speeds_kmh: tuple[float, ...] | None = None):
        try:
            mode = Mode(mode)
        except (TypeError, ValueError):
            raise InvalidRequest(f"mode must be 'free' or 'fixed', got {mode!r}") from None
        nodes_per_phase = integer_in(nodes_per_phase, 'nodes_per_phase', *NODES_PER_PHASE_RANGE)
        horizon_s = PERIODIC_HORIZON_S[mode] if horizon_s is None else finite_number(horizon_s, 'horizon_s')
        lo_h, hi_h = HORIZON_RANGE_S
        if not lo_h <= horizon_s <= hi_h:
            raise InvalidRequest(f'horizon_s must be within [{lo_h:g}, {hi_h:g}] s, got {horizon_s:g}: a shorter '
                                 'cycle has no room for a real pulse, a longer one cannot be resolved by two phases')
        max_wall_time_s = finite_number(max_wall_time_s, 'max_wall_time_s')
        if not max_wall_time_s > 0:
            raise InvalidRequest(f'max_wall_time_s must be positive, got {max_wall_time_s:g}')
        max_iter = integer_in(max_iter, 'max_iter', 1, 10 ** 6)
        self.params = params or load_params()
        self.spec = spec or pulse_glide_spec(mode, horizon_s, int(nodes_per_phase))
        self.mode = Mode(self.spec.mode)
        self.horizon_s = self.spec.horizon_s
        self.max_wall_time_s = max_wall_time_s
        self.verify = verify
        self.min_target_speed_mps, self.max_target_speed_mps = pulse_cycles.cruise_speed_range_mps(self.params)
        self.transcription = Transcription(self.params, self.spec, max_iter=max_iter,
                                           max_wall_time_s=max_wall_time_s)
        # Fallback problems are built on first use (see _starts): the paper's general two-phase problem
        # (engine free in both phases), a pulse split in two where the CVT-ratio cap binds, and the
        # battery-unused variants of the pulse/glide problems.
        self._custom = spec is not None
        self._nodes = int(nodes_per_phase)
        self._max_iter = int(max_iter)
        self._transcriptions = {self.spec: self.transcription}
        self._last: Optimum | None = None      # the last plan that came from an NLP
        self._seeds: list[Optimum] = []
        self._factorisations: dict[ProblemSpec, list[Factorisation]] = {}   # fixed mode's seeds, by problem
        self._recent: dict[ProblemSpec, RecentFactorisations] = {}          # free mode's, by problem
        if not self._custom:
            self._build_seeds(DEFAULT_SEEDS_KMH[self.mode] if seed_speeds_kmh is None else seed_speeds_kmh)

    # --- requests ------------------------------------------------------------------------------------

    def validate(self, target_speed_mps, soc0) -> tuple[float, float]:
        """Check a request; raise :class:`InvalidRequest` with a one-line reason, else return floats."""
        try:
            v = float(target_speed_mps)
            s = float(soc0)
        except (TypeError, ValueError, OverflowError):
            raise InvalidRequest('target speed and SOC must be numbers') from None
        if not math.isfinite(v):
            raise InvalidRequest(f'target speed must be a finite number, got {v}')
        lo, hi = self.min_target_speed_mps, self.max_target_speed_mps
        if not lo <= v <= hi:
            raise InvalidRequest(
                f'target speed {v:.3f} m/s ({v * 3.6:.1f} km/h) is outside [{lo:.3f}, {hi:.3f}] m/s '
                f'([{lo * 3.6:.1f}, {hi * 3.6:.1f}] km/h), the speeds the engine can hold alone within its '
                f'power, the CVT ratio limit and the motor speed limit')
        b = self.params.battery
        if not math.isfinite(s) or not b.soc_min <= s <= b.soc_max:
            raise InvalidRequest(f'SOC {s} is outside its limits [{b.soc_min}, {b.soc_max}] (a fraction, not %)')
        return v, s

    def solve(self, target_speed_mps: float, soc0: float = 0.5, warm_start: bool = True) -> Plan:
        """Plan for a target speed (m/s) and initial SOC (fraction). Raises InvalidRequest/PlanningError.

        The NLP is solved from a warm start (``warm_start``: the last optimum, if this request is close to
        it) or a seed, and otherwise from the mechanism's starts with their fallbacks; every converged point
        must pass :func:`~.simulate.confirm`. The exact plans (CS; in fixed mode the two-level cycle) are
        always candidates, and the cheapest candidate wins.
        """
        v, soc0 = self.validate(target_speed_mps, soc0)
        request = _Request(v, soc0, Tally(WallClock(self.max_wall_time_s, strict=True)))
        confirmed = self._solve_nlp(request, warm_start) + list(self._exact_candidates(v, soc0))
        for candidate in confirmed:
            request.tally.candidates[candidate.label] = candidate.fuel_l_per_100km
        request.tally.budget.check()
        best = min(confirmed, key=lambda c: c.fuel_l_per_100km)
        self._check_physics(best, v)
        if best.spec is not None:
            self._last = Optimum(best.spec, v, soc0, best.solution)
        return self._plan(best, request)

    # --- the steps of a request ----------------------------------------------------------------------

    def _solve_nlp(self, request: _Request, warm_start: bool) -> list[Candidate]:
        """Confirmed NLP candidates: the warm chain first; the cold starts unless it settles the request.

        A warm point is accepted without the cold starts only if it is confirmed and no worse than the
        mechanism's own cycle (an upper bound on the optimum), so a warm start cannot settle in a worse
        local minimum unnoticed. It is only tried where the mechanism's cheap check says pulsing pays.
        """
        v, soc0, tally = request.target_speed_mps, request.soc0, request.tally
        bound = pulse_cycles.mechanism_fuel(self.params, self.mode, self.horizon_s, v)

        def solve(attempt: Attempt, share: Share, tally: Tally) -> NLPSolution | None:
            return self._solve_attempt(attempt, v, soc0, share.deadline, tally.rejected, attempt.label)

        def check(attempt: Attempt, sol: NLPSolution):
            return confirm(self.params, sol.phases, v, simulate=self.verify)
        confirmed = []
        if bound is not None and bound < model.constant_speed_fuel(self.params, v)[1] and not self._custom:
            warm = (self._warm_chain(v, soc0) if warm_start else None) or self._seed_chain(v, soc0)
            if warm is not None:
                candidate = run_chain(warm, solve, check, tally)
                if candidate is not None:
                    if candidate.fuel_l_per_100km <= bound * (1 + 1e-9):
                        return [candidate]
                    confirmed.append(candidate)
        return run_chains(self._starts(v, soc0), solve, check, tally, confirmed)

    def _solve_attempt(self, attempt: Attempt, v: float, soc0: float, deadline: float,
                       rejected: dict | None = None, label: str = '') -> NLPSolution | None:
        """IPOPT from the attempt's start; from a warm point, Newton's method, then the point itself if it is a
        KKT point of the request (why Newton's failed: ``rejected``, ``<label>/newton``). In fixed mode a cold
        start is the best two-level SOC cycle, (to about 1e-12 in fuel) the NLP's own optimum: Newton's method
        from it, on a seed's factorisation or with multipliers estimated there, comes first too; with a seed
        library a warm point whose Newton's method fails gives None, not IPOPT's warm solve: the cold starts on
        the seeds' factorisations are cheaper (about 1 ms against 5-13 ms where the active set changed)."""
        tr = self._transcription(attempt.spec)
        if self.mode is Mode.FIXED and not self._custom and not isinstance(attempt.start, WarmPoint):
            sol = self._solve_newton_seeded(tr, attempt, v, soc0, deadline, rejected, label)
            if sol is not None:
                return sol
            sol = tr.solve_newton_from(attempt.start, v, soc0, deadline)
            if sol is not None:
                return sol
            if rejected is not None:
                rejected[f'{label}/newton'] = Rejection(RejectionKind.NEWTON, tr.newton.last_failure)
        if isinstance(attempt.start, WarmPoint):
            w = attempt.start
            # with seeds (fixed mode) nothing is factorised at a warm point either: the seeds' cold starts are cheaper
            seeded = bool(self._factorisations)
            sol = self._solve_newton(tr, w, v, soc0, deadline, linearize=not seeded)
            if sol is not None:
                return sol
            if rejected is not None and w.source is not None:
                rejected[f'{label}/newton'] = Rejection(RejectionKind.NEWTON, tr.newton.last_failure
                                                        if w.source.linearization else 'no linearisation')
            sol = tr.accept_kkt_point(v, soc0, w.x, w.lam_x, w.lam_g,
                                      linearization=None if w.source is None else w.source.linearization)
            if sol is not None or seeded:
                return sol
            return tr.solve(v, soc0, x0=w.x, lam_x0=w.lam_x, lam_g0=w.lam_g, deadline=deadline)
        return tr.solve(v, soc0, attempt.start, deadline=deadline)

    def _solve_newton_seeded(self, tr: Transcription, attempt: Attempt, v: float, soc0: float, deadline: float,
                             rejected: dict | None, label: str) -> NLPSolution | None:
        """Fixed mode: Newton's method from the attempt's start (the two-level cycle) on the factorisation of
        the nearest seed (within SEED_RADIUS_MPS) whose start is at the same bounds; None if there is none or
        it fails (why: in ``rejected`` under ``<label>/seed``)."""
        seeds = self._factorisations.get(attempt.spec)
        if not seeds:
            return None
        x = tr.pack(attempt.start, v)
        signature = tr.newton.active_signature(x, tr.parameter_vector(v, soc0))
        near = [s for s in seeds if s.signature == signature and abs(s.target_speed_mps - v) <= SEED_RADIUS_MPS]
        if not near:
            if rejected is not None:
                rejected[f'{label}/seed'] = Rejection(RejectionKind.NEWTON,
                                                      'no seed whose start is at the same bounds nearby')
            return None
        seed = min(near, key=lambda s: abs(s.target_speed_mps - v)).solution
        sol = tr.solve_newton(seed.linearization, v, soc0, x, lam_g0=seed.lam_g, lam_x0=seed.lam_x,
                              deadline=deadline)
        if sol is None:
            if rejected is not None:
                rejected[f'{label}/seed'] = Rejection(RejectionKind.NEWTON, tr.newton.last_failure)
            return None
        if sol.linearization is seed.linearization and sol.iterations > NEWTON_REFRESH_STEPS:
            sol.linearization = None
        return sol

    def _solve_newton(self, tr: Transcription, w: WarmPoint, v: float, soc0: float,
                      deadline: float, linearize: bool = True) -> NLPSolution | None:
        """Newton's method from a warm point on its source's linearisation (made on first use if ``linearize``),
        or None. With ``linearize``: first on the recent factorisation (:mod:`.factorisations`) of that active set
        made nearest the request, from its own multipliers; where the steps on the source's do not converge and it
        was another point's, the source is factorised and they are tried once more (one factorisation costs
        2.6-10 ms, some ten times a chord solve). A point found keeps the linearisation its steps ended on."""
        source = w.source
        lin = None if source is None else tr.linearization(source) if linearize else (source.linearization or None)
        if lin is None:
            return None
        recent = self._recent.setdefault(tr.spec, RecentFactorisations()) if linearize else None
        near = recent.nearest(lin, tr.parameter_vector(v, soc0)) if recent is not None else lin
        sol = self._newton_steps(tr, near, w, v, soc0, deadline, own=near is lin)
        if sol is None and near is not lin:
            near, sol = lin, self._newton_steps(tr, lin, w, v, soc0, deadline)
        if (sol is None and linearize and source.linearization_inherited
                and tr.newton.last_failure.startswith('no convergence')):
            source.linearization, source.linearization_inherited = tr.linearize(source) or False, False
            near = source.linearization or None
            sol = self._newton_steps(tr, near, w, v, soc0, deadline) if near is not None else None
        if sol is not None:
            sol.linearization_inherited = sol.linearization is near
            if recent is not None:
                recent.add(sol.linearization)
            elif sol.linearization is near and sol.iterations > NEWTON_REFRESH_STEPS:
                sol.linearization = None
        return sol

    @staticmethod
    def _newton_steps(tr: Transcription, lin, w: WarmPoint, v: float, soc0: float,
                      deadline: float, own: bool = True) -> NLPSolution | None:
        """Newton's steps from ``w`` on ``lin``; from ``w``'s multipliers if they belong to it (``own``: the
        source's linearisation, and the source a Newton point), else from ``lin``'s."""
        from_newton = own and w.source.status == NEWTON_STATUS
        return tr.solve_newton(lin, v, soc0, w.x, lam_g0=w.lam_g if from_newton else None,
                               lam_x0=w.lam_x if from_newton else None, deadline=deadline)

    def _check_physics(self, best: Candidate, v: float) -> None:
        """Refuse a plan that no real vehicle could drive: cheaper than the physical lower bound."""
        bound = pulse_cycles.fuel_lower_bound_l_per_100km(self.params, v)
        if not best.fuel_l_per_100km >= bound * (1.0 - LOWER_BOUND_REL_TOL):
            raise PlanningError(
                f'the best plan ({best.label}, {best.fuel_l_per_100km:.4g} l/100 km) is below the physical lower '
                f'bound of {bound:.4g} l/100 km (road load at the sweet-spot efficiency): an artefact, not a '
                'plan; check the vehicle file and the horizon')

    def _plan(self, best: Candidate, request: _Request) -> Plan:
        v, sol, tally = request.target_speed_mps, best.solution, request.tally
        cs_power, cs_fuel = model.constant_speed_fuel(self.params, v)
        check = best.check
        if self.verify and check is None:
            check = forward_simulate(self.params, sol.phases)
        return Plan(mode=self.mode, target_speed_mps=v, soc0=request.soc0, horizon_s=self.horizon_s,
                    fuel_l_per_100km=sol.fuel_l_per_100km, cs_fuel_l_per_100km=float(cs_fuel),
                    cs_engine_power_w=float(cs_power), knot_times_s=list(sol.knot_times_s),
                    converged=sol.converged, solve_time_s=time.perf_counter() - tally.budget.started,
                    phases=sol.phases, charging_modes=sol.charging_modes, start=best.label,
                    iterations=tally.iterations, candidates=tally.candidates, forward_sim=check,
                    rejected=tally.rejected, params=self.params)

    # --- problems and starts -------------------------------------------------------------------------

    def _transcription(self, spec: ProblemSpec) -> Transcription:
        if spec not in self._transcriptions:
            self._transcriptions[spec] = Transcription(self.params, spec, max_iter=self._max_iter,
                                                       max_wall_time_s=self.max_wall_time_s)
        return self._transcriptions[spec]

    def _warm_chain(self, v: float, soc0: float) -> StartChain | None:
        """'warm': the last optimum, if this request is close to it (see WARM_START_SPEED_REL,
        WARM_START_SPEED_ABS_MPS and WARM_START_SOC)."""
        last = self._last
        if last is None:
            return None
        if (abs(v - last.target_speed_mps) > max(WARM_START_SPEED_REL * last.target_speed_mps,
                                                 WARM_START_SPEED_ABS_MPS)
                or abs(soc0 - last.soc0) > WARM_START_SOC):
            return None
        return StartChain('warm', [Attempt('warm', last.spec, self._shifted(last, soc0))])

    def _seed_chain(self, v: float, soc0: float) -> StartChain | None:
        """'seed@<km/h>': the nearest optimum of the seed library, within SEED_RADIUS_MPS."""
        if not self._seeds:
            return None
        seed = min(self._seeds, key=lambda item: abs(item.target_speed_mps - v))
        if abs(seed.target_speed_mps - v) > SEED_RADIUS_MPS:
            return None
        name = f'seed@{seed.target_speed_mps * 3.6:.0f}'
        return StartChain(name, [Attempt(name, seed.spec, self._shifted(seed, soc0))])

    def _shifted(self, optimum: Optimum, soc0: float) -> WarmPoint:
        """A previous optimum as a warm point, its SOC trajectory moved to start at ``soc0``."""
        tr = self._transcription(optimum.spec)
        sol = optimum.solution
        return WarmPoint(tr.shift_soc(sol.x, soc0 - optimum.soc0), sol.lam_x, sol.lam_g, sol)

    def _build_seeds(self, speeds_kmh) -> None:
        """Free mode: solve (cold, fully guarded) at a few speeds and keep the NLP optima as warm starts.
        Fixed mode: at each speed, Newton's method from the two-level cycle as a first request takes it (with
        multipliers estimated there, :meth:`Transcription.solve_newton_from`), and its factorisation is kept
        where it converges; no IPOPT, so a vehicle whose cycles are no NLP optima costs only the failed
        estimates (a few ms a speed)."""
        if self.mode is Mode.FIXED:
            library: dict[ProblemSpec, list[Factorisation]] = {}
            for speed_kmh in speeds_kmh:
                v = speed_kmh / 3.6
                if not self.min_target_speed_mps <= v <= self.max_target_speed_mps:
                    continue
                try:
                    chains = list(self._starts(v, SEED_SOC))
                except (InvalidRequest, PlanningError):
                    continue
                for chain in chains:
                    attempt = chain.attempts[0]           # the problem a request tries first
                    tr = self._transcription(attempt.spec)
                    sol = tr.solve_newton_from(attempt.start, v, SEED_SOC)
                    if sol is None:
                        continue
                    x = tr.pack(attempt.start, v)
                    signature = tr.newton.active_signature(x, tr.parameter_vector(v, SEED_SOC))
                    if signature is not None:
                        library.setdefault(attempt.spec, []).append(Factorisation(v, signature, sol))
            self._factorisations = library     # only now: each is made at its own cycle, not from another seed
            return
        seeds = []
        for speed_kmh in speeds_kmh:
            v = speed_kmh / 3.6
            if not self.min_target_speed_mps <= v <= self.max_target_speed_mps:
                continue
            try:
                self.solve(v, SEED_SOC, warm_start=False)
            except (InvalidRequest, PlanningError):
                continue
            if self._last is not None and abs(self._last.target_speed_mps - v) < 1e-12:
                seeds.append(self._last)                       # on whichever problem of the chain won
                tr = self._transcription(self._last.spec)
                tr.warm_solver                                 # build it now, not on the first request
                tr.linearization(self._last.solution)          # and Newton's factorisation
        self._seeds = seeds       # only now: each seed is solved from the mechanism, not from another seed
        self._last = None

    def _starts(self, v: float, soc0: float):
        """Each mechanism start as a :class:`StartChain` with its fallbacks.

        The chain is tried in order until forward simulation confirms a point: first the pulse/glide
        problem; then, in free mode, the same with the battery unused (at low speed the general optimum
        lets the motor chatter, which two smooth phases cannot represent); last the paper's general
        two-phase problem. A free-mode pulse that the CVT-ratio cap limits at its start gets a pulse split
        in two phases, with a knot where the cap stops binding.
        """
        for name, guess in guesses.all_guesses(self.params, self.spec, v, soc0):
            if self._custom:
                yield StartChain(name, [Attempt(name, self.spec, guess)])
                continue
            first = guess[0]
            if self.mode is Mode.FREE and (model.engine_power_cap_w(self.params, first.speed_mps[0])
                                        < first.engine_power_w.max()):
                yield from self._capped_starts(name, guess, v, soc0)
                continue
            attempts = [Attempt(name, self.spec, guess)]
            if self.mode is Mode.FREE:
                attempts.append(Attempt(f'{name}/engine_only', battery_unused(self.spec), guess))
            attempts.append(Attempt(f'{name}/general', two_phase_spec(self.mode, self.horizon_s, self._nodes), guess))
            yield StartChain(name, attempts)

    def _capped_starts(self, name: str, guess: list[PhaseTrajectory], v: float, soc0: float):
        """Low speed: the CVT-ratio cap binds and the optimum is flat, with nearby local minima; solve the
        split-pulse problem from several pulse powers and keep the best confirmed point."""
        capped_spec = pulse_glide_spec(Mode.FREE, self.horizon_s, self._nodes, pulse_phases=2)
        sweet = float(guess[0].engine_power_w.max())
        capped = None
        for fraction in CAPPED_START_FRACTIONS:
            capped = guesses.speed_pulse_and_glide(self.params, capped_spec, v, soc0, fraction * sweet)
            if capped is not None:
                label = f'{name}/capped@{fraction:g}'
                yield StartChain(label, [Attempt(label, capped_spec, capped)])
        if capped is not None:
            yield StartChain(FALLBACK, [Attempt(f'{FALLBACK}/capped/engine_only', battery_unused(capped_spec), capped),
                                        Attempt(f'{FALLBACK}/engine_only', battery_unused(self.spec), guess)],
                             fallback=True)

    def _exact_candidates(self, v: float, soc0: float):
        """Constant speed, and in fixed mode the best two-level SOC cycle (constant controls in each phase,
        SOC linear): both satisfy the collocated dynamics exactly, so the planner never returns worse than
        CS, nor worse than the mechanism's own cycle."""
        yield Candidate('cs', self._constant_speed_solution(v, soc0), None, None)
        if self.mode is Mode.FIXED and not self._custom:
            best = pulse_cycles.best_two_level_soc_cycle(self.params, v)
            guess = guesses.soc_pulse_and_glide(self.params, self.spec, v, soc0, best[0]) if best else None
            b = self.params.battery
            if guess is not None and all(b.soc_min - 1e-12 <= ph.soc.min() and ph.soc.max() <= b.soc_max + 1e-12
                                         for ph in guess):
                yield Candidate('soc_png_two_level', _exact_solution(guess, best[1]), None, None)

    def _constant_speed_solution(self, v: float, soc0: float) -> NLPSolution:
        """CS as a one-phase plan at LGL points: engine at the road-load power, battery unused."""
        cs_power, cs_fuel = model.constant_speed_fuel(self.params, v)
        n = max(ph.n_points for ph in self.spec.phases)
        t = (lgl_nodes(n) + 1.0) * self.horizon_s / 2.0
        phase = PhaseTrajectory(t_s=t, distance_m=v * t, speed_mps=np.full(n, v), soc=np.full(n, soc0),
                                engine_power_w=np.full(n, float(cs_power)), motor_power_w=np.zeros(n))
        return _exact_solution([phase], float(cs_fuel), charging_modes=[False])


def _exact_solution(phases: list[PhaseTrajectory], fuel_l_per_100km: float,
                    charging_modes: list[bool] | None = None) -> NLPSolution:
    """An exact plan (no NLP behind it) in the record of an NLP solution; it cannot seed a warm start."""
    return NLPSolution(phases=phases, knot_times_s=[ph.t_s[-1] for ph in phases[:-1]],
                       fuel_l_per_100km=float(fuel_l_per_100km), success=True, status='exact', iterations=0,
                       solve_time_s=0.0, x=np.empty(0), lam_x=np.empty(0), lam_g=np.empty(0),
                       charging_modes=charging_modes or [True, False])
