"""The learning loop of the graph, run in one process on the same pure cores (no ROS).

What each node does per batch, called directly: the simulator's `mt_sim.batch.BatchSim`, the
executor's `mt_executor.schedule.BatchSchedule` and `mt_executor.rollout.BatchRollout`, the
learner's `mt_learner.batch_step.BatchLearner` (its data log, one update a batch with
`mt_learner.learn`, seed + k, warm-started from the previous policy, independent starts where
configured, the policy files and the curve), and the executor's final evaluation
(`mt_executor.evaluation`). The executor acts with the policy as it arrives over ROS, rebuilt
from its arrays. So for a seed and a parameter file this gives the same transitions, learning
curve and final rollout as `run_graph.py` (tests/test_graph.py checks it against the real
graph), without the messaging: benchmarks with many runs (`bench_compare.py`) use it.

The run folder has the graph's layout: learning_curve.csv, greedy_rollout*.csv,
evaluation.json, summary.json, data/, policy/ (with best.npz), timing.jsonl (learn and
rollout seconds and data sizes per iteration).
"""
from __future__ import annotations

import pathlib
import time

import numpy as np

from mt_run.run_folder import write_summary
from mt_executor.evaluation import evaluation_record, write_evaluation
from mt_executor.messages import episode_to_msg, transition_to_msg
from mt_executor.policy_check import policy_from_file
from mt_executor.rollout import BatchRollout, InitialPolicy, write_rollouts
from mt_executor.schedule import BatchSchedule
from mt_executor.tasks import make_task, task_parameters
from mt_learner.batch_step import BatchLearner
from mt_learner.config import config_from_parameters
from mt_learner.policy import Policy
from mt_learner.run_store import EPISODE_FIELDS, TRANSITION_FIELDS, RunStore, message_to_record
from mt_sim.batch import BatchSim
from mt_sim.robots import robot_from_parameters


def _store(store: RunStore, rollout: BatchRollout) -> None:
    """Hand the batch's records to the learner's store exactly as they travel: converted to
    the ROS messages and back to the records the learner node logs."""
    for t in rollout.pop_transitions():
        store.add_transition(message_to_record(transition_to_msg(t), TRANSITION_FIELDS))
    for e in rollout.pop_episodes():
        store.add_episode(message_to_record(episode_to_msg(e), EPISODE_FIELDS))


def collect(sim: BatchSim, rollout: BatchRollout) -> BatchRollout:
    """Run one batch to its end; returns the finished BatchRollout (records not popped)."""
    req = rollout.reset_request()
    B, n = rollout.num_envs, rollout.num_joints
    why = sim.reset(() if B == sim.num_envs else list(range(B)), req.position.ravel(),
                    req.velocity.ravel(), req.push if np.any(req.push) else ())
    if why:
        raise ValueError(f'reset refused: {why}')
    torque = np.zeros((sim.num_envs, n))
    while True:
        x = sim.state
        u = rollout.act(x[:B, :n], x[:B, n:], sim.fallen[:B], sim.applied[:B])
        if rollout.done:
            return rollout
        torque[:B] = u
        sim.advance(torque)


def task_from_parameters(params: dict):
    """The task the nodes build from the merged parameters (its own ones among them)."""
    name = params['task']
    return make_task(name, **{k: v for k, v in params.items() if k in task_parameters(name)})


def _task_and_sim(params: dict):
    """The task and the simulator that the nodes build from the merged parameters."""
    task = task_from_parameters(params)
    model = robot_from_parameters(task.robot, {**params, 'torque_limit': task.torque_limit})
    sim = BatchSim(model, task.num_envs(), task.control_period, int(params.get('substeps', 4)))
    return task, sim


def write_final_evaluation(task, rollout: BatchRollout, version: int, run_dir) -> dict:
    """greedy_rollout*.csv and evaluation.json of a finished evaluation batch."""
    trajectories = rollout.pop_trajectories()
    write_rollouts(run_dir, task, trajectories)
    evaluation = evaluation_record(task, version, rollout.pop_episodes(),
                                   rollout.pop_transitions(), trajectories)
    write_evaluation(run_dir, evaluation)
    return evaluation


def replay(params: dict, run_dir) -> dict:
    """The greedy evaluation of the saved policy ``params['policy_file']`` (what
    `run_graph.py TASK --policy FILE` runs through the graph), written into ``run_dir``:
    greedy_rollout*.csv, evaluation.json, summary.json. Returns the evaluation."""
    run_dir = pathlib.Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    task, sim = _task_and_sim(params)
    policy, version = policy_from_file(task, params['policy_file'])
    schedule = BatchSchedule(0, 0, replay=True)
    schedule.next()
    rollout = collect(sim, schedule.rollout(task, policy, version, int(params['seed']),
                                            sim.control_period))
    evaluation = write_final_evaluation(task, rollout, version, run_dir)
    write_summary(run_dir, task.name, params, time.monotonic() - started,
                  replay=str(params['policy_file']))
    return evaluation


def run(params: dict, run_dir, progress=None) -> dict:
    """Learn with the merged parameters ``params`` (every node's section in one dict, as
    ``run_graph.py`` writes params.yaml: task, seed, max_batches, task and learner
    parameters). ``progress(row)`` is called after every iteration. Returns the summary
    (curve rows, evaluation, seconds spent learning and rolling out)."""
    run_dir = pathlib.Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    seed, iterations = int(params['seed']), int(params['max_batches'])
    task, sim = _task_and_sim(params)
    config = config_from_parameters(params, task.flat, task.beta)
    learner = BatchLearner(run_dir, task.name, config, seed,
                           int(params.get('keep_policy_every', 10)),
                           origin=params.get('policy_origin', ''), max_batches=iterations)
    started = learner.started
    specs = task.template_specs()
    version = 0
    held = {0: InitialPolicy(task)}  # the policies by version that a later batch may run with
    rows, learn_s, rollout_s = [], 0.0, 0.0
    try:
        schedule = BatchSchedule(0, iterations, policy_lag=int(params.get('policy_lag', 0)))
        schedule.next()
        while not schedule.evaluating:
            k = schedule.batch_id
            t0 = time.monotonic()
            acting = schedule.policy_version()
            rollout = collect(sim, schedule.rollout(task, held[acting], acting, seed,
                                                    sim.control_period))
            held = {v: p for v, p in held.items() if v >= acting}
            _store(learner.store, rollout)
            t1 = time.monotonic()
            step = learner.step(specs, k)
            version = step.version
            held[version] = Policy.from_arrays(step.meta, step.arrays)  # what the executor gets
            learner.save(step, rollout_s=round(t1 - t0, 3))
            row = {'iteration': version, 'episodes': step.episodes,
                   'greedy_return': step.greedy, 'mean_return': step.mean,
                   'wall_s': step.wall_s}
            learn_s, rollout_s = learn_s + step.seconds, rollout_s + t1 - t0
            rows.append(row)
            if progress is not None:
                progress(row)
            schedule.finished_batch()
        t0 = time.monotonic()
        rollout = collect(sim, schedule.rollout(task, held[version], version, seed,
                                                sim.control_period))
        rollout_s += time.monotonic() - t0
    finally:
        learner.close()
    evaluation = write_final_evaluation(task, rollout, version, run_dir)
    summary = write_summary(run_dir, task.name, params, time.monotonic() - started)
    return {'task': task.name, 'seed': seed, 'flat': task.flat, 'kernel': config.kernel,
            'params': dict(params), 'curve': rows, 'evaluation': evaluation,
            'best_policy': summary['best_policy'], 'learn_s': learn_s, 'rollout_s': rollout_s,
            'wall_s': time.monotonic() - started}
