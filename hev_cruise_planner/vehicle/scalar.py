"""Scalar arithmetic with branches, written once for Python floats and for CasADi SX.

The plant's limits and step and the baseline cruise control (:mod:`.plant`, :mod:`.drive`) branch on the
state. They are written against one of two sets of operations, passed as ``ops``:

- :data:`FLOAT` works on Python floats: min/max, and a branch is taken lazily (``select`` calls only the
  chosen one), as plain ``if`` statements would (``where`` picks one of two values already computed);
- :class:`SXOps` works on CasADi SX: fmin/fmax, and both branches are built and one is selected
  (``if_else``), so that the same code traces into a CasADi function (the hold candidate of
  :mod:`~hev_cruise_planner.planning.receding`, compiled by :mod:`~hev_cruise_planner.solvers.codegen`).

On finite numbers the two give the same values to the last bit: the same IEEE operations in the same order
(fmin and fmax differ from min and max only on NaN and on the sign of a zero). Iterations that stop when
they have converged (``iterate``) run a fixed number of times in SX, frozen once converged; whether they had
converged by then is recorded in ``guards`` (a caller falls back to the float path where one had not).
"""

from __future__ import annotations

import math

import casadi as ca


class FloatOps:
    symbolic = False
    inf = math.inf
    nan = math.nan

    min = staticmethod(min)
    max = staticmethod(max)
    abs = staticmethod(abs)
    sqrt = staticmethod(math.sqrt)

    @staticmethod
    def scalar(x) -> float:
        return float(x)

    @staticmethod
    def select(condition, if_true, if_false):
        """``if_true()`` if condition else ``if_false()`` (callables; only the chosen one is called)."""
        return if_true() if condition else if_false()

    @staticmethod
    def where(condition, a, b):
        """a if condition else b, both values already computed (for cheap branches; ``select`` for the others)."""
        return a if condition else b

    @staticmethod
    def both(a, b):
        return a and b

    @staticmethod
    def either(a, b):
        return a or b

    @staticmethod
    def iterate(x, update, max_iterations: int):
        """x <- update(x)[0] until update(x)[1] (converged, judged on the new x) or max_iterations."""
        for _ in range(max_iterations):
            x, converged = update(x)
            if converged:
                break
        return x


FLOAT = FloatOps()


class SXOps:
    """The operations on CasADi SX; ``unrolled``: the iterations of ``iterate`` built (each is then frozen
    once converged); ``guards``: one SX flag per ``iterate``, 1 where it had converged within them."""

    symbolic = True
    inf = math.inf
    nan = math.nan

    min = staticmethod(ca.fmin)
    max = staticmethod(ca.fmax)
    abs = staticmethod(ca.fabs)
    sqrt = staticmethod(ca.sqrt)

    def __init__(self, unrolled: int = 8):
        self.unrolled = unrolled
        self.guards: list = []

    @staticmethod
    def scalar(x):
        return x

    def select(self, condition, if_true, if_false):
        """Both branches built, one selected; the guards a branch adds count only where it is the one."""
        before = len(self.guards)
        a = if_true()
        middle = len(self.guards)
        b = if_false()
        self.guards[before:] = ([ca.logic_or(ca.logic_not(condition), g) for g in self.guards[before:middle]]
                                + [ca.logic_or(condition, g) for g in self.guards[middle:]])
        if isinstance(a, tuple):
            return tuple(ca.if_else(condition, u, v) for u, v in zip(a, b))
        return ca.if_else(condition, a, b)

    @staticmethod
    def where(condition, a, b):
        return ca.if_else(condition, a, b)

    @staticmethod
    def both(a, b):
        return ca.logic_and(a, b)

    @staticmethod
    def either(a, b):
        return ca.logic_or(a, b)

    def iterate(self, x, update, max_iterations: int):
        done = ca.SX(0)
        for _ in range(min(self.unrolled, max_iterations)):
            new, converged = update(x)
            x = ca.if_else(done, x, new)
            done = ca.logic_or(done, converged)
        self.guards.append(done)
        return x
