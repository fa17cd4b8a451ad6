"""Benchmark: the full `figures` study (not --quick), wall time overall and per figure.

    python bench/bench_figures.py [--out DIR] [--workers N] [--quick]

Runs the study the way the ``figures`` command does (:func:`hev_cruise_planner.study.generate`: Fig. 10's
tasks start first on the worker processes, the other figures are computed and drawn in this process while
they run). Prints one line per figure: the compute time of its step (solves; ``timings_s`` of
figures_data.json; Fig. 10's from its start, overlapping the others) and the time to draw it; then the
whole run's wall time (solving, drawing, writing the data file). Writes the figures and figures_data.json
into DIR (default: a temporary folder, removed afterwards).
"""

import argparse
import os
import re
import shutil
import sys
import tempfile
import time

os.environ.setdefault('MPLBACKEND', 'Agg')

from hev_cruise_planner.study import generate, key_numbers  # noqa: E402

DRAWN = re.compile(r'^(\w+): drawn in ([0-9.]+) s')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', default=None, help='keep the figures here (default: temporary folder)')
    ap.add_argument('--workers', type=int, default=None, help='worker processes (default: CPU count)')
    ap.add_argument('--quick', action='store_true', help='time the quick run instead')
    args = ap.parse_args(argv)
    out = args.out or tempfile.mkdtemp(prefix='bench_figures_')
    drawn = {}

    def log(message: str) -> None:
        m = DRAWN.match(message)
        if m:
            drawn[m.group(1)] = float(m.group(2))

    try:
        t0 = time.perf_counter()
        data = generate(out, quick=args.quick, workers=args.workers, progress=False, log=log)
        total = time.perf_counter() - t0
        print(f"figures run ({'quick' if args.quick else 'full'}), workers={args.workers or os.cpu_count()}")
        print(f"  {'figure':6s} {'compute':>9s} {'draw':>8s}")
        for name, seconds in data['timings_s'].items():
            print(f'  {name:6s} {seconds:8.2f} s {drawn[name]:6.2f} s')
        print(f'  drawing {sum(drawn.values()):7.2f} s (figures 2(b) to 9 while Fig. 10 is solved)')
        print(f'  total   {total:7.2f} s')
        for line in key_numbers(data)[:-1]:
            print('  ' + line)
    finally:
        if args.out is None:
            shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
