"""The equations of motion of `mt_sim.dynamics` in casadi symbols, and its discrete map.

The closed form is the simulator's own (`mt_sim.dynamics.coefficients`, `mass_matrix_rows`,
`bias_terms`, evaluated on symbols), so the optimiser cannot drift from the model it is
checked against; the RK4 map repeats `mt_sim.dynamics.step`'s.
"""
from __future__ import annotations

import casadi as ca

from mt_sim import dynamics
from mt_sim.robots import RobotModel


def casadi_mass_matrix(model: RobotModel, q):
    """(n, n) joint-space inertia M(q) [kg m^2], symbolic in the joint angles q (n,)."""
    rows = dynamics.mass_matrix_rows(dynamics.coefficients(model), q, xp=ca)
    M = ca.vertcat(*(ca.horzcat(*row) for row in rows))
    return ca.SX(M) if isinstance(q, ca.SX) else M  # 1-link: a constant, SX with SX angles


def casadi_bias_forces(model: RobotModel, q, dq):
    """(n,) Coriolis/centrifugal plus gravity terms [N m], ``M ddq + bias = tau``
    (`mt_sim.dynamics.bias_terms`)."""
    return ca.vertcat(*dynamics.bias_terms(dynamics.coefficients(model), q, dq, xp=ca))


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
