"""The final greedy evaluation of a run: what ``evaluation.json`` holds, and the success test.

Pure (no rclpy): the executor node calls it after its evaluation batch, and so does any
in-process loop, so the criterion and the file format exist once.

Success of a swing-up (``balanced``): at the end of the greedy episode every joint is within
``BALANCED_ANGLE`` of upright and slower than ``BALANCED_SPEED``. A balance2 push succeeds
when the robot did not fall.
"""
from __future__ import annotations

import json
import pathlib

import numpy as np

from mt_executor.templates import wrap_angle

BALANCED_ANGLE = 0.1  #: [rad] largest |wrap(q)| of a balanced final state, every joint
BALANCED_SPEED = 0.5  #: [rad/s] largest |dq| of a balanced final state, every joint


def is_balanced(q, dq) -> bool:
    """The success test of a swing-up's final state (angles [rad], velocities [rad/s])."""
    return bool(np.all(np.abs(wrap_angle(q)) < BALANCED_ANGLE)
                and np.all(np.abs(np.asarray(dq, dtype=float)) < BALANCED_SPEED))


def evaluation_record(task, policy_version: int, episodes, transitions, trajectories) -> dict:
    """The content of ``evaluation.json`` for one greedy evaluation batch.

    Per start condition: the return, template sequence, parameters, whether it fell or
    diverged, the final state (after the last tick) with ``balanced`` and ``success``, and
    the largest |q| and |u| per joint of the greedy trajectory. ``mean_return`` and
    ``success`` are the task's start conditions'; a task with held-out conditions adds
    ``held_out`` (`held_out_summary`), which nothing learns from.
    """
    by_condition = {}
    trajs = {t.condition: t for t in trajectories}
    last = {t.env_index: t for t in transitions if t.terminal or t.truncated}
    for e in sorted(episodes, key=lambda e: e.env_index):
        entry = {'return': e.episode_return, 'duration': e.duration,
                 'template_sequence': e.template_sequence,
                 'params': [p.tolist() for p in e.params], 'fallen': e.fallen,
                 'diverged': e.diverged}
        end = last.get(e.env_index)
        if end is not None:
            q, dq = wrap_angle(end.next_position), np.asarray(end.next_velocity)
            entry['final_q'], entry['final_dq'] = q.tolist(), dq.tolist()
            entry['balanced'] = is_balanced(q, dq)
        entry['success'] = (not (e.fallen or e.diverged)) if task.fall_penalty is not None \
            else bool(entry.get('balanced', False))
        traj = trajs.get(e.condition)
        if traj is not None and traj.t.size:
            entry['max_abs_q'] = np.abs(wrap_angle(traj.q)).max(axis=0).tolist()
            entry['max_abs_u'] = np.abs(traj.u).max(axis=0).tolist()
        by_condition[e.condition] = entry
    nominal = {c: v for c, v in by_condition.items() if c not in task.held_out}
    returns = [v['return'] for v in nominal.values()]
    record = {'task': task.name, 'flat': task.flat, 'policy_version': int(policy_version),
              'mean_return': float(np.mean(returns)) if returns else None,
              'success': all(v['success'] for v in nominal.values()),
              'template_names': task.template_names, 'conditions': nominal}
    held = {c: by_condition[c] for c in task.held_out if c in by_condition}
    if held:
        record['held_out'] = held_out_summary(task, held)
    return record


def held_out_summary(task, entries: dict) -> dict:
    """The final policy on the held-out conditions (`Task.held_out`): success rate, mean and
    worst return, and each condition's entry with its start (q0 [rad], dq0 [rad/s], push
    [N s])."""
    for name, entry in entries.items():
        c = task.held_out[name]
        entry['start'] = {'q': list(c.position), 'dq': list(c.velocity), 'push': c.push}
    returns = [v['return'] for v in entries.values()]
    return {'count': len(entries),
            'success_rate': float(np.mean([v['success'] for v in entries.values()])),
            'mean_return': float(np.mean(returns)), 'worst_return': float(np.min(returns)),
            'conditions': entries}


def write_evaluation(folder, evaluation: dict) -> pathlib.Path:
    """Write ``evaluation.json`` atomically (a reader never sees half a file)."""
    path = pathlib.Path(folder) / 'evaluation.json'
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(evaluation, indent=2))
    tmp.replace(path)
    return path


def read_evaluation(folder) -> dict:
    """``evaluation.json`` of a run folder ({} if there is none yet)."""
    path = pathlib.Path(folder) / 'evaluation.json'
    return json.loads(path.read_text()) if path.exists() else {}
