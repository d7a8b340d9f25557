"""One policy for many situations: the learned feedback policy against its peers on held-out
start conditions that no method learned from.

    python scripts/bench_generalise.py                          # both tasks, seeds 0-2
    python scripts/bench_generalise.py --tasks balance2_random --seeds 0 --oracle-seeds 0

Per task (a ``*_random`` variant: a new start or push for every exploration episode) and seed:

- **MT-Tree**: a learning run with the task file's settings, through the graph's cores in one
  process (`mt_run.pure_loop`, the same data as `run_graph.py`, tested); its final policy is
  evaluated on the task's held-out conditions (25: pushes 5.5 ... 29.5 N s, or start states
  drawn from the start box with a fixed stream).
- **CMA-ES**: one parameter vector of a fixed template sequence (`mt_run.cma_peer.search`),
  learned on the same random draws with the same episode budget. With several candidate
  sequences (`mt_run.generalise.PEERS`), the one whose last generation did best on its own
  training draws is reported; the held-out set never picks.
- **Oracle**: CMA-ES tuned separately on each held-out condition
  (`mt_run.cma_peer.oracle_search`), each with a whole learning run's budget, so 25 times a
  run's episodes per sequence (50 for balance2's two sequences, where the better one per
  condition counts). An upper bound of what these templates reach from each condition; run
  for ``--oracle-seeds``.

Prints one table row per (task, method, seed) and the issue's targets, and writes
OUT/generalise.json, OUT/fig8_generalise.png and the run folders OUT/runs/generalise-*
(reused when they are complete, so a stopped benchmark resumes). The jobs, their table and
figure are `mt_run.generalise`; `reproduce.py` runs the same jobs and puts the table and
figure in REPORT.md.
"""
from __future__ import annotations

import argparse
import pathlib
import sys

import _env

_env.ensure()

from mt_run import generalise, parameters  # noqa: E402

ROOT = _env.ROOT
CONFIG = ROOT / 'config'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--tasks', nargs='+', default=list(generalise.TASKS),
                    choices=sorted(generalise.PEERS))
    ap.add_argument('--seeds', nargs='+', type=int, default=[0, 1, 2])
    ap.add_argument('--oracle-seeds', nargs='*', type=int, default=[0])
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='for every job, e.g. --set max_batches=10 for a smaller benchmark')
    ap.add_argument('--jobs', type=int, default=2, help='runs at a time')
    ap.add_argument('--out', type=pathlib.Path, default=ROOT / 'results')
    args = ap.parse_args(argv)
    for seed in args.seeds + args.oracle_seeds:  # run_graph.py's range of seeds
        try:
            parameters.check_choices(seed=seed)
        except ValueError as error:
            ap.error(str(error))
    jobs = generalise.plan(args.tasks, args.seeds, args.oracle_seeds, args.set)
    command = 'python scripts/bench_generalise.py ' + ' '.join(sys.argv[1:] if argv is None else argv)
    generalise.run_jobs(CONFIG, jobs, args.out / 'runs', args.jobs,
                        log=lambda s: print(s, file=sys.stderr, flush=True))
    summary = generalise.report(CONFIG, jobs, args.out, command.strip())
    print(summary['markdown'])
    print('\n'.join(summary['targets']))
    print(f'wrote {args.out / "generalise.json"}, {args.out / "fig8_generalise.png"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
