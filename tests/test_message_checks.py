"""The learner's checks at the door (mt_learner.message_checks): what a message or a logged
record must be to be learned from. The fuzzing is in test_message_fuzz.py."""
import math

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
    good = dict(batch_id=0, episodes_in_batch=3, num_transitions=2, template_sequence=[0, 3],
                episode_return=-5.0, duration=2.0)
    assert episode_problem(EpisodeSummary(**good), SPECS, {}) == ''
    for edit, reason in ((dict(episode_return=1e300), 'episode_return 1e+300'),
                         (dict(episode_return=math.nan), 'episode_return nan'),
                         (dict(template_sequence=[0, 42]), 'unknown template'),
                         (dict(num_transitions=0), 'announces none')):
        assert reason in episode_problem(EpisodeSummary(**{**good, **edit}), SPECS, {})
    assert 'duration -1' in episode_problem(as_message({**good, 'duration': -1.0,
                                                        'episode_id': 0, 'env_index': 0,
                                                        'policy_version': 0}), SPECS, {})
