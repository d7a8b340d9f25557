"""The best of many local optima, evaluated exactly: `optimal_return` and its `Result`."""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Optional, Sequence

import numpy as np

from mt_executor.evaluation import BALANCED_ANGLE, BALANCED_SPEED
from mt_executor.templates import wrap_angle
from mt_run.optimal_reference.feedback import stabilised_rollout
from mt_run.optimal_reference.guesses import (Guess, default_guesses, first_push, mirror_guess,
                                              warm_start_guess)
from mt_run.optimal_reference.local_optimum import optimise_start
from mt_run.optimal_reference.problem import (DEFAULT_HORIZON, REVERSAL_FRACTION, Problem,
                                              make_problem, project_return)
from mt_run.optimal_reference.rollouts import read_rollout_csv
from mt_run.optimal_reference.transcription import Transcription
from mt_run.run_folder import push_segments

DEFAULT_TAIL = 2.0  #: [s] upright LQR hold simulated after the horizon (reward ~0)
DEFAULT_STARTS = 8  #: [-] initial guesses of the multi-start


@dataclasses.dataclass
class Result:
    """The optimum, evaluated exactly (see the package docstring).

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
    limit, grouped into runs of one sign (`mt_run.run_folder.push_segments`); a reversal is
    a sign change between runs."""
    u1 = np.asarray(torques[:until if until is not None else len(torques), 0])
    segments = push_segments(u1, problem.dt, REVERSAL_FRACTION * float(problem.torque_limit[0]))
    return max(0, len(segments) - 1), segments


def optimal_return(task_name: str, overrides: Optional[dict] = None, *,
                   horizon: float = DEFAULT_HORIZON, starts: int = DEFAULT_STARTS,
                   seed: int = 0, warm_start=None, tail: float = DEFAULT_TAIL,
                   robot_overrides: Optional[dict] = None, x0=None,
                   guesses: Optional[Sequence[Guess]] = None, jit: Optional[bool] = None,
                   shoulder_sign: int = 0, log=None) -> Result:
    """The best discounted return of ``task_name`` (with task parameter ``overrides``) from
    its start state (or ``x0``) by multi-start trajectory optimisation (package docstring).

    ``starts`` default initial guesses (`default_guesses`, random ones seeded by ``seed``);
    ``warm_start``: a rollout (a greedy_rollout.csv or optimal_torques.csv path, a folder
    holding one, or `read_rollout_csv`'s dict) or a list of them, each one more initial
    guess (first; labelled 'warm-start', or 'warm-start K' of several); ``guesses``: more,
    own `Guess` objects.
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
    warm = [] if warm_start is None else (
        list(warm_start) if isinstance(warm_start, (list, tuple)) else [warm_start])
    for k, rollout in enumerate(warm):
        rollout = rollout if isinstance(rollout, dict) else read_rollout_csv(rollout)
        label = 'warm-start' if len(warm) == 1 else f'warm-start {k + 1}'
        candidates.append(warm_start_guess(problem, rollout, label))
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
