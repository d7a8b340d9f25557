"""Collect, then learn (the paper) against `run_graph.py --overlap`, in one run:

    python scripts/bench_overlap.py                    # swingup2, seeds 0 1 2 (about 25 minutes)
    python scripts/bench_overlap.py --task swingup1 --seeds 0

For each seed it runs the task through the real launcher twice, one after the other: in the
paper's order and with ``--overlap`` (batch k collected with policy k-1 while the learner
learns from batch k-1; executor parameter ``policy_lag`` 1). It prints per seed the wall
times and their ratio, where the time went, and what the overlap does to the learning: the
final greedy return, the best and the worst of the last 10. ``results/overlap_curves.png``
shows the learning curves of both (``--plot`` elsewhere). A benchmark prints figures; no test
asserts wall-clock times.
"""
from __future__ import annotations

import argparse
import csv
import pathlib
import sys
import time

import _env

_env.ensure()

from mt_run import benchmarks  # noqa: E402

ROOT = _env.ROOT


def curve(run_dir: pathlib.Path) -> tuple[list[int], list[float]]:
    with open(run_dir / 'learning_curve.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    return [int(r['iteration']) for r in rows], [float(r['greedy_return']) for r in rows]


def plot(pairs, task: str, path: pathlib.Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (seed, folders) in enumerate(pairs):
        color = f'C{i}'
        for kind, style in (('paper', '-'), ('overlap', '--')):
            x, y = curve(folders[kind])
            ax.plot(x, y, style, color=color, label=f'seed {seed}, {kind}')
    ax.set_xlabel('learner update (policy version)')
    ax.set_ylabel('greedy return of the batch')
    ax.set_title(f'{task}: collect, then learn (solid) against --overlap (dashed)')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--task', default='swingup2', help='task, NAME[:PARAM=VALUE,...]')
    parser.add_argument('--seeds', nargs='*', type=int, default=[0, 1, 2])
    parser.add_argument('--plot', type=pathlib.Path,
                        default=ROOT / 'results' / 'overlap_curves.png')
    args = parser.parse_args()
    # --overlap runs one start (each start's batch must run the policy learned just before
    # it), so both runs have one, of the task file's iterations
    one = f'{args.task}{"," if ":" in args.task else ":"}independent_starts=1'
    specs = {'paper': one, 'overlap': f'{one},policy_lag=1'}
    folder = ROOT / 'runs' / f'bench-overlap-{time.strftime("%Y%m%d-%H%M%S")}'
    rows, pairs = [], []
    for seed in args.seeds:
        folders = {}
        for kind, spec in specs.items():  # one after the other, so that neither shares the cores
            folders[kind] = folder / f'{kind}-s{seed}'
            row = benchmarks.graph_run(ROOT / 'scripts' / 'run_graph.py', spec, seed, False,
                                       folders[kind], [], 50 + seed % 50)
            if 'error' in row:
                print(f'{kind} seed {seed} FAILED: {row["error"][-500:]}', file=sys.stderr)
                return 1
            rows.append((seed, kind, row))
        pairs.append((seed, folders))
    print(f'\n{"seed":>4} {"order":8} {"wall s":>7} {"ratio":>6} {"learn":>6} {"roll":>6} '
          f'{"msg":>6} {"final":>8} {"best":>8} {"worst10":>8} {"ok":>4}')
    walls = {}
    for seed, kind, r in rows:
        walls[(seed, kind)] = r['wall_s']
        ratio = r['wall_s'] / walls[(seed, 'paper')]
        print(f'{seed:>4} {kind:8} {r["wall_s"]:>7.0f} {ratio:>6.2f} {r["learning_s"]:>6.0f} '
              f'{r["rollouts_s"]:>6.0f} {r["messaging_s"]:>6.0f} {r["final_return"]:>8.2f} '
              f'{r["best_return"]:>8.2f} {r["worst_last"]:>8.2f} '
              f'{"yes" if r["success"] else "NO":>4}')
    ratios = [walls[(s, 'overlap')] / walls[(s, 'paper')] for s in args.seeds]
    print(f'\nwall time with --overlap / without, per seed: '
          f'{", ".join(f"{x:.2f}" for x in ratios)} (learning runs alongside the rollouts, '
          f'so with --overlap "msg" is what the rollouts leave of the wall time)')
    plot(pairs, args.task, args.plot)
    print(f'plot: {args.plot}\nrun folders in {folder}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
