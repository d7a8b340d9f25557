"""How often the task's *initial* distributions swing up and balance (no learning).

    python scripts/initial_success.py swingup2 --set torque_limit=[6.0,3.0] --batches 12

Runs ``--batches`` batches of the task's exploration episodes with its initial policy
(`mt_executor.rollout.InitialPolicy`: uniform template choice, parameters from the initial
Gaussians), on the same simulator and rollout cores as `mt_run.pure_loop`, and prints the share of
episodes whose final state is balanced (|wrap q| < 0.1 rad, |dq| < 0.5 rad/s every joint),
the mean and best returns, and the best episode's template sequence. ``--init NAME=v,v,...``
replaces a template's initial mean (``--std`` its standard deviation) for a what-if.
"""
from __future__ import annotations

import argparse
import json
import sys

import _env

_env.ensure()

import numpy as np  # noqa: E402

from mt_run import pure_loop  # noqa: E402
from mt_executor.evaluation import is_balanced  # noqa: E402
from mt_executor.rollout import InitialPolicy  # noqa: E402
from mt_executor.schedule import BatchSchedule  # noqa: E402
from mt_executor.tasks import make_task  # noqa: E402
from mt_sim.batch import BatchSim  # noqa: E402
from mt_sim.dynamics import make_robot  # noqa: E402


def _vector(text):
    return np.array([float(x) for x in text.split(',')])


def measure(task, batches: int, seed: int) -> dict:
    """Balanced share, returns and the best episode of ``batches`` initial batches."""
    model = make_robot(task.robot, torque_limit=tuple(task.torque_limit))
    sim = BatchSim(model, task.batch_size(), task.control_period, 4)
    policy = InitialPolicy(task)
    n = task.num_joints
    returns, balanced, best = [], [], None
    for k in range(batches):
        schedule = BatchSchedule(k, k + 1)
        schedule.next()
        rollout = pure_loop.collect(sim, schedule.rollout(task, policy, 0, seed,
                                                          sim.control_period))
        last = {}
        for t in rollout.pop_transitions():
            last[t.episode_id] = t
        for e in rollout.pop_episodes():
            if e.greedy:
                continue
            t = last[e.episode_id]
            ok = bool(is_balanced(np.asarray(t.next_position)[:n],
                                  np.asarray(t.next_velocity)[:n]))
            returns.append(e.episode_return)
            balanced.append(ok)
            if best is None or e.episode_return > best[0]:
                best = (e.episode_return, e.template_sequence,
                        [np.round(p, 2).tolist() for p in e.params])
    returns = np.asarray(returns)
    return {'episodes': int(returns.size), 'balanced': int(np.sum(balanced)),
            'balanced_share': float(np.mean(balanced)), 'mean_return': float(returns.mean()),
            'best_return': float(best[0]), 'best_sequence': best[1], 'best_params': best[2],
            'returns_above_-30': int(np.sum(returns > -30))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('task')
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE')
    ap.add_argument('--init', action='append', default=[], metavar='TEMPLATE=v,v,...')
    ap.add_argument('--std', action='append', default=[], metavar='TEMPLATE=v,v,...')
    ap.add_argument('--batches', type=int, default=12)
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args(argv)
    import yaml
    overrides = {}
    for s in args.set:
        k, v = s.split('=', 1)
        overrides[k] = yaml.safe_load(v)
    task = make_task(args.task, **overrides)
    names = [t.name for t in task.templates]
    for attr, items in (('init_mean', args.init), ('init_std', args.std)):
        for s in items:
            k, v = s.split('=', 1)
            tpl = task.templates[names.index(k)]
            vec = _vector(v)
            if vec.shape != getattr(tpl, attr).shape:
                raise SystemExit(f'{k}: {attr} needs {getattr(tpl, attr).size} values')
            setattr(tpl, attr, vec)
    for tpl in task.templates:
        print(f'{tpl.name}: mean {np.round(tpl.init_mean, 3).tolist()} '
              f'std {np.round(tpl.init_std, 3).tolist()}', file=sys.stderr)
    print(json.dumps(measure(task, args.batches, args.seed)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
