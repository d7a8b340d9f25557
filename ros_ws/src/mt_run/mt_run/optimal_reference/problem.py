"""The optimal-control problem of a swing-up task: its robot, reward, limits, start and horizon.

`make_problem` builds it as the simulator and the executor would run the task;
`project_return` is the project's reward of a tick sequence and `simulate` runs torques
through `mt_sim.dynamics.step`: what every optimum is finally measured with.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np

from mt_executor import smdp
from mt_executor.tasks import make_task
from mt_sim import dynamics
from mt_sim.robots import ROBOT_PARAMETERS, RobotModel, robot_from_parameters

TWO_PI = 2.0 * math.pi
DEFAULT_HORIZON = 8.0  #: [s] optimised horizon, ends upright at rest
REVERSAL_FRACTION = 0.1  #: [-] u1 counts for sign reversals when |u1| > this x its limit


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
