"""Motion templates: parametrised policies that run until their termination condition holds.

Paper section 2: a template m_p has a k_p-dimensional parameter space Theta_p (here a box
given by `lower` and `upper`), a policy u_p(s, t; theta_p) and a termination condition
c_p(s, t; theta_p). This module holds the framework and the functional forms the paper uses
(sigmoids and linear controllers, Table 1 and section 5.2); the tasks in `mt_executor.tasks`
combine them into template sets. No ROS here: the same code runs inside the executor node,
in pure rollouts and in tests.

Array conventions (everything is batched: one call serves all environments that currently
run the template, b of them, with n joints):

- ``q``, ``dq``: (b, n) joint angles [rad] (0 = upright, link 2 relative to link 1) and
  joint velocities [rad/s];
- ``t``: (b,) time already spent in the template [s]; ``torque`` is evaluated at the start
  of a control tick and held for the tick (zero-order hold), ``done`` after a tick;
- ``theta``: (b, k) parameters, columns in the order of ``param_names``;
- ``u_start``: (b, n) the torque applied in the last tick before the template began (u_t of
  the paper) [N m]; zero at the start of an episode;
- ``torque(...)`` returns (b, n) [N m] (before the torque limits, which the task applies);
  ``done(...)`` returns (b,) bool.

A template's *state* (what the learner sees at a decision) is the wrapped joint angles and
the joint velocities, ``[wrap(q_1..q_n), dq_1..dq_n]``, extended by the last torque
``u_1..u_n`` for templates whose outcome depends on it (``extended=True``, the paper's m2/m4).
With ``angle_features='sincos'`` each angle enters as its sine and cosine instead,
``[sin q_1..q_n, cos q_1..q_n, dq_1..dq_n (, u_1..u_n)]``: continuous all the way round,
where the wrapped angle jumps from pi to -pi at the bottom.

Adding a template: subclass `MotionTemplate`, implement `torque` and `done` with the array
conventions above, and list an instance in a task (see `mt_executor.tasks`).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

#: How joint angles enter a template's state (see the module docstring).
ANGLE_FEATURES = ('wrap', 'sincos')
#: Durations are compared with this slack so that k ticks of dt reach a duration of k * dt.
TIME_EPS = 1e-9  #: [s]


def wrap_angle(q: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi) [rad]; 0 stays 0 (upright), pi maps to -pi."""
    return np.mod(np.asarray(q, dtype=float) + np.pi, 2.0 * np.pi) - np.pi


def _as_vector(values, size: int, what: str) -> np.ndarray:
    array = np.asarray(values, dtype=float).reshape(-1)
    if array.shape != (size,):
        raise ValueError(f'{what} needs {size} values, got {array.size}')
    return array


class MotionTemplate:
    """One motion template m_p: parameter box, initial Gaussian, policy and termination.

    Parameters
    ----------
    name : str
        Short name, e.g. ``'m3'``.
    param_names : sequence of str
        Names of the k_p parameters, in column order of ``theta``.
    lower, upper : array-like (k_p,)
        Bounds of the parameter box Theta_p; chosen parameters are clipped into it.
    init_mean, init_std : array-like (k_p,)
        The hand-set initial Gaussian N(init_mean, diag(init_std^2)) used before a learned
        policy exists (paper section 5: "set intuitively and by no means optimal").
    num_joints : int
        n, torque channels.
    extended : bool
        The template's state is extended by the last torque u_t (paper: m2, m4).
    terminal : bool
        The episode ends when this template ends (paper: m5 of the swing-up).
    angle_features : {'wrap', 'sincos'}
        How the joint angles enter the state (see the module docstring).
    state_scale : array-like (state_dim,), optional
        Length scale per state dimension for the learner's kernels; a Gaussian kernel with
        bandwidth matrix D = diag(d_j) corresponds to scale_j = 1 / sqrt(d_j). Default 1.
    description : str
        One line saying what the template does.
    """

    def __init__(self, name: str, param_names: Sequence[str], lower, upper, init_mean,
                 init_std, num_joints: int, *, extended: bool = False, terminal: bool = False,
                 angle_features: str = 'wrap', state_scale=None, description: str = ''):
        self.name = str(name)
        self.param_names = tuple(str(p) for p in param_names)
        k = len(self.param_names)
        self.lower = _as_vector(lower, k, f'{name}: lower')
        self.upper = _as_vector(upper, k, f'{name}: upper')
        self.init_mean = _as_vector(init_mean, k, f'{name}: init_mean')
        self.init_std = _as_vector(init_std, k, f'{name}: init_std')
        if np.any(self.lower > self.upper):
            raise ValueError(f'{name}: lower bound above upper bound')
        if np.any(self.init_mean < self.lower) or np.any(self.init_mean > self.upper):
            raise ValueError(f'{name}: init_mean outside the parameter bounds')
        if np.any(self.init_std < 0):
            raise ValueError(f'{name}: init_std must be >= 0')
        self.num_joints = int(num_joints)
        self.extended = bool(extended)
        self.terminal = bool(terminal)
        if angle_features not in ANGLE_FEATURES:
            raise ValueError(f'{name}: angle_features must be one of {ANGLE_FEATURES}, got '
                             f'{angle_features!r}')
        self.angle_features = angle_features
        dim = self.state_dim
        self.state_scale = (np.ones(dim) if state_scale is None
                            else _as_vector(state_scale, dim, f'{name}: state_scale'))
        if np.any(self.state_scale <= 0):
            raise ValueError(f'{name}: state_scale must be > 0')
        self.description = description

    # -- sizes and the state space -------------------------------------------------------
    @property
    def num_params(self) -> int:
        """k_p, the dimension of the parameter space."""
        return len(self.param_names)

    @property
    def state_dim(self) -> int:
        """Dimension of the template's state: 2n, 3n when extended by u_t; one more n with
        sine-cosine angles."""
        blocks = 2 + self.extended + (self.angle_features == 'sincos')
        return blocks * self.num_joints

    def state(self, q: np.ndarray, dq: np.ndarray, u_last: np.ndarray) -> np.ndarray:
        """The template's state (b, state_dim): [wrap(q), dq] (+ u_last when extended), or
        [sin q, cos q, dq] (+ u_last) with sine-cosine angles."""
        if self.angle_features == 'sincos':
            q = np.asarray(q, dtype=float)
            parts = [np.sin(q), np.cos(q), np.asarray(dq, dtype=float)]
        else:
            parts = [wrap_angle(q), np.asarray(dq, dtype=float)]
        if self.extended:
            parts.append(np.asarray(u_last, dtype=float))
        return np.concatenate(parts, axis=1)

    def clip(self, theta: np.ndarray) -> np.ndarray:
        """Parameters clipped into the box Theta_p (non-finite values become the mean)."""
        theta = np.array(theta, dtype=float, copy=True).reshape(-1, self.num_params)
        bad = ~np.isfinite(theta)
        if bad.any():
            theta[bad] = np.broadcast_to(self.init_mean, theta.shape)[bad]
        return np.clip(theta, self.lower, self.upper)

    def sample_initial(self, rng: np.random.Generator, size: int,
                       greedy: np.ndarray | None = None) -> np.ndarray:
        """(size, k_p) draws from the initial Gaussian, clipped; greedy rows get the mean."""
        theta = self.init_mean + self.init_std * rng.standard_normal((size, self.num_params))
        if greedy is not None:
            theta[np.asarray(greedy, dtype=bool)] = self.init_mean
        return self.clip(theta)

    # -- the policy and the termination condition ----------------------------------------
    def torque(self, q, dq, t, theta, u_start) -> np.ndarray:
        """u_p(s, t; theta_p): (b, n) torque [N m] at template time t (see module doc)."""
        raise NotImplementedError

    def done(self, q, dq, t, theta) -> np.ndarray:
        """c_p(s, t; theta_p): (b,) bool, evaluated after a tick with t the elapsed time."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return (f'{type(self).__name__}({self.name!r}, params={list(self.param_names)}, '
                f'extended={self.extended}, terminal={self.terminal})')


class DurationTemplate(MotionTemplate):
    """A template that ends after a duration: a parameter column, or a fixed time."""

    duration_index: int | None = None   # column of theta holding the duration [s]
    fixed_duration: float | None = None  # [s] used when duration_index is None

    def duration(self, theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=float)
        if self.duration_index is not None:
            return theta[:, self.duration_index]
        return np.full(theta.shape[0], float(self.fixed_duration))

    def done(self, q, dq, t, theta) -> np.ndarray:
        return np.asarray(t, dtype=float) >= self.duration(theta) - TIME_EPS


def _channel_names(base: Sequence[str], num_joints: int) -> list[str]:
    """('a', 'o') -> ['a', 'o'] for one joint, ['a_1', 'o_1', 'a_2', 'o_2'] for two."""
    if num_joints == 1:
        return list(base)
    return [f'{b}_{j + 1}' for j in range(num_joints) for b in base]


class SigmoidRise(DurationTemplate):
    """Ascending part of a torque peak (paper Table 1, m1 and m3).

    u_j(t) = sign * a_j * (2 / (1 + exp(-6 o_j t / d)) - 1) = sign * a_j * tanh(3 o_j t / d)

    for each torque channel j, running for the duration d. The torque starts at 0 and rises
    towards sign * a_j; at the end it has reached sign * a_j * tanh(3 o_j), so o_j sets how
    early the plateau is reached (o_j = 1: 99.5 %). Parameters, in this order: for one joint
    (a, o, d); for two joints (a_1, o_1, a_2, o_2, d) (paper 5.1.2: 5 parameters).
    ``sign`` is +1 for a positive peak (m1) and -1 for a negative one (m3).
    """

    def __init__(self, name, num_joints, sign, lower, upper, init_mean, init_std, **kwargs):
        names = _channel_names(('a', 'o'), num_joints) + ['d']
        super().__init__(name, names, lower, upper, init_mean, init_std, num_joints, **kwargs)
        self.sign = float(np.sign(sign)) or 1.0
        self.duration_index = len(names) - 1

    def torque(self, q, dq, t, theta, u_start):
        theta = np.asarray(theta, dtype=float)
        n = self.num_joints
        a = theta[:, 0:2 * n:2]
        o = theta[:, 1:2 * n:2]
        d = theta[:, [self.duration_index]]
        return self.sign * a * np.tanh(3.0 * o * np.asarray(t, dtype=float)[:, None] / d)


class SigmoidFall(DurationTemplate):
    """Descending part of a torque peak (paper Table 1, m0 and m2/m4).

    u_j(t) = a_j * (1 - 2 / (1 + exp((o_j - t) / d))) = a_j * tanh((o_j - t) / (2 d))

    running for the duration d (the paper's d_i is "the duration of the motion template";
    it is also the sigmoid's time scale in Table 1, so the shape over the duration is a
    gentle, nearly linear fall when o_j is about d). The torque crosses zero at t = o_j:
    o_j = d ends the peak at zero torque, o_j < d overshoots to the opposite sign,
    o_j > d stops before zero.

    With ``amplitude_from_start`` (m2, m4) the template starts from the last torque u_t of
    the template before: a_j = u_t,j / tanh(o_j / (2 d)) so that u_j(0) = u_t,j (paper: "a2
    is already determined by u_t"); its parameters are (o, d) for one joint, (o_1, o_2, d)
    for two, and its state is extended by u_t. The sign of the peak then comes from u_t, so
    m2 and m4 share this form. Without it (m0, which starts the episode at rest) a_j is a
    parameter: (a, o, d) or (a_1, o_1, a_2, o_2, d), and u_j(0) = a_j tanh(o_j / (2 d)).

    ``one_sided`` (m0): the torque ends at its zero crossing instead of overshooting,
    u_j(t) = a_j tanh(max(o_j - t, 0) / (2 d)): the template is the descending half of one
    peak and never the start of the next one of opposite sign (that is a template of its own).
    """

    def __init__(self, name, num_joints, lower, upper, init_mean, init_std, *,
                 amplitude_from_start: bool, one_sided: bool = False, **kwargs):
        self.amplitude_from_start = bool(amplitude_from_start)
        self.one_sided = bool(one_sided)
        if self.amplitude_from_start:
            names = _channel_names(('o',), num_joints) + ['d']
            kwargs.setdefault('extended', True)
        else:
            names = _channel_names(('a', 'o'), num_joints) + ['d']
        super().__init__(name, names, lower, upper, init_mean, init_std, num_joints, **kwargs)
        self.duration_index = len(names) - 1

    def torque(self, q, dq, t, theta, u_start):
        theta = np.asarray(theta, dtype=float)
        n = self.num_joints
        d = theta[:, [self.duration_index]]
        t = np.asarray(t, dtype=float)[:, None]
        if self.amplitude_from_start:
            o = theta[:, 0:n]
            # a = u_t / tanh(o / 2d): u(0) = u_t. o > 0 is guaranteed by the bounds.
            ratio = np.tanh((o - t) / (2.0 * d)) / np.tanh(o / (2.0 * d))
            return np.asarray(u_start, dtype=float) * ratio
        a = theta[:, 0:2 * n:2]
        o = theta[:, 1:2 * n:2]
        left = np.maximum(o - t, 0.0) if self.one_sided else o - t
        return a * np.tanh(left / (2.0 * d))


class LinearController(DurationTemplate):
    """A linear state-feedback controller (paper: m5 of the swing-up, m0/m1 of balance2).

    u = -K1 (wrap(q) - q_ref) - K2 dq

    with K1, K2 (n x n) gain matrices [N m / rad], [N m s / rad]. Parameters, in order:
    for one joint (k1, k2) (Table 1: u = -k1 theta - k2 theta'); for n joints the entries
    of K1 row-major (k1_11, k1_12, ...) then of K2 (k2_11, ...), 2 n^2 of them (8 for two
    joints). With ``setpoint=True`` the n set-points q_ref_j [rad] and a duration d [s]
    follow (11 parameters for two joints, paper 5.2 m1); otherwise q_ref = 0 and the
    template runs for ``fixed_duration`` seconds.
    """

    def __init__(self, name, num_joints, lower, upper, init_mean, init_std, *,
                 setpoint: bool = False, fixed_duration: float | None = None, **kwargs):
        n = int(num_joints)
        if n == 1:
            names = ['k1', 'k2']
        else:
            names = ([f'k1_{i + 1}{j + 1}' for i in range(n) for j in range(n)]
                     + [f'k2_{i + 1}{j + 1}' for i in range(n) for j in range(n)])
        self.setpoint = bool(setpoint)
        if self.setpoint:
            names += ['q_ref'] if n == 1 else [f'q_ref_{j + 1}' for j in range(n)]
            names += ['d']
        elif fixed_duration is None or fixed_duration <= 0:
            raise ValueError(f'{name}: a linear controller without set-point needs '
                             f'fixed_duration > 0')
        super().__init__(name, names, lower, upper, init_mean, init_std, n, **kwargs)
        if self.setpoint:
            self.duration_index = len(names) - 1
        else:
            self.fixed_duration = float(fixed_duration)

    def gains(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """K1, K2 as (b, n, n) arrays."""
        theta = np.asarray(theta, dtype=float)
        n = self.num_joints
        k1 = theta[:, :n * n].reshape(-1, n, n)
        k2 = theta[:, n * n:2 * n * n].reshape(-1, n, n)
        return k1, k2

    def torque(self, q, dq, t, theta, u_start):
        theta = np.asarray(theta, dtype=float)
        n = self.num_joints
        k1, k2 = self.gains(theta)
        error = wrap_angle(q)
        if self.setpoint:
            error = wrap_angle(error - theta[:, 2 * n * n:2 * n * n + n])
        return -(np.einsum('bij,bj->bi', k1, error)
                 + np.einsum('bij,bj->bi', k2, np.asarray(dq, dtype=float)))


class ConstantTorque(DurationTemplate):
    """Hold a constant torque for a fixed time: the one template of flat RL (paper 5.1.1:
    flat LAWER with a time step of 50 ms). Parameters (u,) or (u_1, ..., u_n) [N m]."""

    def __init__(self, name, num_joints, lower, upper, init_mean, init_std, *,
                 fixed_duration: float, **kwargs):
        names = ['u'] if num_joints == 1 else [f'u_{j + 1}' for j in range(num_joints)]
        super().__init__(name, names, lower, upper, init_mean, init_std, num_joints, **kwargs)
        if fixed_duration <= 0:
            raise ValueError(f'{name}: fixed_duration must be > 0')
        self.fixed_duration = float(fixed_duration)

    def torque(self, q, dq, t, theta, u_start):
        return np.array(theta, dtype=float)[:, :self.num_joints]
