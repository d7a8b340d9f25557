"""The optima from the held-out start states of a *_random task (what `mt_run.optima` reads
from ``held_out.json``)."""
from __future__ import annotations

from typing import Optional

import numpy as np

from mt_executor.tasks import make_task
from mt_run.optimal_reference.multistart import DEFAULT_STARTS, DEFAULT_TAIL, optimal_return
from mt_run.optimal_reference.output import describe_overrides
from mt_run.optimal_reference.problem import DEFAULT_HORIZON, task_overrides

#: task parameters of the random starts only: the held-out problems are the base task's
START_SPREADS = {'start_angle_spread', 'start_velocity_spread', 'held_out'}


def held_out_optima(task_name: str, overrides: Optional[dict] = None, *,
                    horizon: float = DEFAULT_HORIZON, starts: int = DEFAULT_STARTS,
                    seed: int = 0, tail: float = DEFAULT_TAIL, jit: Optional[bool] = None,
                    log=None) -> dict:
    """The optimum (`optimal_return`) from every held-out start of the *_random task
    ``task_name``: its base task (swingup1 or swingup2, the same problem but for the start)
    from each start. Returns held_out.json's entry: task (the base task), robot, overrides
    (without the start spreads), settings (as optimal.json's, without x0) and per condition
    its start x0, optimal return, swing-up time and wall time. ``log(str)`` receives a
    header and a line per condition."""
    overrides = dict(overrides or {})
    task = make_task(task_name, **task_overrides(overrides))
    if log is not None:
        log(f'{task_name} ({describe_overrides(overrides)}): the optimum from each of '
            f'{len(task.held_out)} held-out starts, {starts} start(s) each')
    conditions, settings = {}, None
    base = task_name.removesuffix('_random')
    overrides = {k: v for k, v in overrides.items() if k not in START_SPREADS}
    for name, c in task.held_out.items():
        x0 = np.r_[c.position, c.velocity]
        result = optimal_return(base, overrides, horizon=horizon, starts=starts, seed=seed,
                                tail=tail, x0=x0, jit=jit)
        summary = result.summary()
        settings = {k: v for k, v in summary['settings'].items() if k != 'x0'}
        conditions[name] = {'x0': x0.tolist(), 'return': result.return_,
                            'swingup_time_s': result.swingup_time, 'wall_s': result.wall_s}
        if log is not None:
            log(f'  {name} q0 {np.round(c.position, 3).tolist()} dq0 '
                f'{np.round(c.velocity, 3).tolist()}: {result.return_:.6f} '
                f'({result.wall_s:.1f} s)')
    return {'task': base, 'robot': task.robot, 'overrides': overrides, 'settings': settings,
            'conditions': conditions}
