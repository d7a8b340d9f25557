"""scripts/_optima.py: the stored optima are found for the problems they solve, and only those."""
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'scripts'))

import _optima  # noqa: E402
from mt_executor.tasks import make_task  # noqa: E402


def test_default_tasks_have_their_optimum_and_changed_problems_do_not():
    params = make_task('swingup1').parameters()
    best = _optima.known_optimum('swingup1', params)
    assert best is not None and best['settings']['c2'] == 0.025 and best['return'] < 0
    assert _optima.known_optimum('swingup1_flat', params)['return'] == best['return']
    assert _optima.known_optimum('swingup1', {**params, 'c2': 0.075})['return'] > best['return'] - 1
    assert _optima.known_optimum('swingup1', {**params, 'c2': 0.03}) is None
    assert _optima.known_optimum('swingup1', {**params, 'torque_limit': [4.0]}) is None
    assert _optima.known_optimum('balance2', make_task('balance2').parameters()) is None


def test_fraction_of_optimum():
    assert _optima.fraction_of_optimum(-8.0, -7.2) == 0.9
    assert _optima.fraction_of_optimum(-7.2, -7.2) == 1.0
