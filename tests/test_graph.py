"""The real launcher in a subprocess: three node processes, tiny budgets, a complete run folder.

Most runs are launched a few at a time by conftest.py's `graph_runs` (tests/test_record.py
asserts on them too) and `two_namespaces`; the tests here assert on their folders."""
import csv
import json
import pathlib
import subprocess
import sys

import pytest

from conftest import NODE_NAMES, run_files, script, script_env

ROOT = pathlib.Path(__file__).resolve().parents[1]


def launch(*args, timeout=240, cwd=ROOT):
    return subprocess.run(script('run_graph', *args), capture_output=True, text=True,
                          timeout=timeout, env=script_env(7), cwd=cwd)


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


def test_replaying_the_saved_policy_needs_no_learner(graph_runs):
    replay, result = graph_runs['replay']  # the short run's best.npz
    assert result.returncode == 0, result.stderr[-4000:]
    assert (replay / 'greedy_rollout.csv').exists()
    assert not (replay / 'logs' / 'mt_learner.log').exists()


def test_bad_parameter_is_refused_before_any_node_starts(tmp_path):
    result = launch('swingup1', '--set', 'c2=-1', '--out', str(tmp_path / 'bad'), timeout=60)
    assert result.returncode != 0
    assert 'c2' in result.stderr and '>=' in result.stderr
    assert not (tmp_path / 'bad' / 'logs').exists()


def test_interrupted_run_resumes_without_losing_data(graph_runs):
    out, interrupted = graph_runs['interrupted']  # Ctrl-C after the first batch was learned
    assert interrupted.returncode == 130, interrupted.stderr[-3000:]
    assert '--resume' in interrupted.stderr
    received = len((out / 'data' / 'transitions.jsonl').read_text().splitlines())
    assert received > 0

    copy, result = graph_runs['resumed']  # a copy of it, resumed to 3 batches
    assert result.returncode == 0, result.stderr[-4000:]
    with open(copy / 'learning_curve.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    assert [int(r['iteration']) for r in rows] == [1, 2, 3]
    assert int(rows[-1]['episodes']) == 9, '3 batches x (2 + 1) episodes, none counted twice'
    episodes = (copy / 'data' / 'episodes.jsonl').read_text().splitlines()
    assert len({json.loads(line)['episode_id'] for line in episodes}) == 9
    assert len((copy / 'data' / 'transitions.jsonl').read_text().splitlines()) >= received
    assert (copy / 'policy' / 'policy_0003.npz').exists()


def pure_loop_files(out, pure):
    """The run folder ``out`` repeated by mt_run/pure_loop.py (the same cores, no ROS) from
    its own params.yaml into ``pure``; returns {file: (graph text, pure text)} of the data."""
    import yaml
    from mt_run import pure_loop
    params = {}
    for name, section in yaml.safe_load((out / 'params.yaml').read_text()).items():
        if name != 'run_graph':  # the launcher's own choices
            params.update(section['ros__parameters'])
    pure_loop.run(params, pure)
    names = ('data/transitions.jsonl', 'data/episodes.jsonl', 'greedy_rollout.csv')
    return {n: ((out / n).read_text(), (pure / n).read_text()) for n in names}


def test_two_namespaces_share_a_domain_without_crosstalk(two_namespaces, tmp_path):
    """Two graphs at once in one ROS domain, /a and /b (b with a heavier rod), each give
    exactly their own run: the data of the in-process loop of their own parameters, so not
    one message of the other graph was taken. A third graph in /a is refused meanwhile.
    /a runs the simulator and the executor in a process each, /b (the default) in one: the
    ROS graph shows the same nodes either way, and the data are the same cores' data."""
    root, nodes, third = two_namespaces['root'], two_namespaces['nodes'], two_namespaces['third']
    iterations, episodes = {'a': 2, 'b': 8}, {'a': 3, 'b': 3}
    assert two_namespaces['a_was_running'] and third.returncode == 2, third.stderr[-2000:]
    assert 'under namespace /a' in third.stderr and not (root / 'c').exists()
    for ns in iterations:  # composed or not, the ros2 CLI sees the three nodes
        assert nodes[ns] >= {f'/{ns}/{node}' for node in NODE_NAMES}, \
            f'/{ns}: {sorted(nodes[ns])}'
    assert (root / 'a' / 'logs' / 'mt_sim.log').exists()
    assert (root / 'b' / 'logs' / 'mt_sim+mt_executor.log').exists()
    for ns, result in two_namespaces['runs'].items():
        err = result.stderr
        assert result.returncode == 0, f'/{ns}:\n{err[-4000:]}'
        assert f'under namespace /{ns}' in err and f'/{ns}/mt/state_batch' in err
        out = root / ns
        summary = json.loads((out / 'summary.json').read_text())
        assert summary['namespace'] == f'/{ns}' and summary['iterations'] == iterations[ns]
        assert summary['episodes'] == iterations[ns] * (episodes[ns] + 1), \
            f'/{ns}: batches x (L + 1) episodes'
        for name, (graph, pure) in pure_loop_files(out, tmp_path / f'pure-{ns}').items():
            assert graph == pure, f'/{ns}: {name} differs from its own in-process run'
    assert summary['parameters']['link_mass'] == [1.5] and summary['optimal_return'] is None


def test_same_seed_same_run(short_run, two_namespaces):
    """Lockstep makes the whole graph deterministic: same data, curve and greedy rollout
    (/a's run is the short run's, not recorded, in a namespace, not composed)."""
    out, _ = short_run
    again, result = two_namespaces['root'] / 'a', two_namespaces['runs']['a']
    assert result.returncode == 0, result.stderr[-4000:]
    for name in ('data/transitions.jsonl', 'data/episodes.jsonl', 'greedy_rollout.csv'):
        assert (out / name).read_text() == (again / name).read_text(), name
    strip = lambda path: [line.rsplit(",", 1)[0] for line in path.read_text().splitlines()]  # noqa: E731
    assert strip(out / 'learning_curve.csv') == strip(again / 'learning_curve.csv')


def test_pure_loop_gives_the_graphs_data_curve_and_rollout(short_run, tmp_path):
    """mt_run/pure_loop.py (used by the comparison benchmarks) runs the same cores without
    ROS: with the graph's own params.yaml it reproduces its run exactly."""
    import yaml
    from mt_run import pure_loop
    out, _ = short_run
    params = {}
    for section in yaml.safe_load((out / 'params.yaml').read_text()).values():
        params.update(section['ros__parameters'])
    pure = tmp_path / 'pure'
    result = pure_loop.run(params, pure)
    assert [r['iteration'] for r in result['curve']] == [1, 2]
    for name in ('data/transitions.jsonl', 'data/episodes.jsonl', 'greedy_rollout.csv'):
        assert (out / name).read_text() == (pure / name).read_text(), name
    strip = lambda path: [line.rsplit(",", 1)[0] for line in path.read_text().splitlines()]  # noqa: E731
    assert strip(out / 'learning_curve.csv') == strip(pure / 'learning_curve.csv')
    graph_eval = json.loads((out / 'evaluation.json').read_text())
    assert graph_eval == result['evaluation']


def test_overlap_runs_batch_k_with_policy_k_minus_1_as_the_pure_loop_does(graph_runs,
                                                                         tmp_path):
    """--overlap: batch k runs with version k - 1 while the learner learns from batch k - 1;
    the pure loop with the same policy_lag gives the same data, so the run is as deterministic
    as one without the overlap."""
    import yaml
    out, result = graph_runs['overlap']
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


def test_a_run_that_ends_with_the_choice_of_its_starts_hands_over_the_kept_best(graph_runs):
    """max_batches = S N: after the last start the learner publishes the kept start's best
    evaluated policy, the final evaluation runs it and scores that start's best again (one
    start state, a deterministic simulator), and the worst of the last 10 is over the kept
    start's own policies, not the last start's."""
    out, result = graph_runs['starts']  # 4 batches, seed 2, two starts of 2 batches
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


def test_best_policy_is_kept_named_in_the_summary_and_is_the_final_one(short_run):
    """After the last batch the learner publishes its best evaluated policy as the final
    one: the final evaluation scores that policy's greedy return again."""
    out, _ = short_run
    summary = json.loads((out / 'summary.json').read_text())
    best = summary['best_policy']
    assert best['file'] == 'policy/best.npz' and (out / 'policy' / 'best.npz').exists()
    # the curve CSV holds 6 significant digits
    assert best['greedy_return'] == pytest.approx(summary['best_greedy_return'], rel=1e-5)
    assert best['version'] >= 1
    assert json.loads((out / 'evaluation.json').read_text())['policy_version'] == 2
    assert summary['final_greedy_return'] == pytest.approx(best['greedy_return'], rel=1e-5)


def test_replaying_best_npz_gives_the_return_it_was_kept_for(short_run, graph_runs):
    out, _ = short_run
    best = json.loads((out / 'summary.json').read_text())['best_policy']
    folder, result = graph_runs['replay']
    assert result.returncode == 0, result.stderr[-4000:]
    assert result.args[result.args.index('--policy') + 1] == str(out / best['file'])
    replay = json.loads((folder / 'summary.json').read_text())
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
    result = subprocess.run(
        script('run_robot', 'swingup1', '--policy', policy_file, '--set',
               'balance_duration=1.0', '--out', tmp_path / 'robot',
               # the contract is under test here, not the watchdog (tests/test_robot.py): a
               # loaded machine may stall the simulator's timer for more than 50 ms
               '--state-timeout-ticks', '25'),
        capture_output=True, text=True, timeout=120, env=script_env(11))
    assert result.returncode == 0, result.stderr[-4000:]
    robot = json.loads((tmp_path / 'robot' / 'robot_result.json').read_text())
    task = make_task('swingup1', balance_duration=1.0)
    expected = lockstep_return(task, policy_from_file(task, policy_file)[0])
    assert robot['fault'] is None and robot['template_sequence'] == expected.template_sequence
    assert robot['return'] == pytest.approx(expected.episode_return, rel=0.05)
    for name in ('greedy_rollout.csv', 'torques.png', 'animation.gif'):
        assert (tmp_path / 'robot' / name).exists(), name
    assert '"return"' in result.stdout


def test_a_copied_run_folder_resumes_into_the_copy_only(graph_runs):
    out, _ = graph_runs['interrupted']
    assert "run_dir: ." in (out / 'params.yaml').read_text(), 'no absolute path in the folder'
    copy, result = graph_runs['resumed']
    assert result.returncode == 0, result.stderr[-4000:]
    assert len((copy / 'learning_curve.csv').read_text().splitlines()) == 1 + 3
    assert run_files(out) == graph_runs['interrupted_files'], \
        'resuming the copy changed the original folder'


def test_relative_out_works_from_any_folder_and_resume_refuses_another_task(two_namespaces):
    root, result = two_namespaces['root'], two_namespaces['runs']['a']  # --out a, from root
    assert result.returncode == 0, result.stderr[-4000:]
    assert (root / 'a' / 'summary.json').exists()
    wrong = launch('swingup2', '--resume', 'a', cwd=root)
    assert wrong.returncode != 0
    assert 'is a swingup1 run, not swingup2' in wrong.stderr


def test_sigterm_stops_the_nodes_and_still_writes_the_summary(graph_runs):
    out, result = graph_runs['stopped']  # a job scheduler's stop after the first batch
    assert result.returncode == 130, result.stderr[-3000:]
    assert 'interrupted' in result.stderr and (out / 'summary.json').exists()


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
    result = subprocess.run(script('plot_run', run / 'policy' / 'policy_0002.npz',
                                   '--animate'),
                            capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-4000:]
    replay = run / 'policy' / 'policy_0002-replay'
    assert (replay / 'greedy_rollout.csv').read_text() == (out / 'greedy_rollout.csv').read_text()
    summary = json.loads((replay / 'summary.json').read_text())
    assert summary['replayed_policy'].endswith('policy_0002.npz')
    assert (replay / 'animation.gif').stat().st_size > 5000
    bad = tmp_path / 'not_a_policy.npz'
    bad.write_text('hello')
    result = subprocess.run(script('plot_run', bad), capture_output=True, text=True,
                            timeout=60, cwd=ROOT)
    assert result.returncode != 0 and 'is not a policy file' in result.stderr
