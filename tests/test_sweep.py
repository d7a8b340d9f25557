"""scripts/sweep.py (mt_run/sweep.py): the grid, and tiny sweeps of real graph runs (local jobs;
Ray if installed)."""
import csv
import json
import os
import pathlib
import subprocess
import sys

import pytest

from mt_run import sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]

TINY = ['--', '--iterations', '1', '--episodes', '2']


def test_values_split_on_commas_outside_lists():
    assert sweep.split_values('0.005,0.025') == ['0.005', '0.025']
    assert sweep.split_values('[6.0,3.0],[10.0,5.0]') == ['[6.0,3.0]', '[10.0,5.0]']
    for bad in ('0.1,', '[1,2', ''):
        with pytest.raises(ValueError, match='VALUE,VALUE'):
            sweep.split_values(bad)


def test_the_grid_is_the_product_with_one_folder_each():
    points = sweep.grid_points(['swingup1', 'swingup2'], ['mt-tree', 'flat'], [0, 1, 2],
                               {'c2': ['0.005', '0.075'], 'torque_limit': ['[6.0,3.0]']})
    assert len(points) == 2 * 2 * 3 * 2
    names = [sweep.folder_name(p) for p in points]
    assert len(set(names)) == len(names)
    assert names[0] == 'swingup1-mt-tree-c20.005-torque_limit6.0-3.0-s0'


def test_a_task_specs_settings_join_the_grid_and_bad_points_are_refused_up_front(tmp_path):
    tasks, grid = sweep.parse_grid(['swingup1:c2=0.075'], ['lam=0.01,0.05'])
    assert tasks == ['swingup1'] and grid == {'lam': ['0.01', '0.05'], 'c2': ['0.075']}
    result = sweep_run('--tasks', 'swingup1', '--grid', 'c2=0.025,-1', '--out', str(tmp_path))
    assert result.returncode == 2 and not list(tmp_path.iterdir()), 'refused before any run'
    assert 'sweep.py: error: grid point swingup1-mt-tree-c2-1-s0: bad task parameter' in \
        result.stderr


def sweep_run(*args, timeout=600):
    env = dict(os.environ)
    return subprocess.run([sys.executable, str(ROOT / 'scripts' / 'sweep.py'), *args],
                          capture_output=True, text=True, timeout=timeout, env=env)


def read_rows(folder: pathlib.Path) -> list[dict]:
    with open(folder / 'sweep.csv', newline='') as f:
        return list(csv.DictReader(f))


def test_a_tiny_grid_with_two_jobs_gives_one_run_folder_and_row_per_point(tmp_path):
    out = tmp_path / 'sweep'
    result = sweep_run('--tasks', 'swingup1', '--methods', 'mt-tree', 'flat', '--seeds', '0',
                       '--jobs', '2', '--out', str(out), *TINY)
    assert result.returncode == 0, result.stderr[-3000:]
    rows = read_rows(out)
    assert [(r['method'], r['seed']) for r in rows] == [('mt-tree', '0'), ('flat', '0')]
    for r in rows:
        assert not r['error'] and float(r['final_return']) < 0
        summary = json.loads((out / r['run_dir'] / 'summary.json').read_text())
        assert summary['flat'] is (r['method'] == 'flat'), 'each point ran its own method'
        assert float(r['final_return']) == summary['final_greedy_return']
    assert json.loads(result.stdout.splitlines()[-1])['runs'] == 2


def test_a_sweep_on_a_local_ray_instance(tmp_path):
    pytest.importorskip('ray', reason='Ray is an optional extra: python scripts/_env.py '
                                      '--with-ray installs it')
    out = tmp_path / 'sweep'
    result = sweep_run('--tasks', 'swingup1', '--seeds', '0', '1', '--ray', 'local',
                       '--out', str(out), *TINY)
    assert result.returncode == 0, result.stderr[-3000:]
    rows = read_rows(out)
    assert sorted(r['seed'] for r in rows) == ['0', '1']
    for r in rows:  # the folders came back from the Ray workers
        assert (out / r['run_dir'] / 'summary.json').exists() and not r['error']


def test_the_refusal_a_sweep_retries_on_is_the_launchers():
    """sweep.py moves to the next domain when run_graph.py says the domain is taken."""
    from mt_run.launcher import lock_domain
    with pytest.raises(SystemExit) as first:
        handle = lock_domain('97')
        try:
            lock_domain('97')
        finally:
            handle.close()
    assert sweep.DOMAIN_BUSY in str(first.value)
