"""The benchmarks' runs: many learning runs at a time, and the figures read off a run.

`one_run` learns one (task, method, seed) through the pure loop (the graph's cores in one
process: the same data as `run_graph.py`, tests/test_graph.py checks it) and `in_pool` runs
many such calls in worker processes; `graph_run` runs the real launcher instead (a
``run_graph.py`` subprocess in a ROS domain of its own) and reads its run folder.
"""
from __future__ import annotations

import concurrent.futures as cf
import json
import pathlib
import subprocess
import sys
import time

from mt_run import parameters, run_folder


def one_run(config: pathlib.Path, task_spec: str, method: str, seed: int, out: str,
            iterations: int | None, extra: list[str]) -> dict:
    """Learn one (task, method, seed) in this process; returns the pure loop's summary.
    ``task_spec``: TASK[:NAME=VALUE,...]; ``method``: one of `parameters.METHODS`;
    ``extra``: more NAME=VALUE items, after the spec's."""
    from mt_run import pure_loop
    name, sets = run_folder.parse_task_spec(task_spec)
    params = parameters.run_parameters(config, name, seed=seed, iterations=iterations,
                                       sets=sets + extra, **parameters.METHODS[method])
    result = pure_loop.run(params, out)
    result.update(task_spec=task_spec, method=method)
    return result


def in_pool(jobs, work, workers: int):
    """Run ``work(*args)`` for each (key, args) of ``jobs``, ``workers`` processes at a time
    (submitted in the order given); yields (key, future) as each finishes."""
    with cf.ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        futures = {pool.submit(work, *args): key for key, args in jobs}
        for future in cf.as_completed(futures):
            yield futures[future], future


def episodes_to_90(curve: list[dict], final: float) -> int | None:
    """Episodes until the greedy return first got 90 % of the way from its first value to
    ``final`` (returns are negative: 'closer to 0' is better)."""
    first = curve[0]['greedy_return']
    target = first + 0.9 * (final - first)
    for row in curve:
        if row['greedy_return'] >= target:
            return int(row['episodes'])
    return None


def plot_curves(ax, runs: list[dict], label: str, colour=None) -> None:
    """The runs' greedy return against episodes on ``ax``: the mean over the runs, and a band
    from their min to their max (``colour``: the line's, default the next of the cycle)."""
    import numpy as np
    n = min(len(r['curve']) for r in runs)
    episodes = np.array([row['episodes'] for row in runs[0]['curve'][:n]])
    g = np.array([[row['greedy_return'] for row in r['curve'][:n]] for r in runs])
    line, = ax.plot(episodes, g.mean(axis=0), color=colour, label=f'{label} (mean of {len(runs)})')
    ax.fill_between(episodes, g.min(axis=0), g.max(axis=0), color=line.get_color(), alpha=0.2)


def strategy(data: dict, torque_limit) -> dict:
    """balance2's strategy in a greedy rollout (its CSV columns): the largest |hip angle|, the
    hip's share of the summed |torque / torque limit|, and the strategy that makes."""
    hip = max(abs(v) for v in data['q2'])
    effort = [sum(abs(v) for v in data[f'u{j + 1}']) / torque_limit[j] for j in range(2)]
    return {'max_hip_rad': round(hip, 3), 'hip_torque_share': round(effort[1] / sum(effort), 3),
            'strategy': run_folder.strategy_of(hip)}


def graph_run(launcher: pathlib.Path, spec: str, seed: int, flat: bool, out: pathlib.Path,
              extra: list[str], domain_id: int) -> dict:
    """One run of ``spec`` through the real launcher (``launcher``: scripts/run_graph.py)
    in ROS domain ``domain_id`` unless ``extra`` (more run_graph.py arguments) names one;
    returns its row: returns, optimum, success per condition and where the time went."""
    task, sets = run_folder.parse_task_spec(spec)
    # A domain of its own, so that other graphs on this machine cannot cross-talk with it.
    domain = ['--domain-id', str(domain_id)] if '--domain-id' not in extra else []
    cmd = [sys.executable, str(launcher), task, '--seed', str(seed),
           '--out', str(out), *(['--flat'] if flat else []), *domain,
           *[x for s in sets for x in ('--set', s)], *extra]
    print(f'$ {" ".join(cmd[1:])}', flush=True)
    started = time.monotonic()
    result = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.monotonic() - started
    if result.returncode != 0:
        return {'task': spec, 'seed': seed, 'error': result.stdout[-2000:]}
    summary = json.loads((out / 'summary.json').read_text())
    evaluation = summary['final_evaluation']['conditions']
    rollouts = run_folder.read_rollouts(out)
    split = summary['time_split']  # measured by the nodes themselves
    row = {'task': spec, 'seed': seed, 'flat': flat, 'iterations': summary['iterations'],
           'c2': summary['parameters'].get('c2'),
           'final_return': summary['final_greedy_return'],
           'best_return': summary['best_greedy_return'],
           'worst_last': summary[f'worst_of_last_{run_folder.LAST}'],
           'optimal_return': summary['optimal_return'],
           'fraction': summary['final_fraction_of_optimum'], 'wall_s': round(wall, 1),
           'learning_s': split['learning_s'],
           'rollouts_s': round(split['simulation_s'] + split['templates_s'], 1),
           'messaging_s': split['messaging_and_waiting_s'], 'conditions': {}}
    limits = summary['parameters']['torque_limit']
    for condition, info in evaluation.items():
        data = rollouts['' if len(evaluation) == 1 else condition]
        entry = {'return': round(info['return'], 3), 'fallen': info['fallen'],
                 'success': info['success']}
        if task == 'balance2':
            entry.update(strategy(data, limits))
        row['conditions'][condition] = entry
    row['success'] = all(c['success'] for c in row['conditions'].values())
    return row
