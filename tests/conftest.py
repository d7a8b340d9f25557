"""Shared test set-up: import the pure cores straight from the source tree, isolate ROS, and
the helpers several test files use (`from conftest import spin_until`: pytest puts tests/ on
sys.path).

The tests need the environment `python scripts/run_tests.py` makes (the venv or a system ROS,
the built workspace's overlay); plain `python -m pytest` is refused at once (see
`pytest_configure`).
"""
import concurrent.futures
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
for package_dir in sorted((ROOT / 'ros_ws' / 'src').iterdir()):
    if (package_dir / 'setup.py').exists() and str(package_dir) not in sys.path:
        sys.path.insert(0, str(package_dir))

# Keep DDS traffic on loopback and away from other runs on this machine.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))

#: set by scripts/_env.py once the environment is complete (its value: the repository root);
#: without it, importing a script re-executes this process and pytest's output is lost
ENV_READY = 'MT_ENV_READY'
REFUSAL = 'run the tests with `python scripts/run_tests.py [pytest arguments]`: it sets up ' \
          'the ROS 2 environment that plain pytest lacks'
TIMEOUT = 60.0  #: [s] cap of every wait for a ROS condition


def pytest_configure(config):
    if os.environ.get(ENV_READY) != str(ROOT):
        raise pytest.UsageError(REFUSAL)


@pytest.fixture
def context():
    """A ROS context of the test's own (node tests): initialised, shut down afterwards."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def spin_until(executor, predicate, timeout=TIMEOUT, period=0.01):
    """Spin ``executor`` until ``predicate()`` holds or ``timeout`` seconds passed (each
    spin_once waits at most ``period``); returns whether it holds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=period)
    return bool(predicate())


def assert_imports_without_rclpy(*modules: str) -> None:
    """Import ``modules`` in a fresh interpreter: a pure core must not pull in rclpy."""
    code = ('import sys\n' + ''.join(f'import {m}\n' for m in modules)
            + 'assert "rclpy" not in sys.modules, "rclpy imported"\n')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)),
                            timeout=60)
    assert result.returncode == 0, result.stderr


def task_sim_node(context, task, **params):
    """The simulator node a graph of ``task`` runs: its robot, batch size and torque limits
    (``params``: further node parameters)."""
    from rclpy.parameter import Parameter
    from mt_sim.sim_node import SimNode
    values = {'robot': task.robot, 'num_envs': task.batch_size(),
              'torque_limit': [float(v) for v in task.torque_limit], **params}
    return SimNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in values.items()])


def script_env(offset: int, base: int = 1, span: int = 100) -> dict:
    """This environment with a ROS domain of its own for a script a test starts: ``base +
    (pid + offset) % span``, not the in-process tests' domain (offset 0 above)."""
    return dict(os.environ, ROS_DOMAIN_ID=str(base + (os.getpid() + offset) % span))


def script(name: str, *args) -> list[str]:
    """The command line of ``scripts/NAME.py ARGS``."""
    return [sys.executable, str(ROOT / 'scripts' / f'{name}.py'), *map(str, args)]


# --- graph runs shared by tests/test_graph.py and tests/test_record.py -------------------
# Each costs seconds of process start-up, so the tests share them; they start at the
# session's first test when a selected test needs them (`_start_graph_runs_early`) and, being
# processes, run beside the other tests, which come first (`LAST`).

_LIVE: set = set()  #: the launchers running now (killed if the session ends first)
_STOP = threading.Event()


def learned_a_batch(out: pathlib.Path) -> bool:
    curve = out / 'learning_curve.csv'
    return curve.exists() and len(curve.read_text().splitlines()) >= 2


def launch_all(launches: dict, logs: pathlib.Path, timeout: float = 300.0) -> dict:
    """Run ``run_graph.py`` once for every entry ``name: (args, offset, cwd, stop)`` at the
    same time, each in a ROS domain of its own (``offset``, see `script_env`); a ``stop``
    signal is sent once the run learned its first batch (after 120 s at the latest). A
    lockstep graph gives the same data however loaded the machine is, so the runs need not
    wait for each other. Returns ``{name: CompletedProcess}`` (a run still going after
    ``timeout`` seconds is killed: its return code tells)."""
    if _STOP.is_set():
        raise RuntimeError('the test session ended')
    logs.mkdir(parents=True, exist_ok=True)
    procs, outs = {}, {}
    for name, (args, offset, cwd, _) in launches.items():
        with open(logs / f'{name}.out', 'w') as out, open(logs / f'{name}.err', 'w') as err:
            procs[name] = subprocess.Popen(script('run_graph', *args), stdout=out, stderr=err,
                                           env=script_env(offset), cwd=cwd)
        _LIVE.add(procs[name])
        outs[name] = pathlib.Path(cwd, args[args.index('--out') + 1]) if '--out' in args \
            else None
    started, signalled = time.monotonic(), set()
    while time.monotonic() < started + timeout and not _STOP.is_set() and \
            any(p.poll() is None for p in procs.values()):
        for name, (_, _, _, stop) in launches.items():
            if stop and name not in signalled and procs[name].poll() is None and (
                    learned_a_batch(outs[name]) or time.monotonic() > started + 120):
                procs[name].send_signal(stop)
                signalled.add(name)
        time.sleep(0.1)
    results = {}
    for name, proc in procs.items():
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        _LIVE.discard(proc)
        results[name] = subprocess.CompletedProcess(
            proc.args, proc.returncode, (logs / f'{name}.out').read_text(),
            (logs / f'{name}.err').read_text())
    return results


def run_files(folder: pathlib.Path) -> dict:
    """{path in ``folder``: bytes} of every file of a run folder."""
    return {p.relative_to(folder): p.read_bytes() for p in folder.rglob('*') if p.is_file()}


#: the plumbing under test needs no 20 s of balancing: an episode ends 1 s into m5
SHORT_EPISODES = ('--set', 'balance_duration=1.0')
SHORT_RUN = ('swingup1', '--iterations', '2', '--episodes', '3', '--seed', '1', *SHORT_EPISODES)


def make_graph_runs(tmp_path_factory) -> dict:
    """The real graph runs (three node processes each) that several tests assert on, as
    {name: (run folder, CompletedProcess)}:

    short        swingup1, 2 batches of 3 + 1 episodes, seed 1, recorded (--record); this
                 and all but /b of `make_two_namespaces` with SHORT_EPISODES
    interrupted  2 batches of 2 + 1, recorded, Ctrl-C (SIGINT) after the first batch

    one after the other (the recorder slows their start; beside other runs a recorded graph
    may start stepping more than 10 s after its simulator, which can crash mt_sim), then
    all at once:

    stopped      5 batches of 2 + 1, SIGTERM after the first batch
    overlap      3 batches of 3 + 1, seed 1, --overlap
    starts       4 batches of 3 + 1, seed 2, two independent starts of 2 batches
    replay       the short run's best.npz replayed, recorded (--policy, --record)
    resumed      a copy of the interrupted run resumed to 3 batches (--resume COPY
                 --iterations 3)

    and ``interrupted_files``, the interrupted folder's files before its copy was resumed.
    """
    import shutil
    root = tmp_path_factory.mktemp('graph_runs')
    results = launch_all({'short': ([*SHORT_RUN, '--record', '--out', str(root / 'short')],
                                    7, ROOT, None)}, root / 'logs')
    results.update(launch_all({'interrupted': (
        ['swingup1', '--iterations', '2', '--episodes', '2', *SHORT_EPISODES, '--record',
         '--out', str(root / 'interrupted')], 13, ROOT, signal.SIGINT)}, root / 'logs'))
    shutil.copytree(root / 'interrupted', root / 'resumed')
    interrupted_files = run_files(root / 'interrupted')
    results.update(launch_all({
        'stopped': (['swingup1', '--iterations', '5', '--episodes', '2', *SHORT_EPISODES,
                     '--out', str(root / 'stopped')], 17, ROOT, signal.SIGTERM),
        'overlap': (['swingup1', '--iterations', '3', '--episodes', '3', '--seed', '1',
                     *SHORT_EPISODES, '--overlap', '--out', str(root / 'overlap')], 31, ROOT,
                    None),
        'starts': (['swingup1', '--iterations', '4', '--episodes', '3', '--seed', '2',
                    *SHORT_EPISODES, '--set', 'independent_starts=2', '--set',
                    'start_batches=2', '--out', str(root / 'starts')], 37, ROOT, None),
        'replay': (['swingup1', '--policy', str(root / 'short' / 'policy' / 'best.npz'),
                    *SHORT_EPISODES, '--record', '--out', str(root / 'replay')], 41, ROOT,
                   None),
        'resumed': (['swingup1', '--resume', str(root / 'resumed'), '--iterations', '3'],
                    43, ROOT, None),
    }, root / 'logs'))
    runs = {name: (root / name, result) for name, result in results.items()}
    return {**runs, 'interrupted_files': interrupted_files}


NODE_NAMES = ('mt_sim', 'mt_executor', 'mt_learner')


def make_two_namespaces(tmp_path_factory) -> dict:
    """Two graphs at once in one ROS domain, /a and /b, and a third one in /a refused while
    /a runs; what the ROS graph showed of each while they ran. /a runs what the short run of
    `make_graph_runs` does (not recorded, its simulator and executor in a process each,
    started from its own folder with a relative --out); /b is composed, 8 batches of a
    heavier rod. Returns the folder ``root`` (root/a, root/b), ``runs`` {ns:
    CompletedProcess}, ``nodes`` {ns: node names seen}, ``third`` and ``a_was_running``."""
    if _STOP.is_set():
        raise RuntimeError('the test session ended')
    root = tmp_path_factory.mktemp('namespaces')
    env = script_env(19)
    runs = {'a': [*SHORT_RUN[1:], '--separate', '--out', 'a'],
            # b (composed) runs 8 batches: several seconds in all, so that the two graphs
            # overlap in the domain
            'b': ['--iterations', '8', '--episodes', '3', '--seed', '1',
                  '--set', 'link_mass=[1.5]', '--out', str(root / 'b')]}
    procs = {ns: subprocess.Popen(
        script('run_graph', 'swingup1', '--namespace', ns, *extra),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=root)
        for ns, extra in runs.items()}
    _LIVE.update(procs.values())
    nodes = {ns: set() for ns in runs}  # what the ROS graph showed of each, while it ran

    def seen_all(ns):
        return nodes[ns] >= {f'/{ns}/{node}' for node in NODE_NAMES}

    def watch_graph():
        # a node of its own in the runs' domain, polling the graph as `ros2 node list` reads
        # it, from the start: a CLI query every few seconds could miss all of /a's short life
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node
        context = Context()
        rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
        node = Node('graph_watcher', context=context)
        try:
            while any(procs[ns].poll() is None and not seen_all(ns) for ns in runs):
                for name, namespace in node.get_node_names_and_namespaces():
                    if namespace.strip('/') in nodes:
                        nodes[namespace.strip('/')].add(f'{namespace}/{name}')
                time.sleep(0.05)
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=context)
    watcher = threading.Thread(target=watch_graph)
    watcher.start()
    try:
        deadline = time.monotonic() + 60
        while not (root / 'a' / 'params.yaml').exists() and time.monotonic() < deadline:
            time.sleep(0.1)  # /a holds its lock from before it writes params.yaml
        third = subprocess.run(script('run_graph', 'swingup1', '--iterations', '1',
                                      '--episodes', '1', '--namespace', 'a',
                                      '--out', root / 'c'),
                               capture_output=True, text=True, timeout=60, env=env, cwd=ROOT)
        a_was_running = procs['a'].poll() is None
        outputs = {ns: p.communicate(timeout=240) for ns, p in procs.items()}
    finally:
        for p in procs.values():
            p.kill()
            p.wait()
            _LIVE.discard(p)
        watcher.join()
    results = {ns: subprocess.CompletedProcess(p.args, p.returncode, *outputs[ns])
               for ns, p in procs.items()}
    return {'root': root, 'runs': results, 'nodes': nodes, 'third': third,
            'a_was_running': a_was_running}


#: Run last, in this order: the graph tests, whose runs go on in the background meanwhile,
#: the fault harness's graph runs, then the tests that want a quiet machine (real-time
#: timers) or ROS domains the background runs may hold (fixed domain locks, sweep.py's
#: domains 60 .. 99).
LAST = ('test_graph.py', 'test_record.py', 'test_chaos.py', 'test_launcher.py',
        'test_robot.py', 'test_sim_node.py', 'test_sweep.py')


def pytest_collection_modifyitems(items):
    rank = {name: k + 1 for k, name in enumerate(LAST)}
    items.sort(key=lambda item: rank.get(item.path.name, 0))  # stable: file order otherwise


_PREFETCHED: dict = {}  #: fixture name -> Future of its value
_MAKERS = {'graph_runs': make_graph_runs, 'two_namespaces': make_two_namespaces}


@pytest.fixture(scope='session', autouse=True)
def _start_graph_runs_early(request, tmp_path_factory):
    """Start the graph runs the selected tests need, in a thread, at the session's first
    test; the fixtures below wait for them."""
    wanted = [name for name in _MAKERS
              if any(name in item.fixturenames for item in request.session.items)]
    if not wanted:
        yield
        return
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)
    for name in wanted:
        _PREFETCHED[name] = pool.submit(_MAKERS[name], tmp_path_factory)
    yield
    _STOP.set()
    for proc in list(_LIVE):
        proc.kill()
    pool.shutdown(wait=True)


def _prefetched(name, tmp_path_factory):
    future = _PREFETCHED.get(name)
    return future.result() if future else _MAKERS[name](tmp_path_factory)


@pytest.fixture(scope='session')
def graph_runs(tmp_path_factory):
    """`make_graph_runs`' runs."""
    return _prefetched('graph_runs', tmp_path_factory)


@pytest.fixture(scope='session')
def two_namespaces(tmp_path_factory):
    """`make_two_namespaces`' runs."""
    return _prefetched('two_namespaces', tmp_path_factory)


@pytest.fixture(scope='session')
def short_run(graph_runs):
    """(run folder, CompletedProcess) of the short recorded swingup1 run (`graph_runs`)."""
    out, result = graph_runs['short']
    assert result.returncode == 0, f'launcher failed:\n{result.stderr[-4000:]}'
    return out, result
