"""The ``vehicle_sim`` ROS 2 node: the plant (:mod:`.plant`) that follows the published setpoints.

It simulates the vehicle with the project's model (optionally heavier or lighter than the model by
``mass_error_percent`` and on a road from ``grade_file``, a ``distance_m,grade_percent`` CSV), follows the
latest plan published on ``engine_power_setpoints`` and ``motor_power_setpoints`` (std_msgs/Float64MultiArray,
reliable, transient local, depth 1, like the planner publishes them), and publishes the measurements a
planner needs:

- ``vehicle_speed`` (std_msgs/Float64, m/s) and ``soc`` (std_msgs/Float64, fraction), every
  ``publish_period_s`` of simulated time;
- ``~/state`` (std_msgs/Float64MultiArray, labelled ``state;fields=...``, see STATE_FIELDS): the
  simulated time (s, on the clock the other nodes see), distance, speed, SOC, fuel used, the powers
  actually applied over the last step (engine, motor, friction brake, W), the grade (per cent) and the
  id of the plan being followed (-1: none), published with the same period, just before the two above
  (reliable, volatile, history 100: a recorder with a deep enough reader gets every sample);
- ``road_grade`` (std_msgs/Float64MultiArray, labelled ``distance;step_m=...;s0_m=0.0;unit=percent``, see
  :mod:`.road`): with ``grade_preview_m`` > 0, the grade over that many metres ahead of the vehicle every
  ``grade_preview_step_m``, with the same period (the input a grade-aware planner takes);
- ``/clock`` (rosgraph_msgs/Clock) when ``real_time_factor`` is not 1;
- ``lead_gap`` (m) and ``lead_speed`` (m/s), std_msgs/Float64, with ``lead_cycle`` set, with the same period,
  just before ``vehicle_speed``.

**A lead vehicle** (``lead_cycle``: ``hwfet``, ``udds``, ``us06`` or a ``time_s,speed_mps`` CSV, from
``lead_cycle_start_s`` of the cycle, ``lead_initial_gap_m`` ahead): :mod:`.sim_traffic`. The vehicle is then the
core's stop-and-go plant, and every command (the plan's sample, or the hold before a plan) passes the safety
filter against the lead as measured at that plant step: safety never rests on the planner or on messages
arriving. ``~/state`` then carries the gap, the lead's speed, the collisions counted and the steps the filter
overrode.

**Lockstep** (``lockstep``, with its own clock): the simulation does not start before ``vehicle_speed`` has a
subscriber, and at every publish period it stops until a new plan has arrived (at most ``lockstep_timeout_s``
of wall time, then it goes on and counts ``lockstep_timeouts``). With a planner that re-plans every publish
period on this clock (``use_sim_time``), each period then gets the plan made from its own measurement however
loaded the machine is: simulated time runs as fast as the planner answers, never ahead of it.

**Following a plan.** Each setpoint array carries the layout label
``time;period_s=...;t0_s=...;plan_id=...;unit=W`` and, when the planner gives it, ``stamp_ns=<plan start on
the node clock>``. The engine and motor arrays of one ``plan_id`` make a plan; it starts at
``stamp_ns + t0_s`` if stamped, else at the simulated time its second array arrived (+ t0_s), and then
replaces the plan being followed. Sample k applies from start + k period to start + (k + 1) period
(sample and hold, the powers held constant over each plant step); after the last sample the last one is
held. Before the first plan starts, a cruise controller (the baseline of :mod:`.drive`) holds the initial
speed (``hold_speed_before_plan``, default true; false: the vehicle coasts). A malformed array
(unreadable label, no period, non-finite values, engine and motor arrays that disagree) is ignored with a
warning; nothing changes.

**Time.** ``real_time_factor`` 1 (default): the simulation follows the node clock (the wall clock, or
``/clock`` from elsewhere with ``use_sim_time``), stepping the plant every ``step_s``. Any other value: the
node is the clock. It publishes ``/clock`` and advances simulated time by ``real_time_factor`` x 10 ms
every 10 ms of wall time (rounded to whole ``step_s``), so the planner and everything else run on its
time with ``use_sim_time:=true``; the simulated time starts at 0.

Parameters are read-only (set them at start-up). A bad parameter or grade file ends the node at start-up
with one line; SIGINT and SIGTERM end it cleanly (status 0).
"""

from __future__ import annotations

import math
import time

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from ..sim.baseline import BaselineCruiseController
from ..sim.drive import Measurement
from ..sim.plant import PlantError, VehiclePlant
from ..vehicle.loader import default_config_path, load_params
from ..vehicle.road import GradeProfile
from .runner import run
from .sim_traffic import LeadScene
from .wire import (
    INPUT_QOS,
    LEAD_GAP_TOPIC,
    LEAD_SPEED_TOPIC,
    PLAN_QOS,
    ROAD_GRADE_TOPIC,
    SEQUENCES,
    SOC_TOPIC,
    VEHICLE_SPEED_TOPIC,
    grade_to_multiarray,
)

NODE_NAME = 'vehicle_sim'
# The plan topics as the planner publishes them (PLAN_QOS: a late subscriber gets the latest plan), and the
# measurements as the planner's inputs take them: the planner's own profiles.
MEASUREMENT_QOS = INPUT_QOS
# ~/state: the same with a history of 100, so that a recorder (with a deep enough reader) gets every sample.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
ENGINE_TOPIC, MOTOR_TOPIC = SEQUENCES['engine_power_w'][0], SEQUENCES['motor_power_w'][0]
STATE_TOPIC = '~/state'
STATE_FIELDS = ('t_s', 'distance_m', 'speed_mps', 'soc', 'fuel_l', 'engine_power_w', 'motor_power_w',
                'brake_power_w', 'grade_percent', 'plan_id', 'gap_m', 'lead_speed_mps', 'collisions',
                'safety_overrides', 'plans_received', 'lockstep_timeouts')
STATE_LABEL = 'state;fields=' + ','.join(STATE_FIELDS)
FAST_TICK_S = 0.01            # wall-clock tick when the node is the clock
MAX_CATCH_UP_S = 5.0          # real time: a larger jump of the clock re-synchronises instead of simulating it


def _descriptor(description: str, float_range=None) -> ParameterDescriptor:
    d = ParameterDescriptor(description=description, read_only=True)
    if float_range is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(float_range[0]),
                                                     to_value=float(float_range[1]), step=0.0)]
    return d


# name -> (default, descriptor)
PARAMETERS = {
    'vehicle_config': ('', _descriptor('Vehicle parameter file (YAML); empty = the bundled config/vehicle.yaml.')),
    'grade_file': ('', _descriptor('Road grade CSV (header distance_m,grade_percent; linear, flat outside); '
                                   'empty = flat road.')),
    'mass_error_percent': (0.0, _descriptor('Plant mass = (1 + x/100) x the model\'s mass, %.', (-50.0, 50.0))),
    'initial_speed_mps': (60.0 / 3.6, _descriptor('Initial speed, m/s.', (1.0, 100.0))),
    'initial_soc': (0.5, _descriptor('Initial state of charge, fraction (within the battery limits).', (0.0, 1.0))),
    'step_s': (0.01, _descriptor('Plant step (simulated time), s.', (0.001, 1.0))),
    'publish_period_s': (0.1, _descriptor('Period of vehicle_speed, soc and ~/state (simulated time), s.',
                                          (0.001, 10.0))),
    'real_time_factor': (1.0, _descriptor('1 = follow the node clock in real time; otherwise publish /clock '
                                          'and run this many times faster than the wall clock.', (0.01, 1000.0))),
    'grade_preview_m': (0.0, _descriptor('Publish road_grade over this many metres ahead (0 = do not publish), m.',
                                         (0.0, 100000.0))),
    'grade_preview_step_m': (10.0, _descriptor('Sample spacing of road_grade, m.', (0.1, 1000.0))),
    'hold_speed_before_plan': (True, _descriptor('Until the first plan starts, hold the initial speed with the '
                                                 'baseline cruise controller (false: coast).')),
    'lead_cycle': ('', _descriptor('A lead vehicle driven along this cycle: hwfet, udds, us06 or a time_s,speed_mps '
                                   'CSV file; its gap and speed are published on lead_gap and lead_speed, and every '
                                   'command passes the safety filter. Empty = no lead.')),
    'lead_cycle_start_s': (0.0, _descriptor('Time of the lead cycle at the start of the simulation, s.',
                                            (0.0, 100000.0))),
    'lead_initial_gap_m': (0.0, _descriptor('Gap to the lead at the start (bumper to bumper), m; 0 = d0 + 2.1 s x '
                                            'the initial speed (the middle of the gap band).', (0.0, 10000.0))),
    'lockstep': (False, _descriptor('With its own /clock: stop at every publish period until a new plan arrives '
                                    '(at most lockstep_timeout_s of wall time), and start only once vehicle_speed '
                                    'has a subscriber: the simulation waits for the planner, as fast as it answers.')),
    'lockstep_timeout_s': (10.0, _descriptor('Lockstep: wall time to wait for a plan before going on (counted in '
                                             '~/state lockstep_timeouts), s.', (0.01, 3600.0))),
    'max_plan_age_s': (0.0, _descriptor('With lead_cycle: a plan that started more than this long ago with no newer '
                                        'one is stale, and the safe law (the ACC, through the safety filter) '
                                        'drives until the next plan starts (counted in safety_overrides); 0 = '
                                        'hold the last plan, s.', (0.0, 3600.0))),
}


class SetpointError(ValueError):
    """A setpoint array that cannot be followed."""


def parse_setpoints(msg: Float64MultiArray) -> dict:
    """Layout of a setpoint array: period_s, t0_s, plan_id, stamp_ns (None if absent), unit, values.

    Tolerant: unknown keys are ignored, ``t0_s`` defaults to 0, ``unit`` must be W if given;
    :class:`SetpointError` (a ValueError) with the reason otherwise.
    """
    if len(msg.layout.dim) != 1:
        raise SetpointError(f'expected one dimension, got {len(msg.layout.dim)}')
    dim = msg.layout.dim[0]
    name, *items = dim.label.split(';')
    if name.strip() != 'time':
        raise SetpointError(f'dimension label {dim.label!r} does not start with "time"')
    fields = {}
    for item in items:
        key, sep, value = item.partition('=')
        if sep:
            fields[key.strip()] = value.strip()
    try:
        period = float(fields['period_s'])
        t0 = float(fields.get('t0_s', 0.0))
        plan_id = int(fields['plan_id']) if 'plan_id' in fields else None
        stamp = int(fields['stamp_ns']) if 'stamp_ns' in fields else None
    except KeyError:
        raise SetpointError(f'label {dim.label!r} has no period_s') from None
    except ValueError:
        raise SetpointError(f'label {dim.label!r} has a value that is not a number') from None
    if not (math.isfinite(period) and period > 0 and math.isfinite(t0)):
        raise SetpointError(f'label {dim.label!r}: need period_s > 0 and a finite t0_s')
    if fields.get('unit', 'W') != 'W':
        raise SetpointError(f'label {dim.label!r}: unit must be W')
    values = np.asarray(msg.data, dtype=float)[msg.layout.data_offset:]
    if values.size == 0 or values.size < dim.size:
        raise SetpointError(f'dimension size {dim.size} but {values.size} values')
    values = values[:dim.size] if dim.size else values
    if not np.all(np.isfinite(values)):
        raise SetpointError('non-finite setpoints')
    return {'period_s': period, 't0_s': t0, 'plan_id': plan_id, 'stamp_ns': stamp,
            'unit': fields.get('unit', 'W'), 'values': values}


class _Plan:
    def __init__(self, plan_id, start_ns: int, period_s: float, engine_w: np.ndarray, motor_w: np.ndarray):
        self.plan_id, self.start_ns, self.period_s = plan_id, start_ns, period_s
        self.engine_w, self.motor_w = engine_w, motor_w

    def at(self, t_ns: int) -> tuple[float, float]:
        k = int(math.floor((t_ns - self.start_ns) * 1e-9 / self.period_s + 1e-9))
        k = min(max(k, 0), self.engine_w.size - 1)
        return float(self.engine_w[k]), float(self.motor_w[k])


class VehicleSimNode(Node):
    """The ``vehicle_sim`` node (see the module docstring). ``**kwargs`` go to :class:`rclpy.node.Node`.

    Raises ValueError with a one-line reason if the parameters or files do not make a plant.
    """

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        for name, (default, descriptor) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor)
        cfg = {name: self.get_parameter(name).value for name in PARAMETERS}
        try:
            params = load_params(cfg['vehicle_config'] or default_config_path())
        except (OSError, ValueError) as exc:
            name = cfg['vehicle_config'] or '(bundled)'
            raise ValueError(f'vehicle_config {name!r} cannot be loaded: {exc}') from None
        road = GradeProfile.from_csv(cfg['grade_file']) if cfg['grade_file'] else GradeProfile.flat()
        self.scene = None                 # the lead and the safety filter (.sim_traffic), with lead_cycle
        if cfg['lead_cycle']:
            self.scene = LeadScene(params, cfg['lead_cycle'], self._scene_command,
                                   initial_speed_mps=cfg['initial_speed_mps'], soc0=cfg['initial_soc'],
                                   start_s=cfg['lead_cycle_start_s'], initial_gap_m=cfg['lead_initial_gap_m'],
                                   road=road, mass_error_percent=cfg['mass_error_percent'], step_s=cfg['step_s'])
            self.plant = self.scene.car.plant
        else:
            self.plant = VehiclePlant(params, cfg['initial_speed_mps'], cfg['initial_soc'], road=road,
                                      mass_error_percent=cfg['mass_error_percent'])
        self.step_ns = int(round(cfg['step_s'] * 1e9))
        self.publish_ns = max(int(round(cfg['publish_period_s'] * 1e9)), self.step_ns)
        self.factor = float(cfg['real_time_factor'])
        self.own_clock = self.factor != 1.0
        if cfg['lockstep'] and not self.own_clock:
            raise ValueError('lockstep needs the node to be the clock: set real_time_factor to a value other than 1')
        self.lockstep, self.lockstep_timeout_s = bool(cfg['lockstep']), float(cfg['lockstep_timeout_s'])
        self.max_plan_age_ns = int(round(cfg['max_plan_age_s'] * 1e9))
        self.stale_plan_steps = 0         # plant steps the safe law drove because the plan was stale
        self.plans_received = 0           # complete plans (engine and motor arrays of one plan_id) taken
        self.lockstep_timeouts = 0
        self._awaiting: tuple[int, float] | None = None   # lockstep: (plans received, since) while waiting
        self._started = not self.lockstep
        self.holder = (BaselineCruiseController(params, cfg['initial_speed_mps'], cfg['initial_soc'])
                       if cfg['hold_speed_before_plan'] else None)
        self.active: _Plan | None = None
        self.pending: _Plan | None = None
        self._halves = {}                 # 'engine' / 'motor' -> latest parsed array
        self._last_applied = (0.0, 0.0, 0.0, self.plant.grade_percent())
        self.failed = None                # PlantError text once the plant has left the model's range

        self.create_subscription(Float64MultiArray, ENGINE_TOPIC, lambda m: self._on_setpoints('engine', m), PLAN_QOS)
        self.create_subscription(Float64MultiArray, MOTOR_TOPIC, lambda m: self._on_setpoints('motor', m), PLAN_QOS)
        self.speed_pub = self.create_publisher(Float64, VEHICLE_SPEED_TOPIC, MEASUREMENT_QOS)
        self.soc_pub = self.create_publisher(Float64, SOC_TOPIC, MEASUREMENT_QOS)
        self.state_pub = self.create_publisher(Float64MultiArray, STATE_TOPIC, STATE_QOS)
        self.preview = (cfg['grade_preview_m'], cfg['grade_preview_step_m'])
        self.grade_pub = (self.create_publisher(Float64MultiArray, ROAD_GRADE_TOPIC, MEASUREMENT_QOS)
                          if cfg['grade_preview_m'] > 0 else None)
        self.lead_pubs = None if self.scene is None else (
            self.create_publisher(Float64, LEAD_GAP_TOPIC, MEASUREMENT_QOS),
            self.create_publisher(Float64, LEAD_SPEED_TOPIC, MEASUREMENT_QOS))
        if self.own_clock:
            self.clock_pub = self.create_publisher(ClockMsg, '/clock', 10)
            self.sim_ns = 0
            self.steps_per_tick = max(1, int(round(self.factor * FAST_TICK_S * 1e9 / self.step_ns)))
            if self.lockstep:             # at least a period per tick: the planner's answer is what paces it
                self.steps_per_tick = max(self.steps_per_tick, -(-self.publish_ns // self.step_ns))
            self.timer = self.create_timer(FAST_TICK_S, self._tick_fast, clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self.sim_ns = self.get_clock().now().nanoseconds
            self.timer = self.create_timer(cfg['step_s'], self._tick_real_time)
        self.next_publish_ns = self.sim_ns
        self._publish()
        self.get_logger().info(
            f"ready: {cfg['initial_speed_mps']:.3f} m/s, SOC {cfg['initial_soc']:g}, mass error "
            f"{cfg['mass_error_percent']:g} %, road {road.source}, step {cfg['step_s']:g} s, "
            + (f'own /clock at {self.steps_per_tick * self.step_ns / (FAST_TICK_S * 1e9):g}x real time'
               if self.own_clock else 'real time on the node clock')
            + ('' if self.scene is None else f'; lead on {self.scene.name} from {self.scene.start_s:g} s, '
               f'{self.scene.measured().gap_m:.1f} m ahead, under the safety filter')
            + (', in lockstep with the plans' if self.lockstep else '')
            + f"; following {self.resolve_topic_name(ENGINE_TOPIC)} and {self.resolve_topic_name(MOTOR_TOPIC)}")

    # --- setpoints ------------------------------------------------------------------------------------

    def _on_setpoints(self, which: str, msg: Float64MultiArray) -> None:
        try:
            parsed = parse_setpoints(msg)
        except SetpointError as exc:
            self.get_logger().warning(f'ignored {which} setpoints: {exc}', throttle_duration_sec=5.0)
            return
        self._halves[which] = parsed
        engine, motor = self._halves.get('engine'), self._halves.get('motor')
        if engine is None or motor is None or engine['plan_id'] != motor['plan_id']:
            return
        del self._halves['engine'], self._halves['motor']
        if (engine['values'].size != motor['values'].size or engine['period_s'] != motor['period_s']
                or engine['stamp_ns'] != motor['stamp_ns'] or engine['t0_s'] != motor['t0_s']):
            self.get_logger().warning(f"ignored plan {engine['plan_id']}: its engine and motor arrays disagree "
                                      '(size, period, t0 or stamp)')
            return
        base = engine['stamp_ns'] if engine['stamp_ns'] is not None else self.sim_ns
        plan = _Plan(engine['plan_id'], base + int(round(engine['t0_s'] * 1e9)), engine['period_s'],
                     engine['values'], motor['values'])
        self.pending = plan
        self.plans_received += 1
        self.get_logger().debug(f"plan {plan.plan_id}: {plan.engine_w.size} samples every {plan.period_s:g} s "
                                f"from {plan.start_ns * 1e-9:.3f} s")

    def _command(self, t_ns: int, dt_s: float) -> tuple[float, float]:
        if self.pending is not None and self.pending.start_ns <= t_ns:
            self.active, self.pending = self.pending, None
        if self.active is not None:
            return self.active.at(t_ns)
        if self.holder is not None:
            st = self.plant.state
            return self.holder.command(Measurement(st.t_s, st.distance_m, st.speed_mps, st.soc),
                                       self.plant.grade_percent(), dt_s)
        return 0.0, 0.0

    # --- time -----------------------------------------------------------------------------------------

    def _scene_command(self, dt_s: float) -> tuple[float, float] | None:
        """The plan's sample now, or None (the Ego's safe law drives) where the plan is older than
        ``max_plan_age_s``."""
        command = self._command(self.sim_ns, dt_s)
        if (self.max_plan_age_ns > 0 and self.active is not None
                and self.sim_ns - self.active.start_ns > self.max_plan_age_ns):
            self.stale_plan_steps += 1
            return None
        return command

    def _advance_one_step(self) -> None:
        dt = self.step_ns * 1e-9
        if self.failed is None:
            try:
                if self.scene is not None:          # the safety filter has the last word
                    pe, pm, brake = self.scene.step()
                    self._last_applied = (pe, pm, brake, self.plant.grade_percent())
                else:
                    pe, pm = self._command(self.sim_ns, dt)
                    a = self.plant.step(pe, pm, dt)
                    self._last_applied = (a.engine_power_w, a.motor_power_w, a.brake_power_w, a.grade_percent)
            except PlantError as exc:
                self.failed = str(exc)
                self.get_logger().error(f'simulation stopped: {exc}; the state is frozen')
        self.sim_ns += self.step_ns
        while self.sim_ns >= self.next_publish_ns:
            self.next_publish_ns += self.publish_ns
            self._publish()

    def _waiting(self) -> bool:
        """Lockstep: whether the simulation waits (for its planner to appear, or for the next plan)."""
        if not self._started:
            if self.speed_pub.get_subscription_count() == 0:
                return True
            self._started = True
            self._publish()                    # the start, now that someone listens; its period runs freely
            self._awaiting, self.next_publish_ns = None, self.sim_ns + self.publish_ns     # (the first re-plan
            return False                       # comes at its end)
        if self._awaiting is None:
            return False
        count, since = self._awaiting
        if self.plans_received > count:
            self._awaiting = None
        elif time.monotonic() - since > self.lockstep_timeout_s:
            self.lockstep_timeouts += 1
            self.get_logger().warning(f'lockstep: no plan within {self.lockstep_timeout_s:g} s at '
                                      f'{self.sim_ns * 1e-9:.2f} s; going on', throttle_duration_sec=5.0)
            self._awaiting = None
        return self._awaiting is not None

    def _tick_fast(self) -> None:
        try:
            for _ in range(self.steps_per_tick):
                if self.lockstep and self._waiting():
                    break
                self._advance_one_step()
            self._publish_clock()
        except Exception:  # noqa: BLE001 - RCLError if the context's owner shuts it down mid-publish (a test)
            if self.context.ok():
                raise

    def _tick_real_time(self) -> None:
        try:
            self._tick_real_time_unguarded()
        except Exception:  # noqa: BLE001 - see _tick_fast
            if self.context.ok():
                raise

    def _tick_real_time_unguarded(self) -> None:
        now = self.get_clock().now().nanoseconds
        if now - self.sim_ns > MAX_CATCH_UP_S * 1e9 or now < self.sim_ns - self.step_ns:
            self.get_logger().warning(f'the clock jumped by {(now - self.sim_ns) * 1e-9:.3f} s: re-synchronised '
                                      'without simulating the gap', throttle_duration_sec=5.0)
            self.sim_ns = now
            self.next_publish_ns = now
            return
        while self.sim_ns + self.step_ns <= now:
            self._advance_one_step()

    # --- output ---------------------------------------------------------------------------------------

    def _publish_clock(self) -> None:
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = divmod(self.sim_ns, 1_000_000_000)
        self.clock_pub.publish(msg)

    def _publish(self) -> None:
        st = self.plant.state
        pe, pm, brake, grade = self._last_applied
        plan_id = self.active.plan_id if self.active is not None and self.active.plan_id is not None else -1
        lead = None if self.scene is None else self.scene.measured()
        values = [self.sim_ns * 1e-9, st.distance_m, st.speed_mps, st.soc, st.fuel_l, pe, pm, brake, grade,
                  float(plan_id), math.nan if lead is None else lead.gap_m,
                  math.nan if lead is None else lead.speed_mps,
                  float(0 if self.scene is None else self.scene.collisions),
                  float(0 if self.scene is None else self.scene.overrides), float(self.plans_received),
                  float(self.lockstep_timeouts)]
        if self.own_clock:
            self._publish_clock()
        state = Float64MultiArray()
        state.layout.dim = [MultiArrayDimension(label=STATE_LABEL, size=len(values), stride=len(values))]
        state.data = values
        self.state_pub.publish(state)
        if self.grade_pub is not None:
            self.grade_pub.publish(grade_to_multiarray(self.plant.road.preview(st.distance_m, *self.preview)))
        if lead is not None:
            self.lead_pubs[0].publish(Float64(data=float(lead.gap_m)))
            self.lead_pubs[1].publish(Float64(data=float(lead.speed_mps)))
        self.speed_pub.publish(Float64(data=float(st.speed_mps)))
        self.soc_pub.publish(Float64(data=float(st.soc)))
        if self.lockstep and self._started:
            self._awaiting = (self.plans_received, time.monotonic())


def main(args=None) -> int:
    """Console script ``vehicle_sim``: the node until SIGINT or SIGTERM, with the planner's process handling
    (:func:`.runner.run`: the process's own signal handlers, the context shut down after the executor stops)."""
    return run(VehicleSimNode, NODE_NAME, args, start_errors=(ValueError, ParameterException))


if __name__ == '__main__':
    raise SystemExit(main())
