"""Learn a task with the motion-template graph: `python scripts/run_graph.py swingup2`.

Starts the three ROS 2 nodes (simulator, template executor, learner) as separate processes
with the task's parameter file, shows a progress bar with the latest greedy return, stops the
nodes cleanly at the end or on Ctrl-C, and leaves a run folder (default runs/TASK-<time>/):

    learning_curve.csv   iteration,episodes,greedy_return,mean_return,wall_s (one row a batch)
    greedy_rollout*.csv  the final greedy policy, one row per control tick
    summary.json         task, seed, kernel, flat, all parameters, returns, wall time
    params.yaml          the exact ROS 2 parameter file the nodes were started with
                         (--namespace NS: logs/params-in-namespace.yaml, its sections /NS/...)
    policy/, data/       every published policy and the transition log (for --resume)
    logs/                one log file per node
    bag/                 with --record: a rosbag2 bag (MCAP) of every topic of the graph
    *.png                learning curve, torque trajectory with template segments, angles

First use sets everything up (see scripts/_env.py). `--help` lists the options.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import _env

_env.ensure()

import yaml  # noqa: E402  (importable once the environment is set up)

from mt_run import animation as _animate  # noqa: E402
from mt_run import bag as _bag  # noqa: E402
from mt_run import run_folder as _report  # noqa: E402
from mt_executor.tasks import make_task, task_parameters  # noqa: E402
from mt_learner.config import (PARAMETER_FIELDS, LearnerConfig,  # noqa: E402
                               config_from_parameters)
from mt_learner.policy import read_policy_file  # noqa: E402
from mt_learner.starts import RUN_PROCEDURE, Starts  # noqa: E402
from mt_ros.diagnostics import read_exit_lines  # noqa: E402
from mt_sim.robots import ROBOT_PARAMETERS, robot_from_parameters  # noqa: E402

ROOT = _env.ROOT
CONFIG = ROOT / 'config'
#: params.yaml's section of the launcher's own choices (no node has this name): --resume
#: reads the run's namespace there
LAUNCHER = 'run_graph'
NODE_NAMES = ('mt_sim', 'mt_executor', 'mt_learner')
COMPOSED = 'mt_sim+mt_executor'
NODES = {  # process name -> module with main() (a node, or the composed pair)
    'mt_sim': 'mt_sim.sim_node',
    'mt_executor': 'mt_executor.executor_node',
    COMPOSED: 'mt_executor.composed',  # the two above in one process (the default)
    'mt_learner': 'mt_learner.learner_node',
}
RECORDER = 'mt_recorder'  #: the node of mt_run.recorder (--record)
RECORDER_READY_TIMEOUT = 60.0  #: [s] for its subscriptions to exist before the others start
RECORDER_MATCH_TIMEOUT = 30.0  #: [s] for it to be matched with a started node's publishers


def tasks() -> list[str]:
    return sorted(p.stem for p in CONFIG.glob('*.yaml'))


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description='Learn a task by sequencing motion templates (optimized LAWER) '
                    'on a ROS 2 graph of simulator, executor and learner nodes.')
    parser.add_argument('task', choices=tasks(), help='task (a parameter file in config/)')
    parser.add_argument('--iterations', type=int, help='learner updates (batches) to run')
    parser.add_argument('--episodes', type=int,
                        help='exploration episodes L per batch (per start condition)')
    parser.add_argument('--seed', type=int, help='seed of the whole run (default 0)')
    parser.add_argument('--kernel', choices=('tree', 'gauss'), help='state-similarity kernel')
    parser.add_argument('--flat', action='store_true',
                        help='the flat LAWER baseline (one torque every 50 ms) on the same task, '
                             'with flat LAWER\'s learner settings (LearnerConfig.flat(); '
                             '--kernel and --set still apply)')
    parser.add_argument('--out', type=pathlib.Path, help='run folder (default runs/TASK-<time>)')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='any node parameter of the task file, e.g. --set c2=0.075')
    parser.add_argument('--resume', type=pathlib.Path, metavar='DIR',
                        help='continue the run in DIR (stopped or crashed)')
    parser.add_argument('--policy', type=pathlib.Path, metavar='FILE',
                        help='replay a saved policy (greedy, no learning)')
    parser.add_argument('--overlap', action='store_true',
                        help='collect batch k with policy k-1 while the learner learns from '
                             'batch k-1 (not the paper, which collects, then learns; '
                             'executor parameter policy_lag = 1)')
    parser.add_argument('--separate', action='store_true',
                        help='run the simulator and the executor in a process each (by '
                             'default they share one: the same nodes and topics, faster)')
    parser.add_argument('--domain-id', type=int,
                        help='ROS_DOMAIN_ID for the nodes (default: the shell\'s, else 0)')
    parser.add_argument('--namespace', metavar='NS',
                        help='ROS namespace of the nodes and their topics (/NS/mt/...), so that '
                             'graphs in other namespaces can share the ROS domain '
                             '(default: none; --resume: the run\'s)')
    parser.add_argument('--record', action='store_true',
                        help='record every topic of the graph into a rosbag2 bag (MCAP) in '
                             'the run folder, RUN/bag (a resumed run: bag-2, ...)')
    args = parser.parse_args(argv)
    changes = (args.out, args.policy, args.set, args.flat, args.episodes, args.seed, args.kernel)
    if args.resume and any(changes):
        parser.error('--resume continues a run with its own parameters (DIR/params.yaml); '
                     'only --iterations may change the total')
    for name, value in (('--iterations', args.iterations), ('--episodes', args.episodes)):
        if value is not None and value < (0 if name == '--iterations' else 1):
            parser.error(f'{name} must be positive, got {value}')
    if args.seed is not None and not 0 <= args.seed < 2 ** 31:
        parser.error(f'--seed must be in 0 .. 2147483647, got {args.seed}')
    if args.domain_id is not None and not (0 <= args.domain_id <= 101
                                           or 215 <= args.domain_id <= 232):
        parser.error(f'--domain-id must be in 0 .. 101 or 215 .. 232 (the ROS 2 domain ids '
                     f'whose DDS ports are valid on Linux), got {args.domain_id}')
    if args.namespace is not None:
        try:
            args.namespace = normal_namespace(args.namespace)
        except ValueError as error:
            parser.error(str(error))
    # paths are the user's, relative to where they typed them (the nodes run elsewhere)
    for name in ('out', 'resume', 'policy'):
        if getattr(args, name) is not None:
            setattr(args, name, getattr(args, name).resolve())
    return args


def normal_namespace(text: str) -> str:
    """'a', '/a' or 'a/b' -> '/a', '/a/b'; '' or '/' -> '' (no namespace). Raises ValueError
    unless every part is a ROS name: letters, digits and underscores, no leading digit."""
    inner = text.strip().strip('/')
    parts = inner.split('/') if inner else []
    for part in parts:
        if not re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*', part):
            raise ValueError(f'--namespace must be a ROS name (letters, digits and underscores, '
                             f'not starting with a digit; parts separated by /), got {text!r}')
    return ''.join('/' + part for part in parts)


def run_namespace(args: argparse.Namespace) -> str:
    """The run's namespace ('' = none): --namespace, else a resumed run's own (params.yaml)."""
    if args.namespace is not None or not args.resume:
        return args.namespace or ''
    path = args.resume / 'params.yaml'
    params = yaml.safe_load(path.read_text()) if path.exists() else {}
    return str(params.get(LAUNCHER, {}).get('ros__parameters', {}).get('namespace', ''))


# --- parameters ---------------------------------------------------------------------------

def _parse_value(text: str):
    """A --set value as YAML would read it (numbers, booleans, lists)."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def build_parameters(args: argparse.Namespace, run_dir: pathlib.Path) -> dict:
    """The task's parameter file with the command-line choices applied."""
    params = yaml.safe_load((CONFIG / f'{args.task}.yaml').read_text())
    common = params['/**']['ros__parameters']
    nodes = {name: params[name]['ros__parameters'] for name in NODE_NAMES}
    if args.flat:  # the task file's learner section is for templates; flat LAWER has its own
        flat = LearnerConfig.flat()   # but the same run procedure: its independent starts
        for name in (n for n in PARAMETER_FIELDS if n not in RUN_PROCEDURE):
            if name in nodes['mt_learner']:
                nodes['mt_learner'][name] = getattr(flat, name)
    explicit = {'seed': args.seed, 'episodes': args.episodes, 'kernel': args.kernel,
                'max_batches': args.iterations, 'flat': True if args.flat else None,
                'policy_lag': 1 if args.overlap else None}
    for name, value in explicit.items():
        if value is not None:
            _set(params, name, value)
    for item in args.set:
        name, sep, text = item.partition('=')
        if not sep or not name:
            raise SystemExit(f'--set expects NAME=VALUE, got {item!r}')
        _set(params, name.strip(), _parse_value(text.strip()))
    # Validate the task parameters now (a clear error before any node starts) and size the
    # simulator's batch: L exploration + 1 greedy episode per start condition.
    task_values = {k: v for k, v in common.items() if k in task_parameters(args.task)}
    try:
        task = make_task(args.task, **task_values)
    except ValueError as error:
        raise SystemExit(f'bad task parameter: {error}') from None
    sim = nodes['mt_sim']
    try:  # the robot exactly as the simulator will build it
        model = robot_from_parameters(task.robot, {**common, **sim,
                                                   'torque_limit': task.torque_limit})
    except ValueError as error:
        raise SystemExit(f'bad robot parameter: {error}') from None
    for name in ROBOT_PARAMETERS.keys() & sim.keys():  # as the node declares them: floats, one a joint
        sim[name] = list(getattr(model, name))
    learner = {**common, **nodes['mt_learner']}
    try:
        config = config_from_parameters(learner, bool(common.get('flat', False)), common['beta'])
    except (ValueError, TypeError) as error:
        raise SystemExit(f'bad learner parameter: {error}') from None
    starts = Starts.of(config)
    executor = nodes['mt_executor']
    short = 0 <= executor['max_batches'] < starts.choosing_batches
    overlap = bool(executor.get('policy_lag', 0))
    if starts.choosing_batches and (short or overlap):
        if short:
            refusal = (f'max_batches {executor["max_batches"]} ends the run before it chooses '
                       f'among its {starts.count} independent starts of {starts.batches} '
                       f'batches: give --iterations (max_batches) >= '
                       f'{starts.choosing_batches}, or --set independent_starts=1 for a run of '
                       'one start')
            why = (f'need {starts.choosing_batches} iterations; this run of '
                   f'{executor["max_batches"]}')
        else:
            refusal = ('independent_starts > 1 needs each batch to run with the policy learned '
                       'just before it: drop --overlap (policy_lag)')
            why = 'need a run without --overlap; this one'
        if {item.partition('=')[0].strip() for item in args.set} & set(RUN_PROCEDURE):
            raise SystemExit(refusal)  # starts asked for on the command line: say why not
        # the task file's starts do not fit this run (a quick look, a test, --overlap)
        print(f'note: {args.task}\'s {starts.count} independent starts of {starts.batches} '
              f'batches {why} has one start', file=sys.stderr)
        nodes['mt_learner']['independent_starts'] = 1
    nodes['mt_sim']['num_envs'] = task.num_envs()
    # /joint_states and /mt/markers show the greedy episode of the first start condition
    shown = nodes['mt_sim'].setdefault('joint_state_env', task.episodes)
    if not 0 <= shown < task.num_envs():
        raise SystemExit(f'joint_state_env must be an environment, 0 .. {task.num_envs() - 1}, '
                         f'got {shown}')
    if nodes['mt_sim'].get('marker_rate', 0.0) < 0:
        raise SystemExit(f'marker_rate must be >= 0 Hz, got {nodes["mt_sim"]["marker_rate"]}')
    # relative to the run folder, where the nodes run: a copied or moved folder stays whole
    nodes['mt_learner']['run_dir'] = '.'
    nodes['mt_executor']['rollout_dir'] = '.'
    if args.policy:
        try:
            read_policy_file(args.policy)
        except ValueError as error:
            raise SystemExit(f'--policy: {error}') from None
        nodes['mt_executor']['policy_file'] = str(args.policy)
        nodes['mt_executor']['max_batches'] = 0
        nodes['mt_executor']['wait_for_policy'] = False
    return params


#: simulator parameters --set may give although the task files leave them out, and their type
SIM_VIEW = {'joint_state_env': int, 'marker_rate': float}
#: executor parameters --set may give although the task files leave them out
EXECUTOR_VIEW = {'policy_lag'}
#: the robot's parameters a task file may leave out (or list only as a comment): unset, the
#: simulator derives them (mt_sim.robots.robot_from_parameters), so they are added when --set
SIM_ROBOT = sorted(set(ROBOT_PARAMETERS) - {'torque_limit'})


def _set(params: dict, name: str, value) -> None:
    """Set `name` wherever the task file declares it; refuse names no node knows."""
    found = False
    for section in params.values():
        values = section['ros__parameters']
        if name in values:
            old = values[name]
            if isinstance(old, float) and isinstance(value, int):
                value = float(value)  # ROS parameters are typed: 1 would not set a double
            if isinstance(old, list) and isinstance(value, list) \
                    and any(isinstance(v, float) for v in old):  # a double array stays one
                try:
                    value = [float(v) for v in value]
                except (TypeError, ValueError):
                    pass  # refused with a clear line by the task's or the robot's validation
            values[name] = value
            found = True
    if not found and name in SIM_VIEW:  # what the simulator shows; not in the task files
        params['mt_sim']['ros__parameters'][name] = SIM_VIEW[name](value)
        found = True
    if not found and name in EXECUTOR_VIEW:
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise SystemExit(f'{name} must be an integer >= 0, got {value!r}')
        params['mt_executor']['ros__parameters'][name] = value
        found = True
    if not found and name in SIM_ROBOT:  # validated with the whole robot in build_parameters
        params['mt_sim']['ros__parameters'][name] = value
        found = True
    if not found and name in PARAMETER_FIELDS:  # a learner setting the file leaves at default
        default = getattr(LearnerConfig(), name)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        params['mt_learner']['ros__parameters'][name] = value
        found = True
    if not found:
        known = sorted({k for s in params.values() for k in s['ros__parameters']}
                       | set(PARAMETER_FIELDS) | set(SIM_VIEW) | set(EXECUTOR_VIEW)
                       | set(SIM_ROBOT))
        raise SystemExit(f'unknown parameter {name!r} for this task; known: {", ".join(known)}')


def nodes_parameter_file(run_dir: pathlib.Path, params: dict, namespace: str) -> pathlib.Path:
    """The parameter file the nodes read: params.yaml itself without a namespace; in one, a
    copy with the node sections named /NS/NODE (a section 'mt_sim' matches /mt_sim only)."""
    if not namespace:
        return run_dir / 'params.yaml'
    named = {('/**' if key == '/**' else f'{namespace}/{key}'): section
             for key, section in params.items() if key != LAUNCHER}
    path = run_dir / 'logs' / 'params-in-namespace.yaml'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(named, sort_keys=False))
    return path


def _flat_parameters(params: dict) -> dict:
    flat = {}
    for key, section in params.items():
        if key != LAUNCHER:  # the launcher's choices, not the nodes' parameters
            flat.update(section['ros__parameters'])
    return flat


# --- processes ----------------------------------------------------------------------------

def _die_with_parent() -> None:
    """Child processes get SIGTERM if the launcher dies, even by SIGKILL: no orphans."""
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass
    os.setpgrp()  # Ctrl-C reaches the launcher only; it stops the nodes in order


class Graph:
    """The node processes of one run, each logging to run_dir/logs/<node>.log; ``nodes``
    maps a node name to the module whose main() runs it, ``finisher`` names the node that
    ends the run by exiting with status 0 (any other exit is a failure)."""

    def __init__(self, run_dir: pathlib.Path, params_file: pathlib.Path, env: dict,
                 namespace: str = '', nodes: dict = NODES, finisher: str = 'mt_executor'):
        self.run_dir, self.params_file, self.env = run_dir, params_file, env
        self.namespace, self.nodes = namespace, nodes
        self.finisher = finisher  # the node whose exit status 0 means the run is done
        self.procs: dict[str, subprocess.Popen] = {}
        (run_dir / 'logs').mkdir(parents=True, exist_ok=True)

    def start(self, name: str, program: list[str] | None = None) -> None:
        """Start node ``name``: its module of NODES with the run's parameter file, or
        ``program`` (a command line that takes --ros-args, without parameters)."""
        log = open(self.run_dir / 'logs' / f'{name}.log', 'ab')
        if program is None:
            program = [sys.executable, '-m', self.nodes[name], '--ros-args', '--params-file',
                       str(self.params_file)]
        else:
            program = [*program, '--ros-args']
        cmd = list(program)
        if '+' not in name:  # a remap of __node would rename every node of a composed process
            cmd += ['-r', f'__node:={name}']
        if self.namespace:
            cmd += ['-r', f'__ns:={self.namespace}']
        self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                            env=self.env, cwd=self.run_dir,
                                            preexec_fn=_die_with_parent)

    def failed(self) -> tuple[str, int] | None:
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is not None and (code != 0 or name != self.finisher):
                return name, code
        return None

    def refusals(self) -> str:
        """'mt_learner: rejected_episode 2; ...' from the nodes' exit lines ('' if none)."""
        parts = []
        for process in self.procs:
            path = self.run_dir / 'logs' / f'{process}.log'
            lines = read_exit_lines(path.read_text(errors='replace')) if path.exists() else {}
            for name, counts in lines.items():
                if counts.get('rejected'):
                    parts.append(f'{name}: ' + ', '.join(
                        f'{k} {v}' for k, v in counts['rejected'].items()))
        return '; '.join(parts)

    def time_split(self, wall: float, overlap: bool = False) -> dict:
        """[s] where the wall time went, from the nodes' exit lines: learning (the learner's
        updates), simulation (the physics), templates (the executor's pure core: templates,
        policy, SMDP bookkeeping) and the rest (messages, process start-up, waiting).
        ``overlap`` (policy_lag > 0): the learner learns while the rollouts run, so the rest
        is what the rollouts leave of the wall time, and learning is not subtracted."""
        seconds = {}
        for process in self.procs:
            path = self.run_dir / 'logs' / f'{process}.log'
            lines = read_exit_lines(path.read_text(errors='replace')) if path.exists() else {}
            for counts in lines.values():
                seconds.update(counts.get('seconds', {}))
        split = {'wall_s': round(wall, 2)}
        for key, kind in (('learning_s', 'learning'), ('simulation_s', 'physics'),
                          ('templates_s', 'templates')):
            split[key] = round(seconds.get(kind, 0.0), 2)
        counted = ('simulation_s', 'templates_s') + (() if overlap else ('learning_s',))
        split['messaging_and_waiting_s'] = round(wall - sum(split[k] for k in counted), 2)
        if overlap:
            split['overlap'] = True
        return split

    def wait_for_line(self, name: str, text: str, timeout: float) -> bool:
        """Wait until node ``name`` logged ``text``; False if a node exited or the time ran
        out first (at start-up any exit is a failure)."""
        path = self.run_dir / 'logs' / f'{name}.log'
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and \
                all(proc.poll() is None for proc in self.procs.values()):
            if text in path.read_text(errors='replace'):
                return True
            time.sleep(0.1)
        return False

    def log_tail(self, name: str, lines: int = 25) -> str:
        text = (self.run_dir / 'logs' / f'{name}.log').read_text(errors='replace')
        return '\n'.join(text.splitlines()[-lines:])

    def stop(self, timeout: float = 10.0, recorder_timeout: float = 30.0) -> None:
        """SIGINT every node (rclpy shuts down cleanly), then escalate if one hangs. The
        recorder stops last, once nothing else can publish (closing a large bag takes time)."""
        _stop([p for name, p in self.procs.items() if name != RECORDER], timeout)
        _stop([p for name, p in self.procs.items() if name == RECORDER], recorder_timeout)


def _stop(procs: list[subprocess.Popen], timeout: float) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + timeout
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for proc in procs:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.send_signal(sig)
        deadline = time.monotonic() + 3.0
    for proc in procs:
        proc.wait()


def _where(domain: str, namespace: str) -> str:
    return f'ROS_DOMAIN_ID {domain}' + (f' under namespace {namespace}' if namespace else '')


def lock_domain(domain: str, namespace: str = ''):
    """Hold this machine's lock of ROS domain ``domain`` and ``namespace`` for the launcher's
    lifetime (the returned open file), or exit with one line if another launcher holds it. A
    lock cannot race as two discovery probes started at the same moment can."""
    import fcntl
    import tempfile
    # '/' cannot be in a file name, '-' cannot be in a ROS name: one file per namespace
    path = pathlib.Path(tempfile.gettempdir()) / \
        f'mt-ros-domain-{domain}{namespace.replace("/", "-")}.lock'
    handle = open(path, 'a')
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        raise SystemExit(f'another run_graph.py runs in {_where(domain, namespace)} (it holds '
                         f'{path}); two graphs in one namespace would answer each other\'s '
                         'messages. Wait for it, or give this run its own --namespace NS or '
                         '--domain-id N.')
    return handle


def nodes_already_running(domain: str, namespace: str = '', listen: float = 1.0) -> list[str]:
    """Names of this project's nodes already present in the ROS domain under ``namespace``
    ('' = none; discovery ~1 s). Graphs in other namespaces do not count: they share no
    topic with this one."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    context = Context()
    # no rclpy signal handlers in the launcher: Ctrl-C and SIGTERM stay the launcher's own
    rclpy.init(context=context, domain_id=int(domain),
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('mt_launcher_probe', context=context)
        deadline = time.monotonic() + listen
        found = set()
        while time.monotonic() < deadline:
            found |= {name for name, ns in node.get_node_names_and_namespaces()
                      if ns == (namespace or '/')} & set(NODE_NAMES)
            time.sleep(0.1)
        node.destroy_node()
        return sorted(found)
    finally:
        rclpy.try_shutdown(context=context)


class Progress:
    """A one-line progress bar fed from the learning curve the learner writes."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.stream, self.start = max(total, 1), stream, time.monotonic()
        self.tty = stream.isatty()
        self.shown = -1

    def update(self, rows: list[dict], phase: str) -> None:
        done = len(rows)
        if not self.tty and done == self.shown:
            return
        self.shown = done
        width = 30
        filled = int(width * min(done, self.total) / self.total)
        greedy = f'greedy {float(rows[-1]["greedy_return"]):9.2f}' if rows else 'greedy       --'
        best = max((float(r['greedy_return']) for r in rows), default=float('nan'))
        line = (f'[{"#" * filled}{"." * (width - filled)}] {done}/{self.total} '
                f'{greedy}  best {best:9.2f}  {time.monotonic() - self.start:6.0f} s  {phase}')
        if self.tty:
            self.stream.write('\r' + line[:150].ljust(150))
        else:
            self.stream.write(line + '\n')
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write('\n')


# --- the run ------------------------------------------------------------------------------

def prepare_run_dir(args: argparse.Namespace) -> pathlib.Path:
    if args.resume:
        run_dir = args.resume
        if not (run_dir / 'params.yaml').exists():
            raise SystemExit(f'{run_dir} is not a run folder (no params.yaml); '
                             'give the folder a previous run_graph.py created')
        task = yaml.safe_load((run_dir / 'params.yaml').read_text())['/**']['ros__parameters']
        if task.get('task') != args.task:
            raise SystemExit(f'{run_dir} is a {task.get("task")} run, not {args.task}; resume '
                             f'it with: run_graph.py {task.get("task")} --resume {run_dir}')
        return run_dir
    stamp = time.strftime('%Y%m%d-%H%M%S')
    run_dir = args.out or ROOT / 'runs' / f'{args.task}{"-flat" if args.flat else ""}-{stamp}'
    if (run_dir / 'params.yaml').exists():
        raise SystemExit(f'{run_dir} already holds a run; use --resume {run_dir} to continue '
                         'it, or another --out')
    if (run_dir / 'data').exists():
        raise SystemExit(f'{run_dir} holds the data of another run (data/) but no params.yaml; '
                         'give an empty or new --out')
    return run_dir


def missing_transitions(run_dir: pathlib.Path, learned: int) -> int:
    """How many transitions of batches < ``learned`` the run folder's log lacks."""
    from mt_learner.run_store import RunStore
    store = RunStore(run_dir, log=lambda text: None)
    try:
        return store.missing_transitions(learned)
    finally:
        store.close()


def check_writable(run_dir: pathlib.Path) -> None:
    """Exit with one line unless the run folder can be created and written."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / '.mt-write-test'
        probe.write_text('')
        probe.unlink()
    except OSError as error:
        raise SystemExit(f'cannot write the run folder {run_dir} ({error.strerror}); give a '
                         'writable --out') from None


def wait_for_recorder(graph: Graph, nodes: list[str]) -> None:
    """Wait until the recorder is matched with the publishers of ``nodes``. Called before the
    last node starts: the graph steps once that one is up (the executor waits for the
    learner; a replay, without learner, steps once the executor sees the simulator), and a
    volatile message sent before the recorder is matched is not in the bag."""
    for name in nodes:
        if not graph.wait_for_line(RECORDER, _bag.MATCHED_MARK + name,
                                   RECORDER_MATCH_TIMEOUT) and not graph.failed():
            print(f'warning: the recorder did not see {name}\'s publishers within '
                  f'{RECORDER_MATCH_TIMEOUT:g} s; its first messages may be missing',
                  file=sys.stderr)


def report_bag(bag: pathlib.Path, graph: Graph, reported: bool) -> int:
    """One line on the recorded bag; 1 if the recorder did not close it (``reported``: its
    failure was printed already)."""
    metadata = bag / 'metadata.yaml'
    if not metadata.exists():
        if not reported:
            print(f'error: the bag {bag} is incomplete (no metadata.yaml); last lines of the '
                  f'recorder\'s log:\n{graph.log_tail(RECORDER, 5)}', file=sys.stderr)
        return 1
    info = yaml.safe_load(metadata.read_text())['rosbag2_bagfile_information']
    size = sum(p.stat().st_size for p in bag.rglob('*') if p.is_file())
    print(f'bag: {bag} ({info["message_count"]} messages on '
          f'{len(info["topics_with_message_count"])} topics, {size / 1e6:.1f} MB)',
          file=sys.stderr)
    return 0


def ros_environment(domain_id: int | None) -> tuple[dict, str]:
    """(the nodes' environment, their ROS domain): ``--domain-id`` or the shell's, else 0."""
    env = dict(os.environ)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    return env, env.get('ROS_DOMAIN_ID', '0')


def run(args: argparse.Namespace) -> int:
    env, domain = ros_environment(args.domain_id)
    namespace = run_namespace(args)
    lock = lock_domain(domain, namespace)  # noqa: F841 -- held until the launcher exits
    running = nodes_already_running(domain, namespace)
    if running:
        raise SystemExit(f'another graph is running in {_where(domain, namespace)} (nodes: '
                         f'{", ".join(running)}); two graphs in one namespace would answer '
                         'each other\'s messages. Stop it, or give this run its own '
                         '--namespace NS or --domain-id N.')
    run_dir = prepare_run_dir(args)
    params_file = run_dir / 'params.yaml'
    if args.resume:
        params = yaml.safe_load(params_file.read_text())
        rows = _report.read_curve(run_dir)
        done = int(rows[-1]['iteration']) if rows else 0  # the version, even after a gap
        missing = missing_transitions(run_dir, done)
        if missing:
            raise SystemExit(f'{run_dir / "data" / "transitions.jsonl"} lacks {missing} '
                             'transition(s) of the batches already learned (a truncated or '
                             'partial copy?); restore the file, or start a new run')
        params['mt_executor']['ros__parameters']['first_batch'] = done
        # folders written before run-folder paths were relative named themselves absolutely
        params['mt_learner']['ros__parameters']['run_dir'] = '.'
        params['mt_executor']['ros__parameters']['rollout_dir'] = '.'
        if args.iterations is not None:
            params['mt_executor']['ros__parameters']['max_batches'] = args.iterations
        print(f'resuming {run_dir}: {done} batches done', file=sys.stderr)
    else:
        params = build_parameters(args, run_dir)
    params.pop(LAUNCHER, None)
    if namespace:
        params[LAUNCHER] = {'ros__parameters': {'namespace': namespace}}
    check_writable(run_dir)
    params_file.write_text(yaml.safe_dump(params, sort_keys=False))
    node_params_file = nodes_parameter_file(run_dir, params, namespace)
    flat_params = _flat_parameters(params)
    iterations = int(flat_params.get('max_batches', 0))
    overlap = int(flat_params.get('policy_lag', 0)) > 0

    def terminated(signum, frame):  # SIGTERM (kill, a job scheduler): stop like Ctrl-C
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, terminated)
    # SIGINT too, explicitly: a shell starts background jobs with SIGINT ignored, and Python
    # then installs no KeyboardInterrupt handler (a job scheduler's or a test's SIGINT counts)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    # a recorded replay starts the simulator first: the executor steps as soon as it sees the
    # simulator, and the recorder must see both before (a learning run waits for the learner)
    separate = args.separate or (args.record and args.policy is not None)
    pair = ['mt_sim', 'mt_executor'] if separate else [COMPOSED]
    graph = Graph(run_dir, node_params_file, env, namespace, finisher=pair[-1])
    names = pair + ([] if args.policy else ['mt_learner'])
    bag = None
    if args.record:  # first, so that it misses nothing
        bag = _bag.bag_dir(run_dir)
        names.insert(0, RECORDER)
    inspect = f' --namespace {namespace[1:]}' if namespace else ''
    print(f'run folder: {run_dir}\nstarting nodes: {", ".join(names)} in '
          f'{_where(domain, namespace)} (logs in {run_dir / "logs"}; inspect with '
          f'ROS_DOMAIN_ID={domain} python scripts/topics.py list{inspect}, or ros2 topic list: '
          f'{namespace}/mt/state_batch, {namespace}/joint_states, ...)', file=sys.stderr)
    started = time.monotonic()
    progress = Progress(iterations if not args.policy else 1)
    code = 0
    failure = None
    try:
        # the nodes in the processes between the recorder and the last (a composed one holds two)
        before_last = [node for process in names[1:-1] for node in process.split('+')]
        for name in names:
            if graph.failed():
                break  # reported below
            if name == RECORDER:
                graph.start(name, [sys.executable, '-m', 'mt_run.recorder',
                                   str(bag), '--expect', *before_last])
                graph.wait_for_line(name, _bag.READY_MARK, RECORDER_READY_TIMEOUT)
                continue
            if bag is not None and name == names[-1]:
                wait_for_recorder(graph, before_last)
            graph.start(name)
        while True:
            failure = graph.failed()
            if failure:
                name, status = failure
                progress.close()
                print(f'\nerror: node {name} exited with status {status}; last lines of its '
                      f'log ({run_dir / "logs" / (name + ".log")}):\n{graph.log_tail(name)}',
                      file=sys.stderr)
                code = 1
                break
            rows = _report.read_curve(run_dir)
            phase = 'evaluating' if len(rows) >= iterations else 'learning'
            progress.update(rows, 'replaying' if args.policy else phase)
            if graph.procs[graph.finisher].poll() == 0:
                break
            time.sleep(0.5)
    except KeyboardInterrupt:
        progress.close()
        print(f'\ninterrupted: stopping the nodes; continue with --resume {run_dir}',
              file=sys.stderr)
        code = 130
    finally:
        # a second Ctrl-C or a SIGTERM must not cut the shutdown short: the nodes get
        # stopped and the summary written either way
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        graph.stop()
    progress.close()
    if bag is not None:
        code = report_bag(bag, graph, reported=bool(failure) and failure[0] == RECORDER) or code
    refused = graph.refusals()
    if refused:
        print(f'refused messages: {refused} (details in {run_dir / "logs"})', file=sys.stderr)
    wall = time.monotonic() - started
    summary = _report.write_summary(run_dir, task=params['/**']['ros__parameters']['task'],
                                    parameters=flat_params, wall_s=wall,
                                    replay=str(args.policy) if args.policy else None,
                                    time_split=graph.time_split(wall, overlap),
                                    namespace=namespace or '/')
    split = summary['time_split']
    rest = (f'simulation {split["simulation_s"]:.0f} + templates {split["templates_s"]:.0f} + '
            f'messaging and waiting {split["messaging_and_waiting_s"]:.0f} s')
    print(f'time: {split["wall_s"]:.0f} s = ' + (
        f'{rest}, learning {split["learning_s"]:.0f} s alongside' if overlap else
        f'learning {split["learning_s"]:.0f} + {rest}'), file=sys.stderr)
    for path in _report.write_plots(run_dir) + _animate.write_animations(run_dir):
        print(f'plot: {path}', file=sys.stderr)
    held = summary['held_out']
    if held:
        fraction = held['mean_fraction_of_optimum']
        print(f'held out: {held["success_rate"]:.0%} of {held["count"]} conditions succeed, '
              f'mean return {held["mean_return"]:.3f}, worst {held["worst_return"]:.3f}'
              + (f', mean {fraction:.3f} of the optimum' if fraction is not None else '')
              + ' (evaluation.json, held_out.png)', file=sys.stderr)
    print(json.dumps({k: summary[k] for k in ('task', 'iterations', 'final_greedy_return',
                                              'best_greedy_return', 'wall_s')}), flush=True)
    return code


def refusing_main(script: str, run, parse_args) -> int:
    """``run(parse_args())``; a refused input (SystemExit with a message) becomes one line
    ``SCRIPT: error: ...`` and exit status 2, as argparse does."""
    try:
        return run(parse_args())
    except SystemExit as stop:
        if isinstance(stop.code, str):
            print(f'{script}: error: {stop.code}', file=sys.stderr)
            return 2
        raise


def main() -> int:
    return refusing_main('run_graph.py', run, parse_args)


if __name__ == '__main__':
    sys.exit(main())
