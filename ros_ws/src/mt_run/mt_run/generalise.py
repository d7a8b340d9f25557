"""One policy for many situations: the jobs that compare the learned feedback policy with its
peers on held-out start conditions that no method learned from, and their table and figure.

A job is one of, per ``*_random`` task and seed:

- ``mt``: a learning run with the task file's settings through the pure loop, its final
  policy evaluated on the task's held-out conditions;
- ``cma``: CMA-ES on one fixed template sequence (`mt_run.cma_peer.search`), on the same
  random draws with the same episodes; with several candidate sequences (`PEERS`) the one
  whose last generation did best on its own training draws is reported (the held-out set
  never picks);
- ``oracle``: CMA-ES tuned on each held-out condition alone (`mt_run.cma_peer.oracle_search`),
  a whole run's episodes each, the better sequence per condition counting.

Each job has its folder under OUT/runs/ (reused once complete); `report` writes
OUT/generalise.json and OUT/fig8_generalise.png. ``config`` is the folder of the task files.
`scripts/bench_generalise.py` and `scripts/reproduce.py` run these jobs.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import numpy as np

from mt_run import benchmarks, parameters, run_folder

TASKS = ('balance2_random', 'swingup1_random')
#: the fixed sequences CMA-ES searches: the optimum's shape for swingup1 (one peak each way
#: after m0), m0 ... m5 with two peaks for swingup2, both strategies for balance2
PEERS = {'swingup1_random': [('m0', 'm3', 'm4', 'm5')],
         'swingup2_random': [('m0', 'm3', 'm4', 'm1', 'm2', 'm5')],
         'balance2_random': [('m0',), ('m1', 'm0')]}
SMALL_PUSH = 20.0  #: [N s] balance2_random: no held-out push up to this may fall (target)


@dataclasses.dataclass(frozen=True)
class Job:
    kind: str  #: mt | cma | oracle
    task: str
    seed: int
    sequence: tuple = ()
    sets: tuple = ()  #: NAME=VALUE items (a smaller scale)

    @property
    def folder(self) -> str:
        parts = ['generalise', self.task, self.kind, *self.sequence,
                 *[s.replace('=', '_') for s in self.sets], f's{self.seed}']
        return '-'.join(parts)


def plan(tasks, seeds, oracle_seeds, sets=()) -> list[Job]:
    jobs = []
    for task in tasks:
        for seed in seeds:
            jobs.append(Job('mt', task, seed, (), tuple(sets)))
            jobs += [Job('cma', task, seed, seq, tuple(sets)) for seq in PEERS[task]]
        for seed in oracle_seeds:
            jobs += [Job('oracle', task, seed, seq, tuple(sets)) for seq in PEERS[task]]
    return jobs


def done(folder: pathlib.Path, job: Job) -> bool:
    return (folder / ('oracle.json' if job.kind == 'oracle' else 'summary.json')).exists()


def execute(config: pathlib.Path, job: Job, folder: pathlib.Path) -> str:
    """Run one job into ``folder`` (in a worker process); 'reused' if it was complete."""
    if done(folder, job):
        return 'reused'
    from mt_run import cma_peer
    params = parameters.run_parameters(config, job.task, seed=job.seed, sets=list(job.sets))
    if job.kind == 'mt':
        from mt_run import pure_loop
        pure_loop.run(params, folder)
    elif job.kind == 'cma':
        cma_peer.search(params, list(job.sequence), folder)
    else:
        cma_peer.oracle_search(params, list(job.sequence), folder)
    return 'ran'


def run_jobs(config: pathlib.Path, jobs: list[Job], runs: pathlib.Path, workers: int,
             log=print) -> None:
    runs.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    # the oracles are the longest: first, so that the others fill in around them
    order = sorted(jobs, key=lambda j: (j.kind != 'oracle', j.folder))
    pool = benchmarks.in_pool([(j, (config, j, runs / j.folder)) for j in order], execute,
                              workers)
    for k, (job, future) in enumerate(pool, 1):
        log(f'[generalise] {k}/{len(jobs)} {future.result()} {job.folder} '
            f'({time.monotonic() - started:.0f} s)')


def held_out_of(config: pathlib.Path, job: Job, folder: pathlib.Path) -> dict:
    """The held-out block of a finished job, with the stored optima where known."""
    held = json.loads((folder / 'evaluation.json').read_text())['held_out']
    # read against the optima stored now (a run's summary adds those known when it ran)
    params = parameters.run_parameters(config, job.task, seed=job.seed, sets=list(job.sets))
    return run_folder.held_out_with_optima(held, job.task, params)


def collect(config: pathlib.Path, jobs: list[Job], runs: pathlib.Path) -> dict:
    """{(task, seed, method): {'held_out', 'sequence', ...}} with CMA-ES's sequence picked
    on its training draws and the oracle's best sequence per condition."""
    results = {}
    for job in jobs:
        folder = runs / job.folder
        held = held_out_of(config, job, folder)
        if job.kind == 'mt':
            results[(job.task, job.seed, 'MT-Tree')] = {'held_out': held, 'folder': job.folder}
            continue
        if job.kind == 'cma':
            curve = run_folder.read_curve(folder)
            training = float(curve[-1]['mean_return'])  # its last generation, training draws
            key = (job.task, job.seed, 'CMA-ES')
            if key not in results or training > results[key]['training_return']:
                results[key] = {'held_out': held, 'sequence': ' '.join(job.sequence),
                                'training_return': training, 'folder': job.folder}
            continue
        key = (job.task, job.seed, 'oracle')
        entry = results.setdefault(key, {'held_out': None, 'sequences': []})
        entry['sequences'].append(' '.join(job.sequence))
        entry['budget_multiple'] = entry.get('budget_multiple', 0.0) + json.loads(
            (folder / 'oracle.json').read_text())['budget_multiple']
        entry['held_out'] = held if entry['held_out'] is None else _better(entry['held_out'], held)
    return results


def _better(a: dict, b: dict) -> dict:
    """Per condition the better of two held-out blocks, with the block's numbers redone."""
    conditions = {c: max(a['conditions'][c], b['conditions'][c], key=lambda e: e['return'])
                  for c in a['conditions']}
    return summarise(conditions)


def summarise(conditions: dict) -> dict:
    returns = [e['return'] for e in conditions.values()]
    fractions = [e.get('fraction_of_optimum') for e in conditions.values()]
    known = [f for f in fractions if f is not None]
    return {'count': len(conditions),
            'success_rate': float(np.mean([e['success'] for e in conditions.values()])),
            'mean_return': float(np.mean(returns)), 'worst_return': float(np.min(returns)),
            'optima_known': len(known),
            'mean_fraction_of_optimum': float(np.mean(known)) if known else None,
            'conditions': conditions}


def pushes_and_kinds(held: dict):
    entries = list(held['conditions'].values())
    return ([e['start']['push'] for e in entries],
            [run_folder.strategy_of(e.get('max_abs_q', [0.0, 0.0])[1]) for e in entries],
            [e['success'] for e in entries])


def rows(results: dict) -> list[dict]:
    """One row per (task, method, seed): the held-out numbers and the targets' measures."""
    table = []
    for (task, seed, method), r in sorted(results.items()):
        held = r['held_out']
        row = {'task': task, 'method': method, 'seed': seed,
               'success_rate': held['success_rate'], 'mean_return': held['mean_return'],
               'worst_return': held['worst_return'],
               'mean_fraction_of_optimum': held.get('mean_fraction_of_optimum'),
               'sequence': r.get('sequence') or ' or '.join(r.get('sequences', [])) or 'learned'}
        optima = [e.get('optimal_return') for e in held['conditions'].values()]
        if all(o is not None for o in optima):
            row['mean_optimum_over_mean_return'] = float(np.mean(optima)) / held['mean_return']
        if any(e['start']['push'] for e in held['conditions'].values()):
            pushes, kinds, ok = pushes_and_kinds(held)
            row['switch_push'] = run_folder.strategy_switch(
                [p for p, s in zip(pushes, ok) if s], [k for k, s in zip(kinds, ok) if s])
            row['falls_up_to_20'] = sum(1 for p, s in zip(pushes, ok) if p <= SMALL_PUSH and not s)
            oracle = results.get((task, seed, 'oracle')) or next(
                (v for (t, _, m), v in sorted(results.items()) if t == task and m == 'oracle'), None)
            if oracle is not None and method != 'oracle':
                reachable = [c for c, e in oracle['held_out']['conditions'].items() if e['success']]
                row['recovered_of_oracle'] = (sum(held['conditions'][c]['success']
                                                  for c in reachable) / len(reachable)
                                              if reachable else None)
        if 'budget_multiple' in r:
            row['budget_multiple'] = r['budget_multiple']
        table.append(row)
    return table


def _fmt(value, spec='.3f') -> str:
    return '--' if value is None else format(value, spec)


def markdown(table: list[dict]) -> str:
    lines = ['| task | method | seed | sequence | held-out success | mean return | worst return '
             '| fraction of optimum (mean per start; mean opt. / mean return) | ankle-hip from '
             '[N s] | falls up to 20 N s | recovers of the oracle\'s |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for r in table:
        fraction = '--' if r['mean_fraction_of_optimum'] is None else \
            f'{r["mean_fraction_of_optimum"]:.3f}; {r["mean_optimum_over_mean_return"]:.3f}'
        method = r['method'] + (f' (x{r["budget_multiple"]:.0f} budget)'
                                if 'budget_multiple' in r else '')
        lines.append(f'| {r["task"]} | {method} | {r["seed"]} | {r["sequence"]} | '
                     f'{r["success_rate"]:.0%} | {r["mean_return"]:.2f} | {r["worst_return"]:.2f}'
                     f' | {fraction} | {_fmt(r.get("switch_push"), ".1f")} | '
                     f'{r.get("falls_up_to_20", "--")} | '
                     f'{"--" if r.get("recovered_of_oracle") is None else format(r["recovered_of_oracle"], ".0%")} |')
    return '\n'.join(lines)


def targets(table: list[dict]) -> list[str]:
    """The issue's targets, met or not, for MT-Tree's rows."""
    lines = []
    for r in (r for r in table if r['method'] == 'MT-Tree'):
        if r['task'].startswith('balance2'):
            recovered = r.get('recovered_of_oracle')
            ok = (recovered is not None and recovered >= 0.95 and r['falls_up_to_20'] == 0
                  and r['switch_push'] is not None)
            lines.append(f'{r["task"]} seed {r["seed"]}: recovers {_fmt(recovered, ".0%")} of '
                         f'the oracle\'s pushes (target 95 %), {r["falls_up_to_20"]} falls up '
                         f'to 20 N s (target 0), ankle-hip from '
                         f'{_fmt(r["switch_push"], ".1f")} N s: {"met" if ok else "MISSED"}')
        elif r['task'].startswith('swingup1'):
            ratio = r.get('mean_optimum_over_mean_return')
            ok = r['success_rate'] >= 0.95 and ratio is not None and ratio >= 0.9
            lines.append(f'{r["task"]} seed {r["seed"]}: success {r["success_rate"]:.0%} '
                         f'(target 95 %), mean return {_fmt(ratio)} of the mean per-start '
                         f'optimum (target 0.9): {"met" if ok else "MISSED"}')
    return lines


def figure(results: dict, path: pathlib.Path, command: str) -> pathlib.Path:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    tasks = sorted({t for t, _, _ in results})
    fig, axes = plt.subplots(1, len(tasks), figsize=(6.5 * len(tasks), 4.8), squeeze=False)
    colours = {'MT-Tree': 'tab:blue', 'CMA-ES': 'tab:orange', 'oracle': '0.4'}
    for ax, task in zip(axes[0], tasks):
        entries = sorted((k, v) for k, v in results.items() if k[0] == task)
        pushes_task = any(e['start']['push'] for e in entries[0][1]['held_out']['conditions'].values())
        order, fractions_shown = None, False
        for (_, seed, method), r in entries:
            held = r['held_out']
            names = list(held['conditions'])
            if pushes_task:
                x = [held['conditions'][c]['start']['push'] for c in names]
                y = [held['conditions'][c]['return'] for c in names]
            else:
                if order is None:  # conditions sorted by their optimum (or MT's return)
                    key = [held['conditions'][c].get('optimal_return') or held['conditions'][c]['return']
                           for c in names]
                    order = [names[i] for i in np.argsort(key)]
                x = np.arange(1, len(order) + 1)
                fr = [held['conditions'][c].get('fraction_of_optimum') for c in order]
                fractions_shown = all(f is not None for f in fr)
                y = fr if fractions_shown else [held['conditions'][c]['return'] for c in order]
                names = order
            style = '-' if method == 'MT-Tree' else '--' if method == 'CMA-ES' else ':'
            ax.plot(x, y, style, color=colours[method], alpha=0.8, lw=1.2,
                    label=f'{method} seed {seed}' + (f' ({r["sequence"]})' if 'sequence' in r else ''))
            failed = [i for i, c in enumerate(names) if not held['conditions'][c]['success']]
            ax.plot([x[i] for i in failed], [y[i] for i in failed], 'x', color='r', ms=7)
            if pushes_task and method == 'MT-Tree':
                _, kinds, _ = pushes_and_kinds(held)
                hip = [i for i, k in enumerate(kinds) if k == 'ankle-hip']
                ax.plot([x[i] for i in hip], [y[i] for i in hip], '^', color=colours[method], ms=4)
        if pushes_task:
            ax.set_yscale('symlog', linthresh=1.0)
            ax.set_xlabel('held-out push F [N s]')
            ax.set_ylabel('discounted return (symlog; a fall costs 10,000)')
            ax.set_title(f'{task}: ^ MT ankle-hip strategy, x fell', fontsize=9)
        else:
            ax.set_xlabel('held-out start, sorted by its optimal return')
            ax.set_ylabel('fraction of the optimum from that start' if fractions_shown
                          else 'discounted return')
            ax.set_title(f'{task}: x not balanced at the end', fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.text(0.01, 0.005, f'made by: {command}', fontsize=7, color='0.4')
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def report(config: pathlib.Path, jobs: list[Job], out: pathlib.Path, command: str) -> dict:
    """generalise.json and fig8_generalise.png in ``out``; returns {'rows', 'targets', ...}."""
    results = collect(config, jobs, out / 'runs')
    table = rows(results)
    summary = {'command': command, 'rows': table, 'targets': targets(table),
               'markdown': markdown(table)}
    (out / 'generalise.json').write_text(json.dumps(summary, indent=2, default=float))
    figure(results, out / 'fig8_generalise.png', command)
    return summary
