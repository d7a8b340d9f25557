"""A run's greedy rollout (greedy_rollout.csv) as the optimiser reads it: a warm start, and
its own return under a problem's reward and dynamics."""
from __future__ import annotations

import pathlib

import numpy as np

from mt_run.optimal_reference.problem import Problem, project_return
from mt_sim import dynamics


def read_rollout_csv(path) -> dict[str, np.ndarray]:
    """A greedy_rollout.csv (`mt_executor.rollout.write_rollout_csv`) or an
    optimal_torques.csv, or the folder of one: t (K,), template (K,; 0 if absent), q, dq,
    u (K, n) per control tick (state at the tick start, torque of the tick)."""
    path = pathlib.Path(path)
    if path.is_dir():  # a run folder, or a stored optimum's
        path = next((path / name for name in ('greedy_rollout.csv', 'optimal_torques.csv')
                     if (path / name).is_file()), path / 'greedy_rollout.csv')
    data = np.genfromtxt(path, delimiter=',', names=True)
    if data.size == 0:
        raise ValueError(f'{path}: no rows')
    data = np.atleast_1d(data)
    names = data.dtype.names
    n = sum(1 for c in names if c.startswith('u') and c[1:].isdigit())
    if n == 0 or not all(f'{c}{j + 1}' in names for c in ('q', 'dq', 'u') for j in range(n)):
        raise ValueError(f'{path}: expected columns t,template,q1[,q2],dq1[,dq2],u1[,u2], '
                         f'got {",".join(names)}')
    col = lambda c: np.column_stack([data[f'{c}{j + 1}'] for j in range(n)])  # noqa: E731
    return {'t': np.asarray(data['t'], dtype=float),
            'template': np.asarray(data['template'] if 'template' in names
                                   else np.zeros(data.size), dtype=int),
            'q': col('q'), 'dq': col('dq'), 'u': col('u')}


def rollout_report(problem: Problem, rollout: dict) -> dict:
    """A rollout's return by `project_return` on its own states and torques, and how well its
    rows follow `mt_sim.dynamics.step` (largest one-tick defect; the CSV rounds to 9 digits)."""
    n = problem.n
    states = np.hstack([rollout['q'], rollout['dq']])
    value = project_return(problem, rollout['q'], np.clip(rollout['u'], -problem.torque_limit,
                                                          problem.torque_limit))
    defect = 0.0
    if len(states) > 1:
        nxt, _ = dynamics.step(problem.model, states[:-1], rollout['u'][:-1], problem.dt,
                               problem.substeps)
        defect = float(np.max(np.abs(nxt - states[1:])))
    return {'return': value, 'ticks': int(len(states)), 'duration_s': len(states) * problem.dt,
            'max_step_defect': defect, 'joints': n}
