"""Run a grid of full graph runs (tasks x methods x seeds x parameter values) in parallel.

    python scripts/sweep.py --tasks swingup1 --methods mt-tree flat --seeds 0 1 2 --jobs 2
    python scripts/sweep.py --tasks swingup1 --grid c2=0.005,0.025,0.075 --grid lam=0.01,0.05
    python scripts/sweep.py --tasks swingup2 --seeds 0 1 2 3 4 --ray auto -- --iterations 20 --set independent_starts=1

Every grid point is one `run_graph.py` run (three node processes) in a ROS domain of its
own, so runs never answer each other's messages. ``--jobs N`` runs N at a time on this
machine; ``--ray ADDRESS`` sends each run as one Ray task to an existing Ray cluster
(``ray start --head`` gives one; Ray is an optional extra, docs/comparisons.md), which
runs the graph on a worker and sends the run folder back. Methods: ``mt-tree`` (the task
file's settings), ``mt-gauss`` (``--kernel gauss``), ``flat`` (``--flat``). Arguments after
``--`` go to every run_graph.py call.

The results land in one folder (``--out``, default runs/sweep-<time>/): one run folder per
grid point (TASK-METHOD-NAMEVALUE...-sSEED) and ``sweep.csv``, one row per run: the grid
values, final / best / worst-of-the-last-10 greedy returns, the optimum and the fraction of
it where one is known, success, wall time, and the error of a failed run. A failed run
does not stop the others. Ctrl-C stops the runs in flight; finished rows are kept.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

import _env

_env.ensure()

from mt_run import parameters, sweep  # noqa: E402

ROOT = _env.ROOT
CONFIG = ROOT / 'config'
LAUNCHER = ROOT / 'scripts' / 'run_graph.py'


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--tasks', nargs='+', default=['swingup1'],
                        help='tasks, NAME[:PARAM=VALUE,...] as for bench_tasks.py')
    parser.add_argument('--methods', nargs='+', default=['mt-tree'],
                        choices=list(parameters.METHODS))
    parser.add_argument('--seeds', nargs='+', type=int, default=[0])
    parser.add_argument('--grid', action='append', default=[], metavar='NAME=V1,V2,...',
                        help='a parameter and its values (repeatable: the grid is the product)')
    parser.add_argument('--jobs', type=int, default=1, help='runs at a time on this machine')
    parser.add_argument('--ray', metavar='ADDRESS',
                        help='run on an existing Ray cluster (e.g. auto, or ray://host:10001)')
    parser.add_argument('--out', type=pathlib.Path, help='folder (default runs/sweep-<time>)')
    parser.add_argument('extra', nargs='*', help='after --: passed to every run_graph.py')
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f'--jobs must be >= 1, got {args.jobs}')
    try:
        args.task_names, args.grid_values = sweep.parse_grid(args.tasks, args.grid)
    except ValueError as error:
        parser.error(str(error))
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        sweep.check_grid(CONFIG, args.task_names, args.methods, args.seeds, args.grid_values)
    except SystemExit as error:
        print(f'sweep.py: error: {error}', file=sys.stderr)
        return 2
    points = sweep.grid_points(args.task_names, args.methods, args.seeds, args.grid_values)
    folder = (args.out or ROOT / 'runs' / f'sweep-{time.strftime("%Y%m%d-%H%M%S")}').resolve()
    return sweep.run_sweep(LAUNCHER, points, folder, args.extra, args.jobs, args.ray)


if __name__ == '__main__':
    sys.exit(main())
