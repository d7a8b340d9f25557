"""``RUN/learning_curve.csv``: one row per learner update, written by whoever learns (the
learner node, or the in-process loop of the benchmarks) and read by the reports.

Columns: the policy version the update made, the episodes collected so far, the greedy
return of the batch's greedy episode (the previous policy's evaluation), the batch's mean
exploration return, and the wall time since the run started [s].
"""
from __future__ import annotations

import csv
import pathlib

HEADER = ['iteration', 'episodes', 'greedy_return', 'mean_return', 'wall_s']
FILE = 'learning_curve.csv'


def read_curve(run_dir) -> list[dict]:
    """The rows so far (strings, as csv gives them; [] for a folder without a curve)."""
    path = pathlib.Path(run_dir) / FILE
    if not path.exists():
        return []
    with open(path, newline='') as f:
        return [row for row in csv.DictReader(f) if row.get('wall_s')]


def start_curve(run_dir) -> None:
    """Write the header, unless the curve exists already (a resumed run)."""
    path = pathlib.Path(run_dir) / FILE
    if not path.exists():
        with open(path, 'w', newline='') as f:
            csv.writer(f).writerow(HEADER)


def append_row(run_dir, version: int, episodes: int, greedy: float, mean: float,
               wall_s: float) -> None:
    with open(pathlib.Path(run_dir) / FILE, 'a', newline='') as f:
        csv.writer(f).writerow([version, episodes, f'{greedy:.6g}', f'{mean:.6g}',
                                f'{wall_s:.2f}'])
