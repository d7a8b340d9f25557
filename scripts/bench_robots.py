"""The robot-variants benchmark: one task file, many robots, against a bound.

    python scripts/bench_robots.py                         # both swing-ups, 8 variants each, seed 1000
    python scripts/bench_robots.py --tasks swingup1 --variants default u2 --seed 100 --jobs 2
    python scripts/bench_robots.py --set max_batches=6 --set episodes=5 --out /tmp/robots  # a small one

For every variant of `mt_run.robot_variants.VARIANTS` (torque limits, link masses and
lengths, whose optima need 0 to 3 shoulder reversals) it runs MT-Tree with the task file
unchanged but for the robot, the CMA-ES peer over every sequence the task allows with the
same episodes, and the optimal reference warm-started from both and from its neighbouring
robot's optimum. It prints and writes (OUT/robots.md, OUT/robots.json) one row per variant:
the optimum's shoulder reversals (and the elbow's), the optimum, the best template plan
known, MT's final, its fraction of the optimum and of that plan, and the worst greedy
return of its last 10 policies, the peer's final and sequence, and the episodes of each
method. The run folders go to OUT/runs/ and are reused when complete, so a stopped
benchmark resumes. The default seed is a report seed; tune on 100-199.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import _env

_env.ensure()

from mt_run import parameters, robot_variants  # noqa: E402

ROOT = _env.ROOT
CONFIG = ROOT / 'config'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--tasks', nargs='+', default=list(robot_variants.VARIANTS),
                    choices=list(robot_variants.VARIANTS))
    ap.add_argument('--variants', nargs='+', metavar='NAME',
                    help='only these variants, NAME or TASK:NAME (default: all of each task)')
    ap.add_argument('--seed', type=int, default=1000)
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='for every job, e.g. --set max_batches=10 for a smaller benchmark')
    ap.add_argument('--jobs', type=int, default=2, help='jobs at a time')
    ap.add_argument('--out', type=pathlib.Path, default=ROOT / 'results' / 'robots')
    args = ap.parse_args(argv)
    try:
        parameters.check_choices(seed=args.seed)
        jobs = robot_variants.plan(args.tasks, args.seed, args.variants, args.set)
    except ValueError as error:
        ap.error(str(error))
    runs = args.out / 'runs'
    robot_variants.run_jobs(CONFIG, jobs, runs, args.jobs)
    rows = robot_variants.table_rows(jobs, runs)
    table = robot_variants.format_table(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    command = ' '.join(['python', 'scripts/bench_robots.py', *sys.argv[1:]])
    (args.out / 'robots.md').write_text(f'Written by `{command}`.\n\n{table}')
    (args.out / 'robots.json').write_text(json.dumps({'command': command, 'rows': rows},
                                                     indent=2) + '\n')
    print(table, end='')
    print(f'wrote {args.out}/robots.md, robots.json')
    return 0 if all(r['bound'] for r in rows) else 1


if __name__ == '__main__':
    sys.exit(main())
