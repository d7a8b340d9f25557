"""Property-based fuzzing of the learner's and the executor's message validation: random and
adversarial messages (wrong sizes, NaN/inf/1e308, negative durations, ids out of range, empty
and large arrays) never raise anything but a clean refusal, and whatever is accepted is
finite, well-sized and within bounds, so it cannot break an update or a rollout.

The learner: transitions and episode summaries as messages and as logged records (any JSON
a line may hold; `mt_learner.message_checks`). The executor: the simulator's StateBatch in a
running batch cycle (`mt_executor.batch_cycle`) and policies (`mt_executor.policy_check`)."""
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st

from mt_msgs.msg import NamedArray, StateBatch, Transition

from mt_executor.batch_cycle import state_problem
from mt_executor.messages import episode_to_msg, transition_to_msg
from mt_executor.rollout import BatchRollout, InitialPolicy, batch_rng
from mt_executor.tasks import make_task
from mt_learner import policy_msg
from mt_learner.config import LearnerConfig
from mt_learner.data import validate_datasets
from mt_learner.learning import learn
from mt_learner.message_checks import (MAX_MAGNITUDE, MAX_SCALED, as_message,
                                       episode_problem, transition_problem)
from mt_learner.run_store import (EPISODE_FIELDS, TRANSITION_FIELDS, build_datasets,
                                  message_to_record, record_problem)
from test_batch_cycle import cycle_of

FUZZ = settings(max_examples=100, deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
TASK = make_task('swingup1', episodes=1, balance_duration=0.5)
SPECS = TASK.template_specs()
P = len(SPECS)

nasty = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e300, 1e12, 1e7,
                         -0.0, 5e-324])
floats = st.one_of(st.floats(-10.0, 10.0), st.floats(allow_nan=True, allow_infinity=True),
                   nasty)
ids = st.one_of(st.integers(0, P + 1), st.integers(-3, -1), st.integers(2 ** 31 - 2, 2 ** 40))


def vectors(size):
    """float lists: the right ``size`` most of the time, else empty, one off or large."""
    sizes = st.one_of(st.just(size), st.sampled_from([0, max(size - 1, 0), size + 1, 500]))
    return sizes.flatmap(lambda n: st.lists(floats, min_size=n, max_size=n))


@st.composite
def transition_records(draw):
    """A logged transition near a valid one: the right sizes for its templates by default,
    each field mutated now and then (what a hostile sender or an edited line may hold)."""
    p, terminal = draw(st.integers(0, P - 1)), draw(st.booleans())
    nxt = [] if terminal else draw(st.lists(st.integers(0, P - 1), min_size=1, max_size=3,
                                            unique=True))
    spec = SPECS[p]
    near = st.one_of(st.floats(-10.0, 10.0), st.floats(-1.2, 1.2).map(lambda x: x * 1e6))
    state = spec.state_scale * draw(st.lists(near, min_size=spec.state_dim,
                                             max_size=spec.state_dim))
    span = spec.param_upper - spec.param_lower
    params = spec.param_lower - span + 3 * span * np.array(draw(st.lists(
        st.floats(0, 1), min_size=spec.param_dim, max_size=spec.param_dim)))
    record = dict(
        batch_id=draw(st.integers(0, 5)), episode_id=draw(st.integers(0, 50)), env_index=0,
        decision_index=draw(st.integers(0, 5)), policy_version=0, template_id=p,
        greedy=draw(st.booleans()), state=state.tolist(), params=params.tolist(),
        reward=draw(near) * 1e3, duration=abs(draw(near)) * 1e3, start_time=0.0,
        next_position=[0.0], next_velocity=[0.0], next_last_effort=[0.0], next_allowed=nxt,
        next_states=draw(vectors(sum(SPECS[k].state_dim for k in nxt))),
        terminal=terminal, truncated=False, fallen=False, diverged=draw(st.booleans()))
    for name in draw(st.lists(st.sampled_from(sorted(record)), max_size=3, unique=True)):
        record[name] = draw(mutation(name, record[name]))
    return record


def mutation(name, value):
    if isinstance(value, bool):
        return st.one_of(st.booleans(), st.sampled_from([0, 'yes', None]))
    if isinstance(value, int):
        return st.one_of(ids, st.sampled_from([1.5, '3', None, 10 ** 400]))
    if isinstance(value, float):
        return st.one_of(floats, st.sampled_from([10 ** 400, '1.0', None, [1.0]]))
    if name in ('next_allowed', 'template_sequence', 'params_offsets'):
        return st.one_of(st.lists(ids, max_size=4), st.just([0.5]), st.just('3'))
    if isinstance(value, str):
        return st.one_of(st.text(max_size=3), st.just(None))
    return st.one_of(vectors(len(value)), st.just([None]), st.just(1.0),
                     st.lists(st.sampled_from([10 ** 400, True]), min_size=1, max_size=2))


def assert_learnable(record):
    """An accepted transition not marked diverged is within every bound the checks state,
    and the learner's data sets take it."""
    spec = SPECS[record['template_id']]
    nxt = record['next_allowed']
    assert len(set(nxt)) == len(nxt) and all(0 <= k < P for k in nxt)
    state, params = np.array(record['state']), np.array(record['params'])
    assert state.shape == (spec.state_dim,) and params.shape == (spec.param_dim,)
    assert np.all(np.abs(state) <= MAX_SCALED * spec.state_scale)
    span = spec.param_upper - spec.param_lower
    assert np.all(params >= spec.param_lower - span) and np.all(params <= spec.param_upper + span)
    assert math.isfinite(record['reward']) and abs(record['reward']) <= MAX_MAGNITUDE
    assert 0 <= record['duration'] <= MAX_MAGNITUDE
    scales = np.concatenate([np.zeros(0)] + [SPECS[k].state_scale for k in nxt])
    assert np.all(np.abs(np.array(record['next_states'])) <= MAX_SCALED * scales)
    store = SimpleNamespace(records_by_template=lambda batches: {record['template_id']:
                                                                 [record]})
    validate_datasets(build_datasets(store, SPECS), SPECS)


@FUZZ
@given(transition_records())
def test_a_logged_or_received_transition_is_refused_cleanly_or_learnable(record):
    problem = record_problem(record, TRANSITION_FIELDS) or \
        transition_problem(as_message(record), SPECS)
    assert isinstance(problem, str)
    if not problem and not record['diverged']:
        assert_learnable(record)


@FUZZ
@given(transition_records())
def test_a_transition_message_is_refused_cleanly_or_learnable(record):
    try:  # only what the message types can carry (uint32 ids, float64 arrays, ...)
        msg = Transition(check_fields=True, **record)
    except (AssertionError, TypeError, ValueError, OverflowError):
        assume(False)
    problem = transition_problem(msg, SPECS)
    if not problem and not msg.diverged:
        assert_learnable(message_to_record(msg, TRANSITION_FIELDS))


@st.composite
def episode_records(draw):
    """A logged episode summary near a valid one, a few fields mutated."""
    sequence = draw(st.lists(st.integers(0, P - 1), min_size=1, max_size=4))
    record = dict(batch_id=draw(st.integers(0, 5)), episodes_in_batch=draw(st.integers(1, 5)),
                  episode_id=draw(st.integers(0, 50)), env_index=0, policy_version=0,
                  greedy=draw(st.booleans()), condition='start',
                  episode_return=draw(st.floats(-2e9, 2e9)),
                  duration=draw(st.floats(-1.0, 2e9)), template_sequence=sequence,
                  params=[0.0] * sum(SPECS[k].param_dim for k in sequence),
                  params_offsets=[sum(SPECS[k].param_dim for k in sequence[:i])
                                  for i in range(len(sequence))],
                  num_transitions=len(sequence), fallen=False, diverged=draw(st.booleans()))
    for name in draw(st.lists(st.sampled_from(sorted(record)), max_size=3, unique=True)):
        record[name] = draw(mutation(name, record[name]))
    return record


@FUZZ
@given(episode_records())
def test_an_episode_summary_is_refused_cleanly_or_plausible(record):
    problem = record_problem(record, EPISODE_FIELDS) or \
        episode_problem(as_message(record), SPECS, {})
    if not problem:
        assert record['num_transitions'] >= 1 and record['episodes_in_batch'] >= 1
        assert abs(record['episode_return']) <= MAX_MAGNITUDE
        assert all(0 <= p < P for p in record['template_sequence'])
        assert len(record['params']) == sum(SPECS[k].param_dim
                                            for k in record['template_sequence'])


# -- the executor -----------------------------------------------------------------------
def running_cycle():
    """A batch cycle that has reset its batch and waits for the first state."""
    cycle, out, _, counts = cycle_of(TASK)
    B, n = TASK.batch_size(), TASK.num_joints
    cycle.on_state(SimpleNamespace(step=0, num_envs=B, num_joints=n,
                                   control_period=TASK.control_period, position=[0.0] * B * n,
                                   velocity=[0.0] * B * n, effort=[0.0] * B * n,
                                   fallen=[False] * B))
    cycle.on_timer()
    cycle.on_reset_result(1, None)
    assert cycle.phase == 'running'
    return cycle, out, counts


@st.composite
def state_batches(draw, step):
    B, n = TASK.batch_size(), TASK.num_joints
    envs = draw(st.one_of(st.just(B), st.integers(0, B + 3)))
    joints = draw(st.one_of(st.just(n), st.integers(0, 3)))
    size = envs * joints
    return StateBatch(step=step, num_envs=envs, num_joints=joints,
                      control_period=TASK.control_period, position=draw(vectors(size)),
                      velocity=draw(vectors(size)), effort=draw(vectors(size)),
                      fallen=draw(st.one_of(st.lists(st.booleans(), min_size=envs,
                                                     max_size=envs),
                                            st.lists(st.booleans(), max_size=B + 3))))


@settings(FUZZ, max_examples=50)
@given(st.data())
def test_the_executor_answers_any_state_batch_with_finite_torques_or_ignores_it(data):
    """A few ticks of fuzzed states (the first one the first state of the batch): each is
    answered with finite torques within the limits, or counted as malformed; every record
    the batch publishes passes the learner's checks (none would stall its batch)."""
    cycle, out, counts = running_cycle()
    for _ in range(data.draw(st.integers(1, 4))):
        expected = cycle._expected_step
        if expected is None:
            break  # the batch ended
        before = (len(out.efforts), counts['malformed_state'])
        msg = data.draw(state_batches(expected))
        problem = state_problem(msg, TASK.batch_size(), TASK.num_joints)
        cycle.on_state(msg)
        assert (counts['malformed_state'] > before[1]) == bool(problem)
        if len(out.efforts) > before[0]:
            u = out.efforts[-1][1]
            assert u.shape == (msg.num_envs, TASK.num_joints) and np.isfinite(u).all()
            assert np.all(np.abs(u) <= TASK.torque_limit)
    for t in out.transitions:
        assert transition_problem(transition_to_msg(t), SPECS) == '', t
    for e in out.episodes:
        assert episode_problem(episode_to_msg(e), SPECS, {}) == '', e


@pytest.fixture(scope='module')
def policy_message():
    """A learned policy of the task (tree kernel, a few rows) as its message."""
    rollout = BatchRollout(TASK, InitialPolicy(TASK), TASK.episode_specs(5), batch_rng(0, 0))
    rng = np.random.default_rng(0)
    while not rollout.done:
        B, n = rollout.num_envs, TASK.num_joints
        rollout.act(rng.uniform(-3, 3, (B, n)), rng.uniform(-5, 5, (B, n)))
    store = SimpleNamespace(records_by_template=lambda batches: _by_template(
        [message_to_record(transition_to_msg(t), TRANSITION_FIELDS)
         for t in rollout.pop_transitions()]))
    config = LearnerConfig(fqi_iterations=2, n_opt=5, n_opt_exp=5, n_trees=3, n_min=2)
    policy = learn(build_datasets(store, SPECS), SPECS, config, seed=0)
    meta, arrays = policy.to_arrays()
    return policy_msg.to_msg(meta, arrays, 1, TASK.name)


def _by_template(records):
    out = {}
    for r in records:
        if not r['diverged']:
            out.setdefault(r['template_id'], []).append(r)
    return out


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-3, 10 ** 20), floats, st.text(max_size=4)),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner,
                                                                max_size=3), max_leaves=6)


@st.composite
def mutated_policies(draw, msg):
    """A policy message with a few of its parts changed: its meta, a template's entry, an
    array's values (some still plausible, so that some policies are accepted), shape or
    name; from time to time for another task."""
    meta = json.loads(msg.meta_json)
    arrays = [NamedArray(name=a.name, shape=list(a.shape), data=list(a.data))
              for a in msg.arrays]
    for _ in range(draw(st.integers(0, 3))):
        kind = draw(st.sampled_from(['meta', 'template', 'values', 'values', 'value',
                                     'value', 'data', 'shape', 'drop', 'copy']))
        if kind == 'meta' and meta:
            meta[draw(st.sampled_from(sorted(meta)))] = draw(json_values)
        elif kind == 'template':
            entries = meta.get('templates')
            entry = draw(st.sampled_from(entries)) if isinstance(entries, list) and entries \
                else None
            if isinstance(entry, dict) and entry:
                entry[draw(st.sampled_from(sorted(entry)))] = draw(json_values)
        elif arrays:
            a = arrays[draw(st.integers(0, len(arrays) - 1))]
            if kind == 'values':  # all of them scaled
                factor = draw(st.sampled_from([-1.0, 0.0, 1e-300, 1e6, 1e300]))
                a.data = [v * factor for v in a.data]
            elif kind == 'value' and a.data:  # one of them
                a.data[draw(st.integers(0, len(a.data) - 1))] = draw(floats)
            elif kind == 'data':
                a.data = draw(st.lists(floats, max_size=8))
            elif kind == 'shape':
                a.shape = draw(st.lists(st.integers(0, 6), max_size=3))
                a.data = [0.0] * int(np.prod(a.shape)) if draw(st.booleans()) else a.data
            elif kind == 'drop':
                arrays.remove(a)
            else:
                arrays.append(NamedArray(name=a.name, shape=list(a.shape), data=list(a.data)))
    mutated = type(msg)(version=msg.version, task=draw(st.sampled_from([TASK.name] * 3 +
                                                                        ['swingup2'])))
    mutated.meta_json = json.dumps(meta)
    mutated.arrays = arrays
    return mutated


@pytest.mark.parametrize('int_arrays', [None, 3, [1]])
def test_a_policy_message_whose_integer_array_list_is_not_one_is_refused(policy_message,
                                                                         int_arrays):
    """Found by the fuzzing below: it used to raise a TypeError, which ended the executor."""
    meta = json.loads(policy_message.meta_json)
    msg = type(policy_message)(version=1, task=TASK.name, arrays=policy_message.arrays,
                               meta_json=json.dumps({**meta, 'int_arrays': int_arrays}))
    with pytest.raises(ValueError, match='int_arrays must list array names'):
        policy_msg.from_msg(msg)


@settings(FUZZ, max_examples=60)
@given(st.data())
def test_the_executor_takes_a_policy_message_or_refuses_it_cleanly(policy_message, data):
    """A policy that the executor accepts cannot break a batch: at any finite state it
    gives finite torques within the limits, and every record passes the learner's checks
    (a broken choice falls back to the initial distributions)."""
    msg = data.draw(mutated_policies(policy_message))
    cycle, _, counts = running_cycle()
    cycle.offer_policy(1, msg.task, lambda: policy_msg.from_msg(msg))
    assert counts['policy'] + counts['rejected_policy'] == 1
    if not counts['policy']:
        return
    rollout = BatchRollout(TASK, cycle.policy, TASK.episode_specs(), batch_rng(1, 0))
    rng = np.random.default_rng(1)
    B, n = rollout.num_envs, TASK.num_joints
    for _ in range(200):  # long enough for templates to end and decide again
        u = rollout.act(rng.uniform(-4, 4, (B, n)), rng.uniform(-20, 20, (B, n)))
        assert np.isfinite(u).all() and np.all(np.abs(u) <= TASK.torque_limit)
        if rollout.done:
            break
    for t in rollout.pop_transitions():
        assert transition_problem(transition_to_msg(t), SPECS) == ''
