"""What goes over the wire: the planner's names, QoS profiles and the array layouts it reads and writes.

Everything a client, the planner node and ``vehicle_sim`` must agree on, and nothing else (no node here):

- names: :data:`NODE_NAME`, the input topics, the six setpoint sequences (:data:`SEQUENCES`),
  ``~/plan_info``, ``~/solve``, ``/diagnostics``;
- QoS profiles: :data:`PLAN_QOS` (latched plans), :data:`INPUT_QOS`, :data:`SERVICE_QOS`,
  :data:`DIAGNOSTICS_QOS`;
- one codec for the one-dimensional ``std_msgs/Float64MultiArray`` layouts: the setpoint layout
  (:func:`layout_label`, :func:`to_multiarray`, :func:`parse_layout`) and the ``road_grade`` layout
  (:func:`parse_grade`, :func:`grade_to_multiarray`; the label itself is :mod:`..vehicle.road`'s), and the
  ``speed_limit`` layout, labelled like it with ``unit=m/s`` (:func:`speed_limit_label`, :func:`parse_speed_limit`,
  :func:`speed_limit_to_multiarray`).
"""

from __future__ import annotations

import array

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from ..vehicle.road import GradePreview, layout_fields, parse_layout_label
from ..vehicle.road import layout_label as distance_label

NODE_NAME = 'hev_cruise_planner'

# Inputs (std_msgs/Float64 unless said otherwise), relative names.
TARGET_SPEED_TOPIC = 'target_speed'      # m/s
SOC_TOPIC = 'soc'                        # fraction 0..1
VEHICLE_SPEED_TOPIC = 'vehicle_speed'    # m/s, the measured speed (closed loop)
ROAD_GRADE_TOPIC = 'road_grade'          # Float64MultiArray, per cent over distance ahead (closed loop)
LEAD_GAP_TOPIC = 'lead_gap'              # m, the lead's rear bumper to the ego's front bumper (closed loop)
LEAD_SPEED_TOPIC = 'lead_speed'          # m/s, the lead's speed (closed loop)
SPEED_LIMIT_TOPIC = 'speed_limit'        # Float64MultiArray, m/s over distance ahead (closed loop)

# Published sequences: plan key (Plan.resample) -> (topic, unit).
SEQUENCES = {
    'engine_power_w': ('engine_power_setpoints', 'W'),
    'motor_power_w': ('motor_power_setpoints', 'W'),
    'speed_mps': ('speed_setpoints', 'm/s'),
    'soc': ('soc_setpoints', '1'),
    'engine_speed_radps': ('engine_speed_setpoints', 'rad/s'),
    'cvt_ratio': ('cvt_ratio_setpoints', '1'),
}
# Published with the plans made with a lead only: the gap each plan predicts, m (same layout, same plan_id).
GAP_SEQUENCE = ('gap_m', 'gap_setpoints', 'm')
PLAN_INFO_TOPIC = '~/plan_info'
SOLVE_SERVICE = '~/solve'
DIAGNOSTICS_TOPIC = '/diagnostics'

# Plan topics: reliable, transient local, depth 1 -> a controller that starts late still gets the plan.
PLAN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Inputs: reliable, volatile, keep the last one. Volatile matches both volatile and transient-local
# publishers; reliable does not match best-effort publishers (see docs/node.md).
INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# ~/solve: a deep history on both sides. With Fast DDS every client's response reader sees the answers to
# all clients of the service, so a shallow client history can lose its own answer when several clients
# call at once (docs/node.md, "Several clients"); clients should use SERVICE_QOS too.
SERVICE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)

LAYOUT_NAME = 'time'          # the dimension name of a setpoint array


# --- one dimension ---------------------------------------------------------------------------------

def _one_dimension(msg: Float64MultiArray) -> tuple[MultiArrayDimension, np.ndarray]:
    """The single dimension of an array and its values; ValueError unless there is exactly one dimension
    whose size is the number of values after ``data_offset``."""
    if len(msg.layout.dim) != 1:
        raise ValueError(f'expected one dimension, got {len(msg.layout.dim)}')
    dim = msg.layout.dim[0]
    values = np.asarray(msg.data, dtype=float)[msg.layout.data_offset:]
    if values.size != dim.size:
        raise ValueError(f'dimension size {dim.size} but {values.size} values')
    return dim, values


def _labelled(values, label: str) -> Float64MultiArray:
    msg = Float64MultiArray()
    values = np.ascontiguousarray(values, dtype=np.float64)
    n = int(values.size)
    msg.layout.dim = [MultiArrayDimension(label=label, size=n, stride=n)]
    msg.layout.data_offset = 0
    msg.data = array.array('d', values.tobytes())
    return msg


# --- setpoint sequences ----------------------------------------------------------------------------

def layout_label(period_s: float, plan_id: int, unit: str, stamp_ns: int = 0) -> str:
    """Label of the one dimension of a setpoint array:
    ``time;period_s=0.1;t0_s=0.0;stamp_ns=1700000000000000000;plan_id=3;unit=W``.

    Sample ``k`` (``0 <= k < size``) is the value at ``t0_s + k * period_s`` seconds after the plan's
    start, which is ``stamp_ns`` nanoseconds on the node's clock (ROS time: wall time, or ``/clock`` with
    ``use_sim_time``). ``plan_id`` is the same on every sequence and on ``~/plan_info`` of one plan.
    """
    return (f'{LAYOUT_NAME};period_s={float(period_s)!r};t0_s=0.0;stamp_ns={int(stamp_ns)};'
            f'plan_id={int(plan_id)};unit={unit}')


def to_multiarray(values: np.ndarray, period_s: float, plan_id: int, unit: str,
                  stamp_ns: int = 0) -> Float64MultiArray:
    """A setpoint sequence as the planner publishes it (:func:`layout_label`)."""
    return _labelled(values, layout_label(period_s, plan_id, unit, stamp_ns))


def parse_layout(msg: Float64MultiArray) -> dict:
    """Inverse of :func:`to_multiarray` for a received array: period_s, t0_s, stamp_ns, plan_id, unit, size,
    stride, values. ValueError with the reason if it is not a setpoint array."""
    dim, values = _one_dimension(msg)
    name, *items = dim.label.split(';')
    if name != LAYOUT_NAME:
        raise ValueError(f'dimension label {dim.label!r} does not start with {LAYOUT_NAME!r}')
    fields = dict(item.split('=', 1) for item in items)
    return {'period_s': float(fields['period_s']), 't0_s': float(fields.get('t0_s', 0.0)),
            'stamp_ns': int(fields.get('stamp_ns', 0)), 'plan_id': int(fields['plan_id']),
            'unit': fields.get('unit', ''), 'size': int(dim.size), 'stride': int(dim.stride), 'values': values}


# --- road grade ------------------------------------------------------------------------------------

def parse_grade(msg: Float64MultiArray) -> GradePreview:
    """A ``road_grade`` array (label :func:`..vehicle.road.layout_label`, per cent) as a preview ahead of the
    vehicle, at least two samples; ValueError with the reason otherwise."""
    dim, values = _one_dimension(msg)
    if values.size < 2:
        raise ValueError(f'need at least two samples, got {values.size}')
    return parse_layout_label(dim.label, values)


def grade_to_multiarray(preview: GradePreview) -> Float64MultiArray:
    """A grade preview as ``vehicle_sim`` publishes it on ``road_grade``."""
    return _labelled(preview.values, preview.label())


# --- speed limit -----------------------------------------------------------------------------------

SPEED_LIMIT_UNIT = 'm/s'
MAX_SPEED_LIMIT_MPS = 300.0 / 3.6


def speed_limit_label(step_m: float, s0_m: float = 0.0) -> str:
    """``distance;step_m=10.0;s0_m=0.0;unit=m/s``: the one dimension of a ``speed_limit`` array (sample k is the
    limit from ``s0_m + k step_m`` metres ahead of the vehicle to the next sample; the last holds beyond)."""
    return distance_label(step_m, s0_m, SPEED_LIMIT_UNIT)


def parse_speed_limit(msg: Float64MultiArray) -> tuple[float, float, np.ndarray]:
    """A ``speed_limit`` array: (step_m, s0_m, limits m/s), at least one sample, every limit finite and in
    (0, 300 km/h]; ValueError with the reason otherwise."""
    dim, values = _one_dimension(msg)
    fields = layout_fields(dim.label, 'speed limit')
    if fields.get('unit') != SPEED_LIMIT_UNIT:
        raise ValueError(f'speed limit label {dim.label!r}: unit must be {SPEED_LIMIT_UNIT}')
    try:
        step, s0 = float(fields['step_m']), float(fields.get('s0_m', 0.0))
    except KeyError:
        raise ValueError(f'speed limit label {dim.label!r} has no step_m') from None
    except ValueError:
        raise ValueError(f'speed limit label {dim.label!r}: step_m or s0_m is not a number') from None
    if not (np.isfinite(step) and step > 0 and np.isfinite(s0) and s0 >= 0):
        raise ValueError(f'speed limit label {dim.label!r}: need step_m > 0 and s0_m >= 0, finite')
    if values.size < 1:
        raise ValueError('speed limit: no samples')
    if not (np.all(np.isfinite(values)) and np.all(values > 0) and np.all(values <= MAX_SPEED_LIMIT_MPS)):
        raise ValueError(f'speed limit: every limit must be finite and in (0, {MAX_SPEED_LIMIT_MPS:.2f}] m/s')
    return step, s0, values


def speed_limit_to_multiarray(limits_mps, step_m: float, s0_m: float = 0.0) -> Float64MultiArray:
    """A speed-limit preview as a publisher sends it on ``speed_limit``."""
    return _labelled(limits_mps, speed_limit_label(step_m, s0_m))
