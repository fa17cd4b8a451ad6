"""The planner node's parameters: each declared once (default, range, description), their checks, and the
planners they make.

:data:`PARAMETERS` is the one declaration: the node declares its ROS parameters from it (descriptors with
the ranges, which rclpy enforces), and ``config/planner.yaml`` is rendered from it (:func:`planner_yaml`;
``python -m hev_cruise_planner.ros.parameters > config/planner.yaml``, and a test keeps the two equal).
:func:`check_config` holds the checks that need no planner; :func:`build_planner` and
:func:`build_horizon_planner` make the planners, with every failure a :class:`ConfigError` with a reason.
"""

from __future__ import annotations

import dataclasses
import json
import math
import textwrap
import threading

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from ..errors import InvalidRequest
from ..kinds import Mode
from ..planning.periodic import HORIZON_RANGE_S, NODES_PER_PHASE_RANGE, PERIODIC_HORIZON_S, CruisePlanner
from ..planning.receding import CLOSED_LOOP_HORIZON_RANGE_S as REPLAN_HORIZON_RANGE_S
from ..planning.receding import CLOSED_LOOP_HORIZON_S, LONGEST_PLAN_FRACTION, HorizonPlanner
from ..planning.receding import DEFAULT_MAX_WALL_TIME_S as CLOSED_LOOP_MAX_WALL_TIME_S
from ..planning.receding import DEFAULT_NODES as CLOSED_LOOP_NODES
from ..traffic.pg_follower import DEFAULT_MIN_CYCLE_SAVING_PERCENT
from ..vehicle.loader import default_config_path, load_params
from ..vehicle.road import MAX_GRADE_PERCENT

MAX_SAMPLES = 200_000        # horizon_s / setpoint_period_s + 1 may not exceed this (1.6 MB per message)
REPLAN_BUDGET_FRACTION = 0.8               # a re-plan's wall-time budget: this share of the period, <= max_wall_time_s
BUILD_TIMEOUT_S = 30.0       # a planner that takes longer to build is rejected (normal: 0.2-1 s)
# The closed loop's measured speed may be this many re-plan periods old at most (node clock): older, the loop
# has lost its plant and publishes nothing until a fresh one arrives.
MEASUREMENT_MAX_AGE_PERIODS = 3


class ConfigError(ValueError):
    """Parameters that do not make a working planner (bad mode, vehicle file, grid size...)."""


@dataclasses.dataclass(frozen=True)
class Declaration:
    """One ROS parameter of the node. ``value_range`` (inclusive) has the default's type (float or int);
    ``constraint`` is the rest of the rule, in words; ``periodic`` / ``closed_loop``: a change rebuilds the
    CruisePlanner / the closed-loop HorizonPlanner (and restarts the closed loop)."""

    name: str
    default: object
    description: str
    value_range: tuple | None = None
    constraint: str = ''
    periodic: bool = False
    closed_loop: bool = False

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, additional_constraints=self.constraint)
        if self.value_range is not None and isinstance(self.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(self.value_range[0]),
                                                         to_value=float(self.value_range[1]), step=0.0)]
        elif self.value_range is not None:
            d.integer_range = [IntegerRange(from_value=int(self.value_range[0]), to_value=int(self.value_range[1]),
                                            step=1)]
        return d

    def rule(self) -> str:
        """The range and constraint in words, for the parameter file."""
        parts = [f'range [{self.value_range[0]:g}, {self.value_range[1]:g}]'] if self.value_range else []
        parts += [self.constraint] if self.constraint else []
        text = '; '.join(parts)
        return text[:1].upper() + text[1:] + '.' if text else ''


_MODES = ' or '.join(repr(str(m)) for m in Mode)

PARAMETERS = {d.name: d for d in (
    Declaration('mode', str(Mode.FREE),
                f"Cruise mode: '{Mode.FREE}' (mean speed = target, speed may pulse: Speed-PnG) or '{Mode.FIXED}' "
                '(speed held at the target, the battery pulses: SOC-PnG).',
                constraint='one of: ' + ', '.join(str(m) for m in Mode), periodic=True, closed_loop=True),
    Declaration('horizon_s', 0.0, 'Plan length t_f, s. 0 = the mode default (20 s free, 100 s fixed).',
                (0.0, HORIZON_RANGE_S[1]), f'0 or {HORIZON_RANGE_S[0]:g}..{HORIZON_RANGE_S[1]:g} s', periodic=True),
    Declaration('nodes_per_phase', 15, 'LGL collocation points per phase (two phases, pulse and glide).',
                NODES_PER_PHASE_RANGE, periodic=True),
    Declaration('setpoint_period_s', 0.1,
                "Sample period of the published setpoint sequences, s (also in each array's dimension label).",
                (0.001, 10.0), f'horizon / period + 1 <= {MAX_SAMPLES} samples'),
    Declaration('vehicle_config', '',
                'Path of the vehicle parameter file (YAML, see config/vehicle.yaml). Empty = the bundled file.',
                constraint='a file that hev_cruise_planner.vehicle.loader.load_params accepts',
                periodic=True, closed_loop=True),
    Declaration('max_iter', 3000, 'IPOPT iteration limit per start.', (1, 100000), periodic=True, closed_loop=True),
    Declaration('max_wall_time_s', 30.0,
                'Wall-clock budget of one solve, s; a solve that exceeds it fails (success=false).',
                (0.001, 3600.0), periodic=True, closed_loop=True),
    Declaration('max_input_age_s', 5.0,
                'Inputs older than this (s, steady clock) are refused as stale_input, and /diagnostics reports '
                'ERROR when no valid input arrived for this long. 0 = off.', (0.0, 3600.0)),
    Declaration('replan_period_s', 0.0,
                'Closed loop: re-plan every this many seconds of node time (ROS time, use_sim_time honoured) from '
                'the latest vehicle_speed and soc with the receding-horizon planner and publish each plan; '
                '~/solve then makes a closed-loop plan at once. 0 = off: plan only on ~/solve, the periodic problem.',
                (0.0, 3600.0), closed_loop=True),
    Declaration('replan_horizon_s', CLOSED_LOOP_HORIZON_S,
                'Closed loop: nominal plan horizon, s (the plan holds round(horizon / period) pulse-glide cycles of '
                'the periodic orbit after the current phase; free mode lets it run 0.5..2 x this).',
                REPLAN_HORIZON_RANGE_S, closed_loop=True),
    Declaration('replan_nodes_per_phase', CLOSED_LOOP_NODES, 'Closed loop: LGL collocation points per phase.',
                NODES_PER_PHASE_RANGE, closed_loop=True),
    Declaration('follow_min_cycle_saving_percent', DEFAULT_MIN_CYCLE_SAVING_PERCENT,
                'In traffic (closed loop with a lead or a speed limit): the follower plans pulse and glide only where '
                'the periodic orbit at its target saves at least this much fuel on holding that speed, per cent; '
                'elsewhere it follows with the ACC law.', (0.0, 100.0)),
    Declaration('road_grade_percent', 0.0,
                'Closed loop: constant road grade, per cent (positive uphill), used while no fresh road_grade '
                'preview is at hand (a preview wins while it is younger than max_input_age_s).',
                (-MAX_GRADE_PERCENT, MAX_GRADE_PERCENT)),
)}
PERIODIC_PARAMETERS = frozenset(name for name, d in PARAMETERS.items() if d.periodic)
CLOSED_LOOP_PARAMETERS = frozenset(name for name, d in PARAMETERS.items() if d.closed_loop)


def defaults() -> dict:
    return {name: d.default for name, d in PARAMETERS.items()}


# --- checks ------------------------------------------------------------------------------------------

def mode_of(cfg: dict) -> Mode:
    try:
        return Mode(cfg['mode'])
    except ValueError:
        raise ConfigError(f"mode must be {_MODES}, got {cfg['mode']!r}") from None


def horizon_of(cfg: dict) -> float:
    """The periodic plan's length, s: horizon_s, or the mode's default for 0."""
    return float(cfg['horizon_s']) or PERIODIC_HORIZON_S[mode_of(cfg)]


def _samples(length_s: float, period_s: float) -> int:
    return math.floor(length_s / period_s + 1e-9) + 1


def check_config(cfg: dict) -> None:
    """The checks that need no planner: mode, horizon range, sample count. :class:`ConfigError` if bad."""
    horizon = horizon_of(cfg)
    if not HORIZON_RANGE_S[0] <= horizon <= HORIZON_RANGE_S[1]:
        raise ConfigError(f'horizon_s must be 0 (the mode default) or in [{HORIZON_RANGE_S[0]:g}, '
                          f'{HORIZON_RANGE_S[1]:g}] s, got {horizon:g}')
    period = float(cfg['setpoint_period_s'])
    samples = _samples(horizon, period)
    if samples > MAX_SAMPLES:
        raise ConfigError(f'horizon {horizon:g} s / setpoint_period_s {period:g} s gives {samples} samples, '
                          f'more than {MAX_SAMPLES}; raise setpoint_period_s or shorten horizon_s')
    if float(cfg['replan_period_s']) > 0:
        longest = LONGEST_PLAN_FRACTION * float(cfg['replan_horizon_s'])
        samples = _samples(longest, period)
        if samples > MAX_SAMPLES:
            raise ConfigError(f'closed-loop plans up to {longest:g} s / setpoint_period_s {period:g} s give {samples} '
                              f'samples, more than {MAX_SAMPLES}; raise setpoint_period_s or shorten replan_horizon_s')


def replan_budget_s(cfg: dict) -> float:
    """Wall-time budget of one closed-loop plan, s: REPLAN_BUDGET_FRACTION of the re-plan period (the
    horizon planner's own 0.8 s when re-planning is off), at most max_wall_time_s. On time: when the budget
    runs out the planner returns its hold plan, so a re-plan always gives setpoints."""
    period = float(cfg['replan_period_s'])
    share = REPLAN_BUDGET_FRACTION * period if period > 0 else CLOSED_LOOP_MAX_WALL_TIME_S
    return min(float(cfg['max_wall_time_s']), share)


# --- the planners --------------------------------------------------------------------------------------

def _load_vehicle(cfg: dict):
    path = cfg['vehicle_config']
    try:
        return load_params(path or default_config_path())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"vehicle_config {path or '(bundled)'!r} cannot be loaded: {exc}") from None


def build_planner(cfg: dict) -> CruisePlanner:
    """A CruisePlanner from node parameter values; :class:`ConfigError` with a reason if they do not work."""
    check_config(cfg)
    vehicle = _load_vehicle(cfg)
    try:
        return CruisePlanner(vehicle, mode=mode_of(cfg), horizon_s=float(cfg['horizon_s']) or None,
                             nodes_per_phase=int(cfg['nodes_per_phase']), max_iter=int(cfg['max_iter']),
                             max_wall_time_s=float(cfg['max_wall_time_s']))
    except InvalidRequest as exc:
        raise ConfigError(str(exc)) from None


def build_horizon_planner(cfg: dict) -> HorizonPlanner:
    """The closed-loop HorizonPlanner from node parameter values (cheap: its NLPs are built per target
    speed by the closed loop); :class:`ConfigError` with a reason if they do not work."""
    check_config(cfg)
    vehicle = _load_vehicle(cfg)
    try:
        return HorizonPlanner(vehicle, mode_of(cfg), float(cfg['replan_horizon_s']),
                              nodes_per_phase=int(cfg['replan_nodes_per_phase']), max_iter=int(cfg['max_iter']),
                              max_wall_time_s=replan_budget_s(cfg))
    except InvalidRequest as exc:
        raise ConfigError(str(exc)) from None


def guarded_build(factory, cfg: dict, timeout_s: float = BUILD_TIMEOUT_S):
    """``factory(cfg)`` with every failure as :class:`ConfigError`: no parameter value may kill the node.

    ``build_planner`` raises ConfigError for everything it knows; anything else is a vehicle file or value
    the core did not foresee, reported with its type so it can be fixed. A build that takes more than
    ``timeout_s`` (the seed solves of a degenerate vehicle can run for minutes) is rejected too; its thread
    is left to finish in the background and its result is dropped. Blocks the calling thread.
    """
    result = {}

    def build():
        try:
            result['planner'] = factory(cfg)
        except Exception as exc:  # noqa: BLE001 - last-resort guard, see docstring
            result['error'] = exc

    thread = threading.Thread(target=build, name='hev_cruise_planner_build', daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise ConfigError(f'building the planner took more than {timeout_s:g} s (a vehicle file that makes no '
                          'physical sense?); the configuration is unchanged')
    exc = result.get('error')
    if isinstance(exc, ConfigError):
        raise exc
    if exc is not None:
        raise ConfigError(f'these parameters do not make a working planner ({type(exc).__name__}: '
                          f'{" ".join(str(exc).split())})') from None
    return result['planner']


# --- the parameter file --------------------------------------------------------------------------------

YAML_HEADER = """\
# ROS 2 parameters of the hev_cruise_planner node, with their defaults (docs/node.md describes them).
# Generated from hev_cruise_planner/ros/parameters.py (python -m hev_cruise_planner.ros.parameters); edit there.
#   planner --ros-args --params-file config/planner.yaml
#   ros2 run hev_cruise_planner planner --ros-args --params-file \\
#       $(ros2 pkg prefix hev_cruise_planner)/share/hev_cruise_planner/config/planner.yaml
# Floating-point parameters must be written with a decimal point (20.0, not 20): their type is double.
"""


def _yaml_value(value) -> str:
    if isinstance(value, str):
        return value if value.isidentifier() else json.dumps(value)
    return repr(value)


def planner_yaml(node_name: str = 'hev_cruise_planner') -> str:
    """``config/planner.yaml``: every parameter with its default, description and range."""
    lines = [YAML_HEADER.rstrip('\n'), f'{node_name}:', '  ros__parameters:']
    for d in PARAMETERS.values():
        text = f'{d.description} {d.rule()}'.strip()
        lines += textwrap.wrap(text, width=110, initial_indent='    # ', subsequent_indent='    # ')
        lines.append(f'    {d.name}: {_yaml_value(d.default)}')
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    print(planner_yaml(), end='')
