"""mt_executor.schedule and mt_executor.policy_check: the batch protocol and the policy checks
of the executor, without ROS."""
import numpy as np
import pytest

from mt_executor.policy_check import checked_policy
from mt_executor.schedule import BatchSchedule, simulator_mismatch
from mt_executor.tasks import make_task
from mt_learner.policy import Policy


def walk(schedule):
    """(batch_id, evaluating, needed version) of every batch until the schedule is done."""
    steps = []
    schedule.next()
    while not schedule.done:
        steps.append((schedule.batch_id, schedule.evaluating, schedule.needed_version()))
        schedule.finished_batch()
    return steps


def test_batches_then_one_evaluation_each_waiting_for_the_policy_learned_before_it():
    # the evaluation batch takes the next id (its episodes get ids of their own)
    assert walk(BatchSchedule(0, 3)) == [(0, False, None), (1, False, 1), (2, False, 2),
                                         (3, True, 3)]


def test_a_resumed_run_continues_and_a_finished_one_only_evaluates():
    assert walk(BatchSchedule(2, 3)) == [(2, False, 2), (3, True, 3)]
    assert walk(BatchSchedule(3, 3)) == [(3, True, 3)]


def test_replay_and_no_wait_never_wait_for_a_policy():
    assert [v for *_, v in walk(BatchSchedule(0, 2, replay=True))] == [None] * 3
    assert [v for *_, v in walk(BatchSchedule(0, 2, wait_for_policy=False))] == [None] * 3


def test_with_a_policy_lag_batch_k_runs_with_version_k_minus_1_and_the_evaluation_waits():
    steps = []
    schedule = BatchSchedule(0, 3, policy_lag=1)
    schedule.next()
    while not schedule.done:
        steps.append((schedule.batch_id, schedule.policy_version(), schedule.needed_version()))
        schedule.finished_batch()
    # batches 0 and 1 both run with the initial distributions; the evaluation with the last
    assert steps == [(0, 0, None), (1, 0, None), (2, 1, 1), (3, 3, 3)]
    with pytest.raises(ValueError, match='policy_lag must be >= 0'):
        BatchSchedule(0, 3, policy_lag=-1)


def test_rollouts_are_seeded_per_batch_and_greedy_only_when_evaluating():
    task = make_task('swingup1', episodes=4)
    policy = Policy.initial(task.template_specs())
    a, b = BatchSchedule(0, 2), BatchSchedule(0, 2)
    a.next(), b.next()
    first = a.rollout(task, policy, 0, seed=7)
    assert first.num_envs == task.batch_size() == 5
    np.testing.assert_array_equal(first.reset_request().position,
                                  b.rollout(task, policy, 0, seed=7).reset_request().position)
    a.finished_batch(), a.finished_batch()
    assert a.evaluating and a.rollout(task, policy, 2, seed=7).num_envs == 1


def test_simulator_mismatch_names_what_to_set():
    task = make_task('swingup2', episodes=10)
    assert simulator_mismatch(task, 11, 2, replay=False) == ''
    assert simulator_mismatch(task, 1, 2, replay=True) == ''
    assert 'set num_envs = 11' in simulator_mismatch(task, 5, 2, replay=False)
    assert '2 joint(s)' in simulator_mismatch(task, 11, 1, replay=False)


def test_policy_checks_refuse_another_tasks_or_another_shape_and_accept_a_fitting_one():
    task = make_task('swingup1')
    meta, arrays = Policy.initial(task.template_specs()).to_arrays()
    assert checked_policy(task, meta, arrays, 'swingup1').n_templates == task.num_templates
    with pytest.raises(ValueError, match="for task 'swingup2'"):
        checked_policy(task, meta, arrays, 'swingup2')
    other = make_task('swingup2')
    meta2, arrays2 = Policy.initial(other.template_specs()).to_arrays()
    with pytest.raises(ValueError, match='template 0 is m0 .state 4'):
        checked_policy(task, meta2, arrays2, 'swingup1')
