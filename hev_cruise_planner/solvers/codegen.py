"""Compiled copies of CasADi functions, cached on disk and built in the background.

CasADi evaluates an SX function in its virtual machine at about 8 ns an instruction; the same function as
C code compiled with gcc -O1 runs about twice as fast (the KKT residual of :mod:`.kkt_newton`: 31 us against
57 us). Compiling takes seconds, which start-up cannot afford, so :func:`compiled` works like a cache:

- the function's C source (``casadi.CodeGenerator``, ~0.05 s) names the entry: the SHA-256 of the source,
  the compiler command and the CasADi version;
- if ``<cache>/<hash>.so`` exists, it is loaded (``casadi.external``) and returned;
- otherwise ``None`` is returned at once (the caller keeps the virtual machine) and a background thread
  compiles the source with ``nice -n 19 gcc -O1`` into the cache, then hands the loaded function to
  ``on_ready`` (called from that thread: the caller swaps it in at its next safe point).

The cache is ``$HEV_CRUISE_PLANNER_CACHE``, else ``$XDG_CACHE_HOME/hev_cruise_planner``, else
``~/.cache/hev_cruise_planner``. ``HEV_CRUISE_PLANNER_CODEGEN=0`` turns compiling off. Without a compiler,
or a writable cache, nothing is compiled and everything runs as before. Files are written under temporary
names and renamed, so several processes may share the cache; a compile folder that a process left behind
when it ended mid-compile is removed after an hour, and at most MAX_ENTRIES libraries are kept (the least
recently used go).

A compile is bounded: sources over MAX_SOURCE_BYTES are not compiled (gcc -O1 takes 14 s and 350 MB for a 1 MB
source here, and grows faster than the source); the compiler runs in its own process group under a CPU-time
limit (COMPILE_CPU_S) and an address-space limit (COMPILE_MEMORY_BYTES) that its children (cc1, as, ld) inherit, so
even a compiler orphaned by a killed process ends; the whole group is killed after COMPILE_TIMEOUT_S and when
the process exits. Pure Python and CasADi, no ROS.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time

import casadi as ca

from .build_lock import CASADI_BUILD_LOCK  # loading a library is a CasADi build

COMPILER = ('gcc', '-O1', '-shared', '-fPIC')
MAX_SOURCE_BYTES = 4_000_000      # larger functions stay in the virtual machine
COMPILE_CPU_S = 300               # CPU seconds for the compiler and each of its children
COMPILE_MEMORY_BYTES = 4 << 30    # address space for each of them
COMPILE_TIMEOUT_S = 600.0         # wall time, then the compiler's process group is killed
_LOAD_LOCK = threading.Lock()
_PENDING: set[str] = set()        # entries being compiled by this process
_RUNNING: set = set()             # the compilers' processes (each the leader of its own group)


def cache_dir() -> str:
    explicit = os.environ.get('HEV_CRUISE_PLANNER_CACHE')
    if explicit:
        return explicit
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return os.path.join(base, 'hev_cruise_planner')


def enabled() -> bool:
    return os.environ.get('HEV_CRUISE_PLANNER_CODEGEN', '1') != '0' and shutil.which(COMPILER[0]) is not None


def _source_and_key(function: ca.Function) -> tuple[str, str]:
    gen = ca.CodeGenerator(f'{function.name()}.c', {'with_header': False})
    gen.add(function)
    source = gen.dump()
    key = hashlib.sha256('\n'.join([source, ' '.join(COMPILER), ca.__version__]).encode()).hexdigest()[:32]
    return source, key


def compiled(function: ca.Function, on_ready=None) -> ca.Function | None:
    """The compiled copy of ``function`` from the cache, or None (then one is compiled in the background and
    passed to ``on_ready``, if given, when it is loaded)."""
    if not enabled():
        return None
    source, key = _source_and_key(function)
    folder = cache_dir()
    library = os.path.join(folder, f'{key}.so')
    if os.path.exists(library):
        return _load(function.name(), library)
    if len(source) <= MAX_SOURCE_BYTES and _claim(folder, key):
        threading.Thread(target=_compile, args=(function.name(), source, folder, key, on_ready),
                         name=f'codegen-{function.name()}', daemon=True).start()
    return None


def compiled_later(function: ca.Function, on_ready) -> None:
    """:func:`compiled` all in a background thread, the C source's generation included (0.1-0.2 s for a large
    function, which a caller in a hurry cannot afford; CasADi lets the other threads run meanwhile): the
    compiled copy, from the cache or compiled now, is passed to ``on_ready`` (from that thread) when it is
    loaded; nothing happens if compiling is off or fails."""
    if not enabled():
        return

    def run():
        with CASADI_BUILD_LOCK:        # the generator reads the function's expressions: no build meanwhile
            source, key = _source_and_key(function)
        folder = cache_dir()
        library = os.path.join(folder, f'{key}.so')
        if os.path.exists(library):
            loaded = _load(function.name(), library)
            if loaded is not None:
                on_ready(loaded)
        elif len(source) <= MAX_SOURCE_BYTES and _claim(folder, key):
            _compile(function.name(), source, folder, key, on_ready)

    threading.Thread(target=run, name=f'codegen-{function.name()}', daemon=True).start()


def _claim(folder: str, key: str) -> bool:
    """True if this process is to compile the entry (no compile of it is under way here); then the folder's
    stale leftovers are removed first."""
    with _LOAD_LOCK:
        if key in _PENDING:
            return False
        _PENDING.add(key)
    _remove_stale(folder)
    return True


STALE_S = 3600.0     # a compile folder older than this was left by a process that ended while compiling
MAX_ENTRIES = 200    # compiled libraries kept (100-200 KB each); the least recently used go first


def _remove_stale(folder: str) -> None:
    try:
        entries = os.listdir(folder)
    except OSError:
        return
    now = time.time()
    libraries = []
    for entry in entries:
        path = os.path.join(folder, entry)
        try:
            if entry.startswith('tmp') and os.path.isdir(path) and now - os.path.getmtime(path) > STALE_S:
                shutil.rmtree(path, ignore_errors=True)
            elif entry.endswith('.so'):
                libraries.append((os.path.getatime(path), path))
        except OSError:
            pass
    for _, path in sorted(libraries)[:max(0, len(libraries) - MAX_ENTRIES + 1)]:
        try:
            os.remove(path)
        except OSError:
            pass


def _load(name: str, library: str) -> ca.Function | None:
    try:
        with CASADI_BUILD_LOCK:
            return ca.external(name, library)
    except RuntimeError:
        return None


def compile_command(source_path: str, library_path: str) -> list[str]:
    """The compiler's command line: under ``ulimit`` (CPU time, address space; inherited by the compiler's
    children) and ``nice -n 19`` where there is one."""
    command = list(COMPILER) + ['-o', library_path, source_path]
    if shutil.which('nice'):
        command = ['nice', '-n', '19'] + command
    limits = f'ulimit -t {int(COMPILE_CPU_S)} && ulimit -v {int(COMPILE_MEMORY_BYTES) // 1024} && exec "$@"'
    return ['sh', '-c', limits, 'sh'] + command


def run_compiler(command: list[str]) -> int | None:
    """Run ``command`` in a process group of its own and return its exit status, or None when it was killed
    after COMPILE_TIMEOUT_S or could not start; the group (the compiler's children with it) never outlives
    this call or this process."""
    try:
        process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError:
        return None
    with _LOAD_LOCK:
        _RUNNING.add(process)
    try:
        return process.wait(timeout=COMPILE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return None
    finally:
        _kill_group(process)
        with _LOAD_LOCK:
            _RUNNING.discard(process)


def _kill_group(process: subprocess.Popen) -> None:
    try:
        os.killpg(process.pid, signal.SIGKILL)    # the group outlives its leader when a child is still running
    except OSError:
        pass
    try:
        process.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        pass


@atexit.register
def _kill_running_compilers() -> None:
    """At exit, the background compiles (daemon threads, stopped without clean-up) take their compilers along."""
    with _LOAD_LOCK:
        running = list(_RUNNING)
    for process in running:
        _kill_group(process)


def _compile(name: str, source: str, folder: str, key: str, on_ready) -> None:
    try:
        os.makedirs(folder, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            src = os.path.join(tmp, f'{key}.c')
            with open(src, 'w') as fh:
                fh.write(source)
            out = os.path.join(tmp, f'{key}.so')
            if run_compiler(compile_command(src, out)) != 0 or not os.path.exists(out):
                return
            library = os.path.join(folder, f'{key}.so')
            os.replace(out, library)
        function = _load(name, library)
        if function is not None and on_ready is not None:
            on_ready(function)
    except OSError:
        return
    finally:
        with _LOAD_LOCK:
            _PENDING.discard(key)
