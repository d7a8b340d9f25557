"""Known optima of the swing-ups: ``results/optimal/*/optimal.json`` (scripts/optimal_reference.py).

A run's return is read against the optimum of the same problem: the same task (robot and start
state; flat or templates alike), torque limits, c1, c2, beta and control period, and the same
robot body (link lengths, masses, COMs, inertias, gravity: a run with a heavier link has no
stored optimum unless one was computed for that link). Each folder
holds one optimum as optimal_reference.py wrote it, plus its torques (CSV, PNG) to warm-start
a refinement. No casadi needed to read them.
"""
from __future__ import annotations

import json
import math
import pathlib

from mt_run.project import RESULTS, ROOT
from mt_sim.robots import make_robot, robot_from_parameters

FOLDER = RESULTS / 'optimal'
#: task parameter -> the optimum's settings key (what defines the optimal-control problem)
PROBLEM = {'torque_limit': 'torque_limit_Nm', 'c1': 'c1', 'c2': 'c2', 'beta': 'beta',
           'control_period': 'control_period_s'}
#: robot field -> the optimum's settings key; entries written before these keys existed
#: solved the default robot, so a missing key means the default robot's value
BODY = {'link_length': 'link_length_m', 'link_mass': 'link_mass_kg', 'link_com': 'link_com_m',
        'link_inertia': 'link_inertia_kgm2', 'gravity': 'gravity'}


def _close(a, b) -> bool:
    a, b = (list(x) if isinstance(x, (list, tuple)) else [x] for x in (a, b))
    return len(a) == len(b) and all(math.isclose(float(x), float(y), rel_tol=1e-9)
                                    for x, y in zip(a, b))


def base_task(task: str) -> str:
    """The problem a task's start state poses: swingup1 for swingup1, swingup1_flat and
    swingup1_random (whose greedy episodes start hanging at rest, as swingup1's)."""
    return task.removesuffix('_flat').removesuffix('_random')


def _stored(pattern: str, task: str, parameters: dict, folder):
    """(path, entry) of each stored file of ``pattern`` for this task's problem."""
    for path in sorted(pathlib.Path(folder).glob(pattern)):
        try:
            entry = json.loads(path.read_text())
        except ValueError:
            continue
        settings = entry.get('settings', {})
        if entry.get('task') == base_task(task) and all(
                name in parameters and key in settings and _close(parameters[name], settings[key])
                for name, key in PROBLEM.items()) and _same_body(entry, parameters):
            yield path, entry


def known_optimum(task: str, parameters: dict, folder=FOLDER) -> dict | None:
    """The stored optimum (its optimal.json as a dict, plus 'folder') of the problem a run
    with these task parameters solves, or None if none is stored."""
    for path, entry in _stored('*/optimal.json', task, parameters, folder):
        return {**entry, 'folder': str(path.parent.relative_to(ROOT))
                if path.is_relative_to(ROOT) else str(path.parent)}
    return None


def held_out_optima(task: str, parameters: dict, folder=FOLDER) -> list[tuple[list, float]]:
    """(start state [q, dq], optimal return) of every stored start of this task's problem
    (``optimal_reference.py TASK_random --held-out`` writes them)."""
    return [(stored.get('x0', []), float(stored['return']))
            for _, entry in _stored('*/held_out.json', task, parameters, folder)
            for stored in entry.get('conditions', {}).values()]


def optimum_from(optima: list[tuple[list, float]], x0) -> float | None:
    """The optimal return from start state ``x0`` among `held_out_optima`'s, or None."""
    return next((value for start, value in optima if _close(start, x0)), None)


def held_out_optimum(task: str, parameters: dict, x0, folder=FOLDER) -> float | None:
    """The stored optimal return from start state ``x0`` ([q, dq]), or None."""
    return optimum_from(held_out_optima(task, parameters, folder), x0)


def _same_body(entry: dict, parameters: dict) -> bool:
    """The run's robot (as the simulator builds it from the parameters) is the optimum's."""
    try:
        run = robot_from_parameters(parameters.get('robot', entry.get('robot')), parameters)
        default = make_robot(entry.get('robot'))
    except ValueError:  # a robot this stored optimum cannot be for
        return False
    settings = entry.get('settings', {})
    return all(_close(getattr(run, name), settings.get(key, getattr(default, name)))
               for name, key in BODY.items())


def fraction_of_optimum(value: float, optimum: float) -> float:
    """optimum / value for negative returns: 1 is optimal, 0.9 is 11 % more cost."""
    return optimum / value if value < 0 and optimum < 0 else float('nan')
