"""Tests of the pure dynamics core mt_sim.dynamics / robots (no ROS needed).

Properties, not saved floats: energy conservation, the closed-form equations against a
Lagrangian derived numerically here from the link geometry alone, momentum balance of a
push, fall flags, determinism, torque clipping and validation.
"""
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from mt_sim import dynamics as dyn
from mt_sim.robots import ROBOT_NAMES, make_robot, robot_from_parameters

ROOT = pathlib.Path(__file__).resolve().parents[1]


def random_states(model, batch, rng, angle=np.pi, speed=6.0):
    n = model.num_joints
    state = np.empty((batch, 2 * n))
    state[:, :n] = rng.uniform(-angle, angle, (batch, n))
    state[:, n:] = rng.uniform(-speed, speed, (batch, n))
    return state


# ---------------------------------------------------------------- independent derivation
# Geometry only: every link is a rigid body with a COM on its axis; absolute link angles
# are cumulative joint angles measured from the upward vertical, x = sum r sin(phi).

def com_positions(model, q):
    """(B, n, 2) COM positions [m] and (B, n) absolute link angles [rad] (works for complex q)."""
    phi = np.cumsum(q, axis=1)
    base = np.zeros(q.shape[:1] + (2,), dtype=q.dtype)
    points = []
    for i in range(model.num_joints):
        direction = np.stack([np.sin(phi[:, i]), np.cos(phi[:, i])], axis=1)
        points.append(base + model.link_com[i] * direction)
        base = base + model.link_length[i] * direction
    return np.stack(points, axis=1), phi


def push_point_x(model, q):
    phi = np.cumsum(q, axis=1)
    x = sum(model.link_length[i] * np.sin(phi[:, i]) for i in range(model.push_link))
    return x + model.push_offset * np.sin(phi[:, model.push_link])


def velocities(model, q, dq):
    """COM velocities (B, n, 2) and link angular velocities (B, n) by complex-step derivatives."""
    h = 1e-30
    pos, phi = com_positions(model, q + 1j * h * dq)
    return pos.imag / h, phi.imag / h


def kinetic(model, q, dq):
    v, w = velocities(model, q, dq)
    m = np.asarray(model.link_mass)
    inertia = np.asarray(model.link_inertia)
    return 0.5 * np.sum(m * np.sum(v ** 2, axis=2) + inertia * w ** 2, axis=1)


def potential(model, q):
    pos, _ = com_positions(model, q)
    return model.gravity * np.sum(np.asarray(model.link_mass) * pos[..., 1], axis=1)


def lagrangian_accelerations(model, q, dq, tau, eps=1e-5):
    """ddq from d/dt dL/ddq - dL/dq = tau, with every derivative taken numerically."""
    batch, n = q.shape
    eye = np.eye(n)
    # T is exactly quadratic in dq: polarisation gives M without differencing.
    M = np.empty((batch, n, n))
    for i in range(n):
        for j in range(n):
            ei = np.broadcast_to(eye[i], q.shape)
            ej = np.broadcast_to(eye[j], q.shape)
            M[:, i, j] = kinetic(model, q, ei + ej) - kinetic(model, q, ei) - kinetic(model, q, ej)
    # dM/dt dq, by central differences of M(q) dq along the direction of motion.
    def momentum(qq):
        p = np.empty((batch, n))
        for i in range(n):
            ei = np.broadcast_to(eye[i], q.shape)
            p[:, i] = kinetic(model, qq, dq + ei) - kinetic(model, qq, dq) - kinetic(model, qq, ei)
        return p
    mdot_dq = (momentum(q + eps * dq) - momentum(q - eps * dq)) / (2 * eps)
    dT_dq = np.empty((batch, n))
    dV_dq = np.empty((batch, n))
    for i in range(n):
        dT_dq[:, i] = (kinetic(model, q + eps * eye[i], dq) - kinetic(model, q - eps * eye[i], dq)) / (2 * eps)
        dV_dq[:, i] = potential(model, q + 1j * 1e-30 * eye[i]).imag / 1e-30
    rhs = tau - mdot_dq + dT_dq - dV_dq
    return np.linalg.solve(M, rhs[:, :, None])[:, :, 0], M, mdot_dq - dT_dq + dV_dq


@pytest.mark.parametrize('name', ROBOT_NAMES)
def test_equations_match_numeric_lagrangian(name):
    model = make_robot(name)
    rng = np.random.default_rng(1)
    state = random_states(model, 32, rng)
    n = model.num_joints
    q, dq = state[:, :n], state[:, n:]
    tau = rng.uniform(-50, 50, (32, n))
    ddq_ref, M_ref, bias_ref = lagrangian_accelerations(model, q, dq, tau)
    np.testing.assert_allclose(dyn.mass_matrix(model, q), M_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dyn.bias_forces(model, q, dq), bias_ref, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(dyn.accelerations(model, state, tau), ddq_ref, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(dyn.energy(model, state), kinetic(model, q, dq) + potential(model, q),
                               rtol=1e-12, atol=1e-9)


def test_equations_match_with_asymmetric_links():
    """Unequal lengths/masses/COMs catch swapped indices that equal links would hide."""
    model = make_robot('pendulum2', link_length=(0.7, 1.3), link_mass=(2.0, 0.5),
                       link_com=(0.2, 0.9), link_inertia=(0.05, 0.3), push_offset=1.1)
    rng = np.random.default_rng(2)
    state = random_states(model, 16, rng)
    tau = rng.uniform(-5, 5, (16, 2))
    ddq_ref, _, _ = lagrangian_accelerations(model, state[:, :2], state[:, 2:], tau)
    np.testing.assert_allclose(dyn.accelerations(model, state, tau), ddq_ref, rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------- energy, integration

@pytest.mark.parametrize('name', ROBOT_NAMES)
def test_energy_conserved_without_torque(name):
    """Free swinging (joint limits are not enforced) for 10 s at the default substeps."""
    model = make_robot(name)
    rng = np.random.default_rng(3)
    state = random_states(model, 16, rng)
    e0 = dyn.energy(model, state)
    scale = np.abs(e0) + model.gravity * sum(m * (l + c) for m, l, c in
                                             zip(model.link_mass, model.link_length, model.link_com))
    zero = np.zeros((16, model.num_joints))
    worst = 0.0
    for _ in range(1000):  # 10 s at 10 ms
        state, _ = dyn.step(model, state, zero, 0.01, dyn.DEFAULT_SUBSTEPS)
        worst = max(worst, float(np.max(np.abs(dyn.energy(model, state) - e0) / scale)))
    assert worst < 1e-4, f'relative energy drift {worst:.2e} over 10 s'


def numpy_rk4_step(model, state, tau, dt, substeps):
    """The step as plain numpy: classical RK4 on ``state_derivative`` with the torque held."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = dyn.state_derivative(model, state, tau)
        k2 = dyn.state_derivative(model, state + 0.5 * h * k1, tau)
        k3 = dyn.state_derivative(model, state + 0.5 * h * k2, tau)
        k4 = dyn.state_derivative(model, state + h * k3, tau)
        state = state + (2.0 * (k2 + k3) + k1 + k4) * (h / 6.0)
    return state


@pytest.mark.parametrize('name', ROBOT_NAMES)
def test_compiled_step_is_rk4_on_the_equations(name):
    """The compiled kernel against RK4 written out in numpy (to rounding; the bits agree
    where numpy's sin and cos are the C library's)."""
    model = make_robot(name)
    rng = np.random.default_rng(8)
    state = random_states(model, 9, rng)
    tau = dyn.clip_torque(model, rng.uniform(-30, 30, (9, model.num_joints)))
    for substeps in (1, 4):
        new, _ = dyn.step(model, state, tau, 0.01, substeps)
        np.testing.assert_allclose(new, numpy_rk4_step(model, state, tau, 0.01, substeps),
                                   rtol=1e-12, atol=1e-12)


def test_kernels_are_compiled_at_import():
    """A real-time loop must not stall at its first step while numba compiles (a fresh
    process: nothing has called them yet)."""
    code = ('from mt_sim import dynamics as d; from mt_learner.kernels import tree as t; '
            'from mt_executor import accounting as a; '
            'kernels = (d._rk4_steps, d._derivatives, d.all_finite, t._descend, '
            'a.close_tick, a.finish_torques); '
            'assert [len(k.overloads) for k in kernels] == [1] * 6')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]


def test_step_is_fourth_order():
    """Halving the RK4 step cuts the error of a 0.4 s swing by about 16."""
    model = make_robot('pendulum2')
    start = random_states(model, 4, np.random.default_rng(9), speed=3.0)
    tau = np.zeros((4, 2))

    def swing(substeps):
        state = start
        for _ in range(40):
            state, _ = dyn.step(model, state, tau, 0.01, substeps)
        return state

    exact = swing(64)
    e1 = np.abs(swing(1) - exact).max()
    e2 = np.abs(swing(2) - exact).max()
    assert 12 < e1 / e2 < 20, e1 / e2


def test_upright_is_an_equilibrium_and_bottom_is_stable():
    model = make_robot('pendulum2')
    state = np.zeros((2, 4))
    state[1, 0] = np.pi
    for _ in range(100):
        state, _ = dyn.step(model, state, np.zeros((2, 2)))
    np.testing.assert_allclose(state[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(state[1], [np.pi, 0, 0, 0], atol=1e-9)


def test_gravity_tips_positive_lean_further_positive():
    for name in ROBOT_NAMES:
        model = make_robot(name)
        state = dyn.zero_state(model, 1)
        state[0, 0] = 0.05
        ddq = dyn.accelerations(model, state, np.zeros((1, model.num_joints)))
        assert ddq[0, 0] > 0, name


# ---------------------------------------------------------------- pushes

@pytest.mark.parametrize('name', ROBOT_NAMES)
def test_push_changes_generalised_and_angular_momentum_by_the_impulse(name):
    model = make_robot(name)
    rng = np.random.default_rng(4)
    n = model.num_joints
    state = random_states(model, 8, rng, angle=0.5, speed=1.0)
    impulse = rng.uniform(-25, 25, 8)
    after = dyn.apply_push(model, state, impulse)
    q = state[:, :n]
    np.testing.assert_array_equal(after[:, :n], q)  # instantaneous: positions unchanged
    # generalised momentum M dq jumps by J^T F, J from the geometry by complex step
    jac = np.stack([push_point_x(model, q + 1j * 1e-30 * np.eye(n)[i]).imag / 1e-30
                    for i in range(n)], axis=1)
    M = dyn.mass_matrix(model, q)
    dp = np.einsum('bij,bj->bi', M, after[:, n:] - state[:, n:])
    np.testing.assert_allclose(dp, jac * impulse[:, None], rtol=1e-10, atol=1e-10)
    # angular momentum about the pivot (computed from COM velocities) changes by r x F
    def ang_mom(s):
        pos, _ = com_positions(model, s[:, :n])
        v, w = velocities(model, s[:, :n], s[:, n:])
        lz = np.asarray(model.link_mass) * (pos[..., 0] * v[..., 1] - pos[..., 1] * v[..., 0])
        return np.sum(lz - np.asarray(model.link_inertia) * w, axis=1)  # w is clockwise-positive
    phi = np.cumsum(q, axis=1)
    y_push = sum(model.link_length[i] * np.cos(phi[:, i]) for i in range(model.push_link)) \
        + model.push_offset * np.cos(phi[:, model.push_link])
    np.testing.assert_allclose(ang_mom(after) - ang_mom(state), -y_push * impulse, rtol=1e-9, atol=1e-9)


def test_balancer_push_acts_at_upper_body_com():
    model = make_robot('balancer2')
    assert (model.push_link, model.push_offset) == (1, 0.5)
    state = dyn.apply_push(model, dyn.zero_state(model, 2), np.array([0.0, 20.0]))
    np.testing.assert_array_equal(state[0], 0.0)
    # upright: push point at 1.5 m; its horizontal velocity jump is J M^-1 J^T F > 0
    jac = dyn.push_jacobian(model, state[:, :2])
    np.testing.assert_allclose(jac[1], [1.5, 0.5])
    assert state[1, 2] > 0  # forward push tips the body forward (+x)
    assert np.dot(jac[1], state[1, 2:]) > 0


def test_push_shape_checked():
    model = make_robot('balancer2')
    with pytest.raises(ValueError, match='impulse must have shape'):
        dyn.apply_push(model, dyn.zero_state(model, 3), np.zeros(2))


# ---------------------------------------------------------------- falls

def test_leaving_a_joint_limit_raises_the_fall_flag():
    model = make_robot('balancer2')
    state = np.zeros((6, 4))
    state[1, 0] = 0.41   # ankle above 0.4
    state[2, 0] = -0.81  # ankle below -0.8
    state[3, 1] = 1.51   # hip above 1.5
    state[4, 1] = -0.11  # hip below -0.1
    state[5] = [0.39, 1.49, 5.0, -5.0]  # inside, fast: not fallen
    np.testing.assert_array_equal(dyn.fallen(model, state), [False, True, True, True, True, False])


def test_unactuated_balancer_falls_and_pendulums_never_do():
    model = make_robot('balancer2')
    state = np.array([[0.05, 0.0, 0.0, 0.0]])
    flags = []
    for _ in range(300):
        state, _ = dyn.step(model, state, np.zeros((1, 2)))
        flags.append(bool(dyn.fallen(model, state)[0]))
    assert not flags[0] and flags[-1]
    for name in ('pendulum1', 'pendulum2'):
        m = make_robot(name)
        assert not dyn.fallen(m, np.full((3, m.state_dim), 100.0)).any()


# ---------------------------------------------------------------- determinism, clipping

@pytest.mark.parametrize('name', ROBOT_NAMES)
def test_same_inputs_give_identical_states(name):
    model = make_robot(name)
    n = model.num_joints

    def rollout():
        rng = np.random.default_rng(5)
        state = random_states(model, 7, rng, angle=0.3, speed=0.5)
        out = []
        for _ in range(200):
            state, _ = dyn.step(model, state, rng.uniform(-30, 30, (7, n)))
            out.append(state)
        return out

    for k, (a, b) in enumerate(zip(rollout(), rollout())):
        assert np.array_equal(a, b), f'states differ at step {k}'


def test_environments_are_independent_of_the_batch():
    model = make_robot('pendulum2')
    rng = np.random.default_rng(6)
    state = random_states(model, 5, rng)
    tau = rng.uniform(-5, 5, (5, 2))
    batch, _ = dyn.step(model, state, tau)
    single, _ = dyn.step(model, state[3:4], tau[3:4])
    np.testing.assert_allclose(batch[3:4], single, rtol=1e-13, atol=1e-13)


def test_torque_is_clipped_to_the_limits():
    model = make_robot('balancer2')
    state = np.zeros((3, 4))
    tau = np.array([[100.0, -900.0], [-70.0, 499.0], [1e9, 1e9]])
    new, applied = dyn.step(model, state, tau)
    np.testing.assert_array_equal(applied, [[70.0, -500.0], [-70.0, 499.0], [70.0, 500.0]])
    again, _ = dyn.step(model, state, applied)
    np.testing.assert_array_equal(new, again)
    assert not np.shares_memory(applied, tau)


def test_torque_override_changes_the_clip():
    model = make_robot('pendulum2', torque_limit=(20.0, 20.0))
    _, applied = dyn.step(model, np.zeros((1, 4)), np.array([[30.0, -30.0]]))
    np.testing.assert_array_equal(applied, [[20.0, -20.0]])


def test_step_validates_inputs():
    model = make_robot('pendulum2')
    with pytest.raises(ValueError, match=r'state must have shape \(B, 4\)'):
        dyn.step(model, np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r'torque must have shape \(2, 2\)'):
        dyn.step(model, np.zeros((2, 4)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match='NaN or inf'):
        dyn.step(model, np.zeros((1, 4)), np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match='substeps >= 1'):
        dyn.step(model, np.zeros((1, 4)), np.zeros((1, 2)), 0.01, 0)


# ---------------------------------------------------------------- models

def test_paper_parameters():
    p1 = make_robot('pendulum1')
    assert (p1.num_joints, p1.link_length, p1.link_mass, p1.link_com) == (1, (1.0,), (1.0,), (0.5,))
    assert p1.joint_lower is None
    p2 = make_robot('pendulum2')
    assert (p2.link_length, p2.link_mass, p2.link_com) == ((1.0, 1.0), (1.0, 1.0), (0.5, 0.5))
    b = make_robot('balancer2')
    assert b.joint_names == ('ankle', 'hip')
    assert b.link_mass == (35.0, 35.0) and b.torque_limit == (70.0, 500.0)
    assert b.joint_lower == (-0.8, -0.1) and b.joint_upper == (0.4, 1.5)


@pytest.mark.parametrize('overrides, message', [
    ({'torque_limit': (20.0,)}, 'torque_limit must have 2 entries'),
    ({'torque_limit': (20.0, -1.0)}, 'torque_limit must be > 0'),
    ({'torque_limit': (20.0, float('nan'))}, 'torque_limit must be finite'),
    ({'torque_limit': 'big'}, 'torque_limit must be 2 numbers'),
    ({'link_mass': (1.0, 0.0)}, 'link_mass must be > 0'),
    ({'link_com': (0.5, 1.5)}, 'link_com must lie on the link'),
    ({'joint_lower': (0.0, 0.0)}, 'give both joint_lower and joint_upper'),
    ({'joint_lower': (1.0, 0.0), 'joint_upper': (0.0, 1.0)}, 'joint_lower < joint_upper'),
    ({'push_offset': 2.0}, r'push_offset must be in \[0, 1.0\]'),
    ({'gravity': -9.81}, 'gravity must be finite and >= 0'),
    ({'torque': (1.0, 1.0)}, r"unknown override\(s\) \['torque'\]; allowed: .*torque_limit"),
])
def test_bad_overrides_raise_value_error(overrides, message):
    with pytest.raises(ValueError, match=message):
        make_robot('pendulum2', **overrides)


def test_unknown_robot_names_the_choices():
    with pytest.raises(ValueError, match='pendulum1, pendulum2, balancer2'):
        make_robot('acrobot')


def test_overrides_are_normalised():
    model = make_robot('pendulum2', torque_limit=[20, 30])
    assert model.torque_limit == (20.0, 30.0)
    assert make_robot('pendulum2', torque_limit=15).torque_limit == (15.0, 15.0)
    assert hash(model) == hash(make_robot('pendulum2', torque_limit=(20.0, 30.0)))


# ---------------------------------------------------------------- robots from parameters

@pytest.mark.parametrize('name', ROBOT_NAMES)
def test_no_parameters_give_the_paper_robot(name):
    assert robot_from_parameters(name, {'c2': 0.025, 'link_com': [], 'link_mass': None}) == \
        make_robot(name)


def test_a_changed_rod_gets_the_com_and_inertia_of_a_uniform_rod():
    heavy = robot_from_parameters('pendulum2', {'link_mass': [1.5, 1.0], 'link_length': 0.8})
    assert heavy.link_length == (0.8, 0.8) and heavy.link_mass == (1.5, 1.0)
    assert heavy.link_com == pytest.approx((0.4, 0.4))
    assert heavy.link_inertia == pytest.approx((1.5 * 0.64 / 12, 0.64 / 12))
    assert heavy.push_offset == pytest.approx(0.4), 'the push stays at the COM of link 2'
    point = robot_from_parameters('pendulum1', {'link_com': [1.0], 'link_inertia': [0.0]})
    assert (point.link_com, point.link_inertia, point.link_mass) == ((1.0,), (0.0,), (1.0,))


def test_a_heavier_link_moves_differently():
    """Free swinging does not depend on a rod's mass (it cancels), a torque's effect does, and
    so does the free motion of a 2-link chain whose links weigh differently."""
    x0 = np.array([[2.0, 0.0]])
    light, heavy = make_robot('pendulum1'), robot_from_parameters('pendulum1', {'link_mass': [1.5]})
    np.testing.assert_allclose(dyn.step(light, x0, np.zeros((1, 1)))[0],
                               dyn.step(heavy, x0, np.zeros((1, 1)))[0], rtol=1e-12)
    pushed = [dyn.step(m, x0, np.ones((1, 1)))[0] for m in (light, heavy)]
    assert pushed[1][0, 1] < pushed[0][0, 1], 'the same torque turns the heavier rod slower'
    two = np.array([[2.0, 0.5, 0.0, 0.0]])
    free = [dyn.step(robot_from_parameters('pendulum2', {'link_mass': m}), two, np.zeros((1, 2)))[0]
            for m in ([1.0, 1.0], [1.0, 3.0])]
    assert np.abs(free[0] - free[1]).max() > 1e-3


@pytest.mark.parametrize('name, values, message', [
    ('pendulum1', {'link_mass': [-1.0]}, 'link_mass must be > 0'),
    ('pendulum1', {'link_length': [1.0, 1.0]}, r'link_length must have 1 entries \(one per joint: joint1\)'),
    ('pendulum2', {'link_mass': ['heavy', 1.0]}, 'link_mass must be 2 number'),
    ('pendulum2', {'link_length': [0.4, 1.0], 'link_com': [0.5, 0.5]}, 'link_com must lie on the link'),
    ('pendulum1', {'joint_lower': [-1.0], 'joint_upper': [1.0]}, 'continuous joints'),
    ('balancer2', {'joint_lower': [0.5, 0.0]}, 'joint_lower < joint_upper'),
])
def test_bad_robot_parameters_name_what_is_allowed(name, values, message):
    with pytest.raises(ValueError, match=message):
        robot_from_parameters(name, values)


def test_core_does_not_import_rclpy():
    code = ('import sys; import mt_sim.dynamics, mt_sim.robots; '
            'bad = [m for m in sys.modules if m.split(".")[0] in ("rclpy", "rosidl_runtime_py")]; '
            'assert not bad, bad')
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT / 'ros_ws' / 'src' / 'mt_sim'), env.get('PYTHONPATH', '')])
    result = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
