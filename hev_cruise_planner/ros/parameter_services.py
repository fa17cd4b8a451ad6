"""The planner node's parameter services: rclpy's six (``~/describe_parameters``, ``~/get_parameters``,
``~/get_parameter_types``, ``~/list_parameters``, ``~/set_parameters``, ``~/set_parameters_atomically``;
the node is made with ``start_parameter_services=False``), answered the same way except in two points:

- a set request whose values need a new planner (``vehicle_config``, ``mode``, ...) is answered when the
  planner has been built in a thread of its own, or refused: the executor thread goes on serving ``~/solve``
  (with the old planners), the inputs, the other parameter services and ``/diagnostics`` meanwhile. One such
  build at a time: a second change that needs one is refused as busy until the first is answered;
- a malformed parameter (a ``ParameterValue`` of a type rclpy does not know, which makes rclpy's own
  service raise and never answer) gets a failure with the reason.

The services run in their own reentrant callback group, so a set request awaiting its build holds up no
other callback.
"""

from __future__ import annotations

from rcl_interfaces.msg import ListParametersResult, SetParametersResult
from rcl_interfaces.srv import (
    DescribeParameters,
    GetParameters,
    GetParameterTypes,
    ListParameters,
    SetParameters,
    SetParametersAtomically,
)
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterNotDeclaredException, ParameterUninitializedException
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_parameters

from .jobs import one_line
from .worker import call_in_thread

BUSY_BUILDING = ('busy: a planner is being built for another parameter change; set this one again when that '
                 'change has been answered')
CHANGED_DURING_BUILD = 'the configuration changed while the planner was being built; set the parameters again'


def _failure(reason: str) -> SetParametersResult:
    return SetParametersResult(successful=False, reason=reason)


def decode(msg) -> Parameter | SetParametersResult:
    """An rcl_interfaces/Parameter message as an rclpy Parameter, or a failure saying why it is not one."""
    try:
        return Parameter.from_parameter_msg(msg)
    except (ValueError, TypeError, AttributeError) as exc:
        return _failure(f'parameter {msg.name!r} is malformed (its value has type {msg.value.type}: '
                        f'{type(exc).__name__}: {one_line(exc)}); nothing was set')


class ParameterServices:
    """The six parameter services of ``node`` (a :class:`.node.PlannerInterfaceMixin` host): its
    ``config`` (:class:`.configuration.Configuration`) builds the planners, ``wake`` wakes its executor."""

    def __init__(self, node, wake):
        self._node, self._wake = node, wake
        group = ReentrantCallbackGroup()
        name = node.get_name()
        for srv_type, suffix, callback in (
                (DescribeParameters, 'describe_parameters', self._describe),
                (GetParameters, 'get_parameters', self._get),
                (GetParameterTypes, 'get_parameter_types', self._get_types),
                (ListParameters, 'list_parameters', self._list),
                (SetParameters, 'set_parameters', self._set_each),
                (SetParametersAtomically, 'set_parameters_atomically', self._set_atomically)):
            node.create_service(srv_type, f'{name}/{suffix}', callback, qos_profile=qos_profile_parameters,
                                callback_group=group)

    # --- as rclpy answers them ----------------------------------------------------------------------

    def _describe(self, request, response):
        try:
            response.descriptors = [self._node.describe_parameter(name) for name in request.names]
        except ParameterNotDeclaredException:
            response.descriptors = []
        return response

    def _get(self, request, response):
        try:
            response.values = [self._node.get_parameter(name).get_parameter_value() for name in request.names]
        except (ParameterNotDeclaredException, ParameterUninitializedException):
            response.values = []
        return response

    def _get_types(self, request, response):
        try:
            response.types = [self._node.get_parameter_type(name) for name in request.names]
        except ParameterNotDeclaredException:
            response.types = []
        return response

    def _list(self, request, response):
        try:
            response.result = self._node.list_parameters(request.prefixes, request.depth)
        except (TypeError, ValueError):
            response.result = ListParametersResult()
        return response

    # --- setting --------------------------------------------------------------------------------------

    async def _set_each(self, request, response):
        """Each parameter on its own, as rclpy does; a malformed one fails alone."""
        for msg in request.parameters:
            param = decode(msg)
            response.results.append(param if isinstance(param, SetParametersResult) else await self.set([param]))
        return response

    async def _set_atomically(self, request, response):
        params = [decode(msg) for msg in request.parameters]
        bad = next((p for p in params if isinstance(p, SetParametersResult)), None)
        response.result = bad if bad is not None else await self.set(params)
        return response

    def _set_now(self, params) -> SetParametersResult:
        """rclpy's set (descriptor checks, the node's on-set and post-set callbacks), a build deferred."""
        config = self._node.config
        config.defer_builds = True
        try:
            return self._node.set_parameters_atomically(params)
        except ParameterNotDeclaredException as exc:
            return _failure(str(exc))
        finally:
            config.defer_builds = False

    async def set(self, params) -> SetParametersResult:
        """Set ``params`` all or nothing; when they need a new planner, build it in a thread first."""
        config = self._node.config
        if config.building:
            return _failure(BUSY_BUILDING)
        result = self._set_now(params)
        deferred = config.deferred
        if deferred is None:
            return result
        config.building = True
        try:
            built = await call_in_thread(lambda: config.build(deferred), self._wake)
        finally:
            config.building = False
        if isinstance(built, Exception):
            reason = one_line(built)
            self._node.get_logger().warning(f"rejected parameter change ({', '.join(p.name for p in params)}): "
                                            f'{reason}')
            return _failure(reason)
        config.prepared = built
        result = self._set_now(params)
        config.prepared = None
        return _failure(CHANGED_DURING_BUILD) if config.deferred is not None else result
