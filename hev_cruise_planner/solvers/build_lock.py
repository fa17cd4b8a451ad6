"""The one lock around CasADi builds.

Building CasADi solvers and functions (nlpsol, the plugin it loads on first use, Callback objects,
integrators, loading a compiled library) is not safe from two threads at once: two first builds in the
threads of a sweep crashed the process (segmentation fault in nlpsol). Builds are rare and take ~0.2 s,
so they are serialised; solving is not. Re-entrant: a build may load a compiled function
(:mod:`.codegen`) while it holds the lock.
"""

import threading

CASADI_BUILD_LOCK = threading.RLock()
