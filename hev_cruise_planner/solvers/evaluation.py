"""Evaluating CasADi functions into NumPy arrays without copies, shared by the solvers and the planners.

:func:`bind` ties a function's inputs and outputs to NumPy buffers (CasADi's FunctionBuffer), so that a call
costs the arithmetic, not the conversion of its arguments; :func:`rows_cols` gives the row and column of each
structural nonzero of a sparse result, to scatter its nonzeros into a dense matrix.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


def rows_cols(sp: ca.Sparsity) -> tuple[np.ndarray, np.ndarray]:
    """Row and column of each structural nonzero, in CasADi's (column-major) order."""
    rows = np.asarray(sp.row(), dtype=np.intp)
    cols = np.repeat(np.arange(sp.size2(), dtype=np.intp), np.diff(np.asarray(sp.colind())))
    return rows, cols


def bind(function: ca.Function, inputs, outputs):
    """A no-argument callable that evaluates ``function`` from and into the given NumPy arrays."""
    buf, evaluate = function.buffer()
    for i, a in enumerate(inputs):
        buf.set_arg(i, memoryview(a))
    for i, a in enumerate(outputs):
        buf.set_res(i, memoryview(a))

    def call():
        evaluate()
    call.buffer = buf          # keep the buffer alive as long as the callable
    return call
