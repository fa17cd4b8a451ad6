"""The study of paper Sections IV to VI: Figs. 2(b), 3-11 as PNG files plus the data behind them.

Two separate parts: :mod:`.compute` runs the study (sweeps, break-even speeds, mechanism, Rules A and B)
and returns one results dictionary, the content of ``figures_data.json``; :mod:`.draw` draws every figure
from that dictionary alone, so figures can be redrawn from a saved file without solving anything.
:mod:`.settings` holds the grids (:class:`StudyGrids`, quick and full) and the fixed cases; :mod:`.data`
the shape of the results dictionary and its file.

Command line::

    python -m hev_cruise_planner figures --out DIR [--quick] [--workers N | --scheduler ADDR] [--config FILE]
    python -m hev_cruise_planner figures --out DIR --from-data DIR0/figures_data.json

From Python: ``generate(out_dir, executor=...)`` with any ``concurrent.futures`` executor or a Dask
``distributed.Client`` (or ``scheduler=`` a Dask scheduler's address); ``compute_study(...)`` alone for the
data, ``draw_all(data, out_dir)`` to draw. :mod:`.closed_loop` is the closed-loop study (drives under the
receding-horizon planner), on the same executors.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time

from ..vehicle.loader import load_params
from ..vehicle.params import HEVParams
from .compute import ExecutorError, compute_study, connect_scheduler
from .data import StudyDataError, load_data, write_data
from .draw import draw_all
from .settings import DATA_FILE, EARLY_FIGURES, FIGURE_FILES, StudyGrids

__all__ = ['DATA_FILE', 'ExecutorError', 'FIGURE_FILES', 'StudyDataError', 'StudyGrids', 'compute_study', 'draw_all',
           'generate', 'key_numbers', 'load_data', 'redraw', 'run_figures', 'write_data']


def generate(out_dir: str, params: HEVParams | None = None, quick: bool = False, workers: int | None = None,
             executor=None, progress: bool = True, log=None, scheduler: str | None = None) -> dict:
    """Compute the study, write ``figures_data.json`` and every PNG into ``out_dir``; return the data.

    ``executor``: any ``concurrent.futures.Executor`` (or a Dask ``distributed.Client``), or ``scheduler``:
    the address of a Dask scheduler; default: a process pool of ``workers`` processes (``workers=1``:
    everything in this process). See :class:`.compute.Runner`.
    """
    drawn = {}

    def draw_ready(partial: dict) -> None:         # Figs. 2(b) to 9, drawn while Fig. 10 is being solved
        drawn.update(draw_all(partial, out_dir, log=log, keys=EARLY_FIGURES))

    data = compute_study(params, quick=quick, executor=executor, workers=workers, progress=progress, log=log,
                         scheduler=scheduler, while_waiting=draw_ready)
    write_data(data, out_dir)
    draw_all(data, out_dir, log=log, keys=[key for key in FIGURE_FILES if key not in drawn])
    return data


def redraw(data_path: str, out_dir: str, log=None) -> dict:
    """Draw every figure of a saved results file into ``out_dir``, without solving; return the data.

    All figures are drawn into a scratch folder beside ``out_dir`` first, so a file that cannot be drawn
    (:class:`StudyDataError`) leaves ``out_dir`` as it was (or absent).
    """
    data = load_data(data_path)
    parent = os.path.dirname(os.path.abspath(out_dir))
    if not os.path.isdir(parent):
        raise StudyDataError(f'no such folder: {parent}')
    try:
        scratch = tempfile.mkdtemp(prefix='.redraw-', dir=parent)  # same file system: files move, not copy
    except OSError as exc:
        raise StudyDataError(f'cannot write to {parent}: {exc.strerror or exc}') from None
    try:
        try:
            draw_all(data, scratch)
        except (AttributeError, KeyError, IndexError, TypeError, ValueError) as exc:
            raise StudyDataError(f'{data_path} does not hold a complete study ({type(exc).__name__}: {exc})') \
                from None
        os.makedirs(out_dir, exist_ok=True)
        for name in FIGURE_FILES.values():
            os.replace(os.path.join(scratch, name), os.path.join(out_dir, name))
            if log:
                log(f'drew {os.path.join(out_dir, name)}')
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return data


def key_numbers(data: dict) -> list[str]:
    """A short human summary of a run (printed by the CLI)."""
    f5, f7, f8 = data.get('fig5', {}), data.get('fig7', {}), data.get('fig8', {})
    be7 = f7.get('break_even_kmh', {})
    mech = f7.get('mechanism_break_even_kmh', {})

    def fmt(x):
        return f'{x:.2f}' if isinstance(x, (int, float)) else 'n/a'
    return [
        f"Speed-PnG break-even {fmt(f5.get('break_even_kmh'))} km/h (mechanism P_CS = P_S: "
        f"{fmt(f5.get('mechanism_break_even_kmh'))} km/h)",
        f"SOC-PnG break-even {fmt(be7.get('soc_png'))} km/h (eq. 32 optimum: {fmt(mech.get('eq32_optimal_power'))}, "
        f"eq. 31 line at P_S: {fmt(mech.get('eq31_sweet_spot'))})",
        f"SOC-PnG pinned at P_S: {fmt(be7.get('soc_sweet'))} km/h, at 12 kW: {fmt(be7.get('soc_12kw'))} km/h, "
        f"ideal SOC-PnG: {fmt((f8.get('break_even_kmh') or {}).get('soc_png_ideal'))} km/h",
        'timings: ' + ', '.join(f'{k} {v:.1f} s' for k, v in data.get('timings_s', {}).items()),
    ]


def _fail(message: str) -> int:
    print(f'error: {message}', file=sys.stderr)
    return 2


def run_figures(args) -> int:
    """CLI entry point (``python -m hev_cruise_planner figures``): compute and draw, or redraw from a file."""
    from_data = getattr(args, 'from_data', None)
    t0 = time.perf_counter()
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        return _fail(f'--out {args.out} exists and is not a folder')
    if from_data is not None:
        extra = [flag for flag, given in (('--quick', args.quick), ('--workers', args.workers is not None),
                                          ('--scheduler', args.scheduler is not None),
                                          ('--config', args.config is not None)) if given]
        if extra:
            return _fail(f'--from-data redraws a saved study; {", ".join(extra)} does not apply')
        try:
            data = redraw(from_data, args.out)
        except StudyDataError as exc:
            return _fail(str(exc))
        print(f'redrew {len(FIGURE_FILES)} figures from {from_data} into {args.out} in '
              f'{time.perf_counter() - t0:.1f} s')
        return 0
    if args.workers is not None and args.workers < 1:
        return _fail('--workers must be at least 1')
    if args.workers is not None and args.scheduler is not None:
        return _fail('--workers does not apply with --scheduler (the cluster has its workers)')
    try:
        params = load_params(args.config)
    except (OSError, ValueError) as exc:
        return _fail(f'cannot load vehicle config: {exc}')
    client = None
    if args.scheduler is not None:          # connected before anything is written
        try:
            client = connect_scheduler(args.scheduler)
        except ExecutorError as exc:
            return _fail(str(exc))
    try:
        try:                               # the output folder must be usable before the study is run
            os.makedirs(args.out, exist_ok=True)
            probe = tempfile.TemporaryFile(dir=args.out)
            probe.close()
        except OSError as exc:
            return _fail(f'cannot write to --out {args.out}: {exc.strerror or exc}')
        data = generate(args.out, params, quick=args.quick, workers=args.workers, executor=client,
                        progress=not getattr(args, 'no_progress', False))
    finally:
        if client is not None:
            client.close()
    for line in key_numbers(data):
        print(line)
    print(f'wrote {len(FIGURE_FILES)} figures and {DATA_FILE} to {args.out} in {time.perf_counter() - t0:.1f} s')
    return 0
