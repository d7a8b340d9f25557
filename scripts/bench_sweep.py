"""How much a parallel sweep saves: the same grid serially and with --jobs N, in one run.

    python scripts/bench_sweep.py                    # 2 methods x 3 seeds of swingup1, 5 iterations
    python scripts/bench_sweep.py --jobs 2 -- --iterations 10

Prints the wall time of each and the ratio (parallel / serial; below 1 is faster). Both
sweeps run the same grid as `scripts/sweep.py` would (`mt_run.sweep`), so their results must
agree too: the benchmark says whether every run's final return is the same (each run is
deterministic for its seed, whoever runs beside it).
"""
from __future__ import annotations

import argparse
import csv
import pathlib
import sys
import tempfile
import time

import _env

_env.ensure()

from mt_run import sweep  # noqa: E402

LAUNCHER = _env.ROOT / 'scripts' / 'run_graph.py'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--jobs', type=int, default=2)
    parser.add_argument('extra', nargs='*', help='after --: for every run_graph.py')
    args = parser.parse_args()
    if args.jobs < 1:  # as sweep.py refuses it
        parser.error(f'--jobs must be >= 1, got {args.jobs}')
    extra = args.extra or ['--iterations', '5']
    points = sweep.grid_points(['swingup1'], ['mt-tree', 'flat'], [0, 1, 2], {})
    walls, finals = {}, {}
    with tempfile.TemporaryDirectory() as scratch:
        for jobs in (1, args.jobs):
            out = f'{scratch}/jobs{jobs}'
            started = time.monotonic()
            code = sweep.run_sweep(LAUNCHER, points, pathlib.Path(out).resolve(), extra, jobs)
            walls[jobs] = time.monotonic() - started
            if code != 0:
                print(f'the sweep with --jobs {jobs} failed ({out}/sweep.csv)', file=sys.stderr)
                return 1
            with open(f'{out}/sweep.csv', newline='') as f:
                finals[jobs] = {r['run_dir']: r['final_return'] for r in csv.DictReader(f)}
    print(f'\n2 x 3 grid (swingup1 --methods mt-tree flat --seeds 0 1 2; run_graph.py '
          f'{" ".join(extra)}):')
    print(f'  serial      {walls[1]:7.1f} s')
    print(f'  --jobs {args.jobs}    {walls[args.jobs]:7.1f} s   ratio {walls[args.jobs] / walls[1]:.2f}')
    same = finals[1] == finals[args.jobs]
    print(f'  final returns {"identical" if same else "DIFFER"} between the two sweeps')
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
