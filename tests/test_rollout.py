"""BatchRollout (mt_executor.rollout) driven by the pure pendulum dynamics of mt_sim."""
import math

import numpy as np
import pytest

from mt_executor.rollout import BatchRollout, InitialPolicy, write_rollout_csv
from mt_executor.tasks import make_task
from mt_executor.tasks.task import EpisodeSpec
from mt_sim import dynamics


def run_batch(task, specs, seed=0, policy=None, corrupt=None, observe=None, **kwargs):
    """Run a batch against mt_sim.dynamics; ``corrupt(tick, state)`` may edit the state,
    ``observe(tick, state)`` only what the rollout is shown of it (a sensor's glitch)."""
    model = dynamics.make_robot(task.robot, torque_limit=tuple(task.torque_limit))
    rollout = BatchRollout(task, policy or InitialPolicy(task), specs,
                           np.random.default_rng(seed), **kwargs)
    req = rollout.reset_request()
    x = dynamics.apply_push(model, np.concatenate([req.position, req.velocity], axis=1),
                            req.push)
    n = task.num_joints
    applied = np.zeros((len(specs), n))
    tick, commands = 0, []
    while not rollout.done:
        if corrupt is not None:
            x = corrupt(tick, x)
        seen = x if observe is None else observe(tick, x)
        u = rollout.act(seen[:, :n], seen[:, n:], dynamics.fallen(model, x), applied)
        commands.append(u)
        if rollout.done:
            break
        finite = np.isfinite(x).all(axis=1)
        x_next, applied = dynamics.step(model, np.where(finite[:, None], x, 0.0), u,
                                        task.control_period)
        x = np.where(finite[:, None], x_next, np.nan)
        tick += 1
    return rollout, commands


@pytest.fixture(scope='module')
def swing_batch():
    task = make_task('swingup1', episodes=5, eval_horizon=1e4)  # H beyond every episode
    rollout, commands = run_batch(task, task.episode_specs(), seed=3)
    return task, rollout, rollout.pop_transitions(), rollout.pop_episodes(), \
        rollout.pop_trajectories(), commands


def test_batch_ends_with_one_episode_per_env_and_consistent_transitions(swing_batch):
    task, rollout, transitions, episodes, _, _ = swing_batch
    assert rollout.done and len(episodes) == task.batch_size() == 6
    assert sorted(e.env_index for e in episodes) == list(range(6))
    assert sum(e.num_transitions for e in episodes) == len(transitions)
    for ep in episodes:
        mine = sorted((t for t in transitions if t.env_index == ep.env_index),
                      key=lambda t: t.decision_index)
        assert [t.decision_index for t in mine] == list(range(ep.num_transitions))
        assert [t.template_id for t in mine] == ep.template_sequence
        assert ep.template_sequence[0] == 0 and ep.template_sequence[-1] == 5
        assert [t.terminal for t in mine] == [False] * (len(mine) - 1) + [True]
        for a, b in zip(mine, mine[1:]):  # templates tile the episode; A(sigma) is obeyed
            assert b.start_time == pytest.approx(a.start_time + a.duration)
            assert b.template_id in a.next_allowed
        assert mine[-1].duration == pytest.approx(20.0)  # m5 runs 20 s
        assert ep.duration == pytest.approx(mine[-1].start_time + mine[-1].duration)
        ret = sum(math.exp(-0.2 * t.start_time) * t.reward for t in mine)
        assert ep.episode_return == pytest.approx(ret)
        for t in mine:
            tmpl = task.templates[t.template_id]
            assert t.state.shape == (tmpl.state_dim,) and t.params.shape == (tmpl.num_params,)
            assert np.all(t.params >= tmpl.lower) and np.all(t.params <= tmpl.upper)
            assert not t.diverged and not t.fallen


def test_greedy_episode_uses_the_initial_means(swing_batch):
    task, _, transitions, episodes, trajectories, _ = swing_batch
    [greedy] = [e for e in episodes if e.greedy]
    assert greedy.env_index == 5
    for p, theta in zip(greedy.template_sequence, greedy.params):
        np.testing.assert_allclose(theta, task.templates[p].init_mean)
    [traj] = trajectories
    assert traj.env_index == 5 and traj.condition == 'start'
    ticks = round(greedy.duration / task.control_period)
    assert traj.t.shape == (ticks,) and traj.q.shape == (ticks, 1)
    assert traj.q[0, 0] == pytest.approx(np.pi) and traj.t[0] == 0.0
    assert list(dict.fromkeys(traj.template.tolist())) == greedy.template_sequence


def test_torque_limits_and_finished_envs_wait_with_zero_torque(swing_batch):
    task, _, _, episodes, _, commands = swing_batch
    u = np.stack(commands)
    assert np.all(np.abs(u) <= task.torque_limit + 1e-12)
    first_done = min(round(e.duration / task.control_period) for e in episodes)
    last_done = max(round(e.duration / task.control_period) for e in episodes)
    assert first_done < last_done
    early = min(episodes, key=lambda e: e.duration).env_index
    assert np.all(u[first_done:, early] == 0.0)


def test_same_seed_same_transitions_other_seed_differs():
    task = make_task('swingup2', episodes=3, balance_duration=0.5)

    def fingerprint(seed):
        rollout, _ = run_batch(task, task.episode_specs(), seed=seed)
        return [(t.env_index, t.decision_index, t.template_id, t.params, t.reward, t.state,
                 t.next_position) for t in rollout.pop_transitions()]

    a, b, c = fingerprint(11), fingerprint(11), fingerprint(12)
    assert len(a) == len(b)
    for i, (x, y) in enumerate(zip(a, b)):
        assert x[:3] == y[:3], f'transition {i} differs'
        for xa, ya in zip(x[3:], y[3:]):
            np.testing.assert_array_equal(xa, ya, err_msg=f'transition {i} differs')
    assert any(not np.array_equal(x[3], y[3]) for x, y in zip(a, c))


def test_diverged_state_is_marked_not_dropped():
    task = make_task('swingup1', episodes=3, balance_duration=1.0)

    def corrupt(tick, x):
        if tick == 30:
            x = x.copy()
            x[1] = np.nan
        return x

    rollout, commands = run_batch(task, task.episode_specs(), seed=0, corrupt=corrupt)
    transitions, episodes = rollout.pop_transitions(), rollout.pop_episodes()
    assert len(episodes) == 4
    bad = [t for t in transitions if t.env_index == 1]
    assert bad[-1].diverged and bad[-1].terminal and bad[-1].next_allowed == ()
    assert np.isfinite(bad[-1].reward)
    assert bad[-1].start_time + bad[-1].duration == pytest.approx(0.30)
    [ep] = [e for e in episodes if e.env_index == 1]
    assert ep.diverged and ep.num_transitions == len(bad)
    assert not any(t.diverged for t in transitions if t.env_index != 1)
    assert all(np.all(c[1] == 0.0) for c in commands[31:])  # the diverged env waits
    assert all(np.isfinite(c).all() for c in commands)


class FiniteOnlyPolicy(InitialPolicy):
    """The initial policy, but it fails the test if it is ever shown a non-finite state (a
    learned policy's tree traversal may crash on one)."""

    def select(self, states_by_template, allowed, greedy, rng):
        for s in states_by_template.values():
            assert np.isfinite(s).all(), 'a non-finite state reached the policy'
        return super().select(states_by_template, allowed, greedy, rng)


def test_a_non_finite_start_state_never_reaches_the_policy_and_ends_diverged():
    task = make_task('swingup1', episodes=3, balance_duration=1.0)

    def corrupt(tick, x):
        if tick == 0:
            x = x.copy()
            x[2, 0] = np.nan
        return x

    rollout, commands = run_batch(task, task.episode_specs(), seed=0, corrupt=corrupt,
                                  policy=FiniteOnlyPolicy(task))
    episodes = {e.env_index: e for e in rollout.pop_episodes()}
    assert len(episodes) == 4 and episodes[2].diverged
    assert all(np.isfinite(e.episode_return) for e in episodes.values())
    assert not any(e.diverged for i, e in episodes.items() if i != 2)
    assert rollout.policy_errors == 0, 'a bad state is not a bad policy'
    assert all(np.isfinite(c).all() for c in commands)


@pytest.mark.parametrize('column, value', [(0, np.nan), (1, 5e5)], ids=['nan', 'too fast'])
def test_a_diverged_first_observation_ends_its_episode_at_once_and_the_batch_completes(
        tmp_path, column, value):
    """A NaN (or a joint faster than divergence_velocity) in the first state of a batch, the
    robot itself fine (a sensor's glitch): the policy never sees it, no torque is commanded
    on it, its episode ends at once marked diverged, and the learner accepts every record,
    so the batch completes (it used to get a transition with state [nan, 0] not marked
    diverged, refuse it and wait forever)."""
    from mt_executor.messages import episode_to_msg, transition_to_msg
    from mt_learner.message_checks import episode_problem, transition_problem
    from mt_learner.run_store import (EPISODE_FIELDS, TRANSITION_FIELDS, RunStore,
                                      message_to_record)
    task = make_task('swingup1', episodes=3, balance_duration=1.0)

    def glitch(tick, x):
        if tick == 0:
            x = x.copy()
            x[2, column] = value
        return x

    rollout, commands = run_batch(task, task.episode_specs(), seed=0, observe=glitch,
                                  policy=FiniteOnlyPolicy(task))
    transitions, episodes = rollout.pop_transitions(), rollout.pop_episodes()
    [bad] = [t for t in transitions if t.env_index == 2]
    assert bad.diverged and bad.terminal and bad.duration == 0.0
    assert all(np.all(c[2] == 0.0) for c in commands), 'no torque on an unknown state'
    assert not any(t.diverged for t in transitions if t.env_index != 2)
    specs, store = task.template_specs(), RunStore(tmp_path)
    for t in map(transition_to_msg, transitions):
        assert transition_problem(t, specs) == '', (t.env_index, t.decision_index)
        store.add_transition(message_to_record(t, TRANSITION_FIELDS))
    for e in map(episode_to_msg, episodes):
        assert episode_problem(e, specs, store.batches) == ''
        store.add_episode(message_to_record(e, EPISODE_FIELDS))
    assert store.batch_complete(0)


@pytest.mark.parametrize('reading', [np.nan, 2e5])
def test_a_broken_applied_torque_ends_the_episode_diverged_with_plausible_rewards(reading):
    """A torque reading that is not finite, or one no joint can apply (2e5 N m against a
    limit of 3 N m), is a broken driver's: priced as commanded, it ends the episode."""
    from mt_executor.messages import transition_to_msg
    from mt_learner.message_checks import transition_problem
    task = make_task('swingup1', episodes=3, balance_duration=1.0)
    model = dynamics.make_robot(task.robot, torque_limit=tuple(task.torque_limit))
    rollout = BatchRollout(task, InitialPolicy(task), task.episode_specs(),
                           np.random.default_rng(0))
    req = rollout.reset_request()
    x = np.concatenate([req.position, req.velocity], axis=1)
    applied = np.zeros((4, 1))
    for tick in range(5000):
        if tick == 20:
            applied[1] = reading  # the driver reports a broken torque once
        u = rollout.act(x[:, :1], x[:, 1:], dynamics.fallen(model, x), applied)
        if rollout.done:
            break
        x, applied = dynamics.step(model, x, u, task.control_period)
    transitions, episodes = rollout.pop_transitions(), rollout.pop_episodes()
    assert rollout.done
    [ep] = [e for e in episodes if e.env_index == 1]
    assert ep.diverged and np.isfinite(ep.episode_return)
    last = [t for t in transitions if t.env_index == 1][-1]
    assert last.diverged and last.terminal and np.isfinite(last.reward)
    assert all(transition_problem(transition_to_msg(t), task.template_specs()) == ''
               for t in transitions), 'the learner takes every record'


def test_balance2_pushes_falls_and_greedy_files(tmp_path):
    task = make_task('balance2', episodes=2, balance_duration=1.5)
    rollout, _ = run_batch(task, task.episode_specs(), seed=1)
    transitions, episodes = rollout.pop_transitions(), rollout.pop_episodes()
    assert len(episodes) == 12
    assert sorted({e.condition for e in episodes}) == ['F10', 'F15', 'F20', 'F25']
    for e in episodes:
        assert e.template_sequence in ([0], [1, 0]) or e.fallen
        if e.fallen:
            last = max((t for t in transitions if t.env_index == e.env_index),
                       key=lambda t: t.decision_index)
            assert last.fallen and last.terminal and last.reward < -10000 * math.exp(-0.2 * 3.5)
    # the greedy m0 alone (LQR-like gains) cannot hold 25 N s: the fall is recorded
    [g25] = [e for e in episodes if e.greedy and e.condition == 'F25']
    assert g25.fallen or g25.template_sequence == [1, 0]
    trajectories = rollout.pop_trajectories()
    assert sorted(t.condition for t in trajectories) == ['F10', 'F15', 'F20', 'F25']
    for traj in trajectories:
        path = write_rollout_csv(tmp_path / task.rollout_file_name(traj.condition), traj)
        lines = path.read_text().splitlines()
        assert lines[0] == 't,template,q1,q2,dq1,dq2,u1,u2'
        assert len(lines) == 1 + traj.t.size
    assert (tmp_path / 'greedy_rollout_F25.csv').exists()


class BrokenPolicy:
    """Chooses a template that is not allowed: the rollout must fall back, not crash."""

    version = 3

    def select(self, states, allowed, greedy, rng):
        return np.full(allowed.shape[0], 5), [np.zeros(2)] * allowed.shape[0]


class FailingPolicy:
    """Fails where the executor's trial selection never asks (an accepted policy whose
    covariance is broken somewhere): the rollout must fall back, not crash."""

    version = 3

    def select(self, states, allowed, greedy, rng):
        raise np.linalg.LinAlgError('Eigenvalues did not converge')


class HeightPolicy(InitialPolicy):
    """The initial distributions, with m0's height a replaced (a draw beyond the bound)."""

    def __init__(self, task, height):
        super().__init__(task)
        self.height = height

    def select(self, states, allowed, greedy, rng):
        templates, params = super().select(states, allowed, greedy, rng)
        for p, theta in zip(templates, params):
            if p == 0:
                theta[0] = self.height
        return templates, params


def test_a_draw_beyond_a_bound_runs_clipped_and_is_recorded_as_drawn():
    task = make_task('swingup1', episodes=3, balance_duration=0.5)
    limit = task.templates[0].upper[0]  # m0's height bound, the torque limit U
    runs = {}
    for height in (limit, limit + 0.4):
        rollout, commands = run_batch(task, task.episode_specs(), seed=1,
                                      policy=HeightPolicy(task, height))
        runs[height] = (np.array(commands), rollout.pop_transitions(), rollout.pop_episodes())
    (u_at, t_at, e_at), (u_past, t_past, e_past) = runs[limit], runs[limit + 0.4]
    np.testing.assert_array_equal(u_at, u_past)  # the template ran the clipped height
    assert [t.reward for t in t_at] == [t.reward for t in t_past]
    first = [(a, b) for a, b in zip(t_at, t_past) if a.template_id == 0]
    assert first and all(a.params[0] == limit and b.params[0] == limit + 0.4
                         for a, b in first)
    assert all(np.array_equal(a.params[1:], b.params[1:]) for a, b in first)
    assert all(b.params[0][0] == limit + 0.4 for b in e_past)  # the episode summary too
    # a broken policy's draw far beyond the bounds is kept at one range off
    rollout, _ = run_batch(task, task.episode_specs(), seed=1, policy=HeightPolicy(task, 1e9))
    assert {t.params[0] for t in rollout.pop_transitions() if t.template_id == 0} == {2 * limit}


def test_invalid_policy_choices_fall_back_to_the_initial_distributions():
    task = make_task('swingup1', episodes=1, balance_duration=0.2)
    rollout, _ = run_batch(task, task.episode_specs(), policy=BrokenPolicy())
    episodes = rollout.pop_episodes()
    assert all(e.template_sequence[0] == 0 for e in episodes)  # m5 may not start
    assert rollout.policy_errors >= 2
    assert all(e.policy_version == 3 for e in episodes)
    rollout, _ = run_batch(task, task.episode_specs(), policy=FailingPolicy())
    assert rollout.done and rollout.policy_errors >= 2
    # a NaN parameter is a broken choice too: it would stay in the record, and the learner
    # refuses a record with NaN not marked diverged (its batch would never complete)
    from mt_executor.messages import transition_to_msg
    from mt_learner.message_checks import transition_problem
    rollout, _ = run_batch(task, task.episode_specs(), policy=HeightPolicy(task, np.nan))
    transitions = rollout.pop_transitions()
    assert rollout.policy_errors >= 1 and not any(t.diverged for t in transitions)
    assert all(transition_problem(transition_to_msg(t), task.template_specs()) == ''
               for t in transitions)


def test_flat_task_runs_one_template_per_50_ms_until_its_time_limit():
    task = make_task('swingup1_flat', episodes=2, flat_horizon=1.0, eval_horizon=2.0)
    rollout, _ = run_batch(task, task.episode_specs())
    transitions, episodes = rollout.pop_transitions(), rollout.pop_episodes()
    assert len(episodes) == 3 and len(transitions) == 2 * 20 + 40, 'greedy: eval_horizon'
    assert all(t.duration == pytest.approx(0.05) for t in transitions)
    last = [t for t in transitions if t.decision_index == (39 if t.greedy else 19)]
    assert len(last) == 3
    assert all(t.truncated and not t.terminal and t.next_allowed == (0,) for t in last)
    assert sum(t.truncated for t in transitions) == 3


def test_episode_return_is_the_discounted_reward_of_the_first_eval_horizon_seconds():
    horizon = 1.5  # [s] inside m5, which runs 20 s
    task = make_task('swingup1', episodes=1, eval_horizon=horizon)
    rollout, _ = run_batch(task, task.episode_specs(), seed=2)
    [traj] = rollout.pop_trajectories()
    greedy = [e for e in rollout.pop_episodes() if e.greedy][0]
    ticks = traj.t < horizon - 1e-9
    x = (traj.q[ticks, 0] + np.pi) % (2 * np.pi) - np.pi
    rate = -task.c1 * x ** 2 - task.c2 * traj.u[ticks, 0] ** 2
    weight = np.exp(-0.2 * traj.t[ticks]) * (1 - math.exp(-0.2 * 0.01)) / 0.2
    assert ticks.sum() == 150 and greedy.duration > 20.0
    assert greedy.episode_return == pytest.approx(np.sum(rate * weight), rel=1e-12)
