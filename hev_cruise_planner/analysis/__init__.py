"""The study of paper Sections IV-VI: sweeps, break-even speeds, the Section V mechanism, Rules A and B.

Pure Python on top of the core (:mod:`hev_cruise_planner.planner`, :mod:`.transcription`, :mod:`.model`).
"""

from .breakeven import bisect_break_even, bracket
from .common import StrategyResult, pulse_metrics, solve_spec
from .mechanism import (demand_power_w, eta_soc, mechanism_table, optimal_pulse_power, round_trip,
                        soc_png_break_even_eq31_kmh, soc_png_break_even_eq32_kmh, speed_png_break_even_kmh)
from .rules import RULE_HORIZON_S, rule_a_spec, rule_b_spec, solve_rule_a, solve_rule_b
from .sweeps import Progress, Task, make_executor, planner_for, run_task, run_tasks, sweep
from .variants import solve_soc_png_fixed_power

__all__ = [
    'StrategyResult', 'Task', 'Progress', 'RULE_HORIZON_S', 'bisect_break_even', 'bracket', 'demand_power_w',
    'eta_soc', 'make_executor', 'mechanism_table', 'optimal_pulse_power', 'planner_for', 'pulse_metrics',
    'round_trip', 'rule_a_spec', 'rule_b_spec', 'run_task', 'run_tasks', 'soc_png_break_even_eq31_kmh',
    'soc_png_break_even_eq32_kmh', 'solve_rule_a', 'solve_rule_b', 'solve_soc_png_fixed_power', 'solve_spec',
    'speed_png_break_even_kmh', 'sweep',
]
