"""One writer per run folder (mt_run/launcher.py's `lock_run_folder`): a second launcher on
a folder is refused with one line whatever its ROS domain, a stale lock of this host is taken
over, one of another host is left to the user, and the nodes hold it as long as they live."""
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest
import yaml

from conftest import ROOT, script, script_env
from mt_run import launcher, parameters

CONFIG = ROOT / 'config'
TINY = ('--iterations', '1', '--episodes', '1')


def lock_file(folder):
    return folder / launcher.RUN_LOCK


def a_run_folder(folder):
    """A folder a launcher would resume: params.yaml of a tiny swingup1 run."""
    folder.mkdir(parents=True, exist_ok=True)
    params = parameters.build_parameters(CONFIG, 'swingup1', iterations=1, episodes=1)
    (folder / 'params.yaml').write_text(yaml.safe_dump(params, sort_keys=False))
    return folder


def gone_pid() -> int:
    """The pid of a process that has ended."""
    proc = subprocess.Popen([sys.executable, '-c', ''])
    proc.wait()
    return proc.pid


def refusal(call) -> str:
    with pytest.raises(SystemExit) as stop:
        call()
    assert isinstance(stop.value.code, str) and '\n' not in stop.value.code
    return stop.value.code


def test_a_folder_has_one_writer_and_is_left_as_it_was(tmp_path):
    run = tmp_path / 'new'
    lock = launcher.lock_run_folder(run)
    holder = json.loads(lock_file(run).read_text())
    assert holder == {'pid': os.getpid(), 'host': socket.gethostname()}
    line = refusal(lambda: launcher.lock_run_folder(run))
    assert f'another run_graph.py (pid {os.getpid()}) is writing {run}' in line
    lock.release()
    assert not run.exists(), 'a folder the lock made, with nothing else in it, goes with it'
    kept = tmp_path / 'kept'
    (kept / 'logs').mkdir(parents=True)
    launcher.lock_run_folder(kept).release()
    assert sorted(p.name for p in kept.iterdir()) == ['logs']


def test_a_folder_that_cannot_be_written_is_one_line(tmp_path):
    (tmp_path / 'file').write_text('')
    assert 'cannot write the run folder' in refusal(
        lambda: launcher.lock_run_folder(tmp_path / 'file' / 'run'))


def test_a_stale_lock_of_this_host_is_taken_over_with_a_note(tmp_path, capsys):
    run = tmp_path / 'run'
    run.mkdir()
    pid = gone_pid()
    lock_file(run).write_text(json.dumps({'pid': pid, 'host': socket.gethostname()}))
    lock = launcher.lock_run_folder(run)
    try:
        assert f'named run_graph.py pid {pid} on this host, which has ended; taking the run ' \
            'folder over' in capsys.readouterr().err
        assert json.loads(lock_file(run).read_text())['pid'] == os.getpid()
    finally:
        lock.release()
    assert not lock_file(run).exists()


def test_a_lock_of_another_host_is_refused_and_the_line_says_how_to_free_it(tmp_path):
    run = tmp_path / 'run'
    run.mkdir()
    lock_file(run).write_text(json.dumps({'pid': 4242, 'host': 'cluster-node-7'}))
    line = refusal(lambda: launcher.lock_run_folder(run))
    assert f'{run} is being written by run_graph.py pid 4242 on host cluster-node-7' in line
    assert f'remove {lock_file(run)} and try again' in line
    assert json.loads(lock_file(run).read_text())['host'] == 'cluster-node-7', 'left alone'


def test_the_nodes_hold_the_lock_until_they_exit_even_when_the_launcher_is_gone(tmp_path,
                                                                                capsys):
    """A kill -9 of the launcher leaves its nodes running for a moment (a learner finishes
    its update): the folder stays theirs until the last one has exited."""
    run = tmp_path / 'run'
    lock = launcher.lock_run_folder(run)
    pid = gone_pid()
    lock.handle.seek(0)
    lock.handle.truncate()
    lock.handle.write(json.dumps({'pid': pid, 'host': socket.gethostname()}))
    lock.handle.flush()
    graph = launcher.Graph(run, run / 'params.yaml', dict(os.environ),
                           pass_fds=(lock.fileno(),))
    graph.start('node', [sys.executable, '-c', 'import time; time.sleep(60)'])
    lock.handle.close()  # the launcher is gone, without releasing
    try:
        line = refusal(lambda: launcher.lock_run_folder(run))
        assert f'the nodes of run_graph.py pid {pid}, which has ended, still write {run}' in line
    finally:
        graph.procs['node'].kill()
        graph.procs['node'].wait()
    launcher.lock_run_folder(run).release()
    assert 'taking the run folder over' in capsys.readouterr().err


def launch(*args, offset, cwd=ROOT, timeout=120):
    return subprocess.run(script('run_graph', *args), capture_output=True, text=True,
                          env=script_env(offset), cwd=cwd, timeout=timeout)


def one_line_refusal(result) -> str:
    assert result.returncode == 2, result.stderr[-3000:]
    assert 'starting nodes' not in result.stderr and 'Traceback' not in result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith('run_graph.py: error: '), line
    return line


def test_a_second_launcher_on_a_locked_folder_is_refused_however_it_names_it(tmp_path):
    """--resume DIR, through a symlink or a relative path, and --out DIR: one line, exit 2,
    before any node starts, and the folder is untouched."""
    run = a_run_folder(tmp_path / 'run')
    (tmp_path / 'link').symlink_to(run)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    lock = launcher.lock_run_folder(run)
    try:
        for k, (args, cwd) in enumerate([
                (('--resume', run), ROOT), (('--resume', tmp_path / 'link'), ROOT),
                (('--resume', 'run'), tmp_path), (('--resume', './link/'), tmp_path),
                (('--out', run, *TINY), ROOT)]):
            line = one_line_refusal(launch('swingup1', *args, offset=53 + k, cwd=cwd))
            assert f'another run_graph.py (pid {os.getpid()}) is writing {run}' in line, line
    finally:
        lock.release()
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before


def test_two_graphs_never_write_one_run_folder(tmp_path):
    """The issue's case: a run in one domain, then --resume of its folder in another while it
    runs. The second is refused at once; the first ends as if alone (each curve row once)
    and leaves no lock file."""
    out = tmp_path / 'run'
    first = subprocess.Popen(script('run_graph', 'swingup1', '--iterations', '5', '--episodes',
                                    '2', '--set', 'balance_duration=1.0', '--out', out),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=script_env(61), cwd=ROOT)
    try:
        deadline = time.monotonic() + 120
        while not (out / 'params.yaml').exists() and time.monotonic() < deadline \
                and first.poll() is None:
            time.sleep(0.1)
        second = launch('swingup1', '--resume', out, offset=62)
        third = launch('swingup1', *TINY, '--out', out, offset=63)
        running = first.poll() is None
        _, err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.send_signal(signal.SIGINT)
            first.wait(60)
    for other in (second, third):
        line = one_line_refusal(other)
        assert 'is writing' in line and str(out) in line, line
    assert running, 'the first run ended before the others tried'
    assert first.returncode == 0, err[-3000:]
    rows = (out / 'learning_curve.csv').read_text().splitlines()[1:]
    assert [row.split(',')[0] for row in rows] == ['1', '2', '3', '4', '5']
    assert not lock_file(out).exists()
