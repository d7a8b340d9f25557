"""The per-tick accounting of a batch (`mt_executor.rollout`), compiled by numba.

What `BatchRollout` does for every environment on every control tick, apart from the
templates themselves: integrate the tick's reward (`mt_executor.smdp`), count the ticks,
check the state for divergence, and clip the next torques and price the next state. As
numpy on arrays of 51 environments this was some 40 small array operations, 100-125 us a
tick, nearly all of it the operations' overhead; the two compiled calls cost about 10 us.
The arithmetic is numpy's, in numpy's order (``exp`` and ``mod`` give numpy's bits here),
so the rewards and returns are the same to the last bit; a test compares both functions
with the `mt_executor.smdp` functions they replace.

The templates' ``torque`` and ``done`` stay numpy: that is where a new template is written.
"""
from __future__ import annotations

import numba
import numpy as np

__all__ = ['close_tick', 'finish_torques']


@numba.njit(cache=True)
def _sum_of_squares(values):
    """sum(values * values) in the order numpy's row sum of a few values adds them."""
    total = values[0] * values[0]
    for j in range(1, values.size):
        total += values[j] * values[j]
    return total


# Signatures given: compiled (or loaded from numba's cache) at import, so that no tick of a
# real-time loop waits for the compiler.
@numba.njit('Tuple((float64[:, ::1], boolean[::1], boolean[::1], boolean[::1]))('
            'boolean[::1], float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[:, ::1], '
            'boolean[::1], float64[::1], float64[::1], float64[::1], int64[::1], int64[::1], '
            'float64, float64, float64, float64, float64, float64, float64[::1])', cache=True)
def close_tick(run, q, dq, applied, commanded, fallen, state_cost, reward, episode_return,
               ticks, episode_ticks, c2, beta, dt, tick_weight, horizon, max_speed,
               max_torque):
    """Account for the tick that just ended, in place, for the running envs (``run``).

    ``reward``: the template's discounted reward integral, its tick weighted from the
    decision time (``ticks``); ``episode_return``: the same tick weighted from the episode
    start, counted while the tick starts before ``horizon`` (the caller's horizon - eps);
    ``ticks`` and ``episode_ticks`` advance by one. The tick's rate is ``state_cost`` (its
    state term, priced when its torque was commanded) plus the torque term of what was
    applied; an applied torque that is not finite or beyond ``max_torque`` (n,) (a broken
    driver: no joint can apply it) is priced as the commanded one.

    Returns (the applied torques so priced, finite, fell, diverged): finite is a finite
    state and a usable applied torque with every joint speed within ``max_speed``; diverged
    = running and not finite; fell = running, finite and ``fallen``.
    """
    num_envs, num_joints = q.shape
    priced = np.empty_like(applied)
    finite = np.empty(num_envs, dtype=np.bool_)
    fell = np.zeros(num_envs, dtype=np.bool_)
    diverged = np.zeros(num_envs, dtype=np.bool_)
    for e in range(num_envs):
        applied_ok = True
        for j in range(num_joints):
            applied_ok &= abs(applied[e, j]) <= max_torque[j]  # False for NaN and inf
        for j in range(num_joints):
            priced[e, j] = applied[e, j] if applied_ok else commanded[e, j]
        torque_sq = _sum_of_squares(priced[e])
        ok = applied_ok
        for j in range(num_joints):
            ok &= np.isfinite(q[e, j]) and np.isfinite(dq[e, j])
        for j in range(num_joints):
            ok &= abs(dq[e, j]) <= max_speed  # False for NaN, as numpy's comparison
        finite[e] = ok
        if not run[e]:
            continue
        rate = state_cost[e] + -c2 * torque_sq
        reward[e] = reward[e] + rate * (np.exp(-beta * ticks[e] * dt) * tick_weight)
        if episode_ticks[e] * dt < horizon:
            episode_return[e] += rate * (np.exp(-beta * episode_ticks[e] * dt) * tick_weight)
        ticks[e] += 1
        episode_ticks[e] += 1
        diverged[e] = not ok
        fell[e] = ok and fallen[e]
    return priced, finite, fell, diverged


@numba.njit('float64[::1](float64[:, ::1], boolean[::1], float64[:, ::1], float64[::1], '
            'float64)', cache=True)
def finish_torques(u, run, q, torque_limit, c1):
    """The commanded torques, in place: non-finite ones zero, then clipped to +-
    ``torque_limit``, zero for envs not running. Returns each env's state term of the reward
    rate, -c1 |wrap(q)|^2 (0 for envs not running and for non-finite angles)."""
    num_envs, num_joints = u.shape
    state_cost = np.empty(num_envs)
    angle = np.empty(num_joints)
    for e in range(num_envs):
        for j in range(num_joints):
            value = u[e, j] if np.isfinite(u[e, j]) else 0.0
            value = min(max(value, -torque_limit[j]), torque_limit[j])
            u[e, j] = value if run[e] else 0.0
            x = q[e, j] if run[e] and np.isfinite(q[e, j]) else 0.0
            angle[j] = np.mod(x + np.pi, 2.0 * np.pi) - np.pi  # `templates.wrap_angle`
        state_cost[e] = -c1 * _sum_of_squares(angle)
    return state_cost

