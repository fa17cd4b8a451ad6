"""The node's configuration: its parameter values and the two planners they make.

:class:`Configuration` holds the values (``cfg``, name -> value), the periodic :class:`CruisePlanner` and the
closed-loop :class:`HorizonPlanner`. A parameter change is checked before it is accepted (rclpy has checked
types and ranges from the descriptors): the checks that need no planner, then a build of each planner the
change affects; the candidates replace the planners in use when the change is applied. No ROS here but
the result type of rclpy's on-set callback.
"""

from __future__ import annotations

import dataclasses
import threading

from rcl_interfaces.msg import SetParametersResult

from . import parameters
from .parameters import ConfigError, guarded_build


@dataclasses.dataclass(frozen=True)
class Applied:
    """What an applied change did: a new CruisePlanner, a new HorizonPlanner (the closed loop starts
    afresh), another re-plan period."""

    periodic: bool
    closed_loop: bool
    period: bool


class Configuration:
    """Parameter values and planners (see the module docstring). ``planner_factory(cfg)`` and
    ``horizon_factory(cfg)`` build the planners (default :func:`.parameters.build_planner`,
    :func:`.parameters.build_horizon_planner`)."""

    def __init__(self, values: dict, planner_factory=None, horizon_factory=None):
        self.cfg = dict(values)
        self.planner_factory = planner_factory or parameters.build_planner
        self.horizon_factory = horizon_factory or parameters.build_horizon_planner
        self.planner = None           # CruisePlanner, None while not configured
        self.horizon = None           # HorizonPlanner
        self.lock = threading.Lock()
        self._candidates = (None, None)

    # --- values ----------------------------------------------------------------------------------------

    @property
    def configured(self) -> bool:
        return self.planner is not None

    @property
    def replan_period_s(self) -> float:
        return float(self.cfg['replan_period_s'])

    @property
    def setpoint_period_s(self) -> float:
        return float(self.cfg['setpoint_period_s'])

    @property
    def max_input_age_s(self) -> float:
        return float(self.cfg['max_input_age_s'])

    # --- planners --------------------------------------------------------------------------------------

    def open(self) -> None:
        """Build both planners from the values (:class:`ConfigError` if they do not work)."""
        planner = guarded_build(self.planner_factory, dict(self.cfg))
        horizon = guarded_build(self.horizon_factory, dict(self.cfg))
        with self.lock:
            self.planner, self.horizon = planner, horizon

    def close(self) -> None:
        with self.lock:
            self.planner = self.horizon = None

    def candidate(self, params) -> dict:
        """The values with ``params`` (rclpy Parameters) applied."""
        cfg = dict(self.cfg)
        cfg.update({p.name: p.value for p in params if p.name in cfg})
        return cfg

    def validate(self, params) -> SetParametersResult:
        """rclpy's on-set callback: check ``params`` by building the planners they change (only the cheap
        checks while not configured). Never raises: any failure is a rejected change with its reason."""
        self._candidates = (None, None)
        try:
            cfg = self.candidate(params)
            changed = {p.name for p in params}
            parameters.check_config(cfg)
            if self.configured:
                self._candidates = (
                    guarded_build(self.planner_factory, cfg) if changed & parameters.PERIODIC_PARAMETERS else None,
                    guarded_build(self.horizon_factory, cfg) if changed & parameters.CLOSED_LOOP_PARAMETERS else None)
        except Exception as exc:  # noqa: BLE001 - ConfigError, or a value the checks did not foresee
            self._candidates = (None, None)
            reason = str(exc) if isinstance(exc, ConfigError) else f'{type(exc).__name__}: {exc}'
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def apply(self, params) -> Applied:
        """rclpy's post-set callback: take the values and the planners :meth:`validate` built for them."""
        old_period = self.replan_period_s
        planner, horizon = self._candidates
        self._candidates = (None, None)
        with self.lock:
            self.cfg = self.candidate(params)
            if planner is not None:
                self.planner = planner
            if horizon is not None:
                self.horizon = horizon
        return Applied(planner is not None, horizon is not None, self.replan_period_s != old_period)
