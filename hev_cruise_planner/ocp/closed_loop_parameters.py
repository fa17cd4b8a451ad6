"""The closed-loop family's run-time data as CasADi parameters of its NLP, and their values.

A closed-loop NLP (a :class:`~.problem.ProblemSpec` with ``closed_loop`` set) has, after the target speed
and SOC_0 that every NLP of the project has, the parameters named in ``CLOSED_LOOP_PARAMETERS`` (the
measured speed, the terminal set, the speed and SOC bands, ...) and then the grade preview, per cent
(docs/closed_loop.md). :class:`ClosedLoopParameters` holds their symbols while the NLP is assembled
(:mod:`.nlp_assembly`); :func:`parameter_vector` gives the values of a call.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .problem import CLOSED_LOOP_PARAMETERS, ProblemSpec


@dataclass
class ClosedLoopParameters:
    """The closed-loop family's CasADi parameters (names: CLOSED_LOOP_PARAMETERS) and the grade preview,
    with the target speed they are used with."""

    target: ca.SX
    symbols: dict
    grade: ca.SX

    @classmethod
    def make(cls, target, n_grade: int) -> 'ClosedLoopParameters':
        return cls(target, {name: ca.SX.sym(name) for name in CLOSED_LOOP_PARAMETERS},
                   ca.SX.sym('grade_percent', n_grade))

    def __getitem__(self, name):
        return self.symbols[name]

    def vector(self):
        return ca.vertcat(*[self.symbols[n] for n in CLOSED_LOOP_PARAMETERS], self.grade)



def parameter_vector(spec: ProblemSpec, target_speed_mps: float, soc0: float, parameters=None) -> list[float]:
    """The NLP's parameter values: target speed, SOC_0 and (closed loop) CLOSED_LOOP_PARAMETERS then
    the grade preview. Raises ValueError if a closed-loop NLP gets the wrong number of them."""
    p = [float(target_speed_mps), float(soc0)]
    if spec.closed_loop is not None:
        extra = np.asarray(parameters, dtype=float).ravel()
        if extra.size != spec.closed_loop.n_parameters:
            raise ValueError(f'closed-loop NLP needs {spec.closed_loop.n_parameters} parameters, '
                             f'got {extra.size}')
        p = p + extra.tolist()
    return p
