"""Motion templates (mt_executor.templates): the paper's functional forms and terminations."""
import os
import subprocess
import sys

import numpy as np
import pytest

from mt_executor.templates import (ConstantTorque, LinearController, SigmoidFall, SigmoidRise,
                                   wrap_angle)


def _rise(n=1, sign=1):
    k = 3 if n == 1 else 5
    return SigmoidRise('m1', n, sign, np.full(k, -10.0), np.full(k, 10.0), np.zeros(k),
                       np.ones(k))


def _fall(n=1, from_start=True):
    k = (n + 1) if from_start else (2 * n + 1)
    return SigmoidFall('m2', n, np.full(k, -10.0), np.full(k, 10.0), np.full(k, 0.5),
                       np.ones(k), amplitude_from_start=from_start)


def test_wrap_angle_range_and_goal():
    q = np.array([0.0, np.pi, -np.pi, 2 * np.pi + 0.1, -3 * np.pi + 0.2, 1e3])
    w = wrap_angle(q)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(q), atol=1e-9)
    np.testing.assert_allclose(np.sin(w), np.sin(q), atol=1e-9)
    assert w[0] == 0.0
    assert w[3] == pytest.approx(0.1)


def test_rise_is_table1_form_and_ends_at_tanh_3o():
    tmpl = _rise()
    a, o, d = 2.0, 0.7, 0.4
    t = np.linspace(0.0, d, 9)
    theta = np.tile([a, o, d], (t.size, 1))
    u = tmpl.torque(None, None, t, theta, None)[:, 0]
    table1 = a * (2.0 / (1.0 + np.exp(-6.0 * o * t / d)) - 1.0)
    np.testing.assert_allclose(u, table1, rtol=1e-12)
    assert u[0] == 0.0
    assert np.all(np.diff(u) > 0)
    assert u[-1] == pytest.approx(a * np.tanh(3.0 * o))


def test_negative_peak_mirrors_positive():
    theta = np.array([[2.0, 0.5, 0.3]])
    t = np.array([0.2])
    assert _rise(sign=-1).torque(None, None, t, theta, None) == \
        pytest.approx(-_rise(sign=+1).torque(None, None, t, theta, None))


def test_fall_with_free_amplitude_is_table1_form():
    tmpl = _fall(from_start=False)
    a, o, d = 3.0, 0.5, 0.4
    t = np.linspace(0.0, 1.0, 11)
    u = tmpl.torque(None, None, t, np.tile([a, o, d], (t.size, 1)), None)[:, 0]
    np.testing.assert_allclose(u, a * (1.0 - 2.0 / (1.0 + np.exp((o - t) / d))), rtol=1e-12)
    assert u[5] == pytest.approx(0.0, abs=1e-12)  # zero crossing at t = o
    assert np.all(np.diff(u) < 0)


def test_fall_from_last_torque_starts_at_u_t_and_crosses_zero_at_o():
    tmpl = _fall(from_start=True)
    o, d = 0.3, 0.2
    u_t = np.array([[-2.5]])
    theta = np.array([[o, d]])
    assert tmpl.torque(None, None, np.array([0.0]), theta, u_t)[0, 0] == pytest.approx(-2.5)
    assert tmpl.torque(None, None, np.array([o]), theta, u_t)[0, 0] == pytest.approx(0.0, abs=1e-12)
    # a2 is determined by u_t (paper): a2 = u_t / (1 - 2 / (1 + exp(o / d)))
    a2 = -2.5 / (1.0 - 2.0 / (1.0 + np.exp(o / d)))
    t = np.array([0.17])
    expected = a2 * (1.0 - 2.0 / (1.0 + np.exp((o - t) / d)))
    assert tmpl.torque(None, None, t, theta, u_t)[0, 0] == pytest.approx(expected[0])
    assert tmpl.extended and tmpl.state_dim == 3


def test_two_channel_peaks_have_the_papers_parameter_counts():
    assert _rise(n=2).param_names == ('a_1', 'o_1', 'a_2', 'o_2', 'd')
    assert _fall(n=2, from_start=False).num_params == 5
    assert _fall(n=2, from_start=True).param_names == ('o_1', 'o_2', 'd')
    tmpl = _rise(n=2)
    theta = np.array([[2.0, 0.5, -1.0, 1.0, 0.5]])
    u = tmpl.torque(None, None, np.array([0.5]), theta, None)
    np.testing.assert_allclose(u, [[2.0 * np.tanh(1.5), -np.tanh(3.0)]])


def test_pd_balancer_is_minus_k1_theta_minus_k2_dtheta_on_wrapped_angles():
    tmpl = LinearController('m5', 1, [0, 0], [50, 50], [10, 2], [1, 1], fixed_duration=20.0)
    theta = np.array([[12.0, 3.0], [12.0, 3.0]])
    q = np.array([[0.2], [0.2 + 2 * np.pi]])
    dq = np.array([[-0.5], [-0.5]])
    u = tmpl.torque(q, dq, np.zeros(2), theta, None)
    np.testing.assert_allclose(u, -12.0 * 0.2 + 3.0 * 0.5)
    assert tmpl.terminal is False and tmpl.num_params == 2


def test_two_joint_linear_controller_matrices_and_setpoint():
    k1 = np.array([[40.0, 9.0], [8.0, 13.0]])
    k2 = np.array([[15.0, 4.0], [4.0, 3.5]])
    q = np.array([[0.1, -0.2]])
    dq = np.array([[0.3, 0.4]])
    plain = LinearController('m0', 2, np.full(8, -100), np.full(8, 100), np.zeros(8),
                             np.ones(8), fixed_duration=5.0)
    theta = np.r_[k1.ravel(), k2.ravel()][None]
    np.testing.assert_allclose(plain.torque(q, dq, np.zeros(1), theta, None)[0],
                               -(k1 @ q[0] + k2 @ dq[0]))
    sp = LinearController('m1', 2, np.full(11, -100), np.full(11, 100), np.zeros(11),
                          np.ones(11), setpoint=True)
    assert sp.num_params == 11 and sp.param_names[-3:] == ('q_ref_1', 'q_ref_2', 'd')
    ref = np.array([0.05, 0.3])
    theta = np.r_[k1.ravel(), k2.ravel(), ref, 0.5][None]
    np.testing.assert_allclose(sp.torque(q, dq, np.zeros(1), theta, None)[0],
                               -(k1 @ (q[0] - ref) + k2 @ dq[0]))
    assert sp.done(q, dq, np.array([0.49]), theta)[0] == False  # noqa: E712
    assert sp.done(q, dq, np.array([0.5]), theta)[0] == True  # noqa: E712


def test_duration_reached_after_ceil_d_over_dt_ticks():
    tmpl = _rise()
    dt, d = 0.01, 0.3
    theta = np.array([[1.0, 0.5, d]])
    ticks = next(k for k in range(1, 100) if tmpl.done(None, None, np.array([k * dt]), theta)[0])
    assert ticks == 30


def test_constant_torque_holds_for_its_fixed_time():
    tmpl = ConstantTorque('u', 2, [-5, -5], [5, 5], [0, 0], [1, 1], fixed_duration=0.05)
    theta = np.array([[1.0, -2.0]])
    np.testing.assert_allclose(tmpl.torque(None, None, np.array([0.03]), theta, None), theta)
    assert not tmpl.done(None, None, np.array([0.04]), theta)[0]
    assert tmpl.done(None, None, np.array([0.05]), theta)[0]


def test_state_clip_and_initial_samples():
    tmpl = _fall(from_start=True)
    s = tmpl.state(np.array([[np.pi]]), np.array([[1.0]]), np.array([[2.0]]))
    np.testing.assert_allclose(s, [[-np.pi, 1.0, 2.0]])
    np.testing.assert_allclose(tmpl.clip(np.array([[20.0, np.nan]])), [[10.0, 0.5]])
    rng = np.random.default_rng(0)
    draws = tmpl.sample_initial(rng, 1000, greedy=np.r_[True, np.zeros(999, bool)])
    np.testing.assert_allclose(draws[0], tmpl.init_mean)
    assert np.all(draws >= tmpl.lower) and np.all(draws <= tmpl.upper)
    assert draws[1:].std(axis=0) == pytest.approx(tmpl.init_std, rel=0.1)


def test_invalid_templates_are_refused():
    with pytest.raises(ValueError, match='init_mean outside'):
        SigmoidRise('m1', 1, 1, [0, 0, 0], [1, 1, 1], [2, 0.5, 0.5], [1, 1, 1])
    with pytest.raises(ValueError, match='needs 3 values'):
        SigmoidRise('m1', 1, 1, [0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [1, 1, 1])
    with pytest.raises(ValueError, match='fixed_duration'):
        LinearController('m5', 1, [0, 0], [1, 1], [0.5, 0.5], [1, 1])


def test_importing_the_cores_does_not_import_rclpy():
    code = ('import sys\n'
            'import mt_executor.templates, mt_executor.smdp, mt_executor.rollout\n'
            'import mt_executor.tasks\n'
            'from mt_executor.tasks import make_task\n'
            'make_task("swingup2"); make_task("balance2_flat")\n'
            'assert "rclpy" not in sys.modules, "rclpy was imported"\n')
    src = [p for p in sys.path if p.endswith('mt_executor')]
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(src + [env.get('PYTHONPATH', '')])
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            env=env, timeout=60)
    assert result.returncode == 0, result.stderr


def test_sine_cosine_angles_are_continuous_at_the_bottom():
    from mt_executor.tasks import make_task
    task = make_task('swingup2', angle_features='sincos')
    m0, m2 = task.templates[0], task.templates[2]
    assert (m0.state_dim, m2.state_dim) == (6, 8) and m0.state_scale.size == 6
    q = np.array([[np.pi - 1e-6, 0.3], [np.pi + 1e-6, 0.3]])  # either side of the bottom
    s = m2.state(q, np.ones((2, 2)), np.full((2, 2), 2.0))
    np.testing.assert_allclose(s[0], s[1], atol=1e-5)
    np.testing.assert_allclose(s[0, 4:], [1, 1, 2, 2])
    wrapped = make_task('swingup2').templates[0].state(q, np.ones((2, 2)), np.zeros((2, 2)))
    assert abs(wrapped[0, 0] - wrapped[1, 0]) > 6.0  # the wrap jumps by 2 pi there
    assert make_task('swingup2_flat', angle_features='sincos').templates[0].state_dim == 6


def test_start_template_ends_at_its_zero_crossing_and_stays_within_the_limit():
    from mt_executor.tasks import make_task
    task = make_task('swingup2', torque_limit=[6.0, 3.0])
    m0 = task.templates[0]
    np.testing.assert_allclose(m0.upper[[0, 2]], [6.0, 3.0])  # heights a_j <= U_j
    theta = np.array([[6.0, 0.3, -3.0, 0.2, 0.8]])  # zero crossings before the end (0.8 s)
    t = np.linspace(0.0, 0.8, 81)
    u = np.vstack([m0.torque(None, None, np.array([ti]), theta, None) for ti in t])
    assert np.all(u[:, 0] >= 0) and np.all(u[:, 1] <= 0), 'no overshoot to the other sign'
    np.testing.assert_array_equal(u[t > 0.3 + 1e-9, 0], 0.0)
    np.testing.assert_array_equal(u[t > 0.2 + 1e-9, 1], 0.0)
    assert u[0, 0] == pytest.approx(6.0 * np.tanh(0.3 / 1.6))
