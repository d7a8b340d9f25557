"""The equations of motion of `mt_sim.dynamics` in casadi symbols, and its discrete map.
"""
from __future__ import annotations

import dataclasses

import casadi as ca

from mt_sim import dynamics
from mt_sim.robots import RobotModel


@dataclasses.dataclass(frozen=True)
class Coefficients:
    """Lumped constants of the closed-form equations, from the link geometry [SI units].

    2-link (q2 relative to link 1, uniform or not): ``M11 = a + 2 h cos q2``,
    ``M12 = b + h cos q2``, ``M22 = b``, potential ``V = g1 cos q1 + g2 cos(q1 + q2)``;
    1-link: ``M = b``, ``V = g1 cos q1``. With link masses m_i, lengths l_i, COM distances
    c_i and inertias I_i about the COM: b = m_2 c_2^2 + I_2, a = m_1 c_1^2 + I_1 + m_2 l_1^2
    + b, h = m_2 l_1 c_2, g1 = g (m_1 c_1 + m_2 l_1), g2 = g m_2 c_2 (1-link: b = m_1 c_1^2
    + I_1, g1 = g m_1 c_1).
    """

    n: int
    a: float  #: [kg m^2]
    b: float  #: [kg m^2]
    h: float  #: [kg m^2]
    g1: float  #: [N m]
    g2: float  #: [N m]

    @classmethod
    def of(cls, model: RobotModel) -> 'Coefficients':
        m, l, c, inertia, g = (model.link_mass, model.link_length, model.link_com,
                               model.link_inertia, model.gravity)
        if model.num_joints == 1:
            return cls(1, 0.0, m[0] * c[0] ** 2 + inertia[0], 0.0, g * m[0] * c[0], 0.0)
        b = m[1] * c[1] ** 2 + inertia[1]
        return cls(2, m[0] * c[0] ** 2 + inertia[0] + m[1] * l[0] ** 2 + b, b, m[1] * l[0] * c[1],
                   g * (m[0] * c[0] + m[1] * l[0]), g * m[1] * c[1])


def casadi_mass_matrix(model: RobotModel, q):
    """(n, n) joint-space inertia M(q) [kg m^2], symbolic in the joint angles q (n,)."""
    k = Coefficients.of(model)
    if k.n == 1:
        return ca.SX(k.b) if isinstance(q, ca.SX) else ca.DM(k.b)
    hc = k.h * ca.cos(q[1])
    return ca.vertcat(ca.horzcat(k.a + 2.0 * hc, k.b + hc), ca.horzcat(k.b + hc, k.b))


def casadi_bias_forces(model: RobotModel, q, dq):
    """(n,) Coriolis/centrifugal plus gravity terms [N m], ``M ddq + bias = tau``.

    The Lagrangian of the `Coefficients` form: 1-link ``-g1 sin q1``; 2-link
    ``-h sin q2 dq2 (2 dq1 + dq2) - g1 sin q1 - g2 sin(q1 + q2)`` and
    ``h sin q2 dq1^2 - g2 sin(q1 + q2)`` (gravity pulls away from upright).
    """
    k = Coefficients.of(model)
    if k.n == 1:
        return -k.g1 * ca.sin(q[0])
    hs = k.h * ca.sin(q[1])
    g2s12 = k.g2 * ca.sin(q[0] + q[1])
    return ca.vertcat(-hs * dq[1] * (2.0 * dq[0] + dq[1]) - k.g1 * ca.sin(q[0]) - g2s12,
                      hs * dq[0] ** 2 - g2s12)


def _solve_small(M: ca.SX, r: ca.SX) -> ca.SX:
    """M^-1 r for the 1x1 or 2x2 mass matrix, in closed form."""
    if M.shape[0] == 1:
        return r / M[0, 0]
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return ca.vertcat(M[1, 1] * r[0] - M[0, 1] * r[1], M[0, 0] * r[1] - M[1, 0] * r[0]) / det


def casadi_state_derivative(model: RobotModel) -> ca.Function:
    """f(x, u) = [dq, M^-1 (u - bias)] as a casadi Function of x (2n,), u (n,)."""
    n = model.num_joints
    x = ca.SX.sym('x', 2 * n)
    u = ca.SX.sym('u', n)
    q, dq = x[:n], x[n:]
    ddq = _solve_small(casadi_mass_matrix(model, q), u - casadi_bias_forces(model, q, dq))
    return ca.Function('f', [x, u], [ca.vertcat(dq, ddq)], ['x', 'u'], ['xdot'])


def casadi_step(model: RobotModel, dt: float = dynamics.CONTROL_PERIOD,
                substeps: int = dynamics.DEFAULT_SUBSTEPS) -> ca.Function:
    """The discrete map of `mt_sim.dynamics.step`: u held over dt, ``substeps`` RK4 steps.

    F(x (2n,), u (n,)) -> x after one control tick; the torque is not clipped (the
    optimiser's bounds keep it within the limits).
    """
    f = casadi_state_derivative(model)
    n = model.num_joints
    x = ca.SX.sym('x', 2 * n)
    u = ca.SX.sym('u', n)
    h = dt / substeps
    y = x
    for _ in range(substeps):  # mt_sim.integrators.rk4
        k1 = f(y, u)
        k2 = f(y + 0.5 * h * k1, u)
        k3 = f(y + 0.5 * h * k2, u)
        k4 = f(y + h * k3, u)
        y = y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    return ca.Function('F', [x, u], [y], ['x', 'u'], ['x_next'])
