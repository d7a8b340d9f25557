"""What the graph achieves: full runs of the paper's tasks through the real launcher.

    python scripts/bench_tasks.py                       # swingup1 x seeds 0-2, swingup2 x 0-2, balance2
    python scripts/bench_tasks.py --tasks swingup2 --seeds 0 1 2 3 4 --jobs 2
    python scripts/bench_tasks.py --tasks swingup1:c2=0.005 swingup1:c2=0.075 --seeds 0
    python scripts/bench_tasks.py --flat                # the flat LAWER baseline on the same tasks

A task is ``NAME[:PARAM=VALUE,...]`` (task parameters as for ``run_graph.py --set``). For
every run it prints the final greedy return, the best and the worst of the last 10 policies'
greedy returns, the optimal reference where one is stored (results/optimal) and the final
return as a fraction of it (1 = optimal), whether the final greedy policy succeeds and where
the wall time went:
- success is read from the run's evaluation.json (mt_executor.evaluation): swing-ups
  succeed when, at the end of the greedy episode, |q| < 0.1 rad and
  |dq| < 0.5 rad/s for every joint;
- balance2 succeeds when no push makes the greedy policy fall; its strategy per push is
  read off the greedy rollout: the largest hip angle |q2| and the hip's share of the summed
  |torque / torque limit| ("ankle" below 0.1 rad of hip motion, else "ankle-hip");
- time, from the run's ``summary.json`` (``time_split``, measured by the nodes): learning =
  the learner's updates; rollouts = the physics and the executor's pure core; messaging =
  the rest of the launcher's wall time (DDS, process start, waiting). The runs use the
  launcher's default layout (the simulator and the executor in one process). With
  ``--jobs`` above 1 the runs share the cores, so the times grow.
Run folders go to runs/bench-<time>/ with bench_tasks.json.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import sys
import time

import _env

_env.ensure()

from mt_run import benchmarks  # noqa: E402

ROOT = _env.ROOT
LAUNCHER = ROOT / 'scripts' / 'run_graph.py'
DEFAULT = [('swingup1', s) for s in (0, 1, 2)] + [('swingup2', s) for s in (0, 1, 2)] + \
    [('balance2', 0)]


def _number(value, width: int, digits: int = 2) -> str:
    return f'{value:>{width}.{digits}f}' if value is not None else f'{"--":>{width}}'


def print_table(rows: list[dict]) -> None:
    print(f'\n{"task":24} {"c2":>6} {"seed":>4} {"final":>8} {"best":>8} {"optimum":>8} '
          f'{"fraction":>8} {"worst10":>8} {"ok":>4} {"wall s":>7} {"learn":>6} {"roll":>6} '
          f'{"msg":>6}  details')
    for r in rows:
        if 'error' in r:
            print(f'{r["task"]:24} {"":>6} {r["seed"]:>4}  FAILED: {r["error"][-300:]}')
            continue
        details = '; '.join(
            f'{c}: {v.get("strategy", "")} hip {v.get("max_hip_rad", "")} '
            f'{"fell" if v["fallen"] else ""}'.strip() for c, v in r['conditions'].items()) \
            if r['task'].startswith('balance2') else ''
        print(f'{r["task"]:24} {_number(r["c2"], 6, 3)} {r["seed"]:>4} '
              f'{_number(r["final_return"], 8)} {_number(r["best_return"], 8)} '
              f'{_number(r["optimal_return"], 8)} {_number(r["fraction"], 8, 3)} '
              f'{_number(r["worst_last"], 8)} {"yes" if r["success"] else "NO":>4} '
              f'{r["wall_s"]:>7.0f} {r["learning_s"]:>6.0f} {r["rollouts_s"]:>6.0f} '
              f'{r["messaging_s"]:>6.0f}  {details}')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--tasks', nargs='*', help='tasks, NAME[:PARAM=VALUE,...] '
                        '(default: all three)')
    parser.add_argument('--seeds', nargs='*', type=int, help='seeds (default 0 1 2; balance2 0)')
    parser.add_argument('--flat', action='store_true', help='flat LAWER baseline')
    parser.add_argument('--jobs', type=int, default=1, help='runs at a time, each in its own '
                        'ROS domain (default 1)')
    parser.add_argument('extra', nargs='*', help='passed to run_graph.py after --, '
                        'e.g. -- --iterations 10')
    args = parser.parse_args()
    runs = DEFAULT
    if args.tasks or args.seeds:
        runs = [(t, s) for t in (args.tasks or ['swingup1', 'swingup2', 'balance2'])
                for s in (args.seeds if args.seeds is not None else (0, 1, 2))]
    folder = ROOT / 'runs' / f'bench-{time.strftime("%Y%m%d-%H%M%S")}'
    suffix = '-flat' if args.flat else ''
    with cf.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(
            benchmarks.graph_run, LAUNCHER, spec, seed, args.flat,
            folder / f'{spec.replace(":", "-").replace("=", "").replace(",", "-")}{suffix}-s{seed}',
            args.extra, 50 + (os.getpid() + i) % 50) for i, (spec, seed) in enumerate(runs)]
        rows = []
        for future in futures:  # in the order asked, each printed when it is there
            rows.append(future.result())
            print(json.dumps(rows[-1]), flush=True)
    print_table(rows)
    (folder / 'bench_tasks.json').write_text(json.dumps(rows, indent=2))
    print(f'\nrun folders and bench_tasks.json in {folder}')
    return 0 if all(r.get('success') for r in rows) else 1


if __name__ == '__main__':
    sys.exit(main())
