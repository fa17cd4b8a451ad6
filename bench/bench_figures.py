"""Benchmark: the full `figures` run (not --quick), wall time overall and per figure.

    python bench/bench_figures.py [--out DIR] [--workers N]

Prints one line per figure (its stage: solves plus drawing) and the total; writes the figures into DIR
(default: a temporary folder, removed afterwards).
"""

import argparse
import os
import shutil
import sys
import tempfile
import time

os.environ.setdefault('MPLBACKEND', 'Agg')

from hev_cruise_planner.figures import generate, key_numbers  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', default=None, help='keep the figures here (default: temporary folder)')
    ap.add_argument('--workers', type=int, default=None, help='worker processes (default: CPU count)')
    ap.add_argument('--quick', action='store_true', help='time the quick run instead')
    args = ap.parse_args(argv)
    out = args.out or tempfile.mkdtemp(prefix='bench_figures_')
    try:
        t0 = time.perf_counter()
        data = generate(out, quick=args.quick, workers=args.workers, progress=False, log=lambda m: None)
        total = time.perf_counter() - t0
        print(f"figures run ({'quick' if args.quick else 'full'}), workers={args.workers or os.cpu_count()}")
        for name, seconds in data['timings_s'].items():
            print(f'  {name:6s} {seconds:8.2f} s')
        print(f'  total  {total:8.2f} s')
        for line in key_numbers(data)[:-1]:
            print('  ' + line)
    finally:
        if args.out is None:
            shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
