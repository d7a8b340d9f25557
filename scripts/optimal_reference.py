"""Optimal swing-up reference: trajectory optimisation on the project's exact dynamics and reward.

    python scripts/optimal_reference.py swingup1                       # the default task
    python scripts/optimal_reference.py swingup1 --set c2=0.075        # a paper variant
    python scripts/optimal_reference.py swingup2 --set torque_limit=[6.0,3.0]
    python scripts/optimal_reference.py swingup2 --warm-start runs/swingup2-...  # refine a run
    python scripts/optimal_reference.py swingup2 --single-push   # no shoulder torque reversal

What it computes: the best discounted return of an open-loop torque sequence from the task's
start state (hanging at rest, q = (pi[, 0]), dq = 0), i.e. the value the learner's motion
templates are measured against. The optimisation (direct multiple shooting, casadi + IPOPT)
uses *the same discrete map as the simulator*:

- the equations of motion ``M(q) ddq + bias(q, dq) = u`` of `mt_sim.dynamics`, written
  symbolically here in closed form from the link geometry of the task's
  `mt_sim.robots.RobotModel` (`Coefficients`; the tests check them against
  `mt_sim.dynamics.mass_matrix` / `bias_forces` and the discrete map against
  `mt_sim.dynamics.step`);
- the torque held over each control tick (zero-order hold, ``control_period``, 10 ms) and
  the same classical RK4 with ``DEFAULT_SUBSTEPS`` (4) substeps per tick as
  `mt_sim.dynamics.step`;
- the reward of `mt_executor.rollout` / `mt_executor.smdp`: tick k (state x_k at the tick
  start, torque u_k applied during it) has the rate r_k = -c1 |wrap(q_k)|^2 - c2 |u_k|^2,
  weighted by exp(-beta k dt) (1 - exp(-beta dt)) / beta; the return is the sum over ticks;
- torques bounded by the task's ``torque_limit``; the robot built from the task's robot
  parameters as the simulator builds it (`mt_sim.robots.robot_from_parameters`, e.g.
  ``--set link_mass=[1.5]``).

Horizon: ``--horizon T`` seconds (default 8 s) with the final state constrained upright at
rest (q_j = 0 mod 2 pi, dq = 0). From there zero torque keeps the exact equilibrium, so the
remaining infinite-horizon reward is exactly 0 and the optimum over this horizon is the
infinite-horizon optimum up to how much better a trajectory could do by arriving later than
T (exponentially little once T is well past the swing-up; check by a longer ``--horizon``).

The angle cost wrap(q)^2 is non-smooth where a joint passes the bottom (q = pi mod 2 pi).
Each start is first solved with a smoothed cost (a soft minimum of the distances to the two
uprights around q, widths ``SMOOTHING``), then with the exact cost of fixed branches,
c1 |q_k - 2 pi m_k|^2 (an upper bound of the true cost, equal to it when m_k is the
nearest multiple), re-reading the branches from the solution until they no longer change
(a majorise-minimise loop: the true cost never increases). If the optimum passes through
another upright at rest before the target, it is solved again for that upright. Which way
the pendulum turns (and how often it pumps) is left to multi-start: the best episodes of
the task's own motion templates with their initial parameter distributions, energy-pumping
controllers of either direction and gain, linear interpolations to either upright, and
seeded random torque sequences; the best local optimum is kept. It is a local method:
different seeds can find different optima (for swingup2 at (8, 4) N m seed 0 found a
pumping -12.50, seed 1 a single push -10.70). ``--warm-start`` also takes an
``optimal_torques.csv``, so an optimum can be carried to a neighbouring setting
(continuation in the torque limit, c2, ...).

The reported number is never the optimiser's objective: the optimal torques are run through
`mt_sim.dynamics.step` (numpy) from the start state, and the project's reward
(`mt_executor.smdp.reward_rate`, `discounted_integral`) is summed over the simulated ticks.
Because the upright is unstable, a 1e-10 defect would grow by e^(lambda t) over seconds of
open-loop simulation, so the simulation applies the optimal torques plus a time-varying LQR
correction towards the optimised states (corrections below 1e-10 N m, reported as
``max_feedback_correction``) and, after the horizon, a ``--tail`` of seconds of upright LQR
hold (its reward, about 0, is included and reported). The CSV holds exactly the simulated
states and the applied torques whose reward is the reported return.

Output (``--out DIR``, default ``runs/optimal-<task>-<time>/``): ``optimal_torques.csv``
(``t,q1[,q2],dq1[,dq2],u1[,u2]`` per tick), ``optimal.png`` (torques and angles vs time),
``optimal.json`` (return, settings, every start's result, swing-up time, the number of sign
reversals of the shoulder torque before balancing). From Python (no rclpy needed)::

    from optimal_reference import optimal_return          # scripts/ on sys.path
    result = optimal_return('swingup1', {'c2': 0.075}, horizon=8.0)
    result.return_, result.torques, result.states
"""
from __future__ import annotations

if __name__ == '__main__':  # as a command: set up the environment first (scripts/_env.py)
    import _env

    _env.ensure()

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import pathlib  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from typing import Optional, Sequence  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402

from mt_executor import smdp  # noqa: E402
from mt_executor.evaluation import BALANCED_ANGLE, BALANCED_SPEED  # noqa: E402
from mt_executor.tasks import make_task  # noqa: E402
from mt_executor.templates import wrap_angle  # noqa: E402
from mt_sim import dynamics  # noqa: E402
from mt_sim.robots import ROBOT_PARAMETERS, RobotModel, robot_from_parameters  # noqa: E402
from mt_run.run_folder import push_segments  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
TWO_PI = 2.0 * math.pi
DEFAULT_HORIZON = 8.0  #: [s] optimised horizon, ends upright at rest
DEFAULT_TAIL = 2.0  #: [s] upright LQR hold simulated after the horizon (reward ~0)
DEFAULT_STARTS = 8  #: [-] initial guesses of the multi-start
REVERSAL_FRACTION = 0.1  #: [-] u1 counts for sign reversals when |u1| > this x its limit
MAX_BRANCH_ROUNDS = 10  #: [-] re-solves with updated angle branches (module docstring)
MAX_ITERATIONS = 1000  #: [-] IPOPT iterations per solve
TEMPLATE_EPISODES = 200  #: [-] template episodes sampled for the template guesses
MAX_RETARGETS = 2  #: [-] re-solves for an upright reached before the target
SMOOTHING = (0.5, 0.05)  #: [rad^2] widths of the smoothed angle cost before the exact one


# --------------------------------------------------------------------------- the problem

@dataclasses.dataclass(frozen=True)
class Problem:
    """One optimal-control problem: a task's robot, reward, limits, start state and horizon.

    ``x0``: (2n,) start state ``[q1..qn, dq1..dqn]`` [rad, rad/s]; ``ticks``: N control
    ticks of ``dt`` [s] in the optimised horizon.
    """

    task: str
    overrides: dict
    model: RobotModel
    dt: float  #: [s] control period
    substeps: int  #: [-] RK4 steps per tick (as mt_sim.dynamics.step)
    c1: float  #: [1/(rad^2 s)]
    c2: float  #: [1/(N^2 m^2 s)]
    beta: float  #: [1/s]
    torque_limit: np.ndarray  #: [N m] (n,)
    x0: np.ndarray  #: (2n,) start state
    ticks: int  #: [-] N

    @property
    def n(self) -> int:
        return self.model.num_joints

    @property
    def tick_weights(self) -> np.ndarray:
        """(N,) exp(-beta k dt) (1 - exp(-beta dt)) / beta: the reward weight of tick k [s]."""
        return tick_weights(self.ticks, self.dt, self.beta)


def task_overrides(overrides: dict) -> dict:
    """The task parameters among ``overrides`` (the rest are the simulator's robot's)."""
    return {k: v for k, v in overrides.items()
            if k not in ROBOT_PARAMETERS or k == 'torque_limit'}


def tick_weights(ticks: int, dt: float, beta: float) -> np.ndarray:
    """(K,) reward weights of ticks 0..K-1, as `mt_executor.smdp.discounted_integral`."""
    return np.exp(-beta * np.arange(ticks) * dt) * smdp.tick_weight(dt, beta)


def make_problem(task_name: str, overrides: Optional[dict] = None, *,
                 horizon: float = DEFAULT_HORIZON, robot_overrides: Optional[dict] = None,
                 x0: Optional[Sequence[float]] = None,
                 substeps: int = dynamics.DEFAULT_SUBSTEPS) -> Problem:
    """The problem of task ``task_name`` with ``overrides`` of its task and robot parameters
    (validated by `make_task` and `robot_from_parameters`, e.g. ``{'c2': 0.075,
    'link_mass': [1.5]}``), the robot as the simulator builds it, plus ``robot_overrides``
    of any `RobotModel` field for tests (e.g. ``{'gravity': 0.0}``), and the task's start
    state unless ``x0`` is given."""
    overrides = dict(overrides or {})
    task = make_task(task_name, **task_overrides(overrides))
    if task.flat or not task.name.startswith('swingup'):
        raise ValueError(f'the optimal reference covers the swing-up tasks, not {task_name!r}')
    model = robot_from_parameters(task.robot, {**overrides, 'torque_limit': task.torque_limit})
    if robot_overrides:
        model = dataclasses.replace(model, **robot_overrides)
    if x0 is None:
        start = task.conditions['start']
        x0 = np.r_[start.position, start.velocity]
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.shape != (model.state_dim,):
        raise ValueError(f'x0 must have {model.state_dim} entries [q, dq], got {x0.shape}')
    ticks = int(round(horizon / task.control_period))
    if ticks < 2:
        raise ValueError(f'horizon must be at least 2 control periods, got {horizon} s')
    return Problem(task=task.name, overrides=overrides, model=model, dt=task.control_period,
                   substeps=int(substeps), c1=task.c1, c2=task.c2, beta=task.beta,
                   torque_limit=np.asarray(task.torque_limit, dtype=float), x0=x0, ticks=ticks)


# ------------------------------------------------------------- symbolic equations of motion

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


# --------------------------------------------------------------------- the exact evaluator

def project_return(problem: Problem, q: np.ndarray, u: np.ndarray) -> float:
    """The project's discounted return of ticks with start angles q (K, n), torques u (K, n).

    `mt_executor.smdp`: rate -c1 |wrap(q_k)|^2 - c2 |u_k|^2 of the applied torque, weighted
    by exp(-beta k dt) (1 - exp(-beta dt)) / beta, summed (what `BatchRollout` accumulates).
    """
    rates = smdp.reward_rate(np.asarray(q, dtype=float), np.asarray(u, dtype=float),
                             problem.c1, problem.c2)
    return smdp.discounted_integral(rates, problem.dt, problem.beta)


def simulate(problem: Problem, torques: np.ndarray, x0: Optional[np.ndarray] = None,
             feedback=None) -> tuple[np.ndarray, np.ndarray]:
    """Run ``torques`` (K, n) through `mt_sim.dynamics.step` from ``x0`` (default the start).

    ``feedback(k, x) -> du`` (optional) is added to tick k's torque before the simulator
    clips it. Returns (states (K + 1, 2n), applied torques (K, n)).
    """
    model = problem.model
    x = np.asarray(problem.x0 if x0 is None else x0, dtype=float).reshape(1, -1)
    torques = np.asarray(torques, dtype=float).reshape(-1, problem.n)
    states = np.empty((torques.shape[0] + 1, model.state_dim))
    applied = np.empty_like(torques)
    states[0] = x[0]
    for k, u in enumerate(torques):
        if feedback is not None:
            u = u + feedback(k, x[0])
        x, a = dynamics.step(model, x, u.reshape(1, -1), problem.dt, problem.substeps)
        states[k + 1] = x[0]
        applied[k] = a[0]
    return states, applied


def _lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray):
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A), P


# Weights of the stabilising corrections (not of the reward): per angle, speed, torque.
_FB_Q_ANGLE, _FB_Q_SPEED, _FB_R = 10.0, 1.0, 0.01


def _jit_directory() -> pathlib.Path:
    """Where the JIT writes its C sources and libraries: a folder in the system's temporary
    directory, not the working directory. casadi removes its files when it unloads them;
    a killed run leaves them there, not in the repository."""
    path = pathlib.Path(tempfile.gettempdir()) / 'mt-optref-jit'
    path.mkdir(exist_ok=True)
    return path


class Transcription:
    """Direct multiple shooting of one `Problem` with IPOPT (built once, solved per start).

    Decision variables: states X (N + 1, 2n) and torques U (N, n); constraints
    X_{k+1} = F(X_k, U_k) (`casadi_step`), X_0 = x0 and X_N = the chosen upright target
    (bounds), |U_kj| <= torque_limit_j. Objective: minus the return, with the angle term of
    every tick and joint either

    - exact for a fixed branch: c1 (q - o)^2 with o = 2 pi m the parameter ``offsets``
      (N, n) (`branch_offsets`), or
    - smoothed (``tau`` > 0 [rad^2]): c1 softmin_tau((q - a)^2, (q - a - 2 pi)^2) with
      a = 2 pi floor(q / 2 pi) of the guess (``offsets`` then holds a), i.e. the distance
      to the nearer of the two uprights around q with the kink at the bottom rounded off
      over |q - a - pi| < tau / (4 pi); exact elsewhere to exp(-|...| / tau).
    """

    def __init__(self, problem: Problem, *, jit: Optional[bool] = None,
                 shoulder_sign: int = 0, ipopt_options: Optional[dict] = None):
        self.problem = p = problem
        n, N = p.n, p.ticks
        self.nx, self.nu = 2 * n, n
        self.F = casadi_step(p.model, p.dt, p.substeps)
        #: compile the per-tick map and its derivatives to C (Hessians about 10x, whole
        #: 2-link solves about 4x faster; ~1-6 s to compile); default: when a C compiler is
        #: on PATH (the workspace build needs one anyway)
        compiler = shutil.which('gcc') or shutil.which('cc')
        self.jit = (compiler is not None) if jit is None else bool(jit)
        if self.jit:
            if compiler is None:
                raise RuntimeError('jit=True needs a C compiler (gcc or cc) on PATH')
            scratch = _jit_directory()
            compiled = {'jit': True, 'compiler': 'shell',
                        'jit_options': {'compiler': compiler, 'linker': compiler,
                                        'flags': ['-O2'], 'directory': f'{scratch}{os.sep}'}}
            x, u = ca.SX.sym('x', self.nx), ca.SX.sym('u', self.nu)
            F_nlp = ca.Function('F', [x, u], [self.F(x, u)], {**compiled, 'der_options': compiled})
        else:
            F_nlp = self.F
        w = ca.MX.sym('w', self.nx * (N + 1) + self.nu * N)
        X = ca.reshape(w[:self.nx * (N + 1)], self.nx, N + 1)
        U = ca.reshape(w[self.nx * (N + 1):], self.nu, N)
        offsets = ca.MX.sym('offsets', n, N)
        tau = ca.MX.sym('tau')  # 0: exact branch cost
        exact = ca.MX.sym('exact')  # 1 with tau = 0, else 0
        weights = ca.DM(p.tick_weights).T  # (1, N)
        d1 = (X[:n, :N] - offsets) ** 2
        d2 = (X[:n, :N] - offsets - TWO_PI) ** 2
        z = (d1 - d2) / (tau + exact)  # softmin(d1, d2) = d1 - tau softplus((d1 - d2) / tau)
        softmin = d1 - tau * (ca.fmax(z, 0.0) + ca.log(1.0 + ca.exp(-ca.fabs(z))))
        angle_cost = exact * d1 + (1.0 - exact) * softmin
        cost = ca.sum2(weights * (p.c1 * ca.sum1(angle_cost) + p.c2 * ca.sum1(U ** 2)))
        defects = F_nlp.map(N)(X[:, :N], U) - X[:, 1:]
        options = {'expand': False, 'print_time': False,
                   'ipopt': {'print_level': 0, 'sb': 'yes', 'max_iter': MAX_ITERATIONS,
                             'tol': 1e-10, 'constr_viol_tol': 1e-11,
                             'acceptable_tol': 1e-8, 'acceptable_constr_viol_tol': 1e-9,
                             'acceptable_iter': 10, **(ipopt_options or {})}}
        self.solver = ca.nlpsol('swingup', 'ipopt', {
            'x': w, 'p': ca.vertcat(ca.vec(offsets), tau, exact), 'f': cost,
            'g': ca.vec(defects)}, options)
        self.ng = self.nx * N
        lower, upper = -p.torque_limit.copy(), p.torque_limit.copy()
        #: +1 / -1: u1 may not go below / above -/+ REVERSAL_FRACTION of its limit (a single
        #: push of one sign, no reversal counted by `shoulder_pushes`); 0: free
        self.shoulder_sign = int(np.sign(shoulder_sign))
        if self.shoulder_sign > 0:
            lower[0] = -REVERSAL_FRACTION * p.torque_limit[0]
        elif self.shoulder_sign < 0:
            upper[0] = REVERSAL_FRACTION * p.torque_limit[0]
        self.torque_bounds = (lower, upper)
        self._lbu = np.tile(lower, N)
        self._ubu = np.tile(upper, N)
        x, u = ca.MX.sym('x', self.nx), ca.MX.sym('u', self.nu)
        x_next = self.F(x, u)
        self.jacobians = ca.Function('AB', [x, u], [ca.jacobian(x_next, x),
                                                    ca.jacobian(x_next, u)])

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States (N + 1, 2n) and torques (N, n) -> the decision vector."""
        return np.r_[np.asarray(X, dtype=float).reshape(-1),
                     np.asarray(U, dtype=float).reshape(-1)]

    def unpack(self, w) -> tuple[np.ndarray, np.ndarray]:
        w = np.asarray(w, dtype=float).reshape(-1)
        N = self.problem.ticks
        X = w[:self.nx * (N + 1)].reshape(N + 1, self.nx)
        U = w[self.nx * (N + 1):].reshape(N, self.nu)
        return X, U

    def solve(self, X: np.ndarray, U: np.ndarray, target: np.ndarray,
              offsets: np.ndarray, tau: float = 0.0) -> dict:
        """One IPOPT solve from the guess (X, U) to ``target``; ``offsets`` (N, n) and
        ``tau`` select the angle cost (class docstring)."""
        p = self.problem
        N = p.ticks
        lbx = np.full((N + 1, self.nx), -np.inf)
        ubx = np.full((N + 1, self.nx), np.inf)
        lbx[0] = ubx[0] = p.x0
        lbx[N] = ubx[N] = target
        X = np.array(X, dtype=float)
        X[0], X[N] = p.x0, target
        U = np.clip(U, *self.torque_bounds)
        params = np.r_[np.asarray(offsets, dtype=float).reshape(-1), tau, 0.0 if tau > 0 else 1.0]
        sol = self.solver(x0=self.pack(X, U), p=params,
                          lbx=np.r_[lbx.reshape(-1), self._lbu],
                          ubx=np.r_[ubx.reshape(-1), self._ubu],
                          lbg=0.0, ubg=0.0)
        stats = self.solver.stats()
        Xs, Us = self.unpack(sol['x'])
        return {'X': Xs, 'U': Us, 'objective': float(sol['f']), 'status': stats['return_status'],
                'success': bool(stats['success']), 'iterations': int(stats['iter_count']),
                'max_defect': float(np.max(np.abs(np.asarray(sol['g'])))) if self.ng else 0.0}

    def linearise(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A_k = dF/dx, B_k = dF/du along (X_k, U_k): arrays (K, 2n, 2n), (K, 2n, n)."""
        K = U.shape[0]
        A, B = self.jacobians.map(K)(np.asarray(X[:K]).T, np.asarray(U).T)
        A = np.asarray(A).reshape(self.nx, K, self.nx).transpose(1, 0, 2)
        B = np.asarray(B).reshape(self.nx, K, self.nu).transpose(1, 0, 2)
        return A, B


def branch_offsets(q: np.ndarray) -> np.ndarray:
    """2 pi m with wrap(q) = q - 2 pi m (`mt_executor.templates.wrap_angle`), same shape as q."""
    return TWO_PI * np.floor((np.asarray(q, dtype=float) + math.pi) / TWO_PI)


def bracket_offsets(q: np.ndarray) -> np.ndarray:
    """2 pi floor(q / 2 pi): the upright below q (the smoothed cost's lower branch)."""
    return TWO_PI * np.floor(np.asarray(q, dtype=float) / TWO_PI)


# ------------------------------------------------------------------------ initial guesses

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


def _upright_gain(tr: Transcription, target: np.ndarray) -> np.ndarray:
    """Discrete LQR gain of the upright map linearised at ``target`` (for catching/holding)."""
    n = tr.problem.n
    A, B = tr.linearise(target[None, :], np.zeros((1, n)))
    Q = np.diag(np.r_[np.full(n, _FB_Q_ANGLE), np.full(n, _FB_Q_SPEED)])
    return _lqr_gain(A[0], B[0], Q, _FB_R * np.eye(n))[0]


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
                gains[spec[1]] = _upright_gain(tr, upright_target(problem, direction=spec[1]))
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


def read_rollout_csv(path) -> dict[str, np.ndarray]:
    """A greedy_rollout.csv (`mt_executor.rollout.write_rollout_csv`): t (K,), template (K,),
    q, dq, u (K, n) per control tick (state at the tick start, torque of the tick)."""
    path = pathlib.Path(path)
    if path.is_dir():
        path = path / 'greedy_rollout.csv'
    data = np.genfromtxt(path, delimiter=',', names=True)
    if data.size == 0:
        raise ValueError(f'{path}: no rows')
    data = np.atleast_1d(data)
    names = data.dtype.names
    n = sum(1 for c in names if c.startswith('u') and c[1:].isdigit())
    if n == 0 or not all(f'{c}{j + 1}' in names for c in ('q', 'dq', 'u') for j in range(n)):
        raise ValueError(f'{path}: expected columns t,template,q1[,q2],dq1[,dq2],u1[,u2], '
                         f'got {",".join(names)}')
    col = lambda c: np.column_stack([data[f'{c}{j + 1}'] for j in range(n)])  # noqa: E731
    return {'t': np.asarray(data['t'], dtype=float),
            'template': np.asarray(data['template'] if 'template' in names
                                   else np.zeros(data.size), dtype=int),
            'q': col('q'), 'dq': col('dq'), 'u': col('u')}


def warm_start_guess(problem: Problem, rollout: dict) -> Guess:
    """The rollout's states and torques over the horizon (padded with its last state and zero
    torque), to the upright nearest to where it is at the end of the horizon."""
    N, n = problem.ticks, problem.n
    if rollout['q'].shape[1] != n:
        raise ValueError(f'the rollout has {rollout["q"].shape[1]} joints, {problem.task} {n}')
    states = np.hstack([rollout['q'], rollout['dq']])
    K = states.shape[0]
    X = np.vstack([states[:N + 1], np.repeat(states[-1:], max(0, N + 1 - K), axis=0)])
    U = np.vstack([rollout['u'][:N], np.zeros((max(0, N - K), n))])
    return Guess('warm-start', X, U, upright_target(problem, X[N, :n]))


# ------------------------------------------------------------------------------ the driver

@dataclasses.dataclass
class Result:
    """The optimum, evaluated exactly (see the module docstring).

    ``states`` (K + 1, 2n) and ``torques`` (K, n): the simulated ticks (the horizon's N,
    then the tail's) with the torques as applied; ``t`` (K,) the tick start times [s].
    ``return_`` is the project's reward of these ticks; ``horizon_return`` and
    ``tail_return`` its two parts; ``objective_return`` minus the optimiser's objective.
    """

    problem: Problem
    return_: float
    horizon_return: float
    tail_return: float
    objective_return: float
    t: np.ndarray
    states: np.ndarray
    torques: np.ndarray
    label: str  #: the start that won
    target: np.ndarray
    swingup_time: Optional[float]  #: [s] from then on balanced (|wrap q| < 0.1, |dq| < 0.5)
    reversals: int  #: sign changes of u1 before swingup_time (|u1| > 10 % of its limit)
    segments: list  #: the signed pushes of u1 counted there
    horizontal_time: Optional[float]  #: [s] link 1 first above the horizontal (|wrap q1| < pi/2)
    reversals_below_horizontal: int  #: the sign changes of u1 that happen before that
    max_feedback_correction: float  #: [N m] largest stabilising correction in the horizon
    starts: list  #: one dict per start: label, status, iterations, rounds, return, wall_s
    wall_s: float
    shoulder_sign: int = 0  #: +-1: optimised as a single push (`optimal_return`)

    def summary(self) -> dict:
        """A JSON-ready dict of everything but the arrays."""
        p = self.problem
        return {
            'task': p.task, 'overrides': p.overrides, 'robot': p.model.name,
            'return': self.return_, 'horizon_return': self.horizon_return,
            'tail_return': self.tail_return, 'objective_return': self.objective_return,
            'swingup_time_s': self.swingup_time, 'shoulder_torque_reversals': self.reversals,
            'reversal_threshold_Nm': REVERSAL_FRACTION * float(p.torque_limit[0]),
            'shoulder_pushes': self.segments,
            'link1_above_horizontal_s': self.horizontal_time,
            'shoulder_torque_reversals_below_horizontal': self.reversals_below_horizontal,
            'best_start': self.label,
            'target_state': self.target.tolist(),
            'max_feedback_correction_Nm': self.max_feedback_correction,
            'settings': {'horizon_s': p.ticks * p.dt, 'ticks': p.ticks,
                         'tail_s': round((len(self.t) - p.ticks) * p.dt, 10),
                         'control_period_s': p.dt, 'substeps': p.substeps,
                         'torque_limit_Nm': p.torque_limit.tolist(), 'c1': p.c1, 'c2': p.c2,
                         'beta': p.beta, 'x0': p.x0.tolist(),
                         'gravity': p.model.gravity,
                         # the body (mt_run/optima.py keys the stored optima by it)
                         'link_length_m': list(p.model.link_length),
                         'link_mass_kg': list(p.model.link_mass),
                         'link_com_m': list(p.model.link_com),
                         'link_inertia_kgm2': list(p.model.link_inertia),
                         'single_push_sign': self.shoulder_sign},
            'starts': self.starts, 'wall_s': self.wall_s,
        }


def balanced_from(problem: Problem, states: np.ndarray) -> Optional[int]:
    """First row index from which every state is balanced (None: the last one is not)."""
    n = problem.n
    ok = (np.all(np.abs(wrap_angle(states[:, :n])) < BALANCED_ANGLE, axis=1)
          & np.all(np.abs(states[:, n:]) < BALANCED_SPEED, axis=1))
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return int(bad[-1] + 1) if bad.size else 0


def shoulder_pushes(problem: Problem, torques: np.ndarray, until: Optional[int]):
    """(reversals, segments) of u1 over ticks < ``until``: ticks with |u1| above 10 % of the
    limit, grouped into runs of one sign (`_report.push_segments`); a reversal is a sign
    change between runs."""
    u1 = np.asarray(torques[:until if until is not None else len(torques), 0])
    segments = push_segments(u1, problem.dt, REVERSAL_FRACTION * float(problem.torque_limit[0]))
    return max(0, len(segments) - 1), segments


def stabilised_rollout(problem: Problem, tr: Transcription, X: np.ndarray, U: np.ndarray,
                       target: np.ndarray, tail_ticks: int):
    """Simulate U with `mt_sim.dynamics.step`, plus a time-varying LQR correction towards X
    (tiny: X already satisfies the same map up to the solver's tolerance), then hold the
    upright ``target`` with LQR for ``tail_ticks``. Returns (states, applied torques,
    largest correction in the horizon [N m])."""
    n, N = problem.n, problem.ticks
    A, B = tr.linearise(X, U)
    Q = np.diag(np.r_[np.full(n, _FB_Q_ANGLE), np.full(n, _FB_Q_SPEED)])
    R = _FB_R * np.eye(n)
    K_up, P = _lqr_gain(*(a[0] for a in tr.linearise(target[None, :], np.zeros((1, n)))), Q, R)
    gains = np.empty((N, n, 2 * n))
    for k in range(N - 1, -1, -1):
        BtP = B[k].T @ P
        gains[k] = np.linalg.solve(R + BtP @ B[k], BtP @ A[k])
        P = Q + A[k].T @ P @ (A[k] - B[k] @ gains[k])
        P = 0.5 * (P + P.T)
    largest = [0.0]

    def feedback(k, x):
        if k < N:
            du = -gains[k] @ (x - X[k])
            largest[0] = max(largest[0], float(np.max(np.abs(du))))
            return du
        return -K_up @ (x - target)

    torques = np.vstack([U, np.zeros((tail_ticks, n))])
    states, applied = simulate(problem, torques, feedback=feedback)
    return states, applied, largest[0]


def _solve_to_target(tr: Transcription, X: np.ndarray, U: np.ndarray, target: np.ndarray):
    """Smoothed angle cost for each ``SMOOTHING`` width (re-bracketing while some angle left
    the two uprights its cost was built on), then exact branch costs until the branches of
    the solution are those it was solved with. Returns (X, U, last solve, stats)."""
    n, N = tr.problem.n, tr.problem.ticks
    stats = {'iterations': 0, 'rounds': 0, 'converged': False}
    sol = None
    for tau in SMOOTHING:
        for _ in range(MAX_BRANCH_ROUNDS):
            brackets = bracket_offsets(X[:N, :n])
            sol = tr.solve(X, U, target, brackets, tau)
            stats['iterations'] += sol['iterations']
            if not sol['success']:
                return X, U, sol, stats
            X, U = sol['X'], sol['U']
            q = X[:N, :n]
            if np.all((q >= brackets - math.pi) & (q < brackets + 3.0 * math.pi)):
                break
    offsets = branch_offsets(X[:N, :n])
    for stats['rounds'] in range(1, MAX_BRANCH_ROUNDS + 1):
        sol = tr.solve(X, U, target, offsets)
        stats['iterations'] += sol['iterations']
        if not sol['success']:
            break
        X, U = sol['X'], sol['U']
        new = branch_offsets(X[:N, :n])
        if np.array_equal(new, offsets):
            stats['converged'] = True
            break
        offsets = new
    return X, U, sol, stats


def first_upright(problem: Problem, X: np.ndarray) -> Optional[int]:
    """First tick whose state is in the balanced box (|wrap q| < 0.1, |dq| < 0.5), or None."""
    n = problem.n
    ok = (np.all(np.abs(wrap_angle(X[:, :n])) < BALANCED_ANGLE, axis=1)
          & np.all(np.abs(X[:, n:]) < BALANCED_SPEED, axis=1))
    hits = np.flatnonzero(ok)
    return int(hits[0]) if hits.size else None


def optimise_start(tr: Transcription, guess: Guess):
    """Optimise from one guess (`_solve_to_target`). If the optimum reaches another upright
    (q_j = 2 pi m_j) before the target and would turn over to reach it, solve again for the
    upright it reached first (guess: the optimum up to there, then resting there), up to
    ``MAX_RETARGETS`` times, and keep the better.

    Returns (X, U, last solve, report dict: label, status, iterations, rounds, converged,
    target, retargets, max_defect).
    """
    p = tr.problem
    n, N = p.n, p.ticks
    X, U, sol, stats = _solve_to_target(tr, guess.X, guess.U, guess.target)
    target, retargets = guess.target, 0
    tried = {tuple(np.round(target[:n] / TWO_PI).astype(int))}
    while stats['converged'] and retargets < MAX_RETARGETS:
        k = first_upright(p, X)
        if k is None:
            break
        reached = upright_target(p, X[k, :n])
        key = tuple(np.round(reached[:n] / TWO_PI).astype(int))
        if key in tried:
            break
        tried.add(key)
        retargets += 1
        X2 = np.vstack([X[:k], np.repeat(reached[None, :], N + 1 - k, axis=0)])
        U2 = np.vstack([U[:k], np.zeros((N - k, n))])
        X2, U2, sol2, stats2 = _solve_to_target(tr, X2, U2, reached)
        stats2['iterations'] += stats['iterations']
        if stats2['converged'] and sol2['objective'] < sol['objective']:
            X, U, sol, stats, target = X2, U2, sol2, stats2, reached
        else:
            stats['iterations'] = stats2['iterations']
            break
    entry = {'label': guess.label, 'status': sol['status'], 'iterations': stats['iterations'],
             'rounds': stats['rounds'], 'converged': stats['converged'],
             'target': target[:n].tolist(), 'retargets': retargets,
             'max_defect': sol['max_defect']}
    return X, U, sol, target, entry


def optimal_return(task_name: str, overrides: Optional[dict] = None, *,
                   horizon: float = DEFAULT_HORIZON, starts: int = DEFAULT_STARTS,
                   seed: int = 0, warm_start=None, tail: float = DEFAULT_TAIL,
                   robot_overrides: Optional[dict] = None, x0=None,
                   guesses: Optional[Sequence[Guess]] = None, jit: Optional[bool] = None,
                   shoulder_sign: int = 0, log=None) -> Result:
    """The best discounted return of ``task_name`` (with task parameter ``overrides``) from
    its start state (or ``x0``) by multi-start trajectory optimisation (module docstring).

    ``starts`` default initial guesses (`default_guesses`, random ones seeded by ``seed``);
    ``warm_start``: a greedy_rollout.csv path, its folder, or `read_rollout_csv`'s dict,
    used as one more initial guess (first); ``guesses``: more, own `Guess` objects.
    ``jit``: compile the derivatives to C (`Transcription`; None: if a compiler exists).
    ``shoulder_sign`` +1 (or -1): the best *single push*, u1 >= -10 % of its limit (or
    <= +10 %) on every tick, so no shoulder reversal is possible (`Transcription`).
    ``log(str)`` receives a line per start. Raises RuntimeError if no start converges.
    """
    started = time.perf_counter()
    problem = make_problem(task_name, overrides, horizon=horizon,
                           robot_overrides=robot_overrides, x0=x0)
    tr = Transcription(problem, jit=jit, shoulder_sign=shoulder_sign)
    candidates: list[Guess] = []
    if warm_start is not None:
        rollout = warm_start if isinstance(warm_start, dict) else read_rollout_csv(warm_start)
        candidates.append(warm_start_guess(problem, rollout))
    candidates += list(guesses or [])
    candidates += default_guesses(problem, tr, starts, seed)
    if not candidates:
        raise ValueError('no initial guess: give starts > 0, warm_start or guesses')
    if tr.shoulder_sign:  # a single push: turn guesses that push the other way round
        candidates = [mirror_guess(problem, g) if first_push(problem, g.U) == -tr.shoulder_sign
                      else g for g in candidates]
    tail_ticks = int(round(tail / problem.dt))
    n, N = problem.n, problem.ticks
    best = None
    report = []
    for guess in candidates:
        t0 = time.perf_counter()
        X, U, sol, target, entry = optimise_start(tr, guess)
        if entry['converged']:
            states, applied, correction = stabilised_rollout(problem, tr, X, U, target,
                                                             tail_ticks)
            value = project_return(problem, states[:-1, :n], applied)
            entry.update(objective_return=-sol['objective'], **{'return': value})
            if best is None or value > best[0]:
                best = (value, guess, sol, states, applied, correction, target)
        else:
            entry['return'] = None
        entry['wall_s'] = round(time.perf_counter() - t0, 3)
        report.append(entry)
        if log is not None:
            shown = 'failed' if entry['return'] is None else f'{entry["return"]:.6f}'
            log(f'  start {guess.label:<22} {shown:>12}  {entry["status"]}, '
                f'{entry["iterations"]} it, {entry["rounds"]} exact round(s), '
                f'{entry["wall_s"]:.1f} s')
    if best is None:
        raise RuntimeError(f'no start converged: {[(r["label"], r["status"]) for r in report]}')
    value, guess, sol, states, applied, correction, target = best
    k_s = balanced_from(problem, states)
    reversals, segments = shoulder_pushes(problem, applied, k_s)
    above = np.flatnonzero(np.abs(wrap_angle(states[:, 0])) < 0.5 * math.pi)
    horizontal = None if above.size == 0 else round(float(above[0] * problem.dt), 10)
    below = sum(1 for a, b in zip(segments, segments[1:])
                if horizontal is None or b['start_s'] < horizontal)
    return Result(
        problem=problem, return_=value,
        horizon_return=project_return(problem, states[:N, :n], applied[:N]),
        tail_return=project_return(problem, states[N:-1, :n], applied[N:]) *
        math.exp(-problem.beta * N * problem.dt) if tail_ticks else 0.0,
        objective_return=-sol['objective'], t=np.arange(len(applied)) * problem.dt,
        states=states, torques=applied, label=guess.label, target=target,
        swingup_time=None if k_s is None else round(k_s * problem.dt, 10), reversals=reversals,
        segments=segments, horizontal_time=horizontal, reversals_below_horizontal=below,
        max_feedback_correction=correction, starts=report, shoulder_sign=tr.shoulder_sign,
        wall_s=round(time.perf_counter() - started, 3))


# ---------------------------------------------------------------------------------- output

def write_csv(path, result: Result) -> pathlib.Path:
    """``t,q1[,q2],dq1[,dq2],u1[,u2]``: per tick the state at its start and the torque."""
    path = pathlib.Path(path)
    n = result.problem.n
    header = ['t'] + [f'q{j + 1}' for j in range(n)] + [f'dq{j + 1}' for j in range(n)] + \
        [f'u{j + 1}' for j in range(n)]
    data = np.column_stack([result.t, result.states[:-1], result.torques])
    np.savetxt(path, data, delimiter=',', header=','.join(header), comments='',
               fmt=['%.4f'] + ['%.17g'] * (3 * n))
    return path


def describe_overrides(overrides: dict) -> str:
    return ', '.join(f'{k}={v}' for k, v in overrides.items()) or 'defaults'


def write_plot(path, result: Result) -> pathlib.Path:
    """Torques and joint angles against time, the swing-up time marked."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    p = result.problem
    n = p.n
    fig, (ax_u, ax_q) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for j in range(n):
        line, = ax_u.plot(result.t, result.torques[:, j], label=f'u{j + 1}')
        for sign in (-1, 1):
            ax_u.axhline(sign * p.torque_limit[j], color=line.get_color(), ls=':', lw=0.8)
        ax_q.plot(np.r_[result.t, result.t[-1] + p.dt], result.states[:, j], label=f'q{j + 1}')
    low, high = np.min(result.states[:, :n]), np.max(result.states[:, :n])
    for m in range(int(np.floor(low / TWO_PI)), int(np.ceil(high / TWO_PI)) + 1):
        ax_q.axhline(m * TWO_PI, color='grey', lw=0.5, ls='--')
    if result.swingup_time is not None:
        for ax in (ax_u, ax_q):
            ax.axvline(result.swingup_time, color='k', lw=0.8, ls='-.',
                       label='balanced from' if ax is ax_u else None)
    ax_u.axvline(p.ticks * p.dt, color='grey', lw=0.8, label='end of horizon')
    ax_u.set_ylabel('torque [N m]')
    ax_q.set_ylabel('joint angle [rad] (0, ±2π: upright)')
    ax_q.set_xlabel('time [s]')
    for ax in (ax_u, ax_q):
        ax.grid(alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
    fig.suptitle(f'{p.task} ({describe_overrides(p.overrides)}): optimal open-loop swing-up, '
                 f'discounted return {result.return_:.4f}', fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return pathlib.Path(path)


def rollout_report(problem: Problem, rollout: dict) -> dict:
    """A rollout's return by `project_return` on its own states and torques, and how well its
    rows follow `mt_sim.dynamics.step` (largest one-tick defect; the CSV rounds to 9 digits)."""
    n = problem.n
    states = np.hstack([rollout['q'], rollout['dq']])
    value = project_return(problem, rollout['q'], np.clip(rollout['u'], -problem.torque_limit,
                                                          problem.torque_limit))
    defect = 0.0
    if len(states) > 1:
        nxt, _ = dynamics.step(problem.model, states[:-1], rollout['u'][:-1], problem.dt,
                               problem.substeps)
        defect = float(np.max(np.abs(nxt - states[1:])))
    return {'return': value, 'ticks': int(len(states)), 'duration_s': len(states) * problem.dt,
            'max_step_defect': defect, 'joints': n}


# ------------------------------------------------------------------------------- command

def _parse_value(text: str):
    """A --set value as YAML reads it (numbers, lists), like run_graph.py's --set."""
    import yaml
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description='Optimal swing-up reference: trajectory optimisation (casadi + IPOPT) on '
                    'the project\'s exact dynamics and reward; prints the best discounted return.')
    parser.add_argument('task', choices=('swingup1', 'swingup2', 'swingup1_random',
                                         'swingup2_random'))
    parser.add_argument('--held-out', action='store_true',
                        help='a *_random task: the optimum from each of its held-out start '
                             'states, into OUT/held_out.json (what mt_run/optima.py reads)')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='a task or robot parameter, e.g. --set c2=0.075, '
                             '--set torque_limit=[6.0,3.0] or --set link_mass=[1.5] '
                             '(repeatable)')
    parser.add_argument('--horizon', type=float, default=DEFAULT_HORIZON,
                        help=f'[s] optimised horizon, ending upright at rest '
                             f'(default {DEFAULT_HORIZON:g})')
    parser.add_argument('--starts', type=int, default=None,
                        help=f'initial guesses of the multi-start (default {DEFAULT_STARTS}; '
                             f'0 with --warm-start)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the random guesses')
    parser.add_argument('--tail', type=float, default=DEFAULT_TAIL,
                        help=f'[s] upright LQR hold simulated after the horizon '
                             f'(default {DEFAULT_TAIL:g})')
    parser.add_argument('--warm-start', type=pathlib.Path, metavar='RUN_DIR',
                        help='a run folder (or its greedy_rollout.csv): refine its greedy '
                             'rollout and print its own return')
    parser.add_argument('--out', type=pathlib.Path, metavar='DIR',
                        help='output folder (default runs/optimal-TASK-<time>)')
    parser.add_argument('--single-push', action='store_true',
                        help='only single pushes: u1 >= -10%% of its limit throughout, so the '
                             'shoulder torque cannot reverse (is one push enough?)')
    parser.add_argument('--no-jit', action='store_true',
                        help='do not compile the derivatives to C (slower, no compiler needed)')
    args = parser.parse_args(argv)
    if args.horizon <= 0 or args.tail < 0:
        parser.error('--horizon must be > 0 and --tail >= 0')
    if args.held_out != args.task.endswith('_random') or (args.held_out and args.warm_start):
        parser.error('--held-out takes a *_random task (its held-out start states) and no '
                     '--warm-start; from the hanging start a *_random task is its base task '
                     '(swingup1 or swingup2)')
    if args.starts is None:
        args.starts = 0 if args.warm_start else DEFAULT_STARTS
    if args.starts < 0 or (args.starts == 0 and not args.warm_start):
        parser.error('--starts must be positive (or 0 with --warm-start)')
    overrides = {}
    for item in args.set:
        name, sep, text = item.partition('=')
        if not sep or not name.strip():
            parser.error(f'--set expects NAME=VALUE, got {item!r}')
        overrides[name.strip()] = _parse_value(text.strip())
    args.overrides = overrides
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        make_problem(args.task, args.overrides, horizon=args.horizon)
    except ValueError as error:
        raise SystemExit(f'bad task parameter: {error}') from None
    if args.held_out:
        return held_out_main(args)
    rollout = None
    if args.warm_start:
        path = args.warm_start
        if path.is_dir():
            path = path / 'greedy_rollout.csv'
        if not path.is_file():
            raise SystemExit(f'--warm-start: no {path}')
        rollout = read_rollout_csv(path)
    out = args.out or ROOT / 'runs' / f'optimal-{args.task}-{time.strftime("%Y%m%d-%H%M%S")}'
    out.mkdir(parents=True, exist_ok=True)
    print(f'{args.task} ({describe_overrides(args.overrides)})'
          f'{" single push (u1 >= -10 % of its limit)" if args.single_push else ""}: '
          f'horizon {args.horizon:g} s, '
          f'{args.starts} start(s){" + warm start" if rollout is not None else ""}, '
          f'seed {args.seed}', flush=True)
    result = optimal_return(args.task, args.overrides, horizon=args.horizon, starts=args.starts,
                            seed=args.seed, warm_start=rollout, tail=args.tail,
                            jit=False if args.no_jit else None,
                            shoulder_sign=1 if args.single_push else 0,
                            log=lambda line: print(line, flush=True))
    summary = result.summary()
    summary['command'] = ' '.join(['python', 'scripts/optimal_reference.py', *sys.argv[1:]])
    p = result.problem
    print(f'optimal discounted return {result.return_:.6f} (start {result.label}; '
          f'{p.ticks * p.dt:g} s horizon {result.horizon_return:.6f}, '
          f'tail {result.tail_return:.2e}; optimiser objective {result.objective_return:.6f})')
    pushes = ', '.join(f'{"+" if s["sign"] > 0 else "-"}{s["peak_Nm"]:.2f} N m '
                       f'{s["start_s"]:.2f}-{s["end_s"]:.2f} s' for s in result.segments)
    swing = 'never' if result.swingup_time is None else f'{result.swingup_time:.2f} s'
    print(f'balanced (|q| < {BALANCED_ANGLE} rad, |dq| < {BALANCED_SPEED} rad/s) from {swing}; '
          f'shoulder torque reversals before that: {result.reversals} '
          f'(pushes above {REVERSAL_FRACTION:.0%} of the limit: {pushes or "none"}); '
          f'{result.reversals_below_horizontal} of them before link 1 first rises above the '
          f'horizontal' + ('' if result.horizontal_time is None
                           else f' at {result.horizontal_time:.2f} s'))
    if rollout is not None:
        learned = rollout_report(p, rollout)
        summary['warm_start'] = {'path': str(args.warm_start), **learned}
        print(f'warm start {args.warm_start}: its own return {learned["return"]:.6f} over '
              f'{learned["duration_s"]:.2f} s (largest one-tick defect against mt_sim '
              f'{learned["max_step_defect"]:.1e}); optimum - learned = '
              f'{result.return_ - learned["return"]:+.6f}')
        if learned['max_step_defect'] > 1e-6:
            print('  (its rows do not follow this setting\'s dynamics: it was run with other '
                  'parameters or torque limits, so its return here means little)')
    write_csv(out / 'optimal_torques.csv', result)
    write_plot(out / 'optimal.png', result)
    (out / 'optimal.json').write_text(json.dumps(summary, indent=2) + '\n')
    print(f'wrote {out}/optimal_torques.csv, optimal.png, optimal.json '
          f'({result.wall_s:.1f} s)')
    return 0


def held_out_main(args) -> int:
    """--held-out: the optimum from every held-out start of a *_random task, one line each,
    into OUT/held_out.json: the problem's settings (as optimal.json's, without x0) and per
    condition its start x0 and optimal return."""
    task = make_task(args.task, **task_overrides(args.overrides))
    out = args.out or ROOT / 'runs' / f'optimal-{args.task}-held-out-{time.strftime("%Y%m%d-%H%M%S")}'
    out.mkdir(parents=True, exist_ok=True)
    print(f'{args.task} ({describe_overrides(args.overrides)}): the optimum from each of '
          f'{len(task.held_out)} held-out starts, {args.starts} start(s) each', flush=True)
    conditions, settings, started = {}, None, time.perf_counter()
    base = args.task.removesuffix('_random')  # the same problem; only the start differs
    spread = {'start_angle_spread', 'start_velocity_spread', 'held_out'}
    overrides = {k: v for k, v in args.overrides.items() if k not in spread}
    for name, c in task.held_out.items():
        x0 = np.r_[c.position, c.velocity]
        result = optimal_return(base, overrides, horizon=args.horizon,
                                starts=args.starts, seed=args.seed, tail=args.tail, x0=x0,
                                jit=False if args.no_jit else None)
        summary = result.summary()
        settings = {k: v for k, v in summary['settings'].items() if k != 'x0'}
        conditions[name] = {'x0': x0.tolist(), 'return': result.return_,
                            'swingup_time_s': result.swingup_time, 'wall_s': result.wall_s}
        print(f'  {name} q0 {np.round(c.position, 3).tolist()} dq0 '
              f'{np.round(c.velocity, 3).tolist()}: {result.return_:.6f} ({result.wall_s:.1f} s)',
              flush=True)
    entry = {'task': base, 'robot': task.robot, 'overrides': overrides, 'settings': settings, 'conditions': conditions,
             'command': ' '.join(['python', 'scripts/optimal_reference.py', *sys.argv[1:]]),
             'wall_s': round(time.perf_counter() - started, 1)}
    (out / 'held_out.json').write_text(json.dumps(entry, indent=2) + '\n')
    print(f'wrote {out}/held_out.json ({entry["wall_s"]:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
