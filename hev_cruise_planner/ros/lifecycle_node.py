"""The planner as a managed (lifecycle) node, for stacks that bring nodes up in order.

Same interface and behaviour as :class:`hev_cruise_planner.ros.node.CruisePlannerNode` (topics, ~/solve,
parameters, /diagnostics), driven by the standard lifecycle services (``~/change_state``, ``~/get_state``):

- configure: builds the planner from the parameters (FAILURE with the reason logged if they do not work)
  and creates the topics, ``~/solve`` and the diagnostics;
- activate: ``~/solve`` plans and publishes; while inactive it answers ``success=false`` with
  ``error_kind: inactive`` and /diagnostics says WARN ``inactive``;
- deactivate: back to refusing; cleanup and shutdown: release the planner and every entity.

Console script ``planner_lifecycle``; the plain node stays the default of ``planner``.
"""

from __future__ import annotations

from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from .node import PlannerInterfaceMixin
from .parameters import ConfigError
from .runner import run
from .wire import NODE_NAME, SOLVE_SERVICE


class CruisePlannerLifecycleNode(PlannerInterfaceMixin, LifecycleNode):
    """Lifecycle variant; starts unconfigured. ``planner_factory`` and ``**kwargs`` as for the plain node."""

    def __init__(self, node_name: str = NODE_NAME, planner_factory=None, horizon_factory=None, **kwargs):
        kwargs['start_parameter_services'] = False              # the node's own (.parameter_services)
        super().__init__(node_name, **kwargs)
        self._init_interface(planner_factory, horizon_factory)
        self._active = False
        self.get_logger().info('unconfigured: configure, then activate, through ~/change_state')

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._open()
        except ConfigError as exc:
            self.get_logger().error(f'configure failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        cfg = self.config.cfg
        self.get_logger().info(f"configured: mode={cfg['mode']} horizon={self.config.planner.horizon_s:g} s")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = True
        self.get_logger().info(f'active: call {self.resolve_service_name(SOLVE_SERVICE)}')
        self._maybe_prepare()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self):
        self._close()
        return super().destroy_node()


def main(args=None) -> int:
    """Console script ``planner_lifecycle``."""
    return run(CruisePlannerLifecycleNode, 'planner_lifecycle', args, start_errors=(ConfigError, ParameterException))


if __name__ == '__main__':
    raise SystemExit(main())
