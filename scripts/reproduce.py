"""Reproduce the paper in one report: results/REPORT.md, its PNG figures and a claims table.

    python scripts/reproduce.py                 # the full report: seeds 0-2, the task files' sizes
    python scripts/reproduce.py --quick         # the same figures and rows, smaller (about 15 min)
    python scripts/reproduce.py --jobs 2 --out results

Every learning run goes through `mt_run.pure_loop` (the graph's cores in one process;
tests/test_graph.py checks that it gives the graph's run byte for byte, without the DDS
round trips), the peer through `mt_run.cma_peer`, ``--jobs`` runs at a time. Each run
has its own folder under OUT/runs/ (the run folder of `run_graph.py`); a folder that already
holds a summary.json is reused, so an interrupted report picks up where it stopped (delete a
folder to redo its run). The report is written from the folders alone.

Experiments (paper figure -> runs):
- Figures 1, 2: swingup1 with c2 = 0.005, 0.025, 0.075, MT-Tree and flat LAWER, MT-Gauss
  for 0.025 and 0.075.
- Figure 3: swingup1, c2 = 0.025: lambda for Tree (n_min = 5, as in the paper) and Gauss;
  n_min for Tree (lambda = 0.025).
- Figures 4, 5: swingup2, MT-Tree and flat; balance2, MT-Tree (pushes 10, 15, 20, 25 N s).
- The strategy boundary: balance2 learned on pushes from 10 to 25 N s at once.
- The peer: CMA-ES over m0 m3 m4 m5 (the optimum's sequence: a push, one of the other sign,
  the balancer) on swingup1 and swingup2, with the episodes of an MT run.
- Beyond the paper: the jobs of `bench_generalise.py` (balance2_random, swingup1_random:
  MT-Tree, CMA-ES and the per-condition oracle on held-out conditions).
The runs, figures and claims are `mt_run.report`; this is its command line.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

import _env

_env.ensure()

from mt_run import benchmarks, generalise  # noqa: E402
from mt_run.report import FULL, QUICK, TINY, Report, execute, header, load, plan  # noqa: E402

ROOT = _env.ROOT
CONFIG = ROOT / 'config'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='fewer seeds and iterations')
    ap.add_argument('--tiny', action='store_true', help=argparse.SUPPRESS)  # the test's size
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--out', type=pathlib.Path, default=ROOT / 'results')
    args = ap.parse_args(argv)
    scale = TINY if args.tiny else QUICK if args.quick else FULL
    command = 'python scripts/reproduce.py' + (' --quick' if args.quick else '') + \
        (' --tiny' if args.tiny else '')
    out = args.out
    (out / 'runs').mkdir(parents=True, exist_ok=True)
    groups = plan(scale)
    todo = {run.folder(CONFIG): run for runs in groups.values() for run in runs}
    started = time.monotonic()
    print(f'[reproduce] {len(todo)} runs ({scale.name}), {args.jobs} at a time, into '
          f'{out / "runs"}', file=sys.stderr)
    runs = [(name, (CONFIG, todo[name], out / 'runs' / name, scale)) for name in sorted(todo)]
    for k, (name, future) in enumerate(benchmarks.in_pool(runs, execute, args.jobs), 1):
        what = future.result()
        print(f'[reproduce] {k}/{len(todo)} {what} {name} '
              f'({time.monotonic() - started:.0f} s)', file=sys.stderr)
    seeds, oracle_seeds, sets = scale.generalise
    generalise.run_jobs(CONFIG, generalise.plan(generalise.TASKS, seeds, oracle_seeds, sets),
                        out / 'runs', args.jobs,
                        log=lambda line: print(line, file=sys.stderr, flush=True))
    results = {name: [(run, load(out / 'runs' / run.folder(CONFIG))) for run in runs]
               for name, runs in groups.items()}
    report = Report(CONFIG, out, scale, results, command)
    for step in (report.figure1, report.figure2, report.figure3, report.figure4,
                 report.figure5, report.figure6, report.peer, report.optimum_claims,
                 report.generalise):
        step()
    run_seconds = sum({r['folder']: r['summary']['wall_s'] for runs in results.values()
                       for _, r in runs}.values())
    path = report.write(header(ROOT, scale, command, time.monotonic() - started, run_seconds))
    print(f'[reproduce] wrote {path} ({len(report.figures)} figures, {len(report.claims)} '
          f'claims)', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
