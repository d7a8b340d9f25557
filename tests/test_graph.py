"""The real launcher in a subprocess: three node processes, tiny budgets, a complete run folder."""
import csv
import json
import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
NODE_NAMES = ('mt_sim', 'mt_executor', 'mt_learner')


def launch(*args, timeout=240, cwd=ROOT):
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(1 + (os.getpid() + 7) % 100)  # not the in-process tests' domain
    return subprocess.run([sys.executable, str(ROOT / 'scripts' / 'run_graph.py'), *args],
                          capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd)


@pytest.fixture(scope='module')
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('graph') / 'run'
    result = launch('swingup1', '--iterations', '2', '--episodes', '3', '--seed', '1',
                    '--out', str(out))
    assert result.returncode == 0, f'launcher failed:\n{result.stderr[-4000:]}'
    return out, result


def test_run_folder_has_curve_rollout_summary_policy_and_plots(short_run):
    out, result = short_run
    with open(out / 'learning_curve.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    assert [int(r['iteration']) for r in rows] == [1, 2]
    assert [int(r['episodes']) for r in rows] == [4, 8], 'cumulative episodes, 3 + 1 a batch'
    assert all(float(r['greedy_return']) < 0 for r in rows)
    assert float(rows[1]['wall_s']) >= float(rows[0]['wall_s'])

    with open(out / 'greedy_rollout.csv', newline='') as f:
        reader = csv.reader(f)
        header = next(reader)
        ticks = list(reader)
    assert header == ['t', 'template', 'q1', 'dq1', 'u1']
    assert len(ticks) > 100

    summary = json.loads((out / 'summary.json').read_text())
    assert summary['task'] == 'swingup1' and summary['seed'] == 1
    assert summary['iterations'] == 2 and summary['flat'] is False
    assert summary['parameters']['episodes'] == 3
    assert isinstance(summary['final_greedy_return'], float)
    split = summary['time_split']  # where the time went, from the nodes' own clocks
    assert split['learning_s'] > 0 and split['simulation_s'] > 0 and split['templates_s'] > 0
    assert split['messaging_and_waiting_s'] > 0
    assert sum(v for k, v in split.items() if k != 'wall_s') == pytest.approx(split['wall_s'])

    policies = sorted(p.name for p in (out / 'policy').glob('policy_*.npz'))
    assert policies == ['policy_0001.npz', 'policy_0002.npz'], 'the policy version advanced'
    for name in ('learning_curve.png', 'torques.png', 'angles.png'):
        assert (out / name).stat().st_size > 5000, name
    assert (out / 'animation.gif').stat().st_size > 5000
    assert 'final_greedy_return' in result.stdout


def test_replaying_the_saved_policy_needs_no_learner(short_run, tmp_path):
    out, _ = short_run
    result = launch('swingup1', '--policy', str(out / 'policy' / 'policy_0002.npz'),
                    '--out', str(tmp_path / 'replay'))
    assert result.returncode == 0, result.stderr[-4000:]
    assert (tmp_path / 'replay' / 'greedy_rollout.csv').exists()
    assert not (tmp_path / 'replay' / 'logs' / 'mt_learner.log').exists()


def test_bad_parameter_is_refused_before_any_node_starts(tmp_path):
    result = launch('swingup1', '--set', 'c2=-1', '--out', str(tmp_path / 'bad'), timeout=60)
    assert result.returncode != 0
    assert 'c2' in result.stderr and '>=' in result.stderr
    assert not (tmp_path / 'bad' / 'logs').exists()


def test_interrupted_run_resumes_without_losing_data(tmp_path):
    import signal
    import time
    out = tmp_path / 'run'
    env = dict(os.environ, ROS_DOMAIN_ID=str(1 + (os.getpid() + 13) % 100))
    cmd = [sys.executable, str(ROOT / 'scripts' / 'run_graph.py'), 'swingup1',
           '--iterations', '3', '--episodes', '2', '--out', str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=ROOT)
    curve = out / 'learning_curve.csv'
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and \
            not (curve.exists() and len(curve.read_text().splitlines()) >= 2):
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)  # Ctrl-C after the first batch was learned
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-3000:]
    assert '--resume' in err
    received = len((out / 'data' / 'transitions.jsonl').read_text().splitlines())
    assert received > 0

    result = subprocess.run(cmd[:3] + ['--resume', str(out)], capture_output=True, text=True,
                            timeout=240, env=env, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-4000:]
    with open(curve, newline='') as f:
        rows = list(csv.DictReader(f))
    assert [int(r['iteration']) for r in rows] == [1, 2, 3]
    assert int(rows[-1]['episodes']) == 9, '3 batches x (2 + 1) episodes, none counted twice'
    episodes = (out / 'data' / 'episodes.jsonl').read_text().splitlines()
    assert len({json.loads(line)['episode_id'] for line in episodes}) == 9
    assert len((out / 'data' / 'transitions.jsonl').read_text().splitlines()) >= received
    assert (out / 'policy' / 'policy_0003.npz').exists()


def pure_loop_files(out, pure):
    """The run folder ``out`` repeated by mt_run/pure_loop.py (the same cores, no ROS) from
    its own params.yaml into ``pure``; returns {file: (graph text, pure text)} of the data."""
    import yaml
    from mt_run import pure_loop as _pure_loop
    params = {}
    for name, section in yaml.safe_load((out / 'params.yaml').read_text()).items():
        if name != 'run_graph':  # the launcher's own choices
            params.update(section['ros__parameters'])
    _pure_loop.run(params, pure)
    names = ('data/transitions.jsonl', 'data/episodes.jsonl', 'greedy_rollout.csv')
    return {n: ((out / n).read_text(), (pure / n).read_text()) for n in names}


def test_two_namespaces_share_a_domain_without_crosstalk(tmp_path):
    """Two graphs at once in one ROS domain, /a and /b (b with a heavier rod), each give
    exactly their own run: the data of the in-process loop of their own parameters, so not
    one message of the other graph was taken. A third graph in /a is refused meanwhile.
    /a runs the simulator and the executor in a process each, /b (the default) in one: the
    ROS graph shows the same nodes either way, and the data are the same cores' data."""
    import threading
    import time
    env = dict(os.environ, ROS_DOMAIN_ID=str(1 + (os.getpid() + 19) % 100))
    def expected(ns):
        return {f'/{ns}/{node}' for node in NODE_NAMES}

    runs = {'a': ['--episodes', '2', '--separate'],
            'b': ['--episodes', '3', '--set', 'link_mass=[1.5]']}
    # b (composed) runs 8 batches: several seconds in all, long enough for topics.py (a few
    # seconds a query) to see its nodes while they run (with 4, one CI-like run missed them)
    iterations = {'a': 2, 'b': 8}
    procs = {ns: subprocess.Popen(
        [sys.executable, str(ROOT / 'scripts' / 'run_graph.py'), 'swingup1', '--iterations',
         str(iterations[ns]), '--seed', '1', '--namespace', ns, '--out', str(tmp_path / ns),
         *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
        for ns, extra in runs.items()}
    nodes = {ns: set() for ns in runs}  # what the ROS graph showed of each, while it ran

    def watch_graph():  # from the start, so that a short run cannot end unseen
        while any(procs[ns].poll() is None and not nodes[ns] >= expected(ns) for ns in runs):
            seen = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'topics.py'), 'nodes'],
                                  capture_output=True, text=True, timeout=60, env=env).stdout
            for ns in runs:
                nodes[ns] |= {name for name in seen.split() if name.startswith(f'/{ns}/')}
    watcher = threading.Thread(target=watch_graph)
    watcher.start()
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / 'a' / 'params.yaml').exists() and time.monotonic() < deadline:
            time.sleep(0.1)  # /a holds its lock from before it writes params.yaml
        third = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'run_graph.py'),
                                'swingup1', '--iterations', '1', '--episodes', '1',
                                '--namespace', 'a', '--out', str(tmp_path / 'c')],
                               capture_output=True, text=True, timeout=60, env=env, cwd=ROOT)
        a_was_running = procs['a'].poll() is None
        results = {ns: p.communicate(timeout=240) for ns, p in procs.items()}
    finally:
        for p in procs.values():
            p.kill()
        watcher.join()
    assert a_was_running and third.returncode == 2, third.stderr[-2000:]
    assert 'under namespace /a' in third.stderr and not (tmp_path / 'c').exists()
    for ns in runs:  # composed or not, the ros2 CLI sees the three nodes
        assert nodes[ns] >= expected(ns), f'/{ns}: {sorted(nodes[ns])}'
    assert (tmp_path / 'a' / 'logs' / 'mt_sim.log').exists()
    assert (tmp_path / 'b' / 'logs' / 'mt_sim+mt_executor.log').exists()
    for ns, (_, err) in results.items():
        assert procs[ns].returncode == 0, f'/{ns}:\n{err[-4000:]}'
        assert f'under namespace /{ns}' in err and f'/{ns}/mt/state_batch' in err
        out = tmp_path / ns
        summary = json.loads((out / 'summary.json').read_text())
        assert summary['namespace'] == f'/{ns}' and summary['iterations'] == iterations[ns]
        episodes = iterations[ns] * (int(runs[ns][1]) + 1)
        assert summary['episodes'] == episodes, f'/{ns}: batches x (L + 1) episodes'
        for name, (graph, pure) in pure_loop_files(out, tmp_path / f'pure-{ns}').items():
            assert graph == pure, f'/{ns}: {name} differs from its own in-process run'
    assert summary['parameters']['link_mass'] == [1.5] and summary['optimal_return'] is None


def test_same_seed_same_run(short_run, tmp_path):
    """Lockstep makes the whole graph deterministic: same data, curve and greedy rollout."""
    out, _ = short_run
    again = tmp_path / 'again'
    result = launch('swingup1', '--iterations', '2', '--episodes', '3', '--seed', '1',
                    '--out', str(again))
    assert result.returncode == 0, result.stderr[-4000:]
    for name in ('data/transitions.jsonl', 'data/episodes.jsonl', 'greedy_rollout.csv'):
        assert (out / name).read_text() == (again / name).read_text(), name
    strip = lambda path: [line.rsplit(",", 1)[0] for line in path.read_text().splitlines()]  # noqa: E731
    assert strip(out / 'learning_curve.csv') == strip(again / 'learning_curve.csv')


def test_pure_loop_gives_the_graphs_data_curve_and_rollout(short_run, tmp_path):
    """mt_run/pure_loop.py (used by the comparison benchmarks) runs the same cores without
    ROS: with the graph's own params.yaml it reproduces its run exactly."""
    import yaml
    from mt_run import pure_loop as _pure_loop
    out, _ = short_run
    params = {}
    for section in yaml.safe_load((out / 'params.yaml').read_text()).values():
        params.update(section['ros__parameters'])
    pure = tmp_path / 'pure'
    result = _pure_loop.run(params, pure)
    assert [r['iteration'] for r in result['curve']] == [1, 2]
    for name in ('data/transitions.jsonl', 'data/episodes.jsonl', 'greedy_rollout.csv'):
        assert (out / name).read_text() == (pure / name).read_text(), name
    strip = lambda path: [line.rsplit(",", 1)[0] for line in path.read_text().splitlines()]  # noqa: E731
    assert strip(out / 'learning_curve.csv') == strip(pure / 'learning_curve.csv')
    graph_eval = json.loads((out / 'evaluation.json').read_text())
    assert graph_eval == result['evaluation']


def test_overlap_runs_batch_k_with_policy_k_minus_1_as_the_pure_loop_does(tmp_path):
    """--overlap: batch k runs with version k - 1 while the learner learns from batch k - 1;
    the pure loop with the same policy_lag gives the same data, so the run is as deterministic
    as one without the overlap."""
    import yaml
    out = tmp_path / 'run'
    result = launch('swingup1', '--iterations', '3', '--episodes', '3', '--seed', '1',
                    '--overlap', '--out', str(out))
    assert result.returncode == 0, f'launcher failed:\n{result.stderr[-4000:]}'
    assert 'learning' in result.stderr and 'alongside' in result.stderr
    transitions = [json.loads(line) for line in
                   (out / 'data' / 'transitions.jsonl').read_text().splitlines()]
    used = {t['batch_id']: set() for t in transitions}
    for t in transitions:
        used[t['batch_id']].add(t['policy_version'])
    assert used == {0: {0}, 1: {0}, 2: {1}}
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['time_split']['overlap'] is True
    assert json.loads((out / 'evaluation.json').read_text())['policy_version'] == 3
    assert yaml.safe_load((out / 'params.yaml').read_text())['mt_executor'][
        'ros__parameters']['policy_lag'] == 1
    for name, (graph, pure) in pure_loop_files(out, tmp_path / 'pure').items():
        assert graph == pure, name


def test_a_run_that_ends_with_the_choice_of_its_starts_hands_over_the_kept_best(tmp_path):
    """max_batches = S N: after the last start the learner publishes the kept start's best
    evaluated policy, the final evaluation runs it and scores that start's best again (one
    start state, a deterministic simulator), and the worst of the last 10 is over the kept
    start's own policies, not the last start's."""
    out = tmp_path / 'run'
    result = launch('swingup1', '--iterations', '4', '--episodes', '3', '--seed', '2',
                    '--set', 'independent_starts=2', '--set', 'start_batches=2', '--out', str(out))
    assert result.returncode == 0, f'launcher failed:\n{result.stderr[-4000:]}'
    summary = json.loads((out / 'summary.json').read_text())
    starts = summary['independent_starts']
    kept = starts['chosen']
    with open(out / 'learning_curve.csv', newline='') as f:
        greedy = [float(r['greedy_return']) for r in csv.DictReader(f)]
    assert len(greedy) == 4 and starts['scores'] == pytest.approx([greedy[1], greedy[3]],
                                                                  rel=1e-5)
    assert json.loads((out / 'evaluation.json').read_text())['policy_version'] == 4
    # the curve CSV holds 6 significant digits
    assert summary['final_greedy_return'] == pytest.approx(starts['scores'][kept], rel=1e-5)
    assert summary['worst_of_last_10'] == pytest.approx(
        min(greedy[2 * kept:2 * kept + 2] + [summary['final_greedy_return']]), rel=1e-5)


def test_best_policy_is_kept_and_named_in_the_summary(short_run):
    out, _ = short_run
    summary = json.loads((out / 'summary.json').read_text())
    best = summary['best_policy']
    assert best['file'] == 'policy/best.npz' and (out / 'policy' / 'best.npz').exists()
    # the curve CSV holds 6 significant digits
    assert best['greedy_return'] == pytest.approx(summary['best_greedy_return'], rel=1e-5)
    assert best['version'] >= 1


def test_replaying_best_npz_gives_the_return_it_was_kept_for(short_run, tmp_path):
    out, _ = short_run
    best = json.loads((out / 'summary.json').read_text())['best_policy']
    result = launch('swingup1', '--policy', str(out / best['file']), '--out', str(tmp_path / 'replay'))
    assert result.returncode == 0, result.stderr[-4000:]
    replay = json.loads((tmp_path / 'replay' / 'summary.json').read_text())
    # the swing-up starts from one state and the greedy episode is deterministic
    assert replay['final_greedy_return'] == pytest.approx(best['greedy_return'], rel=1e-5)


def test_run_robot_drives_the_free_running_simulator_with_a_learned_policy(short_run,
                                                                          tmp_path):
    """scripts/run_robot.py end to end: two processes, the ros2_control contract, real time."""
    from mt_executor.policy_check import policy_from_file
    from mt_executor.tasks import make_task
    from test_robot import lockstep_return
    out, _ = short_run
    policy_file = out / json.loads((out / 'summary.json').read_text())['best_policy']['file']
    env = dict(os.environ, ROS_DOMAIN_ID=str(1 + (os.getpid() + 11) % 100))
    result = subprocess.run(
        [sys.executable, str(ROOT / 'scripts' / 'run_robot.py'), 'swingup1', '--policy',
         str(policy_file), '--set', 'balance_duration=1.0', '--out', str(tmp_path / 'robot'),
         # the contract is under test here, not the watchdog (tests/test_robot.py): a
         # loaded machine may stall the simulator's timer for more than 50 ms
         '--state-timeout-ticks', '25'],
        capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr[-4000:]
    robot = json.loads((tmp_path / 'robot' / 'robot_result.json').read_text())
    task = make_task('swingup1', balance_duration=1.0)
    expected = lockstep_return(task, policy_from_file(task, policy_file)[0])
    assert robot['fault'] is None and robot['template_sequence'] == expected.template_sequence
    assert robot['return'] == pytest.approx(expected.episode_return, rel=0.05)
    for name in ('greedy_rollout.csv', 'torques.png', 'animation.gif'):
        assert (tmp_path / 'robot' / name).exists(), name
    assert '"return"' in result.stdout


def test_a_copied_run_folder_resumes_into_the_copy_only(short_run, tmp_path):
    import shutil
    out, _ = short_run
    assert "run_dir: ." in (out / 'params.yaml').read_text(), 'no absolute path in the folder'
    copy = tmp_path / 'copy'
    shutil.copytree(out, copy)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob('*') if p.is_file()}
    result = launch('swingup1', '--resume', str(copy), '--iterations', '3')
    assert result.returncode == 0, result.stderr[-4000:]
    assert len((copy / 'learning_curve.csv').read_text().splitlines()) == 1 + 3
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob('*') if p.is_file()}
    assert after == before, 'resuming the copy changed the original folder'


def test_relative_out_works_from_any_folder_and_resume_refuses_another_task(tmp_path):
    result = launch('swingup1', '--iterations', '1', '--episodes', '2', '--out', 'rel',
                    cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-4000:]
    assert (tmp_path / 'rel' / 'summary.json').exists()
    wrong = launch('swingup2', '--resume', 'rel', cwd=tmp_path)
    assert wrong.returncode != 0
    assert 'is a swingup1 run, not swingup2' in wrong.stderr


def test_sigterm_stops_the_nodes_and_still_writes_the_summary(tmp_path):
    import signal
    import time
    out = tmp_path / 'run'
    env = dict(os.environ, ROS_DOMAIN_ID=str(1 + (os.getpid() + 17) % 100))
    proc = subprocess.Popen([sys.executable, str(ROOT / 'scripts' / 'run_graph.py'), 'swingup1',
                             '--iterations', '5', '--episodes', '2', '--out', str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=ROOT)
    curve = out / 'learning_curve.csv'
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and \
            not (curve.exists() and len(curve.read_text().splitlines()) >= 2):
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)  # a job scheduler's stop
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-3000:]
    assert 'interrupted' in err and (out / 'summary.json').exists()


def test_resume_refuses_a_folder_whose_transitions_were_cut_short(short_run, tmp_path):
    import shutil
    out, _ = short_run
    copy = tmp_path / 'cut'
    shutil.copytree(out, copy)
    log = copy / 'data' / 'transitions.jsonl'
    lines = log.read_text().splitlines(keepends=True)
    log.write_text(''.join(lines[:len(lines) // 2]))  # a partial copy, cut at a line end
    result = launch('swingup1', '--resume', str(copy), '--iterations', '3', timeout=60)
    assert result.returncode == 2
    assert 'lacks' in result.stderr and 'transition(s) of the batches already learned' in \
        result.stderr
    assert len((copy / 'learning_curve.csv').read_text().splitlines()) == 3, 'unchanged'



def test_plot_run_replays_and_animates_a_saved_policy(short_run, tmp_path):
    """`plot_run.py FILE.npz --animate`: the policy's greedy episode, played in one process
    with the run's params.yaml, is the graph's final greedy episode of that policy."""
    import shutil
    out, _ = short_run
    run = tmp_path / 'run'
    shutil.copytree(out, run)
    result = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'plot_run.py'),
                             str(run / 'policy' / 'policy_0002.npz'), '--animate'],
                            capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-4000:]
    replay = run / 'policy' / 'policy_0002-replay'
    assert (replay / 'greedy_rollout.csv').read_text() == (out / 'greedy_rollout.csv').read_text()
    summary = json.loads((replay / 'summary.json').read_text())
    assert summary['replayed_policy'].endswith('policy_0002.npz')
    assert (replay / 'animation.gif').stat().st_size > 5000
    bad = tmp_path / 'not_a_policy.npz'
    bad.write_text('hello')
    result = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'plot_run.py'), str(bad)],
                            capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert result.returncode != 0 and 'is not a policy file' in result.stderr
