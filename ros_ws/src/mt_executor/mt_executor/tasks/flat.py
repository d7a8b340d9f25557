"""The flat-RL variant of any task: one constant-torque template, one decision per flat_dt.

Paper section 5.1.1: flat LAWER chooses a new torque every 50 ms. As a template set this
is a single template ``u`` (`mt_executor.templates.ConstantTorque`) that holds its torque
u_1..u_n [N m] for ``flat_dt`` (default 0.05 s, a multiple of the control period), with
the same state (wrapped angles and velocities, not extended), reward, discount, start
conditions, fall penalty and robot as the motion-template task, so returns are comparable.

The episode ends at a time limit, which is not an absorbing state: the last transition
stays non-terminal (``truncated``) and allows ``u`` next, so the learner bootstraps from
V(s') as for every other transition. (Time is not part of the state; an absorbing end would
give the states reached after 10 s the value of one 50 ms step, better than any real state
of the swing-up, which is what the learner then steered towards.)

Values the paper leaves open: the length of the exploration episodes ``flat_horizon``
(swing-ups 10 s, which is 200 decisions: the swing-up happens in the first few seconds and
exp(-0.2 * 10) = 0.14 is left of the discount; balance2 5 s like its m0); greedy episodes
run ``eval_horizon`` (swing-ups 20 s, balance2 5 s), the horizon over which every return
of the task, flat or not, is counted, so flat and template returns compare directly. The
torque bounds (the torque limits),
the initial Gaussian (mean 0, std half the limit: undirected exploration) and the state
scales (those of the task's non-extended templates; for swingup2 the paper's flat D).
"""
from __future__ import annotations

import numpy as np

from mt_executor.tasks.task import Task
from mt_executor.templates import ConstantTorque


class FlatTask(Task):
    """A task's flat variant: template 0 ``u`` again and again until the time limit."""

    def __init__(self, base: Task):
        config = dict(base.config)
        dt, flat_dt = float(config['control_period']), float(config['flat_dt'])
        ticks = flat_dt / dt
        if abs(ticks - round(ticks)) > 1e-6 * max(1.0, ticks) or round(ticks) < 1:
            raise ValueError(f'{base.name}: flat_dt ({flat_dt} s) must be a whole multiple of '
                             f'control_period ({dt} s)')
        U = np.asarray(config['torque_limit'], dtype=float)
        plain = [t for t in base.templates if not t.extended]
        scale = plain[0].state_scale if plain else None
        template = ConstantTorque('u', U.size, -U, U, np.zeros(U.size), 0.5 * U,
                                  fixed_duration=flat_dt, state_scale=scale,
                                  angle_features=base.templates[0].angle_features,
                                  description=f'constant torque for {flat_dt * 1e3:g} ms')
        super().__init__(config, base.table, [template], [0], list(base.conditions.values()),
                         fall_penalty=base.fall_penalty, spread=base.spread,
                         held_out=list(base.held_out.values()),
                         description=f'flat RL baseline of {base.name}: {base.description}')
        self.horizon = float(config['flat_horizon'])
        self.base = base

    def allowed_after(self, prev, count, elapsed):
        return np.ones((np.size(prev), 1), dtype=bool)

    def time_limit(self, greedy):
        """Exploration episodes ``flat_horizon``, greedy ones ``eval_horizon`` [s]."""
        return np.where(np.asarray(greedy, dtype=bool), self.eval_horizon, self.horizon)


def make_flat(task: Task) -> FlatTask:
    """The flat-RL variant of ``task``."""
    return FlatTask(task)
