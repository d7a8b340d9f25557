"""Known optima of the swing-ups: ``results/optimal/*/optimal.json`` (scripts/optimal_reference.py).

A run's return is read against the optimum of the same problem: the same task (robot and start
state; flat or templates alike), torque limits, c1, c2, beta and control period. Each folder
holds one optimum as optimal_reference.py wrote it, plus its torques (CSV, PNG) to warm-start
a refinement. No casadi needed to read them.
"""
from __future__ import annotations

import json
import math
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
FOLDER = ROOT / 'results' / 'optimal'
#: task parameter -> the optimum's settings key (what defines the optimal-control problem)
PROBLEM = {'torque_limit': 'torque_limit_Nm', 'c1': 'c1', 'c2': 'c2', 'beta': 'beta',
           'control_period': 'control_period_s'}


def _close(a, b) -> bool:
    a, b = (list(x) if isinstance(x, (list, tuple)) else [x] for x in (a, b))
    return len(a) == len(b) and all(math.isclose(float(x), float(y), rel_tol=1e-9)
                                    for x, y in zip(a, b))


def known_optimum(task: str, parameters: dict, folder=FOLDER) -> dict | None:
    """The stored optimum (its optimal.json as a dict, plus 'folder') of the problem a run
    with these task parameters solves, or None if none is stored."""
    base = task[:-5] if task.endswith('_flat') else task
    for path in sorted(pathlib.Path(folder).glob('*/optimal.json')):
        try:
            entry = json.loads(path.read_text())
        except ValueError:
            continue
        settings = entry.get('settings', {})
        if entry.get('task') == base and all(
                name in parameters and key in settings and _close(parameters[name], settings[key])
                for name, key in PROBLEM.items()):
            return {**entry, 'folder': str(path.parent.relative_to(ROOT))
                    if path.is_relative_to(ROOT) else str(path.parent)}
    return None


def fraction_of_optimum(value: float, optimum: float) -> float:
    """optimum / value for negative returns: 1 is optimal, 0.9 is 11 % more cost."""
    return optimum / value if value < 0 and optimum < 0 else float('nan')
