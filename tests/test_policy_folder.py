"""mt_learner.policy_folder: pruning of old policy files and the best policy so far."""
import json

import numpy as np
import pytest

from mt_learner.policy import read_policy_file
from mt_learner.policy_folder import PolicyFolder


def _save(folder, version):
    folder.save({'format': 'x', 'v': version}, {'a': np.full(2, float(version))}, version)


def test_old_versions_are_pruned_but_the_first_newest_and_every_nth_stay(tmp_path):
    folder = PolicyFolder(tmp_path, 'swingup1', keep_every=3)
    for v in range(1, 8):
        _save(folder, v)
    names = sorted(p.name for p in (tmp_path / 'policy').glob('policy_*.npz'))
    assert names == ['policy_0001.npz', 'policy_0003.npz', 'policy_0006.npz',
                     'policy_0007.npz']


def test_the_previous_version_survives_the_save_of_the_next(tmp_path):
    # a learner that dies after saving version 5 but before the curve's row 5 resumes at
    # version 4 and re-publishes its file
    folder = PolicyFolder(tmp_path, 'swingup1', keep_every=10)
    for v in range(1, 6):
        _save(folder, v)
    assert folder.path(4).exists() and folder.path(5).exists()
    assert not folder.path(3).exists()


def test_best_npz_follows_the_best_greedy_return_only(tmp_path):
    folder = PolicyFolder(tmp_path, 'swingup1', keep_every=0)
    assert folder.best() is None
    for v in (1, 2, 3):
        _save(folder, v)
    assert folder.record(1, -20.0) and folder.best()['version'] == 1
    assert folder.record(2, -9.0)
    assert not folder.record(3, -30.0), 'a worse policy does not replace the best'
    assert not folder.record(0, 5.0), 'version 0 (initial distributions) has no file'
    assert not folder.record(3, float('nan'))
    best = folder.best()
    assert best == {'version': 2, 'greedy_return': -9.0, 'file': 'policy/best.npz'}
    with np.load(tmp_path / 'policy' / 'best.npz') as f:
        np.testing.assert_array_equal(f['a'], [2.0, 2.0])


def test_every_file_records_its_version_task_and_origin(tmp_path):
    """What the run's launcher says the policies are learned for (its robot and task
    settings) goes into every file, best.npz included; without one, none is recorded."""
    origin = {'robot': {'name': 'pendulum1', 'link_mass': [1.5]}, 'task': {'c2': 0.075}}
    folder = PolicyFolder(tmp_path, 'swingup1', origin=json.dumps(origin))
    _save(folder, 1)
    folder.record(1, -3.0)
    for name in ('policy_0001.npz', 'best.npz'):
        _, _, info = read_policy_file(tmp_path / 'policy' / name, arrays=False)
        assert info == {'version': 1, 'task': 'swingup1', 'origin': origin}, name
    plain = PolicyFolder(tmp_path / 'plain', 'swingup1')
    _save(plain, 1)
    assert 'origin' not in read_policy_file(plain.path(1))[2]
    with pytest.raises(ValueError, match='the policy origin must be JSON'):
        PolicyFolder(tmp_path, 'swingup1', origin='{robot')
