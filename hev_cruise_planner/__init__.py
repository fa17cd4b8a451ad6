"""Fuel-optimal pulse-and-glide cruising for parallel HEVs (see README.md and docs/).

Importing the package sets ``OPENBLAS_NUM_THREADS=1`` unless it is set already, and only takes effect if
NumPy is not loaded yet (the console scripts and ``python -m hev_cruise_planner`` import the package
first). The planner's matrices are small (a few hundred rows): on a loaded 2-core machine a multithreaded
OpenBLAS made one 200 x 200 factorisation 20-50 times slower than a single thread (measured in
:mod:`hev_cruise_planner.solvers.kkt_newton`'s linearisation: 0.28 s against 6 ms), and the study runs one process per
core anyway.
"""

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
