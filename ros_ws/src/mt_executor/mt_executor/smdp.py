"""SMDP bookkeeping: reward rate, discounted reward integral, transitions and episode returns.

Paper sections 2.1, 3.1 and 5. Continuous-time SMDP with discount rate beta (paper: 0.2):

- reward rate r(t) = -c1 |x(t) - x_G|^2 - c2 |a(t)|^2, with x the joint angles wrapped to
  [-pi, pi), x_G = 0 (upright) and a the torque applied [N m] (`reward_rate`);
- reward of a template that ran for d seconds from its decision time sigma_k:
  r_k = integral_0^d exp(-beta t) r(sigma_k + t) dt, discounted from the decision time;
- episode return R = sum_k exp(-beta sigma_k) r_k (`episode_return`), which equals the
  discounted integral over the whole episode because the templates tile it. What episodes
  report is this integral over their first H = ``eval_horizon`` seconds (the rollout sums
  the ticks that start before H, and a fall before H), so that templates and the flat
  baseline, whose episodes have different lengths, are scored over the same horizon;
- the learner's target uses exp(-beta d_k) (paper Eq. 4).

Quadrature. The torque is piecewise constant over control ticks (zero-order hold), and the
rate of tick k is taken as its value at the start of the tick: state x_k observed at the
tick start and the torque a_k actually applied during the tick. Each tick's constant piece
is integrated exactly against the discount,

    integral_{t_k}^{t_k + dt} exp(-beta t) dt = exp(-beta t_k) (1 - exp(-beta dt)) / beta,

so the torque term is exact for the applied torque, the state term is a left-endpoint rule
(first order in dt; with dt = 10 ms and beta = 0.2 the weight of one tick is within 0.1 % of
dt). This is also what a flat MDP with gamma = exp(-beta dt) computes (paper footnote 1), so
flat and template returns are directly comparable. The final state of the episode (after its
last tick) contributes no tick of its own.

A terminal fall (balance2) adds a one-off reward `fall_penalty` (paper: -10000) at the
instant tau at which the fall is observed, discounted as exp(-beta tau) inside the template
that fell.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from mt_executor.templates import wrap_angle

#: The paper's discount rate (section 5.1.1: "a discount factor of beta = 0.2 was used").
BETA = 0.2  #: [1/s]


def state_rate(q: np.ndarray, c1: float) -> np.ndarray:
    """The state term -c1 |wrap(q)|^2 of the reward rate per environment, q (b, n) [rad]."""
    x = wrap_angle(q)
    return -c1 * np.sum(x * x, axis=-1)


def torque_rate(u: np.ndarray, c2: float) -> np.ndarray:
    """The torque term -c2 |u|^2 of the reward rate per environment, u (b, n) [N m]."""
    u = np.asarray(u, dtype=float)
    return -c2 * np.sum(u * u, axis=-1)


def reward_rate(q: np.ndarray, u: np.ndarray, c1: float, c2: float) -> np.ndarray:
    """r = -c1 |wrap(q)|^2 - c2 |u|^2 per environment: q (b, n) [rad], u (b, n) [N m]."""
    return state_rate(q, c1) + torque_rate(u, c2)


def tick_weight(dt: float, beta: float) -> float:
    """integral_0^dt exp(-beta t) dt = (1 - exp(-beta dt)) / beta [s] (dt for beta = 0)."""
    if beta == 0.0:
        return float(dt)
    return float(-np.expm1(-beta * dt) / beta)


def tick_discount(ticks, dt: float, beta: float):
    """The weight of tick k (k ticks after the discount's origin) in the reward integral:
    exp(-beta k dt) (1 - exp(-beta dt)) / beta; its rate is constant over the tick."""
    return np.exp(-beta * ticks * dt) * tick_weight(dt, beta)


def fall_reward(penalty: float, t, beta: float):
    """The one-off fall penalty, seen t seconds after the discount's origin."""
    return penalty * np.exp(-beta * t)


def discounted_integral(rates: np.ndarray, dt: float, beta: float) -> float:
    """The template reward integral_0^{K dt} exp(-beta t) r(t) dt for per-tick rates (K,).

    The rate of tick k (constant over [k dt, (k + 1) dt), see the module doc) is weighted by
    exp(-beta k dt) (1 - exp(-beta dt)) / beta.
    """
    rates = np.asarray(rates, dtype=float).reshape(-1)
    return float(np.sum(rates * tick_discount(np.arange(rates.size), dt, beta)))


def episode_return(rewards: Sequence[float], start_times: Sequence[float],
                   beta: float) -> float:
    """R = sum_k exp(-beta sigma_k) r_k for template rewards r_k decided at sigma_k [s]."""
    rewards = np.asarray(rewards, dtype=float)
    start_times = np.asarray(start_times, dtype=float)
    return float(np.sum(np.exp(-beta * start_times) * rewards))


@dataclasses.dataclass
class TransitionRecord:
    """One executed template: an SMDP transition (fields as in mt_msgs/Transition)."""

    batch_id: int
    episode_id: int
    env_index: int
    decision_index: int       # k, 0 = first template of the episode
    policy_version: int       # 0 = the task's initial distributions
    template_id: int          # p
    greedy: bool
    state: np.ndarray         # s, in the template's own state space (see the task)
    params: np.ndarray        # theta_p as executed (clipped to the bounds)
    reward: float             # r_k, discounted from sigma_k, fall penalty included
    duration: float           # d_k [s]
    start_time: float         # sigma_k [s] since the episode started
    next_position: np.ndarray   # [rad] when the template ended
    next_velocity: np.ndarray   # [rad/s]
    next_last_effort: np.ndarray  # [N m] torque applied in the template's last tick
    next_allowed: tuple[int, ...]  # A(sigma_{k+1}); empty when terminal
    next_states: np.ndarray   # s' in each next_allowed template's state space, concatenated
    terminal: bool
    fallen: bool
    diverged: bool
    truncated: bool = False   # the episode stopped here at a time limit (not absorbing)


@dataclasses.dataclass
class EpisodeRecord:
    """The outcome of one episode (fields as in mt_msgs/EpisodeSummary)."""

    batch_id: int
    episodes_in_batch: int
    episode_id: int
    env_index: int
    policy_version: int
    greedy: bool
    condition: str
    episode_return: float     # discounted reward of the first eval_horizon seconds
    duration: float           # [s]
    template_sequence: list[int]
    params: list[np.ndarray]  # theta of each template in execution order
    num_transitions: int
    fallen: bool
    diverged: bool

    @property
    def params_flat(self) -> tuple[np.ndarray, np.ndarray]:
        """(all parameters concatenated, start offset of each template's block)."""
        sizes = [len(p) for p in self.params]
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) if sizes \
            else np.zeros(0, dtype=np.int64)
        flat = np.concatenate(self.params) if sizes else np.zeros(0)
        return flat.astype(float), offsets
