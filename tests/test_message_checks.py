"""The learner's checks at the door (mt_learner.message_checks): what a message or a logged
record must be to be learned from. The fuzzing is in test_message_fuzz.py."""
import math
from types import SimpleNamespace

import pytest

from mt_msgs.msg import EpisodeSummary, Transition

from mt_executor.tasks import make_task
from mt_learner.message_checks import (MAX_MAGNITUDE, MAX_SCALED, as_message,
                                       episode_problem, transition_problem)

SPECS = make_task('swingup1').template_specs()
# m0 -> the negative peak m3 or the balancer m5, each with the state [q, dq]
GOOD = dict(template_id=0, state=[math.pi, 0.0], params=[1.0, 0.5, 0.5], reward=-1.0,
            duration=0.5, next_position=[3.0], next_velocity=[0.1], next_last_effort=[0.0],
            next_allowed=[3, 5], next_states=[-3.0, 0.1, -3.0, 0.1])


def problem(**edit):
    return transition_problem(Transition(**{**GOOD, **edit}), SPECS)


def test_a_good_transition_passes():
    assert problem() == ''


@pytest.mark.parametrize('edit, reason', [
    (dict(state=[1e300, 1e300]), 'state[0] = 1e+300 is outside'),  # passed, then broke every update
    (dict(state=[math.pi, 0.0, 0.0]), 'state has 3 values'),
    (dict(reward=math.nan), 'non-finite reward'),
    (dict(reward=1e308), 'reward = 1e+308 is outside'),
    (dict(duration=math.inf), 'non-finite duration'),
    (dict(duration=-0.1), 'negative duration'),
    (dict(next_allowed=[3, 42]), 'names an unknown template'),
    (dict(next_allowed=[3, 3]), 'names a template twice'),
    (dict(next_states=[-3.0, 0.1, -3.0]), 'next_states has 3 values'),
    (dict(next_states=[-3.0, 0.1, -3.0, 1e12]), 'next_states[3] = 1e+12 is outside'),
    (dict(params=[1.0, 50.0, 0.5]), 'params[1] = 50 is outside'),
    (dict(template_id=6), 'template_id 6 but the task has 6 templates'),
])
def test_a_transition_out_of_its_specs_or_physical_bounds_is_refused(edit, reason):
    assert reason in problem(**edit)


def test_the_bounds_follow_from_the_specs():
    scale = SPECS[0].state_scale
    assert problem(state=list(0.99 * MAX_SCALED * scale)) == ''
    assert 'not a physical state' in problem(state=list(1.01 * MAX_SCALED * scale))
    span = SPECS[0].param_upper - SPECS[0].param_lower  # a draw at most one range off
    assert problem(params=list(SPECS[0].param_lower - span)) == ''
    assert 'one range beyond' in problem(params=list(SPECS[0].param_upper + 1.01 * span))
    assert problem(reward=-MAX_MAGNITUDE) == '' and problem(reward=-2 * MAX_MAGNITUDE)


def test_a_diverged_transition_needs_its_sizes_only():
    assert problem(state=[math.nan, 0.0], reward=1e308, diverged=True, terminal=True,
                   next_allowed=[], next_states=[]) == ''
    assert 'state has 1 values' in problem(state=[math.nan], diverged=True)


def test_a_logged_record_may_hold_what_no_message_can():
    record = {**GOOD, 'batch_id': 0, 'episode_id': 0, 'env_index': 0, 'decision_index': 0,
              'policy_version': 0, 'terminal': False, 'diverged': False}
    assert transition_problem(as_message(record), SPECS) == ''
    for edit, reason in ((dict(template_id=-1), 'template_id -1'),
                         (dict(next_allowed=[-1, 3]), 'unknown template'),
                         (dict(episode_id=-4), 'episode_id -4 is implausible'),
                         (dict(reward=10 ** 400), 'beyond the range of a float')):
        assert reason in transition_problem(as_message({**record, **edit}), SPECS)


def test_episode_summaries_are_checked_too():
    # m0 and m3 take 3 parameters each: m3's start at 3
    good = dict(batch_id=0, episodes_in_batch=3, num_transitions=2, template_sequence=[0, 3],
                params=[1.0] * 6, params_offsets=[0, 3], episode_return=-5.0, duration=2.0)
    assert episode_problem(EpisodeSummary(**good), SPECS, {}) == ''
    for edit, reason in ((dict(episode_return=1e300), 'episode_return 1e+300'),
                         (dict(episode_return=math.nan), 'episode_return nan'),
                         (dict(template_sequence=[0, 42]), 'unknown template'),
                         # as chaos.py's edits of a logged line: these passed before
                         (dict(params=[1.0] * 7), 'params has 7 values'),
                         (dict(template_sequence=[0]), 'do not fit template_sequence [0]'),
                         (dict(params_offsets=[0, 2]), 'parameters start at [0, 3]'),
                         (dict(params=[1.0] * 4 + [1e308, 1.0]), 'params[4] = 1e+308'),
                         (dict(params=[math.nan] + [1.0] * 5), 'params[0] = nan'),
                         (dict(num_transitions=0), 'announces none')):
        assert reason in episode_problem(EpisodeSummary(**{**good, **edit}), SPECS, {})
    assert 'duration -1' in episode_problem(as_message({**good, 'duration': -1.0,
                                                        'episode_id': 0, 'env_index': 0,
                                                        'policy_version': 0}), SPECS, {})


@pytest.mark.parametrize('kernel', ['tree', 'gauss'])
def test_records_at_the_bounds_still_learn(kernel):
    """What the checks let through cannot break an update: a batch whose every other
    record sits at the bounds (states and next states 1e6 state scales out, parameters one
    range beyond their bounds, rewards of 1e9, durations of 1e9 s) is learned from. (At
    1e9 rad/s, beyond the bounds, the regressions became singular.)"""
    import numpy as np
    from mt_executor.messages import transition_to_msg
    from mt_executor.rollout import BatchRollout, InitialPolicy, batch_rng
    from mt_learner.config import LearnerConfig
    from mt_learner.learning import learn
    from mt_learner.run_store import TRANSITION_FIELDS, build_datasets, message_to_record
    from mt_run.pure_loop import collect
    from mt_sim.batch import BatchSim
    from mt_sim.robots import make_robot
    task = make_task('swingup1', episodes=3)
    sim = BatchSim(make_robot(task.robot), task.batch_size(), task.control_period)
    rollout = collect(sim, BatchRollout(task, InitialPolicy(task), task.episode_specs(),
                                        batch_rng(0, 0)))
    records = [message_to_record(transition_to_msg(t), TRANSITION_FIELDS)
               for t in rollout.pop_transitions() if not t.diverged]
    rng = np.random.default_rng(0)
    for r in records[::2]:
        spec, sign = SPECS[r['template_id']], lambda n: rng.choice([-1.0, 1.0], n)
        span = spec.param_upper - spec.param_lower
        r.update(state=list(MAX_SCALED * spec.state_scale * sign(spec.state_dim)),
                 params=list(np.where(sign(spec.param_dim) > 0, spec.param_upper + span,
                                      spec.param_lower - span)),
                 next_states=list(np.concatenate([np.zeros(0)] + [
                     MAX_SCALED * SPECS[k].state_scale * sign(SPECS[k].state_dim)
                     for k in r['next_allowed']])),
                 reward=-MAX_MAGNITUDE, duration=MAX_MAGNITUDE)
        assert transition_problem(as_message(r), SPECS) == ''
    by_template = {}
    for r in records:
        by_template.setdefault(r['template_id'], []).append(r)
    store = SimpleNamespace(records_by_template=lambda batches: by_template)
    policy = learn(build_datasets(store, SPECS), SPECS, LearnerConfig(kernel=kernel), seed=0)
    assert sum(policy.info['n_support']) == len(records)
