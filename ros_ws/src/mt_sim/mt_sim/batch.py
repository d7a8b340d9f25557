"""The simulated batch of B environments: state, step counter, checks of commands and resets.

Pure numpy (no rclpy): ``sim_node`` turns messages into the arrays used here and back.
Bookkeeping rules (the lockstep contract of the graph):

- ``step`` counts published states. Advancing one control period and a successful reset
  each add 1, so every state the simulator publishes has its own step; a command answers
  exactly one step.
- ``sim_time_ns`` counts simulated time in integer nanoseconds (no float drift): control
  periods advanced. Resets take no simulated time, so ``/clock`` never runs backwards.
- ``fallen`` is sticky: True from the first state outside the joint limits until that
  environment is reset (a balancer that left its limits has fallen even if the integration
  swings it back).
- Torque commands are checked before anything changes: a rejected command or reset leaves
  every array untouched.

State arrays as in ``mt_sim.dynamics``: (B, 2n) ``[q1..qn, dq1..dqn]``, rad, rad/s.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from mt_sim import dynamics as dyn
from mt_sim.robots import RobotModel

STALE = 'stale'
MALFORMED = 'malformed'


class BatchSim:
    """B independent copies of one robot, advanced together by ``mt_sim.dynamics.step``."""

    def __init__(self, model: RobotModel, num_envs: int, control_period: float = dyn.CONTROL_PERIOD,
                 substeps: int = dyn.DEFAULT_SUBSTEPS, initial_position=None):
        """``initial_position``: None (upright), n angles for every env, or B * n [rad]."""
        if int(num_envs) < 1:
            raise ValueError(f'num_envs must be >= 1, got {num_envs}')
        if not control_period > 0.0 or int(substeps) < 1:
            raise ValueError(f'need control_period > 0 s and substeps >= 1, '
                             f'got {control_period} and {substeps}')
        self.model = model
        self.num_envs = int(num_envs)
        self.num_joints = model.num_joints
        self.control_period = float(control_period)
        self.period_ns = int(round(self.control_period * 1e9))
        self.substeps = int(substeps)
        self.state = dyn.zero_state(model, self.num_envs)
        if initial_position is not None and len(initial_position):
            q = np.asarray(initial_position, dtype=float)
            if q.size == self.num_joints:
                q = np.broadcast_to(q, (self.num_envs, self.num_joints))
            elif q.size == self.num_envs * self.num_joints:
                q = q.reshape(self.num_envs, self.num_joints)
            else:
                raise ValueError(f'initial_position needs {self.num_joints} or '
                                 f'{self.num_envs * self.num_joints} angles, got {q.size}')
            if not np.isfinite(q).all():
                raise ValueError('initial_position must be finite')
            self.state[:, :self.num_joints] = q
        self.applied = np.zeros((self.num_envs, self.num_joints))  #: [N m] torque of the last period
        self.fallen = dyn.fallen(model, self.state)
        self.step = 0
        self.sim_time_ns = 0

    # ------------------------------------------------------------------ torque commands
    def check_effort(self, effort, num_envs: int, num_joints: int,
                     step: Optional[int] = None):
        """Return ``(torque (B, n), None)`` for a valid command, else ``(None, (kind, why))``.

        ``effort`` is the flat environment-major array of the message; ``step`` is the
        state the command answers (None: not checked, the free-running mode). ``kind`` is
        ``STALE`` (answers another step) or ``MALFORMED`` (sizes, NaN/inf).
        """
        if step is not None and step != self.step:
            return None, (STALE, f'answers step {step}, the current state is step {self.step}')
        if num_envs != self.num_envs or num_joints != self.num_joints:
            return None, (MALFORMED, f'num_envs={num_envs}, num_joints={num_joints}; this simulator '
                                     f'has num_envs={self.num_envs}, num_joints={self.num_joints}')
        effort = np.ascontiguousarray(effort, dtype=float).reshape(-1)
        if effort.size != self.num_envs * self.num_joints:
            return None, (MALFORMED, f'{effort.size} efforts, expected num_envs * num_joints = '
                                     f'{self.num_envs * self.num_joints}')
        if not dyn.all_finite(effort):
            bad = np.flatnonzero(~np.isfinite(effort))
            return None, (MALFORMED, f'non-finite effort at flat index {bad[:5].tolist()}')
        return effort.reshape(self.num_envs, self.num_joints), None

    def advance(self, torque: np.ndarray) -> None:
        """One control period with ``torque`` (B, n) [N m], clipped to the robot's limits."""
        self.state, self.applied = dyn.step(self.model, self.state, torque,
                                            self.control_period, self.substeps)
        self.fallen |= dyn.fallen(self.model, self.state)
        self.step += 1
        self.sim_time_ns += self.period_ns

    # ------------------------------------------------------------------ resets and pushes
    def reset(self, env_ids=(), position=(), velocity=(), push=()) -> Optional[str]:
        """Set environments to states, then push them; return None, or why it was refused.

        ``env_ids`` empty = all in order; ``position``/``velocity``: len(ids) * n values
        [rad, rad/s] or empty (zeros); ``push``: len(ids) impulses [N s] or empty. On
        success the step advances by 1 and the applied torque of these envs is zeroed.
        """
        n = self.num_joints
        ids = np.arange(self.num_envs) if len(env_ids) == 0 else np.asarray(env_ids, dtype=np.int64)
        k = ids.size
        bad = ids[(ids < 0) | (ids >= self.num_envs)]
        if bad.size:
            return f'env_ids must be in [0, {self.num_envs - 1}], got {bad[:5].tolist()}'
        if np.unique(ids).size != k:
            return 'env_ids contains duplicates'
        arrays = {}
        for name, values, per_env in (('position', position, n), ('velocity', velocity, n),
                                      ('push', push, 1)):
            values = np.asarray(values, dtype=float)
            if values.size == 0:
                arrays[name] = np.zeros((k, per_env))
                continue
            if values.size != k * per_env:
                return (f'{name} has {values.size} values, expected {k * per_env} '
                        f'({k} envs x {per_env}) or none')
            if not np.isfinite(values).all():
                return f'{name} contains NaN or inf'
            arrays[name] = values.reshape(k, per_env)
        new = np.concatenate([arrays['position'], arrays['velocity']], axis=1)
        if push is not None and len(push):
            new = dyn.apply_push(self.model, new, arrays['push'][:, 0])
        self.state[ids] = new
        self.applied[ids] = 0.0
        self.fallen[ids] = dyn.fallen(self.model, new)
        self.step += 1
        return None
