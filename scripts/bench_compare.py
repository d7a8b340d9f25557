"""The paper's comparisons: motion templates (tree and Gaussian kernel) against flat LAWER.

    python scripts/bench_compare.py                     # the default grid below, 2 jobs
    python scripts/bench_compare.py --tasks swingup1:c2=0.075 --methods mt-tree flat --seeds 0

Default grid: swingup1 with c2 = 0.025 and 0.075 and swingup2 (c2 = 0.025), each learned by
MT-Tree (the task file's settings), MT-Gauss (``--kernel gauss``) and flat LAWER
(``--flat``), seeds 0-2, the task files' iteration counts. Every run goes through the pure
loop (`mt_run.benchmarks.one_run`: the graph's cores in one process; tests/test_graph.py
checks it reproduces the graph's run exactly), ``--jobs`` at a time.

Prints per task and method, over the seeds (mean +- standard deviation, and the worst seed):
- best and final greedy return, and the worst greedy return of the last 10 policies (what
  a user who stops a little earlier or later would take home);
- episodes needed to get 90 % of the way from the first greedy return to the final one;
- final policies that succeed (swing-ups: balanced at the end of the greedy episode);
- the ratio MT/flat of the mean best greedy returns, next to the paper's (0.79 for swingup1
  with c2 = 0.075, 0.54 for swingup2; a ratio below 1 means templates do better).
Writes compare.json, one run folder per run and one PNG of the learning curves per task
into runs/compare-<time>/.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

import _env

_env.ensure()

import numpy as np  # noqa: E402

from mt_run import benchmarks, parameters, run_folder  # noqa: E402

ROOT = _env.ROOT
CONFIG = ROOT / 'config'
DEFAULT_TASKS = ['swingup1:c2=0.025', 'swingup1:c2=0.075', 'swingup2']
PAPER_RATIO = {'swingup1:c2=0.075': 0.79, 'swingup2': 0.54}
LAST = run_folder.LAST


def greedy_returns(run: dict) -> list[float]:
    return run_folder.policy_returns([r['greedy_return'] for r in run['curve']],
                                     run['evaluation']['mean_return'])


def row_stats(runs: list[dict]) -> dict:
    best = [max(greedy_returns(run)) for run in runs]
    final = [run['evaluation']['mean_return'] for run in runs]
    worst_last = [min(greedy_returns(run)[-LAST:]) for run in runs]
    to90 = [benchmarks.episodes_to_90(run['curve'], f) for run, f in zip(runs, final)]
    return {'seeds': [run['seed'] for run in runs], 'best': best, 'final': final,
            'worst_last': worst_last, 'episodes_to_90': to90,
            'success': sum(bool(run['evaluation']['success']) for run in runs),
            'wall_s': [run['wall_s'] for run in runs]}


def _ms(values) -> str:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return '--'
    return f'{v.mean():8.2f} +- {v.std():5.2f}'


def plot(task_spec: str, groups: dict, path: pathlib.Path, command: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for method, runs in groups.items():
        benchmarks.plot_curves(ax, runs, method)
    ax.set_xlabel('episodes')
    ax.set_ylabel(f'greedy return (discounted, first {groups_horizon(groups):g} s)')
    ax.set_title(f'{task_spec}: greedy return over seeds (band: min-max)', fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.text(0.01, 0.01, command, fontsize=7, alpha=0.7)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def groups_horizon(groups) -> float:
    return float(next(iter(groups.values()))[0]['params']['eval_horizon'])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--tasks', nargs='*', default=DEFAULT_TASKS,
                        help='task[:NAME=VALUE,...] (default: %(default)s)')
    parser.add_argument('--methods', nargs='*', default=list(parameters.METHODS),
                        choices=list(parameters.METHODS))
    parser.add_argument('--seeds', nargs='*', type=int, default=[0, 1, 2])
    parser.add_argument('--iterations', type=int, help='learner updates (default: task file)')
    parser.add_argument('--jobs', type=int, default=2, help='runs at a time (default 2)')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='a parameter for every run (e.g. --set max_neighbors=200)')
    parser.add_argument('--out', type=pathlib.Path, help='folder (default runs/compare-<time>)')
    args = parser.parse_args()
    known = parameters.task_names(CONFIG)
    try:  # what run_graph.py refuses of these choices, refused before any run starts
        for t in args.tasks:
            if run_folder.parse_task_spec(t)[0] not in known:
                raise ValueError(f'unknown task in {t!r}; known: {", ".join(known)}')
        parameters.check_choices(iterations=args.iterations)
        for seed in args.seeds:
            parameters.check_choices(seed=seed)
    except ValueError as error:
        parser.error(str(error))
    folder = args.out or ROOT / 'runs' / f'compare-{time.strftime("%Y%m%d-%H%M%S")}'
    folder.mkdir(parents=True, exist_ok=True)
    command = 'python scripts/bench_compare.py ' + ' '.join(sys.argv[1:])
    # one BLAS thread per run: the runs themselves are the parallelism
    os.environ.update(OMP_NUM_THREADS='1', OPENBLAS_NUM_THREADS='1', MKL_NUM_THREADS='1')
    jobs = [(t, m, s) for t in args.tasks for m in args.methods for s in args.seeds]
    results = []
    started = time.monotonic()
    runs = []
    for t, m, s in jobs:
        out = folder / t.replace(':', '-').replace('=', '').replace(',', '-') / f'{m}-s{s}'
        runs.append(((t, m, s, out), (CONFIG, t, m, s, str(out), args.iterations, args.set)))
    for (t, m, s, out), future in benchmarks.in_pool(runs, benchmarks.one_run, args.jobs):
        try:
            result = future.result()
        except Exception as error:  # noqa: BLE001 -- report it, keep the other runs
            print(f'FAILED {t} {m} seed {s}: {type(error).__name__}: {error}', flush=True)
            continue
        result['run_dir'] = str(out)
        results.append(result)
        print(f'[{time.monotonic() - started:7.0f} s] {t:22} {m:9} seed {s}: final '
              f'{result["evaluation"]["mean_return"]:8.2f}, best '
              f'{max(r["greedy_return"] for r in result["curve"]):8.2f}, '
              f'{result["wall_s"]:6.0f} s', flush=True)

    table = {}
    print(f'\n{"task":22} {"method":9} {"best (mean +- sd)":>19} {"final":>19} '
          f'{"worst of last 10":>19} {"episodes to 90 %":>17} {"ok":>5} {"wall s":>7}')
    for t in args.tasks:
        groups = {}
        for m in args.methods:
            runs = sorted((r for r in results if r['task_spec'] == t and r['method'] == m),
                          key=lambda r: r['seed'])
            if not runs:
                continue
            groups[m] = runs
            st = table.setdefault(t, {})[m] = row_stats(runs)
            to90 = [x for x in st['episodes_to_90'] if x is not None]
            print(f'{t:22} {m:9} {_ms(st["best"]):>19} {_ms(st["final"]):>19} '
                  f'{_ms(st["worst_last"]):>19} {_ms(to90):>17} '
                  f'{st["success"]:>2}/{len(runs):<2} {np.mean(st["wall_s"]):7.0f}')
        if 'flat' in groups and any(m.startswith('mt-') for m in groups):
            for m in (m for m in groups if m.startswith('mt-')):
                ratio = np.mean(table[t][m]['best']) / np.mean(table[t]['flat']['best'])
                table[t][f'ratio_{m}_flat'] = ratio
                paper = PAPER_RATIO.get(t)
                print(f'{"":22} {m}/flat ratio of best greedy returns: {ratio:.2f}'
                      f'{f" (paper: {paper})" if paper else ""}')
        if groups:
            png = folder / f'curves-{t.replace(":", "-").replace("=", "")}.png'
            plot(t, groups, png, command)
            print(f'{"":22} curves: {png}')
    (folder / 'compare.json').write_text(json.dumps(
        {'command': command, 'table': table,
         'runs': [{k: r[k] for k in ('task_spec', 'method', 'seed', 'curve', 'evaluation',
                                     'learn_s', 'rollout_s', 'wall_s', 'run_dir')}
                  for r in results]}, indent=1, default=float))
    print(f'\nrun folders, compare.json and the curves in {folder}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
