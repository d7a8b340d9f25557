"""mt_run/optima.py: the stored optima are found for the problems they solve, and only those."""
import pathlib

from mt_run import optima
from mt_executor.tasks import make_task

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_default_tasks_have_their_optimum_and_changed_problems_do_not():
    params = make_task('swingup1').parameters()
    best = optima.known_optimum('swingup1', params)
    assert best is not None and best['settings']['c2'] == 0.025 and best['return'] < 0
    assert optima.known_optimum('swingup1_flat', params)['return'] == best['return']
    assert optima.known_optimum('swingup1', {**params, 'c2': 0.075})['return'] > best['return'] - 1
    assert optima.known_optimum('swingup1', {**params, 'c2': 0.03}) is None
    assert optima.known_optimum('swingup1', {**params, 'torque_limit': [4.0]}) is None
    assert optima.known_optimum('balance2', make_task('balance2').parameters()) is None


def test_a_changed_robot_is_not_read_against_the_default_robots_optimum(tmp_path):
    import json
    import shutil
    params = make_task('swingup1').parameters()
    assert optima.known_optimum('swingup1', {**params, 'link_mass': [1.5]}) is None
    assert optima.known_optimum('swingup1', {**params, 'link_length': [0.8]}) is None
    assert optima.known_optimum('swingup1', {**params, 'link_mass': [1.0]}) is not None
    # an optimum computed for the heavier rod names its body and is found for it only
    entry = ROOT / 'results' / 'optimal' / 'swingup1-c2_0.025'
    heavy = tmp_path / 'heavy'
    shutil.copytree(entry, heavy)
    data = json.loads((heavy / 'optimal.json').read_text())
    data['settings'].update(link_length_m=[1.0], link_mass_kg=[1.5], link_com_m=[0.5],
                            link_inertia_kgm2=[0.125])
    (heavy / 'optimal.json').write_text(json.dumps(data))
    found = optima.known_optimum('swingup1', {**params, 'link_mass': [1.5]}, folder=tmp_path)
    assert found is not None and found['folder'].endswith('heavy')
    assert optima.known_optimum('swingup1', params, folder=tmp_path) is None


def test_fraction_of_optimum():
    assert optima.fraction_of_optimum(-8.0, -7.2) == 0.9
    assert optima.fraction_of_optimum(-7.2, -7.2) == 1.0
