"""The compiled per-tick accounting (mt_executor.accounting) against the numpy it replaces.

Written out here with `mt_executor.smdp` as `BatchRollout` computed it before it was compiled;
the two must agree to the last bit (the learner's data and every result depend on them),
for 1-3 joints, with envs that stopped running, fell, diverged or got a non-finite torque.
"""
import numpy as np
import pytest

from mt_executor import accounting, smdp

C1, C2, BETA, DT, HORIZON, MAX_SPEED = 1.0, 0.025, 0.2, 0.01, 20.0 - 1e-9, 50.0
MAX_TORQUE = 12.0  #: [N m] beyond it an applied torque is a broken driver's


def batch(num_envs, num_joints, seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(0.0, 4.0, (num_envs, num_joints))
    dq = rng.normal(0.0, 20.0, (num_envs, num_joints))
    applied = rng.normal(0.0, 5.0, (num_envs, num_joints))
    q[1, 0], dq[2, -1], applied[3, 0], dq[4, 0] = np.nan, np.inf, np.nan, 80.0
    applied[5, -1] = -2e5  # finite, but no joint applies it
    return dict(
        run=rng.random(num_envs) < 0.8, q=q, dq=dq, applied=applied,
        commanded=rng.normal(0.0, 5.0, (num_envs, num_joints)),
        fallen=rng.random(num_envs) < 0.3, state_cost=-rng.random(num_envs) * 5.0,
        reward=-rng.random(num_envs), episode_return=-rng.random(num_envs) * 10.0,
        ticks=rng.integers(0, 300, num_envs),
        episode_ticks=rng.integers(1900, 2100, num_envs))


def numpy_close_tick(b):
    """`BatchRollout._after_tick`'s accounting as numpy (the code before it was compiled)."""
    run = b['run']
    with np.errstate(invalid='ignore'):
        applied_ok = (np.abs(b['applied']) <= MAX_TORQUE).all(axis=1)  # False for NaN
    applied = np.where(applied_ok[:, None], b['applied'], b['commanded'])
    rate = b['state_cost'] + smdp.torque_rate(applied, C2)
    weight = smdp.tick_discount(b['ticks'], DT, BETA)
    reward = np.where(run, b['reward'] + rate * weight, b['reward'])
    counted = run & (b['episode_ticks'] * DT < HORIZON)
    episode_return = b['episode_return'] + np.where(
        counted, rate * smdp.tick_discount(b['episode_ticks'], DT, BETA), 0.0)
    finite = np.isfinite(b['q']).all(axis=1) & np.isfinite(b['dq']).all(axis=1) & applied_ok
    with np.errstate(invalid='ignore'):
        finite &= (np.abs(b['dq']) <= MAX_SPEED).all(axis=1)
    return dict(applied=applied, finite=finite, fell=run & finite & b['fallen'],
                diverged=run & ~finite, reward=reward, episode_return=episode_return,
                ticks=b['ticks'] + run, episode_ticks=b['episode_ticks'] + run)


@pytest.mark.parametrize('num_joints', [1, 2, 3])
def test_close_tick_is_the_numpy_accounting_bit_for_bit(num_joints):
    b = batch(64, num_joints, seed=num_joints)
    want = numpy_close_tick(b)
    got = {k: v.copy() for k, v in b.items()}
    given = got['applied']
    applied, finite, fell, diverged = accounting.close_tick(
        got['run'], got['q'], got['dq'], got['applied'], got['commanded'], got['fallen'],
        got['state_cost'], got['reward'], got['episode_return'], got['ticks'],
        got['episode_ticks'], C2, BETA, DT, smdp.tick_weight(DT, BETA), HORIZON, MAX_SPEED,
        np.full(num_joints, MAX_TORQUE))
    got.update(applied=applied, finite=finite, fell=fell, diverged=diverged)
    for key, value in want.items():
        np.testing.assert_array_equal(got[key], value, err_msg=key)  # exact, not close
    assert want['diverged'].any() and want['fell'].any() and (~b['run']).any()
    np.testing.assert_array_equal(given, b['applied'])  # the message's torques stay as they came


@pytest.mark.parametrize('num_joints', [1, 2, 3])
def test_finish_torques_is_the_numpy_clip_and_state_cost_bit_for_bit(num_joints):
    b = batch(64, num_joints, seed=10 + num_joints)
    u = b['commanded'] * 3.0
    u[5, 0], u[6, -1] = np.nan, -np.inf
    limit = np.linspace(6.0, 3.0, num_joints)
    run, q = b['run'], b['q']
    want_u = np.clip(np.where(np.isfinite(u), u, 0.0), -limit, limit)
    want_u[~run] = 0.0
    want_cost = smdp.state_rate(np.where(run[:, None] & np.isfinite(q), q, 0.0), C1)
    got_u = u.copy()
    got_cost = accounting.finish_torques(got_u, run, q, limit, C1)
    np.testing.assert_array_equal(got_u, want_u)
    np.testing.assert_array_equal(got_cost, want_cost)
    assert np.isfinite(got_cost).all() and (np.abs(got_u) <= limit).all()
