"""LQR feedback: the upright hold, and the simulation that keeps an open-loop optimum on
its track (the upright is unstable: open loop, a 1e-10 defect grows over seconds)."""
from __future__ import annotations

import numpy as np
import scipy.linalg

from mt_run.optimal_reference.problem import Problem, simulate
from mt_run.optimal_reference.transcription import Transcription


def _lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray):
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A), P


# Weights of the stabilising corrections (not of the reward): per angle, speed, torque.
_FB_Q_ANGLE, _FB_Q_SPEED, _FB_R = 10.0, 1.0, 0.01


def upright_gain(tr: Transcription, target: np.ndarray) -> np.ndarray:
    """Discrete LQR gain of the upright map linearised at ``target`` (for catching/holding)."""
    n = tr.problem.n
    A, B = tr.linearise(target[None, :], np.zeros((1, n)))
    Q = np.diag(np.r_[np.full(n, _FB_Q_ANGLE), np.full(n, _FB_Q_SPEED)])
    return _lqr_gain(A[0], B[0], Q, _FB_R * np.eye(n))[0]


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
