"""Initial guesses of the multi-start: template episodes, energy pumps, interpolations,
random torques, mirror images and warm starts."""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from mt_executor import smdp
from mt_executor.tasks import make_task
from mt_executor.templates import wrap_angle
from mt_run.optimal_reference.feedback import upright_gain
from mt_run.optimal_reference.problem import (REVERSAL_FRACTION, TWO_PI, Problem, make_problem,
                                              simulate, task_overrides)
from mt_run.optimal_reference.transcription import Transcription
from mt_sim import dynamics

TEMPLATE_EPISODES = 200  #: [-] template episodes sampled for the template guesses


@dataclasses.dataclass
class Guess:
    """An initial guess: states (N + 1, 2n), torques (N, n), the upright target (2n,)."""

    label: str
    X: np.ndarray
    U: np.ndarray
    target: np.ndarray


def upright_target(problem: Problem, q_end: Optional[np.ndarray] = None,
                   direction: int = 0) -> np.ndarray:
    """(2n,) upright at rest: q_j a multiple of 2 pi, dq = 0.

    ``q_end`` given: the uprights nearest to it; otherwise joint 1 turns half a revolution
    from the start in ``direction`` (+1: q1 grows, -1: q1 falls; 0: the nearest upright),
    the other joints return to their nearest upright.
    """
    n = problem.n
    q = np.asarray(problem.x0[:n] if q_end is None else q_end, dtype=float).copy()
    if q_end is None:
        q[0] += direction * math.pi
    return np.r_[TWO_PI * np.round(q / TWO_PI), np.zeros(n)]


def pump_guess(problem: Problem, gain_up: np.ndarray, direction: int, gain: float,
               elbow: str = 'straight') -> Guess:
    """Energy pumping, u1 = U1 sat(gain (E_top - E) dq1) (the first push towards
    ``direction``), then the upright LQR once every angle is within 0.5 rad of upright.

    ``elbow``: 'straight' (PD holding q2 = 0) or 'pump' (the same rule on the elbow speed).
    Falls back to `interp_guess` if it diverges.
    """
    model, n, N = problem.model, problem.n, problem.ticks
    lim = problem.torque_limit
    e_top = float(dynamics.energy(model, dynamics.zero_state(model, 1))[0])
    x = problem.x0.reshape(1, -1).copy()
    X = np.empty((N + 1, 2 * n))
    U = np.zeros((N, n))
    X[0] = x[0]
    for k in range(N):
        q, dq = x[0, :n], x[0, n:]
        wrapped = wrap_angle(q)
        if np.all(np.abs(wrapped) < 0.5):
            u = -gain_up @ np.r_[wrapped, dq]
        else:
            deficit = e_top - float(dynamics.energy(model, x)[0])
            u = np.zeros(n)
            u[0] = (direction * lim[0] if abs(dq[0]) < 1e-3 and deficit > 0
                    else lim[0] * np.clip(gain * deficit * dq[0], -1.0, 1.0))
            if n == 2:
                u[1] = (lim[1] * np.clip(gain * deficit * dq[1], -1.0, 1.0) if elbow == 'pump'
                        else -30.0 * wrapped[1] - 5.0 * dq[1])
        u = np.clip(u, -lim, lim)
        x, _ = dynamics.step(model, x, u[None, :], problem.dt, problem.substeps)
        if not np.isfinite(x).all():
            return interp_guess(problem, direction)
        X[k + 1], U[k] = x[0], u
    balanced = np.all(np.abs(wrap_angle(X[-1, :n])) < 0.2)
    target = (upright_target(problem, X[-1, :n]) if balanced
              else upright_target(problem, direction=direction))
    return Guess(f'pump{direction:+d}-g{gain:g}-{elbow}', X, U, target)


def interp_guess(problem: Problem, direction: int) -> Guess:
    """States on the straight line from the start to the upright of ``direction``, u = 0."""
    target = upright_target(problem, direction=direction)
    s = np.linspace(0.0, 1.0, problem.ticks + 1)[:, None]
    return Guess(f'interp{direction:+d}', (1 - s) * problem.x0 + s * target,
                 np.zeros((problem.ticks, problem.n)), target)


def random_guess(problem: Problem, rng: np.random.Generator, direction: int,
                 index: int) -> Guess:
    """Piecewise-constant random torques (pieces of 0.15-0.6 s, uniform within the limits),
    simulated open loop for the states; the target is the upright of ``direction``."""
    N, n = problem.ticks, problem.n
    U = np.empty((N, n))
    k = 0
    while k < N:
        length = max(1, int(rng.uniform(0.15, 0.6) / problem.dt))
        U[k:k + length] = rng.uniform(-1.0, 1.0, n) * problem.torque_limit
        k += length
    X, U = simulate(problem, U)
    if not np.isfinite(X).all():
        return interp_guess(problem, direction)
    return Guess(f'random{index}{direction:+d}', X, U,
                 upright_target(problem, direction=direction))


def template_guesses(problem: Problem, count: int, seed: int,
                     episodes: int = TEMPLATE_EPISODES) -> list[Guess]:
    """The ``count`` best of ``episodes`` episodes of the task's own motion templates with
    their initial parameter distributions (`mt_executor.rollout.InitialPolicy`, what the
    learner starts from), simulated over the horizon; ranked by their return there."""
    from mt_executor.rollout import BatchRollout, InitialPolicy
    from mt_executor.tasks import EpisodeSpec

    if count <= 0:
        return []
    n, N = problem.n, problem.ticks
    overrides = task_overrides(problem.overrides)
    overrides['balance_duration'] = max(float(overrides.get('balance_duration', 0.0)),
                                        (N + 1) * problem.dt)  # m5 holds past the horizon
    task = make_task(problem.task, **overrides)
    rollout = BatchRollout(task, InitialPolicy(task), [EpisodeSpec('start', False)] * episodes,
                           np.random.default_rng(seed), record_greedy=False)
    x = np.repeat(problem.x0[None, :], episodes, axis=0)
    X = np.empty((N + 1, episodes, 2 * n))
    U = np.zeros((N, episodes, n))
    applied = np.zeros((episodes, n))
    for k in range(N):
        X[k] = x
        u = rollout.act(x[:, :n], x[:, n:], None, applied)
        x, applied = dynamics.step(problem.model, x, np.where(np.isfinite(x[:, :n]), u, 0.0),
                                   problem.dt, problem.substeps)
        U[k] = applied
    X[N] = x
    finite = np.isfinite(X).all(axis=(0, 2))
    rates = smdp.reward_rate(X[:N, :, :n].reshape(-1, n), U.reshape(-1, n),
                             problem.c1, problem.c2).reshape(N, episodes)
    scores = np.where(finite, problem.tick_weights @ np.where(np.isfinite(rates), rates, 0.0),
                      -np.inf)
    out = []
    for e in np.argsort(-scores)[:count]:
        if np.isfinite(scores[e]):
            out.append(Guess(f'templates{e}', X[:, e].copy(), U[:, e].copy(),
                             upright_target(problem, X[N, e, :n])))
    return out


def default_guesses(problem: Problem, tr: Transcription, count: int, seed: int) -> list[Guess]:
    """``count`` initial guesses: from the task's start, half of them the best template
    episodes (`template_guesses`); then energy pumps of both directions (hard and soft,
    elbow held straight or pumping), straight-line interpolations, and seeded random torque
    sequences, in this order."""
    rng = np.random.default_rng(seed)
    out: list[Guess] = []
    start = make_problem(problem.task, problem.overrides, horizon=2 * problem.dt).x0
    if np.array_equal(problem.x0, start):
        out += template_guesses(problem, (count + 1) // 2, seed)
    specs = [('pump', +1, 20.0, 'straight'), ('pump', -1, 20.0, 'straight'), ('interp', +1),
             ('pump', +1, 2.0, 'pump'), ('random', +1), ('interp', -1),
             ('pump', -1, 2.0, 'pump'), ('random', -1)]
    gains: dict = {}
    index = 0
    while len(out) < count:
        spec = specs[index] if index < len(specs) else ('random', (-1) ** index)
        index += 1
        if spec[0] == 'pump':
            if spec[1] not in gains:
                gains[spec[1]] = upright_gain(tr, upright_target(problem, direction=spec[1]))
            out.append(pump_guess(problem, gains[spec[1]], spec[1], spec[2], spec[3]))
        elif spec[0] == 'interp':
            out.append(interp_guess(problem, spec[1]))
        else:
            out.append(random_guess(problem, rng, spec[1], index))
    return out


def first_push(problem: Problem, U: np.ndarray) -> int:
    """Sign of the first shoulder torque above ``REVERSAL_FRACTION`` of its limit (0: none)."""
    big = np.flatnonzero(np.abs(U[:, 0]) > REVERSAL_FRACTION * problem.torque_limit[0])
    return int(np.sign(U[big[0], 0])) if big.size else 0


def mirror_guess(problem: Problem, guess: Guess) -> Guess:
    """The mirror image of a guess, q -> 2 pi m - q (m keeps the start), dq -> -dq,
    u -> -u: the chains are left-right symmetric, so it is as good as the original. Returns
    the guess unchanged if the start state has no mirror image among its own branches."""
    n = problem.n
    shift = TWO_PI * np.round(problem.x0[:n] / math.pi)  # 2 pi m that maps x0 onto itself
    mirrored_x0 = np.r_[shift - problem.x0[:n], -problem.x0[n:]]
    if not np.allclose(mirrored_x0, problem.x0, atol=1e-12):
        return guess

    def flip(X):
        return np.hstack([shift - X[:, :n], -X[:, n:]])

    return Guess(guess.label + '-mirrored', flip(guess.X), -guess.U,
                 flip(guess.target[None, :])[0])


def warm_start_guess(problem: Problem, rollout: dict, label: str = 'warm-start') -> Guess:
    """The rollout's states and torques over the horizon (padded with its last state and zero
    torque; the torques clipped to this problem's limits, so a neighbouring robot's optimum
    serves too), to the upright nearest to where it is at the end of the horizon."""
    N, n = problem.ticks, problem.n
    if rollout['q'].shape[1] != n:
        raise ValueError(f'the rollout has {rollout["q"].shape[1]} joints, {problem.task} {n}')
    states = np.hstack([rollout['q'], rollout['dq']])
    K = states.shape[0]
    X = np.vstack([states[:N + 1], np.repeat(states[-1:], max(0, N + 1 - K), axis=0)])
    U = np.clip(np.vstack([rollout['u'][:N], np.zeros((max(0, N - K), n))]),
                -problem.torque_limit, problem.torque_limit)
    return Guess(label, X, U, upright_target(problem, X[N, :n]))
