"""run_graph.py's parameter handling (mt_run/parameters.py) and what its launcher does around
the nodes (mt_run/launcher.py), without starting nodes."""
import json
import os
import pathlib
import sys

import pytest

from conftest import assert_imports_without_rclpy

from mt_executor.tasks import make_task
from mt_learner.config import config_from_parameters
from mt_learner.policy import Policy, write_policy_file
from mt_run import launcher, parameters

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'


def build(task, **choices):
    return parameters.build_parameters(CONFIG, task, **choices)


def learner_config(task, **choices):
    flat = parameters.run_parameters(CONFIG, task, **choices)
    return config_from_parameters(flat, bool(flat['flat']), flat['beta'])


def test_flat_gets_flat_lawer_settings_whatever_the_task_file_says():
    # config/swingup1.yaml's learner section asks for the tree kernel and interpolation
    mt = learner_config('swingup1')
    assert mt.kernel == 'tree' and mt.interpolate and mt.weighting == 'optimized'
    flat = learner_config('swingup1', flat=True)
    assert flat.kernel == 'gauss' and flat.weighting == 'tau' and flat.tau == 4.0
    assert not flat.interpolate


def test_flat_gets_the_task_file_s_run_procedure_too():
    # config/swingup2.yaml begins each run with independent starts: flat LAWER as well
    mt = learner_config('swingup2')
    flat = learner_config('swingup2', flat=True)
    assert mt.independent_starts > 1 and flat.weighting == 'tau' and not flat.double_estimator
    assert (flat.independent_starts, flat.start_batches) == (mt.independent_starts,
                                                             mt.start_batches)


def test_a_run_shorter_than_the_task_file_s_starts_has_one_start(capsys):
    """The task file's starts need S N iterations; a shorter run (a quick look, a test) has
    one start and says so, as does one with --overlap (each batch of a start must run the
    policy learned just before it); a run of exactly S N ends with the choice (its final
    policy is the kept start's best); starts given with --set are refused instead (below)."""
    full = learner_config('swingup2')
    needed = full.independent_starts * full.start_batches
    assert full.independent_starts > 1
    assert learner_config('swingup2', iterations=needed).independent_starts == \
        full.independent_starts
    capsys.readouterr()
    short = learner_config('swingup2', iterations=needed - 1)
    assert short.independent_starts == 1
    assert f'need {needed} iterations; this run of {needed - 1} has one start' in \
        capsys.readouterr().err
    overlapping = learner_config('swingup2', overlap=True)
    assert overlapping.independent_starts == 1
    assert 'need a run without --overlap; this one has one start' in capsys.readouterr().err


def test_explicit_choices_still_win_over_the_flat_settings():
    cfg = learner_config('swingup1', flat=True, kernel='tree', sets=['n_min=5'])
    assert cfg.kernel == 'tree' and cfg.n_min == 5 and cfg.weighting == 'tau'


def test_any_learner_setting_can_be_set_even_if_the_task_file_does_not_list_it():
    cfg = learner_config('swingup1_random', sets=['double_estimator=true', 'n_opt=1000', 'eta=2'])
    assert cfg.double_estimator is True and cfg.n_opt == 1000 and cfg.eta == 2.0


def test_an_integer_list_setting_stays_integers_when_set():
    """template_n_min is a ROS integer array: --set must not turn it into doubles."""
    cfg = learner_config('balance2_random', sets=['template_n_min=[0,40]'])
    assert cfg.template_n_min == (0, 40)
    params = build('balance2_random', sets=['template_n_min=[0,40]'])
    assert params['mt_learner']['ros__parameters']['template_n_min'] == [0, 40]
    assert all(type(v) is int for v in params['mt_learner']['ros__parameters']['template_n_min'])


def test_overlap_gives_the_executor_a_policy_lag_of_1_and_the_default_none():
    def executor(**choices):
        return build('swingup1', **choices)['mt_executor']['ros__parameters']
    assert 'policy_lag' not in executor()  # the node's default: 0, the paper's
    assert executor(overlap=True)['policy_lag'] == 1
    assert executor(sets=['policy_lag=2'])['policy_lag'] == 2


def policy_file(path, task='swingup1', flat=False, sets=None, recorded=None):
    """``path``: a policy file of ``task`` (its initial distributions) as the learner of a
    run with --set ``sets`` writes it (None: one written before files recorded their robot
    and task); ``recorded``: the task name it records."""
    meta, arrays = Policy.initial(make_task(task, flat=flat).template_specs()).to_arrays()
    origin = {} if sets is None else {'origin': json.loads(
        build(task, flat=flat, sets=sets)['/**']['ros__parameters']['policy_origin'])}
    write_policy_file(path, meta, arrays, version=1, task=recorded or task, **origin)
    return path


def damaged_policy_files(folder) -> dict:
    """name -> a policy file damaged as files are: not a zip, empty, truncated, a flipped
    byte in the compressed data, meta that is a list."""
    good = policy_file(folder / 'good.npz').read_bytes()
    flipped = bytearray(good)
    flipped[200] ^= 0xFF  # inside the compressed meta: a bad CRC or a broken deflate stream
    damaged = {'not_a_zip': b'not a policy', 'empty': b'', 'truncated': good[:len(good) // 2],
               'bit_flipped': bytes(flipped)}
    files = {}
    for name, content in damaged.items():
        files[name] = folder / f'{name}.npz'
        files[name].write_bytes(content)
    import zipfile
    import numpy as np
    files['meta_a_list'] = folder / 'meta_a_list.npz'
    with zipfile.ZipFile(files['meta_a_list'], 'w') as z, z.open('__meta__.npy', 'w') as f:
        np.lib.format.write_array(f, np.array('[1, 2]'))
    return files


def refused(argv, cwd=ROOT, **environment):
    """run_graph.py's exit code and stderr for ``argv`` (it must stop before any node);
    ``environment``: variables of its environment (ROS_DOMAIN_ID: this test's own)."""
    import subprocess
    env = {**os.environ, 'ROS_DOMAIN_ID': str(1 + (os.getpid() + 29) % 100), **environment}
    result = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'run_graph.py'), *argv],
                            capture_output=True, text=True, timeout=60, env=env, cwd=cwd)
    assert 'starting nodes' not in result.stderr, result.stderr[-2000:]
    return result.returncode, result.stderr.strip().splitlines()[-1]


def refusal(call) -> str:
    """The one line a refused choice exits with (SystemExit, or ValueError from a check of the
    command line). run_graph.py prints it as ``run_graph.py: error: LINE`` with exit status 2
    (`launcher.refusing_main`, argparse), and every refusal comes before run_graph.run starts
    a node (the command-line cases above check that end to end)."""
    with pytest.raises((SystemExit, ValueError)) as stop:
        call()
    line = stop.value.code if isinstance(stop.value, SystemExit) else str(stop.value)
    assert isinstance(line, str) and '\n' not in line, line
    return line


def test_a_refusal_is_one_line_and_exit_status_2_from_the_command_line(tmp_path):
    """One case of each kind end to end (the in-process tables below have them all)."""
    old = tmp_path / 'old'
    (old / 'data').mkdir(parents=True)
    truncated = damaged_policy_files(tmp_path)['truncated']
    heavy = policy_file(tmp_path / 'heavy.npz', sets=['link_mass=[1.5]'])
    for argv, text, env in [
            (['swingup1', '--seed', '-1'], '--seed must be in 0', {}),
            (['swingup1', '--domain-id', '300'], '--domain-id must be in 0 .. 101', {}),
            (['swingup1', '--set', 'lam=abc'], 'bad learner parameter: lam', {}),
            (['swingup1', '--out', str(old)], 'holds the data of another run', {}),
            (['swingup1', '--set', 'seed=abc'], 'seed must be an integer', {}),
            (['swingup1', '--policy', str(truncated)], 'is not a policy file', {}),
            (['swingup1', '--policy', str(heavy)], 'link_mass [1.5] (here [1.0])', {}),
            (['swingup1', '--force'], '--force is for --policy', {}),
            (['swingup1', '--namespace', 'a' * 230], 'give one of at most 208 characters', {}),
            (['swingup1'], 'ROS_DOMAIN_ID=\'abc\' in the environment is not a ROS domain id',
             {'ROS_DOMAIN_ID': 'abc'}),
            (['swingup1'], 'write ROS_DOMAIN_ID=44', {'ROS_DOMAIN_ID': '044'})]:
        code, line = refused(argv, **env)
        assert code == 2 and line.startswith('run_graph.py: error:') and text in line, line


def test_a_refused_input_becomes_one_line_and_exit_status_2(capsys):
    def refuse(args):
        raise SystemExit('bad choice')
    assert launcher.refusing_main('run_graph.py', refuse, lambda: None) == 2
    assert capsys.readouterr().err == 'run_graph.py: error: bad choice\n'
    with pytest.raises(SystemExit) as stop:  # an exit with a status (argparse's) is kept
        launcher.refusing_main('run_graph.py', lambda args: sys.exit(3), lambda: None)
    assert stop.value.code == 3


def test_bad_command_lines_are_refused_with_one_line_before_any_node_starts(tmp_path):
    bad_npz = tmp_path / 'bad.npz'
    bad_npz.write_bytes(b'not a policy')
    old = tmp_path / 'old'
    (old / 'data').mkdir(parents=True)
    cases = [(lambda: parameters.check_choices(seed=-1), '--seed must be in 0'),
             (lambda: launcher.check_domain_id(-1), '--domain-id must be in 0 .. 101'),
             (lambda: launcher.check_domain_id(300), '--domain-id must be in 0 .. 101'),
             (lambda: build('swingup1', sets=['lam=abc']), 'bad learner parameter: lam'),
             (lambda: build('swingup1', sets=['kernel=bogus']), 'bad learner parameter: kernel'),
             (lambda: build('swingup1', sets=['n_min=-5']), 'bad learner parameter: n_min'),
             (lambda: build('swingup1', sets=['template_n_min=[0,1]']),
              'bad learner parameter: template_n_min entries must be 0'),
             (lambda: build('swingup1', policy=bad_npz), '--policy:'),
             (lambda: build('swingup1', iterations=20,
                            sets=['independent_starts=3', 'start_batches=10']),
              'max_batches 20 ends the run before it chooses among its 3 independent starts'),
             (lambda: build('swingup1', overlap=True,
                            sets=['independent_starts=2', 'start_batches=2']), 'drop --overlap'),
             (lambda: launcher.check_run_dir(old, 'swingup1', False),
              'holds the data of another run'),
             (lambda: build('swingup1', sets=['episodes=0']), 'episodes'),
             (lambda: build('swingup1', sets=['joint_state_env=51']), 'joint_state_env must be'),
             (lambda: launcher.check_writable(bad_npz / 'run'), 'cannot write the run folder'),
             (lambda: build('swingup1', sets=['link_mass=[-1.5]']),
              'bad robot parameter: pendulum1: link_mass must be > 0'),
             (lambda: build('swingup2', sets=['link_length=[1.0]']),
              'bad robot parameter: pendulum2: link_length must have 2 entries'),
             (lambda: build('swingup1', sets=['joint_lower=[-1.0]']), 'continuous joints'),
             (lambda: build('swingup1', sets=['policy_lag=-1']),
              'bad mt_executor parameter: policy_lag must be in 0 .. 1000, got -1'),
             (lambda: launcher.normal_namespace('2a'), '--namespace must be a ROS name'),
             # values the nodes would refuse only once started (exit 1, after the nodes)
             (lambda: build('swingup1', sets=['joint_state_env=abc']),
              'bad mt_sim parameter: joint_state_env must be an integer, got \'abc\''),
             (lambda: build('swingup1', sets=['marker_rate=abc']),
              'bad mt_sim parameter: marker_rate must be a finite number, got \'abc\''),
             (lambda: build('swingup1', sets=['marker_rate=-1']), 'marker_rate must be in 0'),
             (lambda: build('swingup1', sets=['max_batches=-5']),
              'bad mt_executor parameter: max_batches must be in -1 .. 1000000000, got -5'),
             (lambda: build('swingup1', sets=['seed=abc']),
              'bad mt_executor parameter: seed must be an integer, got \'abc\''),
             (lambda: build('swingup1', sets=['seed=-3']), 'seed must be in 0 .. 2147483647'),
             (lambda: build('swingup1', sets=['task=swingup2']),
              '--set task=swingup2: the task is the command line\'s first argument'),
             (lambda: parameters.robot_parameters(CONFIG, 'swingup1', sets=['task=swingup2']),
              'the task is the command line\'s first argument'),
             (lambda: parameters.robot_parameters(CONFIG, 'swingup1', sets=['seed=abc']),
              'seed must be an integer'),
             # names longer than ROS takes: a file name too long for the lock (300), or
             # nodes that crash on their service names (230)
             (lambda: launcher.normal_namespace('a' * 230),
              '(/mt_executor/set_parameters_atomically) would be 269, ROS allows 247; give one '
              'of at most 208 characters'),
             (lambda: launcher.normal_namespace('a' * 300), 'would be 339, ROS allows 247'),
             (lambda: launcher.check_shell_domain_id('abc'),
              'ROS_DOMAIN_ID=\'abc\' in the environment is not a ROS domain id'),
             (lambda: launcher.check_shell_domain_id('-1'), 'is not a ROS domain id'),
             (lambda: launcher.check_shell_domain_id('300'),
              'ROS_DOMAIN_ID in the environment must be in 0 .. 101 or 215 .. 232'),
             (lambda: launcher.check_free_space(tmp_path, need=10**18),
              'MB free on the disk of')]
    for k, (call, text) in enumerate(cases):
        line = refusal(call)
        assert text in line, (k, line)


def test_a_policy_for_another_task_or_method_or_a_damaged_file_is_refused_before_any_node(
        tmp_path):
    """Checked by the launcher, not first by the executor once the nodes run (exit 1)."""
    swingup2 = policy_file(tmp_path / 'swingup2.npz', task='swingup2')
    flat = policy_file(tmp_path / 'flat.npz', flat=True)
    templates = policy_file(tmp_path / 'templates.npz')
    cases = [(lambda: build('swingup1', policy=swingup2),
              "--policy: it is for task 'swingup2', not 'swingup1'"),
             (lambda: build('swingup1', policy=flat),
              '--policy: it has 1 templates (u), swingup1 has 6 (m0, m1, m2, m3, m4, m5)'),
             (lambda: build('swingup1', flat=True, policy=templates),
              '--policy: it has 6 templates (m0, m1, m2, m3, m4, m5), swingup1 (flat) has 1 (u)'),
             (lambda: parameters.robot_parameters(CONFIG, 'swingup1', policy=flat),
              '--policy: it has 1 templates')]
    for name, path in damaged_policy_files(tmp_path).items():
        cases.append((lambda path=path: build('swingup1', policy=path),
                      f'--policy: {path} is not a policy file written by the learner'))
    for k, (call, text) in enumerate(cases):
        line = refusal(call)
        assert text in line, (k, line)
    assert build('swingup1', flat=True, policy=flat)['mt_executor']['ros__parameters'][
        'policy_file'] == str(flat)


def test_a_policy_learned_for_another_robot_or_task_setting_is_refused_unless_forced(
        tmp_path, capsys):
    """Policy files record the robot and the task settings they were learned for; replaying
    one elsewhere is refused naming the differences, --force replays it with a warning, and
    a file written before they recorded it replays with a note."""
    heavy = policy_file(tmp_path / 'heavy.npz', sets=['link_mass=[1.5]', 'c2=0.075'])
    line = refusal(lambda: build('swingup1', policy=heavy))
    assert line.startswith(f'--policy {heavy} was learned for another robot or task setting: ')
    assert 'link_mass [1.5] (here [1.0])' in line and 'c2 0.075 (here 0.025)' in line
    assert 'link_inertia [0.125] (here [0.08333333333333333])' in line  # a heavier rod
    assert 'give --force to replay it here anyway' in line
    assert 'link_length' not in line and 'beta' not in line, 'only what differs'
    line = refusal(lambda: parameters.robot_parameters(CONFIG, 'swingup1', policy=heavy))
    assert 'link_mass [1.5] (here [1.0])' in line and '--force' in line
    capsys.readouterr()
    replay = build('swingup1', policy=heavy, force=True)
    assert replay['mt_executor']['ros__parameters']['policy_file'] == str(heavy)
    assert 'warning: replaying' in capsys.readouterr().err
    parameters.robot_parameters(CONFIG, 'swingup1', policy=heavy, force=True)
    assert 'link_mass [1.5] (here [1.0])' in capsys.readouterr().err
    # where it was learned it replays without a word
    build('swingup1', policy=heavy, sets=['link_mass=[1.5]', 'c2=0.075'])
    assert capsys.readouterr().err == ''
    # another torque limit: named as well
    line = refusal(lambda: build('swingup1', policy=policy_file(
        tmp_path / 'strong.npz', sets=['torque_limit=[5.0]'])))
    assert 'torque_limit [5.0] (here [3.0])' in line
    old = policy_file(tmp_path / 'old.npz')
    build('swingup1', policy=old)
    assert 'the robot cannot be checked' in capsys.readouterr().err


def test_the_run_s_policy_origin_names_its_robot_and_task_for_its_policy_files():
    """What the learner records in every policy file: the robot as the simulator builds it
    (a changed mass changes the rod's inertia) and the task's settings."""
    origin = json.loads(build('swingup2', flat=True, sets=['link_mass=[1.5,1]', 'c1=2'])[
        '/**']['ros__parameters']['policy_origin'])
    assert origin == {
        'robot': {'name': 'pendulum2', 'link_length': [1.0, 1.0], 'link_mass': [1.5, 1.0],
                  'link_com': [0.5, 0.5], 'link_inertia': [1.5 / 12, 1 / 12],
                  'torque_limit': [6.0, 3.0], 'gravity': 9.81},
        'task': {'name': 'swingup2', 'c1': 2.0, 'c2': 0.025, 'beta': 0.2,
                 'control_period': 0.01, 'flat': True}}


def test_the_shell_s_ros_domain_id_is_checked_and_a_leading_zero_is_refused(monkeypatch):
    """ROS reads ROS_DOMAIN_ID=044 as octal (domain 36) while the launcher would lock and
    probe 44: refused, so that the nodes and every ROS tool of the shell agree with it."""
    line = refusal(lambda: launcher.check_shell_domain_id('044'))
    assert line == ('ROS_DOMAIN_ID=044 in the environment has a leading 0, which ROS reads as '
                    'octal (domain 36): write ROS_DOMAIN_ID=44, or give --domain-id 44')
    for good in ('0', '7', '44', '232'):
        launcher.check_shell_domain_id(good)
    monkeypatch.setenv('ROS_DOMAIN_ID', '')  # empty: unset, domain 0 (as ROS reads it)
    assert launcher.ros_environment(None)[1] == '0'
    monkeypatch.setenv('ROS_DOMAIN_ID', '044')
    assert launcher.ros_environment(44) == (dict(os.environ, ROS_DOMAIN_ID='44'), '44'), \
        '--domain-id replaces the shell\'s'
    assert 'write ROS_DOMAIN_ID=44' in refusal(lambda: launcher.ros_environment(None))


def test_the_longest_namespace_allowed_is_the_longest_ros_takes(context, tmp_path):
    """The limit of `normal_namespace` is ROS's own: every node of the graph starts with the
    longest namespace allowed, and not with one character more."""
    import rclpy
    longest = 'a' * 208
    assert max(len(name) for name in launcher.graph_names('/' + longest)) == \
        launcher.MAX_NAME_LENGTH == 247
    assert launcher.normal_namespace(longest) == '/' + longest
    for node in ('mt_sim', 'mt_executor', 'mt_learner', launcher.RECORDER):
        rclpy.create_node(node, namespace='/' + longest, context=context).destroy_node()
    with pytest.raises(Exception):  # rclpy's InvalidServiceNameException
        rclpy.create_node('mt_executor', namespace='/' + longest + 'a', context=context)
    assert 'give one of at most 208' in refusal(lambda: launcher.normal_namespace(longest + 'a'))
    run = tmp_path / 'run'  # a resumed run's own, from an edited params.yaml
    run.mkdir()
    (run / 'params.yaml').write_text('run_graph:\n  ros__parameters:\n    namespace: /'
                                     + 'a' * 300 + '\n')
    assert 'give one of at most 208' in refusal(lambda: launcher.run_namespace(None, run))


def test_a_run_needs_room_on_its_disk(tmp_path, monkeypatch):
    monkeypatch.setattr(launcher, 'MIN_FREE_BYTES', 10**18)
    line = refusal(lambda: launcher.check_writable(tmp_path / 'new' / 'run'))
    assert line.startswith('only ') and 'MB free on the disk of' in line and \
        'a run needs 1000000000000 MB' in line
    assert not (tmp_path / 'new').exists(), 'refused before the folder is made'
    monkeypatch.setattr(launcher, 'MIN_FREE_BYTES', 1)
    launcher.check_writable(tmp_path / 'new' / 'run')


def test_the_robot_is_set_from_the_command_line_and_listed_when_a_name_is_unknown():
    params = build('swingup2', sets=['link_mass=[1.5,1]', 'link_com=0.3'])
    sim = params['mt_sim']['ros__parameters']
    assert sim['link_mass'] == [1.5, 1.0] and sim['link_com'] == [0.3, 0.3]
    assert 'link_inertia' not in sim, 'left to the simulator: the rods of the given masses'
    line = refusal(lambda: build('swingup1', sets=['mass=2']))
    assert all(name in line for name in ('link_mass', 'link_inertia', 'link_com'))


def test_a_second_launcher_in_a_locked_domain_is_refused_at_once(tmp_path):
    lock = launcher.lock_domain('97')
    try:
        code, line = refused(['swingup1', '--domain-id', '97', '--out', str(tmp_path / 'r')])
        assert code == 2 and 'another run_graph.py runs in ROS_DOMAIN_ID 97' in line
        assert not (tmp_path / 'r').exists(), 'nothing was written'
    finally:
        lock.close()


def test_namespaces_are_ros_names_and_a_resumed_run_keeps_its_own(tmp_path):
    assert [launcher.normal_namespace(s) for s in ('a', '/a', 'a_1/b', '', '/')] == \
        ['/a', '/a', '/a_1/b', '', '']
    for bad in ('1a', 'a-b', 'a b', 'a//b', 'ä'):
        with pytest.raises(ValueError, match='letters, digits and underscores'):
            launcher.normal_namespace(bad)
    run = tmp_path / 'run'
    run.mkdir()
    (run / 'params.yaml').write_text('run_graph:\n  ros__parameters:\n    namespace: /a\n')
    assert launcher.run_namespace(None, run) == '/a'  # --resume RUN
    assert launcher.run_namespace(launcher.normal_namespace('b'), run) == '/b'
    assert launcher.run_namespace(None, None) == ''


def test_the_domain_lock_and_probe_are_per_namespace():
    import rclpy
    from rclpy.context import Context
    domain = os.environ['ROS_DOMAIN_ID']  # this test process's own (conftest.py)
    lock = launcher.lock_domain('96', '/a')
    try:
        other = launcher.lock_domain('96', '/b')  # another namespace: not refused
        other.close()
        with pytest.raises(SystemExit, match='96 under namespace /a .*--namespace NS'):
            launcher.lock_domain('96', '/a')
    finally:
        lock.close()
    context = Context()
    rclpy.init(context=context)
    try:
        sim = rclpy.create_node('mt_sim', namespace='/a', context=context)
        assert launcher.nodes_already_running(domain, '/a') == ['mt_sim']
        assert launcher.nodes_already_running(domain, '/b') == []
        assert launcher.nodes_already_running(domain, '') == []
        sim.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_the_launcher_sums_up_the_nodes_refusals_from_their_exit_lines(tmp_path):
    graph = launcher.Graph(tmp_path, tmp_path / 'params.yaml', {})
    graph.procs = {'mt_sim': None, 'mt_learner': None}
    (tmp_path / 'logs' / 'mt_sim.log').write_text(
        '[mt_sim] step 9: ...\n[mt_sim] counts {"counts": {"applied": 9}, "rejected": {}}\n')
    (tmp_path / 'logs' / 'mt_learner.log').write_text(
        'noise\n[mt_learner] counts {"counts": {"episode": 3, "rejected_episode": 2}, '
        '"rejected": {"rejected_episode": 2}}\n')
    assert graph.refusals() == 'mt_learner: rejected_episode 2'


def test_a_composed_process_reports_both_nodes_and_the_time_split_adds_up(tmp_path):
    graph = launcher.Graph(tmp_path, tmp_path / 'params.yaml', {})
    graph.procs = {launcher.COMPOSED: None, 'mt_learner': None}
    (tmp_path / 'logs' / f'{launcher.COMPOSED}.log').write_text(
        '[mt_executor] counts {"counts": {}, "rejected": {"malformed_state": 1}, '
        '"seconds": {"templates": 2.5}}\n'
        '[mt_sim] counts {"counts": {}, "rejected": {"stale": 4}, "seconds": {"physics": 1.5}}\n')
    (tmp_path / 'logs' / 'mt_learner.log').write_text(
        '[mt_learner] counts {"counts": {}, "rejected": {}, "seconds": {"learning": 4.0}}\n')
    assert graph.refusals() == 'mt_executor: malformed_state 1; mt_sim: stale 4'
    assert graph.time_split(10.0) == {'wall_s': 10.0, 'learning_s': 4.0, 'simulation_s': 1.5,
                                      'templates_s': 2.5, 'messaging_and_waiting_s': 2.0}


def test_the_checks_before_any_node_starts_import_without_rclpy():
    assert_imports_without_rclpy('mt_run.parameters', 'mt_executor.executor_parameters',
                                 'mt_executor.policy_check')


OLD_CURVE = 'iteration,episodes,greedy_return,mean_return,wall_s\n1,4,-8.8976,-20.5,3.0\n'


def old_run_files(folder, names):
    """``folder`` with the files ``names`` of some earlier run (a name without a dot is a
    folder)."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        if '.' in name:
            (folder / name).write_text(OLD_CURVE if name.endswith('.csv') else '{}')
        else:
            (folder / name).mkdir()
    return folder


@pytest.mark.parametrize('names', [('learning_curve.csv', 'policy'), ('learning_curve.csv',),
                                   ('summary.json',), ('evaluation.json',), ('data',),
                                   ('policy',), ('greedy_rollout.csv',)])
def test_out_refuses_a_folder_that_holds_files_of_another_run(tmp_path, names):
    """A run's files are never mixed with another's: --out DIR with any of them but no
    params.yaml (nothing to resume) is refused; with params.yaml, --resume is offered."""
    folder = old_run_files(tmp_path / 'old', names)
    line = refusal(lambda: launcher.check_run_dir(folder, 'swingup1', False))
    shown = ', '.join(name if '.' in name else name + '/' for name in names)
    assert f'holds the data of another run ({shown}) but no params.yaml, so it ' \
        'cannot be resumed; give an empty or new --out' in line, line
    (folder / 'params.yaml').write_text('{}')
    line = refusal(lambda: launcher.check_run_dir(folder, 'swingup1', False))
    assert f'already holds a run; use --resume {folder}' in line
    launcher.check_run_dir(old_run_files(tmp_path / 'other', ['logs']), 'swingup1', False)


def test_out_on_an_old_curve_and_policy_is_refused_before_any_node_starts(tmp_path):
    """The issue's cases: an old learning_curve.csv and policy/ (the old final was reported
    as this run's), and a curve alone (the executor waited for a policy forever)."""
    for k, names in enumerate([('learning_curve.csv', 'policy'), ('learning_curve.csv',)]):
        folder = old_run_files(tmp_path / f'old{k}', names)
        code, line = refused(['swingup1', '--iterations', '1', '--episodes', '1',
                              '--out', str(folder)])
        assert code == 2 and 'cannot be resumed; give an empty or new --out' in line, line
        assert sorted(p.name for p in folder.iterdir()) == sorted(names), 'nothing written'
        assert (folder / 'learning_curve.csv').read_text() == OLD_CURVE


def starts_run(folder):
    """A run folder (params.yaml only) of 4 batches with 2 independent starts of 2."""
    import yaml
    folder.mkdir()
    params = build('swingup1', iterations=4, episodes=1,
                   sets=['independent_starts=2', 'start_batches=2'])
    (folder / 'params.yaml').write_text(yaml.safe_dump(params, sort_keys=False))
    return folder


def test_resume_refuses_overlap_rather_than_ignoring_it(tmp_path):
    """--resume continues the run as it began, with its own policy_lag: --overlap is
    refused (one line, exit 2) like every other change but --iterations."""
    run = starts_run(tmp_path / 'run')
    code, line = refused(['swingup1', '--resume', str(run), '--overlap'])
    assert code == 2 and '--overlap or not included); only --iterations may change' in line


def test_resume_refuses_a_total_that_ends_before_the_choice_as_a_new_run_does(tmp_path):
    run = starts_run(tmp_path / 'run')
    fresh = refusal(lambda: build('swingup1', iterations=3,
                                  sets=['independent_starts=2', 'start_batches=2']))
    resumed = refusal(lambda: launcher.resume_parameters(run, 3))
    assert 'max_batches 3 ends the run before it chooses among its 2 independent starts of 2 ' \
        'batches: give --iterations (max_batches) >= 4' in resumed
    assert fresh.startswith(resumed), (fresh, resumed)
    code, line = refused(['swingup1', '--resume', str(run), '--iterations', '3'])
    assert code == 2 and line.endswith(resumed), line
    params, _ = launcher.resume_parameters(run, 5)
    assert params['mt_executor']['ros__parameters']['max_batches'] == 5
