"""SMDP bookkeeping (mt_executor.smdp): reward rate, discounted integral, episode return.

The constant-torque cases drive `BatchRollout` with a plant that does not move, so every
number is known by hand: a constant rate r over [sigma, sigma + d] gives the template
reward r (1 - exp(-beta d)) / beta, and the episode return telescopes to
r (1 - exp(-beta T)) / beta for an episode of length T.
"""
import math

import numpy as np
import pytest

from mt_executor import smdp
from mt_executor.rollout import BatchRollout
from mt_executor.tasks import make_task
from mt_executor.tasks.task import EpisodeSpec


class ConstantPolicy:
    """Always the first allowed template with the given parameters."""

    version = 7

    def __init__(self, theta):
        self.theta = np.asarray(theta, dtype=float)

    def select(self, states, allowed, greedy, rng):
        templates = np.argmax(allowed, axis=1)
        return templates, [self.theta.copy() for _ in templates]


def test_reward_rate_uses_wrapped_angles():
    q = np.array([[0.0], [2 * np.pi], [0.5], [0.5 + 2 * np.pi], [np.pi]])
    u = np.array([[0.0], [0.0], [2.0], [2.0], [0.0]])
    r = smdp.reward_rate(q, u, c1=1.0, c2=0.025)
    np.testing.assert_allclose(r, [0.0, 0.0, -0.25 - 0.1, -0.25 - 0.1, -np.pi ** 2], atol=1e-12)
    two = smdp.reward_rate(np.array([[0.1, -0.2]]), np.array([[1.0, 2.0]]), c1=2.0, c2=0.5)
    assert two[0] == pytest.approx(-2.0 * 0.05 - 0.5 * 5.0)


def test_tick_weight_is_the_exact_discounted_tick():
    assert smdp.tick_weight(0.01, 0.2) == pytest.approx((1 - math.exp(-0.002)) / 0.2, rel=1e-14)
    assert smdp.tick_weight(0.01, 0.0) == 0.01


def test_discounted_integral_of_a_constant_rate_is_exact():
    beta, dt, K, r = 0.2, 0.01, 137, -3.0
    value = smdp.discounted_integral(np.full(K, r), dt, beta)
    assert value == pytest.approx(r * (1 - math.exp(-beta * K * dt)) / beta, rel=1e-12)


def test_episode_return_discounts_each_template_from_its_start():
    rewards, starts = [-1.0, -2.0, -0.5], [0.0, 0.4, 1.1]
    expected = -1.0 - 2.0 * math.exp(-0.2 * 0.4) - 0.5 * math.exp(-0.2 * 1.1)
    assert smdp.episode_return(rewards, starts, 0.2) == pytest.approx(expected)


def test_constant_torque_rollout_matches_hand_computed_values():
    # swingup1 flat: one constant-torque template of 50 ms, episode of 0.2 s = 4 templates
    task = make_task('swingup1_flat', flat_horizon=0.2, c1=1.0, c2=0.025)
    u, q = 1.5, 0.5  # [N m], [rad]; the "plant" holds q still
    rollout = BatchRollout(task, ConstantPolicy([u]), [EpisodeSpec('start', False)],
                           np.random.default_rng(0))
    while not rollout.done:
        command = rollout.act(np.array([[q]]), np.zeros((1, 1)))
        if not rollout.done:
            assert command[0, 0] == pytest.approx(u)
    transitions = rollout.pop_transitions()
    [episode] = rollout.pop_episodes()
    beta, d = 0.2, 0.05
    rate = -1.0 * q ** 2 - 0.025 * u ** 2
    assert len(transitions) == 4 == episode.num_transitions
    for k, tr in enumerate(transitions):
        assert tr.duration == pytest.approx(d)
        assert tr.start_time == pytest.approx(k * d)
        assert tr.reward == pytest.approx(rate * (1 - math.exp(-beta * d)) / beta, rel=1e-12)
        assert tr.policy_version == 7 and tr.decision_index == k
        assert not tr.terminal, 'the time limit is not absorbing'
        assert tr.truncated == (k == 3)
        assert tr.next_allowed == (0,)
    assert episode.episode_return == pytest.approx(
        rate * (1 - math.exp(-beta * 0.2)) / beta, rel=1e-12)
    assert episode.duration == pytest.approx(0.2)


def test_torque_limit_and_applied_effort_enter_the_reward():
    """The torque term uses the torque really applied (here: clipped to 3 N m)."""
    task = make_task('swingup1_flat', flat_horizon=0.05, c1=0.0, c2=1.0)
    rollout = BatchRollout(task, ConstantPolicy([3.0]), [EpisodeSpec('start', False)],
                           np.random.default_rng(0))
    applied = None
    while not rollout.done:
        cmd = rollout.act(np.zeros((1, 1)), np.zeros((1, 1)), None, applied)
        applied = 0.5 * cmd  # a robot that only delivers half of the command
    [tr] = rollout.pop_transitions()
    assert tr.reward == pytest.approx(-(1.5 ** 2) * (1 - math.exp(-0.2 * 0.05)) / 0.2)
    np.testing.assert_allclose(tr.next_last_effort, [1.5])


def test_fall_penalty_is_discounted_to_the_instant_of_the_fall():
    task = make_task('balance2', c1=0.0, c2=0.0, pushes=[10.0])
    zero_gains = np.zeros(8)
    rollout = BatchRollout(task, ConstantPolicy(zero_gains), [EpisodeSpec('F10', False)],
                           np.random.default_rng(0))
    fall_tick = 25  # the plant reports a fall in the observation after 25 ticks
    tick = 0
    while not rollout.done:
        rollout.act(np.zeros((1, 2)), np.zeros((1, 2)), np.array([tick >= fall_tick]))
        tick += 1
    [tr] = rollout.pop_transitions()
    [episode] = rollout.pop_episodes()
    assert tr.fallen and tr.terminal and episode.fallen
    assert tr.duration == pytest.approx(0.25)
    assert tr.reward == pytest.approx(-10000.0 * math.exp(-0.2 * 0.25))
    assert episode.episode_return == pytest.approx(tr.reward)


def test_a_fall_after_the_evaluation_horizon_is_not_part_of_the_return():
    task = make_task('balance2', c1=0.0, c2=0.0, pushes=[10.0], eval_horizon=0.2)
    rollout = BatchRollout(task, ConstantPolicy(np.zeros(8)), [EpisodeSpec('F10', False)],
                           np.random.default_rng(0))
    tick = 0
    while not rollout.done:
        rollout.act(np.zeros((1, 2)), np.zeros((1, 2)), np.array([tick >= 25]))
        tick += 1
    [tr] = rollout.pop_transitions()
    [episode] = rollout.pop_episodes()
    assert tr.fallen and tr.reward == pytest.approx(-10000.0 * math.exp(-0.2 * 0.25))
    assert episode.fallen and episode.episode_return == 0.0
