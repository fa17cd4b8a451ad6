"""The node's configuration: its parameter values and the two planners they make.

:class:`Configuration` holds the values (``cfg``, name -> value), the periodic :class:`CruisePlanner` and the
closed-loop :class:`HorizonPlanner`. A parameter change is checked before it is accepted (rclpy has checked
types and ranges from the descriptors): the checks that need no planner, then a build of each planner the
change affects; the candidates replace the planners in use when the change is applied.

A build can take long (seconds; a degenerate vehicle file up to the build time-out), so the parameter
services (:mod:`.parameter_services`) set ``defer_builds``: a change that needs a build is then refused
with ``deferred`` set to what must be built; they run :meth:`Configuration.build` in a thread of their own,
put its result in ``prepared`` and set the same values again, which now takes the prepared planners. A
change made in-process (``node.set_parameters``) builds at once, on the calling thread. No ROS here but the
result type of rclpy's on-set callback.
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
        self.defer_builds = False      # set by the parameter services around a set call
        self.deferred = None           # (key, values) of the build that the last refused change needs
        self.prepared = None           # (key, (planner, horizon)) built for it
        self.building = False          # a deferred build is running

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

    @property
    def measurement_max_age_s(self) -> float | None:
        """The closed loop's limit on its measured speed's age, s of node time (None: not re-planning)."""
        period = self.replan_period_s
        return parameters.MEASUREMENT_MAX_AGE_PERIODS * period if period > 0 else None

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

    @staticmethod
    def _key(cfg: dict, changed: set) -> tuple:
        """Which planners a change needs and the values they are built from."""
        need = (bool(changed & parameters.PERIODIC_PARAMETERS), bool(changed & parameters.CLOSED_LOOP_PARAMETERS))
        names = sorted(parameters.PERIODIC_PARAMETERS | parameters.CLOSED_LOOP_PARAMETERS)
        return need, tuple((name, cfg[name]) for name in names)

    def build(self, deferred) -> tuple:
        """(key, (planner or None, horizon or None)) for a :attr:`deferred` build; :class:`ConfigError` with
        the reason. Any thread."""
        key, cfg = deferred
        (periodic, closed_loop), _values = key
        return key, (guarded_build(self.planner_factory, cfg) if periodic else None,
                     guarded_build(self.horizon_factory, cfg) if closed_loop else None)

    def validate(self, params) -> SetParametersResult:
        """rclpy's on-set callback: check ``params`` by building the planners they change (only the cheap
        checks while not configured), or take those prepared for them, or defer the build (see the module
        docstring). Never raises: any failure is a rejected change with its reason."""
        self._candidates, self.deferred = (None, None), None
        try:
            cfg = self.candidate(params)
            parameters.check_config(cfg)
            key = self._key(cfg, {p.name for p in params})
            if self.configured and any(key[0]):
                if self.prepared is not None and self.prepared[0] == key:
                    self._candidates = self.prepared[1]
                elif self.defer_builds:
                    self.deferred = (key, cfg)
                    return SetParametersResult(successful=False, reason='deferred: the planner is being built')
                else:
                    self._candidates = self.build((key, cfg))[1]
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
