"""The co-simulation in SUMO: the ego (the project's plant under a following controller) in real traffic.

SUMO (Eclipse SUMO, the ``eclipse-sumo`` and ``libsumo`` wheels, pinned 1.28.0; headless, in-process through
libsumo, which allows one simulation per process at a time; :func:`run_traffic` starts and closes its own)
simulates a straight road (:class:`TrafficScenario`): one lane, or a two-lane highway where SUMO's drivers change
lanes (SUMO's LC2013 model) and may cut in between the ego and its lead. On it, nose to tail from the front:

- the **lead**, a SUMO vehicle driven along a speed trace (:mod:`.cycles`): every step its speed is set to the
  trace's at the step's end with all of SUMO's checks off (``speedMode 0``, no lane changes), and SUMO moves it
  (``--step-method.ballistic``: by the mean of the two speeds, the exact distance of a trace that is linear
  between samples on the step grid);
- the **ego**: its longitudinal motion is the project's plant (:class:`~.following.Ego`: plant with stop and
  go, the controller, the safety filter); every step it measures its leader in SUMO (``vehicle.getLeader``:
  the lead, or whoever cut in), the plant steps, and SUMO is given the plant's new speed the same way as the
  lead's; where SUMO's trapezoid of the speeds has drifted more than POSITION_TOLERANCE_M (0.1 mm) from the
  plant's distance (mostly at stops within a step), the ego is moved back onto it (``vehicle.moveTo``, counted
  in ``ego_position_corrections``: 641 of the 13 690 steps of UDDS, 46 of the 7650 of HWFET);
- ``followers`` SUMO vehicles behind it, departing at rest, each with SUMO's own car following (IDM by default,
  SUMO's parameters), its own lane changing, and the HBEFA4 petrol Euro 6 emission model for their fuel;
- with ``cut_in_at_s`` (two lanes only), a **forced cut-in**: a SUMO car (``cutin``) drives in the left lane
  beside the gap between the ego and the lead, scripted (``speedMode 0``, its speed set every step to the mean of
  the two and a pull of 1/CUT_IN_TRACKING_S towards the middle of their fronts), and at ``cut_in_at_s`` changes
  into the ego's lane (``vehicle.changeLane``, forced: ``laneChangeMode 0`` respects no one), so that it lands
  in the middle of the gap, at about half the ego's gap and time gap; from the step it is in the lane on, SUMO's
  own car following drives it (its speed released, ``speedMode`` back to SUMO's default 31, no lane changes).
  The ego's leader becomes the cut-in car (``vehicle.getLeader``), and the safety filter opens the gap again.

Reported (:func:`run_traffic`): SUMO's version; the ego's report as in :mod:`.following` (fuel, gap, time gap,
overrides; here the gap is to the ego's leader in SUMO); ``collisions`` as SUMO reports them
(``simulation.getCollisions()``, with ``--collision.action warn`` so that nothing is removed, and
``--collision.mingap-factor 0``: a collision is bodies touching, not a follower inside its ``minGap``; counted
once per pair of vehicles) and ``emergency_braking`` as SUMO reports them (its warnings "performs emergency
braking": with ``--emergencydecel.warning-threshold`` at its default 1, where a vehicle brakes at its
``emergencyDecel`` or harder; counted per vehicle role); the followers' fuel per 100 km of their own distance
(SUMO's ``getFuelConsumption``, mg/s in SUMO 1.28: the traci docstring says "the fuel consumption in mg/s for
the last time step"; ``--emissions.volumetric-fuel``, not used, would give the legacy volumetric unit; summed
over the steps, in litres with the project's fuel density), and their travel time (the mean time the followers
take from the start to a finish line at FINISH_FRACTION of the distance the lead covers). :func:`compare` sets
two runs in the same traffic side by side (a controller against the ACC) and adds the changes.

The ego's SUMO type declares the ACC's deceleration (3.5 m/s^2) as its ``decel`` and the filter's full braking
as its ``emergencyDecel`` (8 m/s^2), so that SUMO reports the ego's own emergency braking, and the followers
see it as a car that may brake that hard (``apparentDecel``).

Only this module imports SUMO (``libsumo``, ``sumolib``), and only when called; nothing in the ROS node needs
it. Deterministic: SUMO runs with a fixed ``--seed``.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from ..sim.drive import DEFAULT_STEP_S
from ..vehicle.params import HEVParams
from .acc import ACC_MAX_DECEL_MPS2
from .cycles import SpeedTrace
from .following import Ego, summarise
from .lead import LeadState, LeadVehicle
from .safety import BrakingLimits, GapBand

FINISH_FRACTION = 0.8
DEFAULT_SPEED_LIMIT_MPS = 130.0 / 3.6
CAR_LENGTH_M = 4.5                  # SUMO's default passenger car is 5 m; 4.5 m is a mid-size saloon
FOLLOWER_START_GAP_M = 4.0          # at rest behind each other, beyond SUMO's minGap 2.5 m
FOLLOWER_START_TIME_GAP_S = 2.0     # and this much more per m/s of a moving start (SUMO inserts only safe gaps)
ROAD_MARGIN_M = 1000.0
CUT_IN_ID = 'cutin'
CUT_IN_TRACKING_S = 2.0             # the scripted cut-in car closes on the gap's middle with this time constant
SUMO_DEFAULT_SPEED_MODE = 31
LEADER_RANGE_M = 500.0              # beyond it there is no leader
EGO_ID, LEAD_ID = 'ego', 'lead'
EGO_LANE = 'road_0'
POSITION_TOLERANCE_M = 1e-4         # the ego is moved back onto the plant's position when SUMO is further off
SUMO_EGO_TYPE, SUMO_LEAD_TYPE, SUMO_FOLLOWER_TYPE = 'ego_type', 'lead_type', 'follower_type'
FOLLOWER_EMISSION_CLASS = 'HBEFA4/PC_petrol_Euro-6ab'


@dataclass(frozen=True)
class TrafficScenario:
    """The road and the traffic: ``lanes`` 1 or 2, ``followers`` >= 0 SUMO cars behind the ego with
    ``follower_model`` (a SUMO ``carFollowModel``), the road's speed limit (raised above the trace's top speed
    if lower), SUMO's ``seed``; ``cut_in_at_s``: when a car cuts in between the ego and the lead (two lanes only;
    None: no cut-in; see the module docstring)."""

    lanes: int = 1
    followers: int = 5
    follower_model: str = 'IDM'
    speed_limit_mps: float = DEFAULT_SPEED_LIMIT_MPS
    seed: int = 42
    cut_in_at_s: float | None = None

    def __post_init__(self):
        if self.lanes not in (1, 2):
            raise ValueError(f'lanes must be 1 or 2, got {self.lanes!r}')
        if not (isinstance(self.followers, int) and 0 <= self.followers <= 200):
            raise ValueError(f'followers must be an integer in [0, 200], got {self.followers!r}')
        if not re.fullmatch(r'[A-Za-z0-9]+', str(self.follower_model)):
            raise ValueError(f'follower_model must be a SUMO carFollowModel name, got {self.follower_model!r}')
        if not (math.isfinite(self.speed_limit_mps) and self.speed_limit_mps > 0):
            raise ValueError(f'speed_limit_mps must be positive, got {self.speed_limit_mps!r}')
        if self.cut_in_at_s is not None:
            if self.lanes != 2:
                raise ValueError('a cut-in needs the two-lane road (lanes=2)')
            if not (isinstance(self.cut_in_at_s, (int, float)) and math.isfinite(self.cut_in_at_s)
                    and self.cut_in_at_s > 0):
                raise ValueError(f'cut_in_at_s must be a positive time, s, got {self.cut_in_at_s!r}')


def sumo_version() -> str:
    """SUMO's version string, e.g. ``SUMO 1.28.0`` (libsumo's, without starting a simulation)."""
    import libsumo
    return str(libsumo.getVersion()[1])


def _write_network(folder: str, length_m: float, lanes: int, speed_mps: float) -> str:
    import sumolib
    nodes, edges, net = (os.path.join(folder, n) for n in ('road.nod.xml', 'road.edg.xml', 'road.net.xml'))
    with open(nodes, 'w', encoding='utf-8') as f:
        f.write(f'<nodes>\n  <node id="start" x="0" y="0"/>\n  <node id="end" x="{length_m:.1f}" y="0"/>\n</nodes>\n')
    with open(edges, 'w', encoding='utf-8') as f:
        f.write(f'<edges>\n  <edge id="road" from="start" to="end" numLanes="{lanes}" speed="{speed_mps:.3f}"/>\n'
                '</edges>\n')
    out = subprocess.run([sumolib.checkBinary('netconvert'), '--node-files', nodes, '--edge-files', edges,
                          '--output-file', net, '--no-warnings'], capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f'netconvert failed: {out.stderr.strip() or out.stdout.strip()}')
    return net


def _write_routes(folder: str, scenario: TrafficScenario, lead_front_m: float, ego_front_m: float,
                  speed_mps: float, limits: BrakingLimits) -> str:
    routes = os.path.join(folder, 'road.rou.xml')
    L = CAR_LENGTH_M
    spacing = L + FOLLOWER_START_GAP_M + FOLLOWER_START_TIME_GAP_S * speed_mps
    lines = [
        '<routes>',
        f'  <vType id="{SUMO_LEAD_TYPE}" length="{L}" speedFactor="1" emissionClass="Zero" '
        f'decel="4.5" emergencyDecel="{limits.lead_max_decel_mps2:g}" color="0,0,1"/>',
        f'  <vType id="{SUMO_EGO_TYPE}" length="{L}" speedFactor="1" emissionClass="Zero" '
        f'decel="{ACC_MAX_DECEL_MPS2:g}" emergencyDecel="{limits.ego_max_decel_mps2:g}" '
        f'apparentDecel="{limits.ego_max_decel_mps2:g}" color="1,0,0"/>',
        f'  <vType id="{SUMO_FOLLOWER_TYPE}" length="{L}" carFollowModel="{scenario.follower_model}" '
        f'emissionClass="{FOLLOWER_EMISSION_CLASS}"/>',
        '  <route id="road" edges="road"/>',
        f'  <vehicle id="{LEAD_ID}" type="{SUMO_LEAD_TYPE}" route="road" depart="0" departLane="0" '
        f'departPos="{lead_front_m:.6f}" departSpeed="{speed_mps:.6f}"/>',
        f'  <vehicle id="{EGO_ID}" type="{SUMO_EGO_TYPE}" route="road" depart="0" departLane="0" '
        f'departPos="{ego_front_m:.6f}" departSpeed="{speed_mps:.6f}"/>',
    ]
    for i in range(scenario.followers):
        lane = i % scenario.lanes
        row = i // scenario.lanes
        pos = ego_front_m - (row + 1) * spacing
        lines.append(f'  <vehicle id="f{i}" type="{SUMO_FOLLOWER_TYPE}" route="road" depart="0" departLane="{lane}" '
                     f'departPos="{pos:.6f}" departSpeed="{speed_mps:.6f}"/>')
    if scenario.cut_in_at_s is not None:        # beside the middle of the gap, in the left lane
        lines.append(f'  <vehicle id="{CUT_IN_ID}" type="{SUMO_LEAD_TYPE}" route="road" depart="0" '
                     f'departLane="1" departPos="{0.5 * (lead_front_m + ego_front_m):.6f}" '
                     f'departSpeed="{speed_mps:.6f}" color="1,0.5,0"/>')
    lines.append('</routes>')
    with open(routes, 'w', encoding='utf-8') as f:
        f.write('\n'.join(lines) + '\n')
    return routes


@dataclass
class TrafficResult:
    """One co-simulation (see the module docstring); ``ego``: the following report's dict."""

    sumo_version: str
    scenario: TrafficScenario
    ego: dict
    collisions: int
    collision_pairs: list
    emergency_braking: dict
    followers_fuel_g: float
    followers_distance_m: float
    followers_travel_time_s: float | None
    followers_finished: int
    ego_position_drift_m: float
    ego_position_corrections: int
    ego_leader_changes: int
    wall_time_s: float
    cut_in: dict | None                 # None, or when the cut-in car was in the ego's lane and the gap it left
    fuel_density_kg_per_l: float        # to put the followers' fuel in litres (the project's petrol)
    traces: dict = field(repr=False, default_factory=dict)

    @property
    def followers_fuel_l_per_100km(self) -> float | None:
        if self.followers_distance_m <= 0:
            return None
        return self.followers_fuel_g / 1000.0 / self.fuel_density_kg_per_l / self.followers_distance_m * 1e5

    def to_dict(self) -> dict:
        d = dict(self.ego)
        d.update({
            'sumo_version': self.sumo_version, 'lanes': self.scenario.lanes, 'followers': self.scenario.followers,
            'follower_model': self.scenario.follower_model, 'seed': self.scenario.seed,
            'ego_collisions': self.ego['collisions'], 'collisions': self.collisions,
            'collision_pairs': [list(p) for p in self.collision_pairs],
            'emergency_braking': dict(self.emergency_braking),
            'followers_fuel_g': self.followers_fuel_g, 'followers_distance_m': self.followers_distance_m,
            'followers_fuel_l_per_100km': self.followers_fuel_l_per_100km,
            'followers_travel_time_s': self.followers_travel_time_s, 'followers_finished': self.followers_finished,
            'ego_position_drift_m': self.ego_position_drift_m,
            'ego_position_corrections': self.ego_position_corrections, 'ego_leader_changes': self.ego_leader_changes,
            'cut_in': self.cut_in, 'sumo_wall_time_s': self.wall_time_s,
        })
        return d


def _role(vehicle_id: str) -> str:
    return {EGO_ID: 'ego', LEAD_ID: 'lead', CUT_IN_ID: 'cut_in'}.get(vehicle_id, 'followers')


def _emergency_braking(log_path: str, cut_in: bool = False) -> dict:
    counts = {'lead': 0, 'ego': 0, 'followers': 0, **({'cut_in': 0} if cut_in else {})}
    try:
        with open(log_path, encoding='utf-8', errors='replace') as f:
            for line in f:
                m = re.search(r"Vehicle '([^']+)' performs emergency braking", line)
                if m:
                    counts[_role(m.group(1))] += 1
    except OSError:
        pass
    return counts


def run_traffic(params: HEVParams, controller, trace: SpeedTrace, *, scenario: TrafficScenario | None = None,
                duration_s: float | None = None, initial_gap_m: float | None = None, soc0: float = 0.5,
                band: GapBand | None = None, limits: BrakingLimits | None = None,
                step_s: float = DEFAULT_STEP_S) -> TrafficResult:
    """Co-simulate ``controller`` (a following controller, :mod:`.following`) as the ego behind a lead driving
    ``trace`` for ``duration_s`` (default: the trace's duration); see the module docstring."""
    import libsumo
    import sumolib

    scenario = scenario or TrafficScenario()
    band = band or GapBand()
    limits = limits or BrakingLimits()
    step = float(step_s)
    duration = trace.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(duration) and duration > 0 and math.isfinite(step) and 0 < step <= duration):
        raise ValueError(f'duration_s {duration_s!r} and step_s {step_s!r} must be positive, step <= duration')
    if libsumo.isLoaded():
        raise RuntimeError('a SUMO simulation is already running in this process (libsumo allows one)')
    t0 = float(trace.t_s[0])
    lead_model = LeadVehicle(trace)
    v0 = lead_model.speed_mps(t0)
    g0 = band.initial_gap_m(v0, initial_gap_m)
    rows = math.ceil(scenario.followers / scenario.lanes)
    ego_front = ROAD_MARGIN_M / 10.0 + rows * (CAR_LENGTH_M + FOLLOWER_START_GAP_M + FOLLOWER_START_TIME_GAP_S * v0)
    lead_front = ego_front + g0 + CAR_LENGTH_M
    lead_distance = float(lead_model.position_m(t0 + duration) - lead_model.position_m(t0))
    length = lead_front + lead_distance + ROAD_MARGIN_M
    speed_limit = max(scenario.speed_limit_mps, 1.05 * float(np.max(trace.speed_mps)))
    finish = ego_front + FINISH_FRACTION * lead_distance
    ego = Ego(params, controller, initial_speed_mps=v0, soc0=soc0, band=band, limits=limits, step_s=step)
    n = int(round(duration / step))
    followers = [f'f{i}' for i in range(scenario.followers)]
    fuel_mg = 0.0
    last_distance = {f: 0.0 for f in followers}
    finish_time = {}
    pairs: dict[tuple[str, str], float] = {}
    wall = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix='hev_sumo_') as folder:
        net = _write_network(folder, length, scenario.lanes, speed_limit)
        routes = _write_routes(folder, scenario, lead_front, ego_front, v0, limits)
        log = os.path.join(folder, 'messages.log')
        libsumo.start([sumolib.checkBinary('sumo'), '--net-file', net, '--route-files', routes,
                       '--step-length', f'{step:g}', '--step-method.ballistic', '--no-step-log',
                       '--collision.action', 'warn', '--collision.mingap-factor', '0', '--time-to-teleport', '-1',
                       '--seed', str(int(scenario.seed)), '--message-log', log, '--duration-log.disable'])
        try:
            version = str(libsumo.getVersion()[1])
            libsumo.simulationStep()                 # inserts everyone at rest (SUMO's clock: one step)
            cast = {LEAD_ID, EGO_ID, *followers} | ({CUT_IN_ID} if scenario.cut_in_at_s is not None else set())
            missing = cast - set(libsumo.vehicle.getIDList())
            if missing:
                raise RuntimeError(f'SUMO could not insert {sorted(missing)}')
            scripted = (LEAD_ID, EGO_ID) + ((CUT_IN_ID,) if scenario.cut_in_at_s is not None else ())
            for vid in scripted:
                libsumo.vehicle.setSpeedMode(vid, 0)
                libsumo.vehicle.setLaneChangeMode(vid, 0)
            cut_in, cut_in_state = None, 'beside' if scenario.cut_in_at_s is not None else None
            ego_sumo0 = libsumo.vehicle.getLanePosition(EGO_ID)
            min_gap_ego = libsumo.vehicle.getMinGap(EGO_ID)
            lead_state, last_leader, leader_changes, corrections = None, None, 0, 0
            for k in range(n):
                leader = libsumo.vehicle.getLeader(EGO_ID, LEADER_RANGE_M)
                lead_state = (LeadState(gap_m=leader[1] + min_gap_ego, speed_mps=libsumo.vehicle.getSpeed(leader[0]))
                              if leader and leader[0] else None)
                if lead_state is not None and (k == 0 or leader[0] != last_leader):
                    leader_changes += k > 0
                last_leader = leader[0] if lead_state is not None else None
                # put the ego back where the plant is if SUMO's trapezoid has drifted from it
                error = libsumo.vehicle.getLanePosition(EGO_ID) - ego_sumo0 - ego.state.distance_m
                if abs(error) > POSITION_TOLERANCE_M:
                    libsumo.vehicle.moveTo(EGO_ID, EGO_LANE, libsumo.vehicle.getLanePosition(EGO_ID) - error)
                    corrections += 1
                ego.step(lead_state)
                libsumo.vehicle.setSpeed(EGO_ID, ego.state.speed_mps)
                libsumo.vehicle.setSpeed(LEAD_ID, lead_model.speed_mps(t0 + (k + 1) * step))
                if cut_in_state is not None:
                    cut_in_state, cut_in = _drive_cut_in(libsumo, cut_in_state, cut_in, scenario.cut_in_at_s,
                                                         k * step, lead_state, min_gap_ego)
                libsumo.simulationStep()
                for c in libsumo.simulation.getCollisions():
                    pairs.setdefault((c.collider, c.victim), (k + 1) * step)
                present = set(libsumo.vehicle.getIDList())
                for f in followers:
                    if f in present:
                        fuel_mg += libsumo.vehicle.getFuelConsumption(f) * step
                        last_distance[f] = libsumo.vehicle.getDistance(f)
                        if f not in finish_time and libsumo.vehicle.getLanePosition(f) >= finish:
                            finish_time[f] = (k + 1) * step
            leader = libsumo.vehicle.getLeader(EGO_ID, LEADER_RANGE_M)
            final = (LeadState(gap_m=leader[1] + min_gap_ego, speed_mps=libsumo.vehicle.getSpeed(leader[0]))
                     if leader and leader[0] else None)
            drift = (libsumo.vehicle.getLanePosition(EGO_ID) - ego_sumo0) - ego.state.distance_m
        finally:
            libsumo.close()
        emergency = _emergency_braking(log, scenario.cut_in_at_s is not None)
    report = summarise(ego, final, trace.name, time.perf_counter() - wall)
    travel = float(np.mean([finish_time[f] for f in followers])) if followers and len(finish_time) == len(followers) \
        else None
    return TrafficResult(
        sumo_version=version, scenario=scenario, ego=report.to_dict(), collisions=len(pairs),
        collision_pairs=sorted(pairs), emergency_braking=emergency, followers_fuel_g=fuel_mg / 1000.0,
        followers_distance_m=float(sum(last_distance.values())), followers_travel_time_s=travel,
        followers_finished=len(finish_time), ego_position_drift_m=float(drift), ego_position_corrections=corrections,
        ego_leader_changes=int(leader_changes), wall_time_s=time.perf_counter() - wall, cut_in=cut_in,
        fuel_density_kg_per_l=params.fuel.density, traces=report.traces)


def _drive_cut_in(libsumo, state: str, cut_in: dict | None, at_s: float, t_s: float, lead: LeadState | None,
                  min_gap_ego: float) -> tuple[str | None, dict | None]:
    """One step of the cut-in car (the module docstring): ``beside`` (scripted beside the gap's middle), ``changing``
    (asked to change lanes), then None (SUMO drives it); returns the new state and the record of the cut-in."""
    v = libsumo.vehicle
    if state == 'changing':
        if v.getLaneIndex(CUT_IN_ID) != 0:
            return state, cut_in
        leader = v.getLeader(EGO_ID, LEADER_RANGE_M)
        v.setSpeedMode(CUT_IN_ID, SUMO_DEFAULT_SPEED_MODE)
        v.setSpeed(CUT_IN_ID, -1.0)                           # SUMO's car following from now on
        speed = v.getSpeed(EGO_ID)
        gap = leader[1] + min_gap_ego if leader and leader[0] == CUT_IN_ID else None
        return None, {'time_s': t_s, 'gap_m': gap, 'ego_speed_mps': speed,
                      'time_gap_s': gap / speed if gap is not None and speed > 0 else None,
                      'gap_before_m': cut_in['gap_before_m'] if cut_in else None}
    ego_front, lead_front = v.getLanePosition(EGO_ID), v.getLanePosition(LEAD_ID)
    middle = 0.5 * (ego_front + lead_front)
    pull = (middle - v.getLanePosition(CUT_IN_ID)) / CUT_IN_TRACKING_S
    v.setSpeed(CUT_IN_ID, max(0.0, 0.5 * (v.getSpeed(EGO_ID) + v.getSpeed(LEAD_ID)) + pull))
    if t_s + 1e-9 >= at_s:
        v.changeLane(CUT_IN_ID, 0, 1.0)
        return 'changing', {'gap_before_m': None if lead is None else lead.gap_m}
    return state, cut_in


def change_percent(new: float | None, old: float | None) -> float | None:
    if new is None or old is None or old == 0:
        return None
    return (new / old - 1.0) * 100.0


def compare(result: TrafficResult, baseline: TrafficResult) -> dict:
    """``result``'s report with the changes against ``baseline`` (the ACC in the same traffic): the ego's
    fuel saving (corrected for SOC, per cent, positive = less fuel) and the followers' fuel and travel time
    changes (per cent, positive = more)."""
    d = result.to_dict()
    ego_new, ego_old = result.ego['corrected_fuel_l_per_100km'], baseline.ego['corrected_fuel_l_per_100km']
    saving = change_percent(ego_new, ego_old)
    d['baseline'] = baseline.ego['controller']
    d['fuel_saving_percent'] = -saving if saving is not None else None
    d['followers_fuel_change_percent'] = change_percent(result.followers_fuel_l_per_100km,
                                                        baseline.followers_fuel_l_per_100km)
    d['followers_travel_time_change_percent'] = change_percent(result.followers_travel_time_s,
                                                               baseline.followers_travel_time_s)
    return d
