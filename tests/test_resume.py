"""--resume of a run whose launcher was killed with the executor ahead of the learner
(--overlap), and of a finished run whose summary cannot be written (a full disk): the runs
through the real launcher, against the in-process loop's uninterrupted run."""
import json
import os
import shutil
import subprocess
import sys

import pytest
import yaml

from conftest import ROOT, script, script_env
from mt_run import launcher, parameters, pure_loop

CONFIG = ROOT / 'config'
#: swingup1, 4 batches of 2 + 1 episodes, --overlap: batch k runs with policy k - 1
CHOICES = dict(seed=1, episodes=2, iterations=4, overlap=True, sets=['balance_duration=1.0'])
DATA = ('data/transitions.jsonl', 'data/episodes.jsonl')


def node_parameters(**changes) -> dict:
    return parameters.build_parameters(CONFIG, 'swingup1', **{**CHOICES, **changes})


def pure_run(folder, **changes) -> None:
    """The in-process loop's run of CHOICES (with ``changes``) in ``folder``, with the
    params.yaml of CHOICES' graph run, which --resume reads."""
    pure_loop.run(parameters.flat_parameters(node_parameters(**changes)), folder)
    (folder / 'params.yaml').write_text(yaml.safe_dump(node_parameters(), sort_keys=False))


def lines_of(folder, name, batch):
    return [line for line in (folder / name).read_text().splitlines(True)
            if json.loads(line)['batch_id'] == batch]


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """``whole``: the uninterrupted run. ``cut``: the same run as a kill -9 of the launcher
    leaves it while the learner learned from batch 2 and the executor, one batch ahead, had
    sent 3 transitions of batch 3 (with policy 2): 2 curve rows, policies 1 and 2, batch 2
    complete in data/ (collected with policy 1) but not learned."""
    root = tmp_path_factory.mktemp('resume')
    pure_run(root / 'whole')
    cut = root / 'cut'
    pure_run(cut, iterations=2)
    for name in ('evaluation.json', 'summary.json', 'greedy_rollout.csv'):
        (cut / name).unlink()
    shutil.copytree(cut, root / 'begun')  # as killed a batch earlier: batch 2 just begun
    for name in DATA:
        later = lines_of(root / 'whole', name, 2) + (
            lines_of(root / 'whole', name, 3)[:3] if 'transitions' in name else [])
        with open(cut / name, 'a') as f:
            f.writelines(later)
    with open(root / 'begun' / DATA[0], 'a') as f:
        f.writelines(lines_of(root / 'whole', DATA[0], 2)[:3])
    return root


def test_a_complete_batch_whose_update_was_cut_short_is_learned_not_collected_again(runs):
    """The executor goes on at the first batch data/ lacks, with the policy the run gave it
    (version 2 for batch 3, which the learner no longer publishes once it has learned 3;
    the learner re-publishes only its newest version)."""
    params, done = launcher.resume_parameters(runs / 'cut', None)
    executor = params['mt_executor']['ros__parameters']
    assert done == 2 and executor['first_batch'] == 3
    assert executor['first_policy_file'] == 'policy/policy_0002.npz'
    # killed a batch earlier: batch 2, begun with policy 1, is collected again with it
    params, done = launcher.resume_parameters(runs / 'begun', None)
    executor = params['mt_executor']['ros__parameters']
    assert done == 2 and executor['first_batch'] == 2
    assert executor['first_policy_file'] == 'policy/policy_0001.npz'
    # a finished run: the evaluation comes next, with the newest policy the learner sends
    params, _ = launcher.resume_parameters(runs / 'whole', None)
    assert params['mt_executor']['ros__parameters']['first_batch'] == 4
    assert 'first_policy_file' not in params['mt_executor']['ros__parameters']


def test_resume_after_a_kill_with_the_executor_ahead_gives_the_uninterrupted_run(runs):
    """The issue's case: batch 2 was complete but is collected again with another policy,
    its records replaced. Resumed, the run's data, curve and final evaluation are the
    uninterrupted run's exactly, and no record was refused."""
    cut = runs / 'cut'
    result = subprocess.run(script('run_graph', 'swingup1', '--resume', cut), text=True,
                            capture_output=True, env=script_env(71), cwd=ROOT, timeout=300)
    assert result.returncode == 0, result.stderr[-4000:]
    assert 'refused messages' not in result.stderr, result.stderr[-2000:]
    whole = runs / 'whole'
    for name in (*DATA, 'greedy_rollout.csv'):
        assert (cut / name).read_text() == (whole / name).read_text(), name
    strip = lambda path: [line.rsplit(',', 1)[0] for line in path.read_text().splitlines()]  # noqa: E731
    assert strip(cut / 'learning_curve.csv') == strip(whole / 'learning_curve.csv')
    assert json.loads((cut / 'evaluation.json').read_text()) == \
        json.loads((whole / 'evaluation.json').read_text())
    assert not (cut / 'data' / 'rejected.jsonl').exists()


def test_a_full_disk_at_the_summary_is_one_line_and_keeps_the_old_one(runs, tmp_path):
    """--resume of a finished run repeats its final evaluation; summary.json cannot be
    written (the disk is full): one line, exit 1, the old summary whole."""
    run = tmp_path / 'run'
    shutil.copytree(runs / 'whole', run)
    old = (run / 'summary.json').read_text()
    full_disk = (
        'import errno, os, pathlib, runpy, sys\n'
        'write_text = pathlib.Path.write_text\n'
        'def full(self, text, *args, **kwargs):\n'
        '    if not self.name.startswith("summary.json"):\n'
        '        return write_text(self, text, *args, **kwargs)\n'
        '    write_text(self, text[:len(text) // 2])\n'
        '    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))\n'
        'pathlib.Path.write_text = full\n'
        f'sys.argv = [{str(ROOT / "scripts" / "run_graph.py")!r}, *sys.argv[1:]]\n'
        f'sys.path.insert(0, {str(ROOT / "scripts")!r})\n'
        'runpy.run_path(sys.argv[0], run_name="__main__")\n')
    result = subprocess.run([sys.executable, '-c', full_disk, 'swingup1', '--resume', run],
                            text=True, capture_output=True, cwd=ROOT, timeout=300,
                            env=dict(script_env(73), PYTHONPATH=os.pathsep.join(sys.path)))
    assert result.returncode == 1, result.stderr[-4000:]
    assert 'Traceback' not in result.stderr, result.stderr[-4000:]
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith(f'error: cannot write {run / "summary.json"} (No space left on '
                           'device); the old file is kept'), line
    assert (run / 'summary.json').read_text() == old
    assert not (run / 'summary.json.tmp').exists()
