"""One learner step a batch (mt_learner.batch_step): the policy first, its files after."""
import csv
import json
import sys

import numpy as np
import pytest

from conftest import assert_imports_without_rclpy

from mt_learner.batch_step import BatchLearner
from mt_learner.config import LearnerConfig
from mt_learner.data import TemplateSpec

SPECS = [TemplateSpec('m0', 1, [-1.0], [1.0], [0.0], [0.5], [1.0])]
CONFIG = LearnerConfig(kernel='gauss', fqi_iterations=1, n_opt=5, n_opt_exp=5)


def fill(learner, batch, episodes=3):
    """A batch of one-decision episodes (the last one greedy) in the learner's data log."""
    for k in range(episodes):
        e = batch * episodes + k
        learner.store.add_transition(dict(
            batch_id=batch, episode_id=e, env_index=k, decision_index=0, policy_version=batch,
            template_id=0, greedy=k == episodes - 1, state=[0.1 * k], params=[0.2 * k],
            reward=-1.0 - k, duration=0.5, start_time=0.0, next_position=[0.0],
            next_velocity=[0.0], next_last_effort=[0.0], next_allowed=[], next_states=[],
            terminal=True, truncated=False, fallen=False, diverged=False))
        learner.store.add_episode(dict(
            batch_id=batch, episodes_in_batch=episodes, episode_id=e, env_index=k,
            policy_version=batch, greedy=k == episodes - 1, condition='start',
            episode_return=-1.0 - k, duration=0.5, template_sequence=[0], params=[0.2 * k],
            params_offsets=[0], num_transitions=1, fallen=False, diverged=False))


def curve(run_dir):
    with open(run_dir / 'learning_curve.csv', newline='') as f:
        return list(csv.DictReader(f))


def test_a_step_writes_nothing_until_it_is_saved_and_then_the_file_before_the_curve(tmp_path):
    learner = BatchLearner(tmp_path, 'swingup1', CONFIG, seed=3)
    assert not learner.ready(0), 'no data yet'
    fill(learner, 0)
    assert learner.ready(0)
    step = learner.step(SPECS, 0)
    assert (step.version, learner.version) == (1, 1) and not learner.ready(0)
    assert not (tmp_path / 'policy' / 'policy_0001.npz').exists() and curve(tmp_path) == []
    learner.save(step, rollout_s=0.5)
    assert (tmp_path / 'policy' / 'policy_0001.npz').exists()
    assert [(r['iteration'], r['episodes'], r['greedy_return']) for r in curve(tmp_path)] == \
        [('1', '3', '-3')]
    assert (step.greedy, step.mean, step.sizes) == (-3.0, -1.5, [3])
    timing = json.loads((tmp_path / 'timing.jsonl').read_text())
    assert timing['iteration'] == 1 and timing['sizes'] == [3] and timing['rollout_s'] == 0.5
    assert step.summary().startswith('policy 1: greedy return -3.00, exploration mean -1.50')
    assert learner.start_note(0) is None
    learner.close()

    again = BatchLearner(tmp_path, 'swingup1', CONFIG, seed=3)  # a resumed learner
    assert again.version == 1 and again.policy is None
    meta, arrays = again.latest()
    np.testing.assert_array_equal(arrays['t0/q'], step.arrays['t0/q'])
    assert again.policy is not None and not again.ready(0)
    again.close()


def test_a_refused_update_changes_nothing(tmp_path, monkeypatch):
    learner = BatchLearner(tmp_path, 'swingup1', CONFIG, seed=3)
    fill(learner, 0)

    def refuse(*args, **kwargs):
        raise ValueError('bad data')
    monkeypatch.setattr(sys.modules['mt_learner.batch_step'], 'learn_batch', refuse)
    with pytest.raises(ValueError, match='bad data'):
        learner.step(SPECS, 0)
    assert learner.version == 0 and learner.policy is None and learner.ready(0)
    learner.close()


# the edits of one logged line of issue 44 (each broke every update, or was learned wrong)
CORRUPTIONS = {
    'state one value too long': dict(state=[0.1, 0.2]),
    'state 1e300': dict(state=[1e300]),
    'NaN reward': dict(reward=float('nan')),
    '1e308 reward': dict(reward=1e308),
    'unknown next template': dict(terminal=False, next_allowed=[0, 42], next_states=[0.1]),
    'next_states one value short': dict(terminal=False, next_allowed=[0], next_states=[]),
}


def edit_line(run_dir, number, edit):
    path = run_dir / 'data' / 'transitions.jsonl'
    lines = path.read_text().splitlines()
    lines[number] = json.dumps({**json.loads(lines[number]), **edit})
    path.write_text('\n'.join(lines) + '\n')


@pytest.mark.parametrize('edit', CORRUPTIONS.values(), ids=CORRUPTIONS)
def test_a_resumed_learner_refuses_an_edited_line_and_learns_from_the_rest(tmp_path, edit):
    learner = BatchLearner(tmp_path, 'swingup1', CONFIG, seed=3)
    fill(learner, 0)
    fill(learner, 1)
    learner.save(learner.step(SPECS, 0))
    learner.close()
    edit_line(tmp_path, 1, edit)  # a transition of the learned batch 0

    again = BatchLearner(tmp_path, 'swingup1', CONFIG, seed=3)  # --resume
    again.latest()
    assert again.screen(SPECS) == 1 and again.store.refused == 1
    step = again.step(SPECS, 1)
    assert step.policy.info['n_support'] == [5], 'six rows, one refused'
    [entry] = [json.loads(line) for line in
               (tmp_path / 'data' / 'rejected.jsonl').read_text().splitlines()]
    assert entry['file'] == 'transitions.jsonl' and entry['reason']
    assert all(json.dumps(entry['record'][k]) == json.dumps(v) for k, v in edit.items()), \
        'the record is kept as it was'
    assert len((tmp_path / 'data' / 'transitions.jsonl').read_text().splitlines()) == 5
    assert again.store.missing_transitions(2) == 0, 'refused, not missing: it resumes again'
    again.close()


def test_an_update_that_fails_drops_the_refused_records_and_learns_from_the_rest(tmp_path):
    """A record that never passed the checks (the in-process loop stores the executor's
    records as they come) breaks the update: it is refused then, and the update goes on."""
    learner = BatchLearner(tmp_path, 'swingup1', CONFIG, seed=3, log=lambda text: None)
    fill(learner, 0)
    learner.store.transitions[(1, 0)]['state'] = [1e300]  # taken in as it came, unchecked
    step = learner.step(SPECS, 0)
    assert step.version == 1 and step.policy.info['n_support'] == [2]
    assert learner.store.refused == 1 and (1, 0) not in learner.store.transitions
    [entry] = (tmp_path / 'data' / 'rejected.jsonl').read_text().splitlines()
    assert 'state[0] = 1e+300' in json.loads(entry)['reason']
    learner.close()


def test_the_end_of_an_independent_start_is_told(tmp_path):
    config = LearnerConfig(independent_starts=2, start_batches=2)
    learner = BatchLearner(tmp_path, 'swingup1', config, seed=0)
    assert learner.start_note(0) is None and learner.start_note(4) is None
    assert learner.start_note(1) == ('independent start 0 ended; start 1 begins from the '
                                     'initial distributions')
    learner.policies.record_starts(0, [-5.0, None], 2)
    assert learner.start_note(3) == ('independent start 1 ended; start 0 is kept, its best '
                                     'policy published (best greedy returns of the starts: '
                                     '-5.00, none)')
    learner.close()


def test_the_learner_s_cores_import_without_rclpy():
    assert_imports_without_rclpy('mt_learner.batch_step', 'mt_learner.message_checks')


@pytest.mark.parametrize('max_batches', [2, -1])
def test_the_step_after_the_last_batch_hands_over_the_best_evaluated_policy(tmp_path,
                                                                             max_batches):
    learner = BatchLearner(tmp_path, 'swingup1', CONFIG, seed=3, max_batches=max_batches)
    fill(learner, 0)
    first = learner.save(learner.step(SPECS, 0))
    fill(learner, 1)  # its greedy episode evaluated policy 1
    last = learner.save(learner.step(SPECS, 1))
    best = json.loads((tmp_path / 'policy' / 'best.json').read_text())
    assert (best['version'], best['greedy_return']) == (1, -3.0)
    if max_batches == 2:  # policy 2 is policy 1 again: what the final evaluation runs
        assert last.version == 2 and last.sizes == [3]
        np.testing.assert_array_equal(last.arrays['t0/q'], first.arrays['t0/q'])
    else:  # no last batch: an update on both batches
        assert last.sizes == [6]
    learner.close()
