"""The study of paper Sections IV-VI: sweeps, break-even speeds, the Section V mechanism, Rules A and B.

Pure Python on top of the core (:mod:`hev_cruise_planner.planning.periodic`, :mod:`.transcription`, :mod:`.model`).
"""

from .breakeven import THRESHOLD_PERCENT, bisect_break_even, bracket
from .common import StrategyResult, pulse_metrics, solve_spec
from .mechanism import (
    demand_power_w,
    eta_soc,
    mechanism_table,
    optimal_pulse_power,
    round_trip,
    soc_png_break_even_eq31_kmh,
    soc_png_break_even_eq32_kmh,
    speed_png_break_even_kmh,
)
from .rules import RULE_HORIZON_S, rule_a_spec, rule_b_spec, solve_rule_a, solve_rule_b, solve_rule_over_caps
from .sweeps import (
    Progress,
    Task,
    break_even_tasks,
    make_executor,
    planner_for,
    refine_break_even,
    run_task,
    run_tasks,
    sweep,
)
from .variants import solve_soc_png_fixed_power

__all__ = [
    'Progress', 'RULE_HORIZON_S', 'StrategyResult', 'THRESHOLD_PERCENT', 'Task', 'bisect_break_even',
    'break_even_tasks', 'bracket', 'demand_power_w', 'eta_soc', 'make_executor', 'mechanism_table',
    'optimal_pulse_power', 'planner_for', 'pulse_metrics', 'refine_break_even', 'round_trip', 'rule_a_spec',
    'rule_b_spec', 'run_task', 'run_tasks', 'soc_png_break_even_eq31_kmh', 'soc_png_break_even_eq32_kmh',
    'solve_rule_a', 'solve_rule_b', 'solve_rule_over_caps', 'solve_soc_png_fixed_power', 'solve_spec',
    'speed_png_break_even_kmh', 'sweep',
]
