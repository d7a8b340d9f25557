"""Equations of motion of the 1- and 2-link chains, over a batch of environments.

numpy, plus numba for the hot path (no rclpy). Array conventions (every function):

- ``state``: (B, 2n) rows ``[q1..qn, dq1..dqn]`` in rad and rad/s; 0 = upright, ``q2`` is
  link 2 relative to link 1, positive angles tilt towards +x (see ``mt_sim.robots``).
  Angles are *not* wrapped: a pendulum that turns over keeps counting.
- ``torque``: (B, n) joint torques in N m; ``impulse``: (B,) horizontal pushes in N s.
- The model: ``M(q) ddq + c(q, dq) + g(q) = tau`` with the uniform-rod links of
  ``RobotModel``; no friction; joint limits are not enforced (leaving them is a fall,
  reported by ``fallen``).

Integration: ``step`` holds the (clipped) torque constant over one control period ``dt``
(zero-order hold, as a lockstep controller commands it) and takes ``substeps`` classical
RK4 steps of ``dt / substeps``. Default 4 substeps (2.5 ms at the 10 ms control period):
with a constant torque over the period the integrated system is the open-loop chain, whose
fastest time scales (gravity, 2-link coupling: a few rad/s; swing-up speeds up to about
15 rad/s) are far slower than 2.5 ms. Stiff feedback gains (the balancer's hip PD) act
through the 10 ms torque hold, so their stability is a property of the control period, not
of the substeps; more substeps would not change it. Measured: over 10 s of free swinging
from random states (speeds up to 28 rad/s) the relative energy drift is about 3e-6 with 4
substeps (1e-4 with 2, 3e-3 with 1, 1e-7 with 8), so 4 substeps is the accuracy/speed knee.

The step is compiled by numba (`_rk4_steps`). As numpy on arrays of 51 environments it cost
about 480 us a control tick, nearly all of it the overhead of some 640 small array
operations; compiled, about 60 us. The arithmetic is numpy's, in the same order: the same
bits wherever numpy's sin and cos are the C library's (x86-64 without AVX-512, as here).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from mt_sim.robots import ROBOT_NAMES, RobotModel, make_robot  # noqa: F401  (re-exported)

CONTROL_PERIOD = 0.01  #: [s] default control period (one StateBatch per period)
DEFAULT_SUBSTEPS = 4  #: [-] RK4 steps per control period (2.5 ms at 10 ms), see module docstring

__all__ = [
    'CONTROL_PERIOD', 'DEFAULT_SUBSTEPS', 'ROBOT_NAMES', 'RobotModel', 'make_robot',
    'Coefficients', 'coefficients', 'mass_matrix_rows', 'bias_terms', 'mass_matrix',
    'bias_forces', 'accelerations', 'state_derivative', 'clip_torque', 'step', 'energy',
    'push_jacobian', 'apply_push', 'fallen', 'zero_state',
]


class Coefficients(NamedTuple):
    """Lumped constants of the closed-form equations, from the link geometry [SI units].

    2-link (q2 relative to link 1): ``M11 = a + 2 h cos q2``, ``M12 = b + h cos q2``,
    ``M22 = b``, potential ``V = g1 cos q1 + g2 cos(q1 + q2)``; 1-link: ``M = b``,
    ``V = g1 cos q1`` (a = h = g2 = 0). With link masses m_i, lengths l_i, COM distances c_i
    and inertias I_i about the COM: b = m_2 c_2^2 + I_2, a = m_1 c_1^2 + I_1 + m_2 l_1^2 + b,
    h = m_2 l_1 c_2, g1 = g (m_1 c_1 + m_2 l_1), g2 = g m_2 c_2 (1-link: b = m_1 c_1^2 + I_1,
    g1 = g m_1 c_1). As an array, ``[n, a, b, h, g1, g2]`` is what the compiled kernels read.
    """

    n: int  #: [-] joints
    a: float  #: [kg m^2] M11 less its 2 h cos q2
    b: float  #: [kg m^2] the last link about its joint
    h: float  #: [kg m^2] coupling
    g1: float  #: [N m]
    g2: float  #: [N m]


def coefficients(model: RobotModel) -> Coefficients:
    """The `Coefficients` of ``model``'s links (the optimal reference uses them too)."""
    m, l, c, inertia, g = (model.link_mass, model.link_length, model.link_com,
                           model.link_inertia, model.gravity)
    if model.num_joints == 1:
        return Coefficients(1, 0.0, m[0] * c[0] ** 2 + inertia[0], 0.0, g * m[0] * c[0], 0.0)
    b = m[1] * c[1] ** 2 + inertia[1]
    return Coefficients(2, m[0] * c[0] ** 2 + inertia[0] + m[1] * l[0] ** 2 + b, b,
                        m[1] * l[0] * c[1], g * (m[0] * c[0] + m[1] * l[0]), g * m[1] * c[1])


def mass_matrix_rows(k: Coefficients, q, xp=np) -> tuple:
    """The rows of M(q) [kg m^2] from the joint angles ``q = (q1[, q2])``: each a batch
    array (``xp`` numpy) or a symbol (``xp`` casadi, for the optimiser)."""
    if k.n == 1:
        return ((k.b,),)
    hc = k.h * xp.cos(q[1])
    return ((k.a + 2.0 * hc, k.b + hc), (k.b + hc, k.b))


def bias_terms(k: Coefficients, q, dq, xp=np) -> tuple:
    """The entries of bias(q, dq) [N m] (``M ddq + bias = tau``) from ``q = (q1[, q2])``,
    ``dq = (dq1[, dq2])``, as `mass_matrix_rows` takes them; gravity pulls away from
    upright: 1-link ``-g1 sin q1``; 2-link ``-h sin q2 dq2 (2 dq1 + dq2) - g1 sin q1 -
    g2 sin(q1 + q2)`` and ``h sin q2 dq1^2 - g2 sin(q1 + q2)``."""
    if k.n == 1:
        return (-k.g1 * xp.sin(q[0]),)
    hs = k.h * xp.sin(q[1])
    g2s12 = k.g2 * xp.sin(q[0] + q[1])
    return (-hs * dq[1] * (2.0 * dq[0] + dq[1]) - k.g1 * xp.sin(q[0]) - g2s12,
            hs * dq[0] ** 2 - g2s12)


def _coefficients(model: RobotModel) -> tuple[Coefficients, np.ndarray]:
    """`coefficients` and their array, computed once a model (a step needs them each tick)."""
    cache = model.__dict__.get('_mt_coefficients')  # frozen dataclass: cache beside the fields
    if cache is None:
        k = coefficients(model)
        cache = model.__dict__['_mt_coefficients'] = (k, np.array(k, dtype=float))
    return cache


def _check_state(model: RobotModel, state) -> np.ndarray:
    state = np.asarray(state, dtype=float)
    if state.ndim != 2 or state.shape[1] != model.state_dim:
        raise ValueError(f'{model.name}: state must have shape (B, {model.state_dim}) '
                         f'[q1..qn, dq1..dqn], got {state.shape}')
    return state


def _check_torque(model: RobotModel, torque, batch: int) -> np.ndarray:
    torque = np.asarray(torque, dtype=float)
    if torque.shape != (batch, model.num_joints):
        raise ValueError(f'{model.name}: torque must have shape ({batch}, {model.num_joints}), '
                         f'got {torque.shape}')
    return torque


def zero_state(model: RobotModel, batch: int) -> np.ndarray:
    """(B, 2n) all-upright, at-rest states."""
    return np.zeros((batch, model.state_dim))


def mass_matrix(model: RobotModel, q) -> np.ndarray:
    """(B, n, n) joint-space inertia matrix M(q) in kg m^2 for joint angles q (B, n)."""
    k, _ = _coefficients(model)
    q = np.asarray(q, dtype=float)
    out = np.empty(q.shape[:1] + (k.n, k.n))
    for i, row in enumerate(mass_matrix_rows(k, q.T)):
        for j, entry in enumerate(row):
            out[:, i, j] = entry
    return out


def bias_forces(model: RobotModel, q, dq) -> np.ndarray:
    """(B, n) Coriolis/centrifugal plus gravity terms c(q, dq) + g(q) in N m (`bias_terms`)."""
    k, _ = _coefficients(model)
    q = np.asarray(q, dtype=float)
    dq = np.asarray(dq, dtype=float)
    out = np.empty(q.shape)
    for j, term in enumerate(bias_terms(k, q.T, dq.T)):
        out[:, j] = term
    return out


@numba.njit(cache=True)
def _derivative(k, x, tau, out):
    """d x / dt of one environment into ``out``: x = [q, dq], torque ``tau`` held constant,
    ``k`` = `Coefficients` as an array; the closed form of `mass_matrix` and `bias_forces`."""
    if k[0] == 1.0:
        b, g1 = k[2], k[4]
        out[0] = x[1]
        out[1] = (tau[0] + g1 * math.sin(x[0])) * (1.0 / b)
        return
    a, b, h, g1, g2 = k[1], k[2], k[3], k[4], k[5]
    q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
    hc = h * math.cos(q2)
    hs = h * math.sin(q2)
    g2s12 = g2 * math.sin(q1 + q2)
    m12 = b + hc
    m11 = a + 2.0 * hc
    r1 = tau[0] + g1 * math.sin(q1) + g2s12 + hs * dq2 * (2.0 * dq1 + dq2)  # tau - bias
    r2 = tau[1] + g2s12 - hs * dq1 * dq1
    inv_det = 1.0 / (m11 * b - m12 * m12)
    out[0] = dq1
    out[1] = dq2
    out[2] = (b * r1 - m12 * r2) * inv_det
    out[3] = (m11 * r2 - m12 * r1) * inv_det


# Signatures given: compiled (or loaded from numba's cache) at import, so that the first
# step of a real-time loop does not stall for it.
@numba.njit('float64[:, ::1](float64[::1], float64[:, ::1], float64[:, ::1])', cache=True)
def _derivatives(k, state, torque):
    out = np.empty_like(state)
    for e in range(state.shape[0]):
        _derivative(k, state[e], torque[e], out[e])
    return out


@numba.njit('float64[:, ::1](float64[::1], float64[:, ::1], float64[:, ::1], float64, int64)',
            cache=True)
def _rk4_steps(k, state, torque, h, substeps):
    """``substeps`` classical RK4 steps of length h [s] of every environment (a new array)."""
    d = state.shape[1]
    out = state.copy()
    k1, k2, k3, k4, y = np.empty(d), np.empty(d), np.empty(d), np.empty(d), np.empty(d)
    half = 0.5 * h
    for e in range(state.shape[0]):
        x, tau = out[e], torque[e]
        for _ in range(substeps):
            _derivative(k, x, tau, k1)
            for i in range(d):
                y[i] = x[i] + half * k1[i]
            _derivative(k, y, tau, k2)
            for i in range(d):
                y[i] = x[i] + half * k2[i]
            _derivative(k, y, tau, k3)
            for i in range(d):
                y[i] = x[i] + h * k3[i]
            _derivative(k, y, tau, k4)
            for i in range(d):
                x[i] = x[i] + (2.0 * (k2[i] + k3[i]) + k1[i] + k4[i]) * (h / 6.0)
    return out


@numba.njit('boolean(float64[::1])', cache=True)
def all_finite(values):
    """``np.isfinite(values).all()`` for a flat array, in a tenth of the time: the simulator
    checks every torque command with it."""
    for v in values:
        if not np.isfinite(v):
            return False
    return True


def accelerations(model: RobotModel, state, torque) -> np.ndarray:
    """(B, n) joint accelerations ddq = M^-1 (tau - bias) in rad/s^2 (torque not clipped)."""
    return state_derivative(model, state, torque)[:, model.num_joints:]


def state_derivative(model: RobotModel, state, torque) -> np.ndarray:
    """(B, 2n) d state / dt = [dq, ddq] (torque not clipped)."""
    state = _check_state(model, state)
    torque = _check_torque(model, torque, state.shape[0])
    return _derivatives(_coefficients(model)[1], np.ascontiguousarray(state),
                        np.ascontiguousarray(torque))


def clip_torque(model: RobotModel, torque) -> np.ndarray:
    """Torque (B, n) clipped to ``model.torque_limit``; a new array."""
    lim = model.torque_limit_array
    return np.minimum(np.maximum(torque, -lim), lim)


def step(model: RobotModel, state, torque, dt: float = CONTROL_PERIOD,
         substeps: int = DEFAULT_SUBSTEPS):
    """Advance every environment by one control period ``dt`` [s].

    The torque (B, n) [N m] is clipped to the limits and held constant over ``dt``;
    ``substeps`` RK4 steps of ``dt / substeps`` integrate the motion. Returns
    ``(new_state (B, 2n), applied_torque (B, n))``. Non-finite torques raise ValueError
    (a caller must reject them, not integrate NaN).
    """
    state = _check_state(model, state)
    torque = _check_torque(model, torque, state.shape[0])
    if not np.isfinite(torque).all():
        raise ValueError(f'{model.name}: torque contains NaN or inf')
    substeps = int(substeps)
    if substeps < 1 or not dt > 0.0:
        raise ValueError(f'need dt > 0 s and substeps >= 1, got dt={dt}, substeps={substeps}')
    applied = np.ascontiguousarray(clip_torque(model, torque))  # one compiled layout
    new_state = _rk4_steps(_coefficients(model)[1], np.ascontiguousarray(state), applied,
                           dt / substeps, substeps)
    return new_state, applied


def energy(model: RobotModel, state) -> np.ndarray:
    """(B,) total mechanical energy T + V in J; V = 0 with every COM at pivot height."""
    state = _check_state(model, state)
    k, _ = _coefficients(model)
    n = k.n
    q, dq = state[:, :n], state[:, n:]
    if n == 1:
        return 0.5 * k.b * dq[:, 0] ** 2 + k.g1 * np.cos(q[:, 0])
    hc = k.h * np.cos(q[:, 1])
    kinetic = 0.5 * ((k.a + 2.0 * hc) * dq[:, 0] ** 2 + 2.0 * (k.b + hc) * dq[:, 0] * dq[:, 1]
                     + k.b * dq[:, 1] ** 2)
    return kinetic + k.g1 * np.cos(q[:, 0]) + k.g2 * np.cos(q[:, 0] + q[:, 1])


def push_jacobian(model: RobotModel, q) -> np.ndarray:
    """(B, n) d x_push / dq: horizontal velocity of the push point per joint velocity [m/rad]."""
    q = np.asarray(q, dtype=float)
    r = model.push_offset
    out = np.zeros(q.shape)
    if model.push_link == 0:
        out[:, 0] = r * np.cos(q[:, 0])
    else:
        c12 = r * np.cos(q[:, 0] + q[:, 1])
        out[:, 0] = model.link_length[0] * np.cos(q[:, 0]) + c12
        out[:, 1] = c12
    return out


def apply_push(model: RobotModel, state, impulse) -> np.ndarray:
    """States after horizontal pushes ``impulse`` (B,) [N s], +x, at the model's push point.

    An instantaneous impulse: positions unchanged, ``dq += M^-1 J^T F`` with ``J`` the
    horizontal push-point Jacobian (``push_jacobian``), i.e. the generalised momentum
    ``M dq`` jumps by ``J^T F``. Where the push acts: ``model.push_link`` at
    ``model.push_offset`` (the balancer: COM of the upper body; see ``make_robot``).
    Returns a new array.
    """
    state = _check_state(model, state)
    impulse = np.asarray(impulse, dtype=float)
    if impulse.shape != state.shape[:1]:
        raise ValueError(f'{model.name}: impulse must have shape ({state.shape[0]},), got {impulse.shape}')
    n = model.num_joints
    generalised = push_jacobian(model, state[:, :n]) * impulse[:, None]  # J^T F, (B, n)
    jump = np.linalg.solve(mass_matrix(model, state[:, :n]), generalised[:, :, None])[:, :, 0]
    out = state.copy()
    out[:, n:] += jump
    return out


def fallen(model: RobotModel, state) -> np.ndarray:
    """(B,) bool: some joint is outside [joint_lower, joint_upper]; always False without limits."""
    state = _check_state(model, state)
    if not model.has_limits:
        return np.zeros(state.shape[0], dtype=bool)
    q = state[:, :model.num_joints]
    return ((q < np.asarray(model.joint_lower)) | (q > np.asarray(model.joint_upper))).any(axis=1)

