"""The local optimum from one initial guess: smoothed, then exact angle costs of fixed
branches until the branches hold, and a re-solve for an upright reached before the target."""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from mt_executor.evaluation import BALANCED_ANGLE, BALANCED_SPEED
from mt_executor.templates import wrap_angle
from mt_run.optimal_reference.guesses import Guess, upright_target
from mt_run.optimal_reference.problem import TWO_PI, Problem
from mt_run.optimal_reference.transcription import (Transcription, bracket_offsets,
                                                    branch_offsets)

MAX_BRANCH_ROUNDS = 10  #: [-] re-solves with updated angle branches (package docstring)
MAX_RETARGETS = 2  #: [-] re-solves for an upright reached before the target
SMOOTHING = (0.5, 0.05)  #: [rad^2] widths of the smoothed angle cost before the exact one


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
