"""Direct multiple shooting of a `Problem` with IPOPT: the nonlinear program and its solves."""
from __future__ import annotations

import math
import os
import pathlib
import shutil
import tempfile
from typing import Optional

import casadi as ca
import numpy as np

from mt_run.optimal_reference.equations import casadi_step
from mt_run.optimal_reference.problem import REVERSAL_FRACTION, TWO_PI, Problem

MAX_ITERATIONS = 1000  #: [-] IPOPT iterations per solve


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
