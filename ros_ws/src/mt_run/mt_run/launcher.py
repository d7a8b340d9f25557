"""What a launcher does around its nodes: the run folder, the node processes, the domain locks.

`Graph` starts each node as a process of its own (``python -m MODULE --ros-args ...``) in the
run folder, logging to logs/NODE.log, waits for lines in those logs, reads the nodes' exit
lines (refusals, where the time went) and stops the nodes in order. `lock_domain` and
`nodes_already_running` keep two graphs out of one ROS domain and namespace, where they would
answer each other's messages; `lock_run_folder` keeps two launchers out of one run folder,
whatever their domains. Before any node starts, `check_shell_domain_id`, `normal_namespace`
(ROS's name length too) and `check_writable` (with room on the disk: `MIN_FREE_BYTES`)
refuse with one line. `run_graph.py` and `run_robot.py` are command lines over this.
"""
from __future__ import annotations

import ctypes
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time

import yaml

from mt_ros import topics
from mt_ros.diagnostics import read_exit_lines
from mt_run.bag import MATCHED_MARK, READY_MARK
from mt_run import run_folder
from mt_run.parameters import LAUNCHER, NODE_NAMES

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


def interrupt_on_signals() -> None:
    """Make SIGTERM (kill, a job scheduler) stop the launcher as Ctrl-C does: a
    KeyboardInterrupt, so that it stops its nodes in order."""
    def terminated(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, terminated)
    # SIGINT too, explicitly: a shell starts background jobs with SIGINT ignored, and Python
    # then installs no KeyboardInterrupt handler (a job scheduler's or a test's SIGINT counts)
    signal.signal(signal.SIGINT, signal.default_int_handler)


# --- where the graph runs -----------------------------------------------------------------

def check_domain_id(domain_id: int | None, what: str = '--domain-id') -> None:
    """Raise ValueError unless ``domain_id`` (None: the shell's) is a usable ROS domain;
    ``what`` names where it came from."""
    if domain_id is not None and not (0 <= domain_id <= 101 or 215 <= domain_id <= 232):
        raise ValueError(f'{what} must be in 0 .. 101 or 215 .. 232 (the ROS 2 domain ids '
                         f'whose DDS ports are valid on Linux), got {domain_id}')


def check_shell_domain_id(text: str) -> None:
    """Exit with one line unless ``text``, the environment's ROS_DOMAIN_ID ('' = unset: 0),
    is a usable domain that the nodes read as this launcher does. Why a leading 0 is
    refused, not rewritten: ROS reads 044 as octal (domain 36), and every other ROS tool of
    the same shell (ros2 topic list, ...) would then look at another domain than the graph."""
    if text == '':
        return
    if not re.fullmatch(r'[0-9]+', text):
        raise SystemExit(f'ROS_DOMAIN_ID={text!r} in the environment is not a ROS domain id: '
                         'set it to a number in 0 .. 101 or 215 .. 232 (or unset it), or give '
                         '--domain-id N')
    if len(text) > 1 and text.startswith('0'):
        octal = f' (domain {int(text, 8)})' if re.fullmatch(r'[0-7]+', text) else ''
        raise SystemExit(f'ROS_DOMAIN_ID={text} in the environment has a leading 0, which ROS '
                         f'reads as octal{octal}: write ROS_DOMAIN_ID={int(text)}, or give '
                         f'--domain-id {int(text)}')
    try:
        check_domain_id(int(text), 'ROS_DOMAIN_ID in the environment')
    except ValueError as error:
        raise SystemExit(f'{error}; set another, or give --domain-id N') from None


#: [characters] the longest topic or service name ROS accepts: rmw's
#: RMW_TOPIC_MAX_NAME_LENGTH, 255 less 8 reserved for the middleware's prefixes
MAX_NAME_LENGTH = 247
#: the longest of the parameter services every rclpy node offers under its own name
NODE_SERVICE = 'set_parameters_atomically'


def graph_names(namespace: str) -> list[str]:
    """The resolved names of the graph's topics and services under ``namespace`` ('' or
    '/a'), the services every node offers under its own name included."""
    nodes = [node for process in NODES for node in process.split('+')] + [RECORDER]
    return [f'{namespace}/{name}' for name in (*topics.TOPIC_TYPES, topics.RESET_ENVS)] + \
        [f'{namespace}/{node}/{NODE_SERVICE}' for node in nodes]


def normal_namespace(text: str) -> str:
    """'a', '/a' or 'a/b' -> '/a', '/a/b'; '' or '/' -> '' (no namespace). Raises ValueError
    unless every part is a ROS name: letters, digits and underscores, no leading digit, and
    every name of the graph under it fits ROS's length limit (`graph_names`)."""
    inner = text.strip().strip('/')
    parts = inner.split('/') if inner else []
    for part in parts:
        if not re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*', part):
            raise ValueError(f'--namespace must be a ROS name (letters, digits and underscores, '
                             f'not starting with a digit; parts separated by /), got {text!r}')
    namespace = ''.join('/' + part for part in parts)
    longest = max(graph_names(namespace), key=len)
    if len(longest) > MAX_NAME_LENGTH:
        room = MAX_NAME_LENGTH - (len(longest) - len(namespace)) - 1  # without the first /
        raise ValueError(f'--namespace is {len(namespace) - 1} characters long: the graph\'s '
                         f'longest name under it ({longest[len(namespace):]}) would be '
                         f'{len(longest)}, ROS allows {MAX_NAME_LENGTH}; give one of at most '
                         f'{room} characters')
    return namespace


def run_namespace(namespace: str | None, resume: pathlib.Path | None) -> str:
    """The run's namespace ('' = none): ``namespace`` (--namespace), else a resumed run's own
    (its params.yaml)."""
    if namespace is not None or not resume:
        return namespace or ''
    path = resume / 'params.yaml'
    params = yaml.safe_load(path.read_text()) if path.exists() else {}
    recorded = str(params.get(LAUNCHER, {}).get('ros__parameters', {}).get('namespace', ''))
    try:  # an edited params.yaml is checked as --namespace is
        return normal_namespace(recorded)
    except ValueError as error:
        raise SystemExit(f'{path}: {error}') from None


def where(domain: str, namespace: str) -> str:
    return f'ROS_DOMAIN_ID {domain}' + (f' under namespace {namespace}' if namespace else '')


def ros_environment(domain_id: int | None) -> tuple[dict, str]:
    """(the nodes' environment, their ROS domain): ``--domain-id`` or the shell's, else 0;
    exits with one line if the shell's is unusable (`check_shell_domain_id`)."""
    env = dict(os.environ)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    else:
        check_shell_domain_id(env.get('ROS_DOMAIN_ID', ''))
    return env, env.get('ROS_DOMAIN_ID') or '0'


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
        raise SystemExit(f'another run_graph.py runs in {where(domain, namespace)} (it holds '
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


def claim_domain(domain: str, namespace: str):
    """`lock_domain`, then exit with one line if this project's nodes already run there
    (started without a launcher's lock); returns the lock, held while it is open."""
    lock = lock_domain(domain, namespace)
    running = nodes_already_running(domain, namespace)
    if running:
        raise SystemExit(f'another graph is running in {where(domain, namespace)} (nodes: '
                         f'{", ".join(running)}); two graphs in one namespace would answer '
                         'each other\'s messages. Stop it, or give this run its own '
                         '--namespace NS or --domain-id N.')
    return lock


# --- the run folder -----------------------------------------------------------------------

#: what a run leaves in its folder (a name or a glob): a folder holding any of them holds a run
RUN_CONTENT = ('params.yaml', 'learning_curve.csv', 'summary.json', 'evaluation.json',
               'timing.jsonl', 'data', 'policy', 'greedy_rollout*.csv')


def run_dir_for(runs: pathlib.Path, task: str, out: pathlib.Path | None, flat: bool,
                resume: pathlib.Path | None) -> pathlib.Path:
    """The run folder: ``resume``, else ``out``, else a new one in ``runs``."""
    return resume or out or runs / f'{task}{"-flat" if flat else ""}-' \
        f'{time.strftime("%Y%m%d-%H%M%S")}'


def run_content(run_dir: pathlib.Path) -> list[str]:
    """The files and folders of `RUN_CONTENT` that ``run_dir`` holds (a folder as 'data/')."""
    return [path.name + ('/' if path.is_dir() else '') for name in RUN_CONTENT
            for path in sorted(run_dir.glob(name))]


def check_run_dir(run_dir: pathlib.Path, task: str, resume: bool) -> None:
    """Exit with one line unless ``run_dir`` fits: with ``resume`` a run of ``task``, else a
    folder that holds nothing of a run (a run's files are never mixed with another's)."""
    if resume:
        if not (run_dir / 'params.yaml').exists():
            raise SystemExit(f'{run_dir} is not a run folder (no params.yaml); '
                             'give the folder a previous run_graph.py created')
        common = yaml.safe_load((run_dir / 'params.yaml').read_text())['/**']['ros__parameters']
        if common.get('task') != task:
            raise SystemExit(f'{run_dir} is a {common.get("task")} run, not {task}; resume '
                             f'it with: run_graph.py {common.get("task")} --resume {run_dir}')
        return
    found = run_content(run_dir)
    if 'params.yaml' in found:
        raise SystemExit(f'{run_dir} already holds a run; use --resume {run_dir} to continue '
                         'it, or another --out')
    if found:
        raise SystemExit(f'{run_dir} holds the data of another run ({", ".join(found)}) but no '
                         'params.yaml, so it cannot be resumed; give an empty or new --out')


# --- one writer per run folder ------------------------------------------------------------

RUN_LOCK = 'run_graph.lock'  #: in the run folder while a launcher writes it: {"pid", "host"}


class RunFolderLock:
    """The lock of one run folder: an exclusive flock on RUN_LOCK, which names its holder
    (`lock_run_folder`). The node processes inherit it (`Graph`'s ``pass_fds``), so a
    folder stays locked until the last of them has exited, even after a kill -9 of the
    launcher. `release` (also at the launcher's exit) removes the file, and the folder
    too if the lock created it and nothing else was written."""

    def __init__(self, handle, run_dir: pathlib.Path, created: bool):
        self.handle, self.run_dir, self.created = handle, run_dir, created

    def fileno(self) -> int:
        return self.handle.fileno()

    def release(self) -> None:
        if self.handle.closed:
            return
        (self.run_dir / RUN_LOCK).unlink(missing_ok=True)  # still held: no one else has it
        self.handle.close()
        if self.created and not any(self.run_dir.iterdir()):
            self.run_dir.rmdir()


def _lock_holder(handle) -> dict:
    """The holder a lock file names ({} if none or unreadable)."""
    import json
    handle.seek(0)
    try:
        holder = json.loads(handle.read() or '{}')
        return holder if isinstance(holder, dict) else {}
    except ValueError:
        return {}


def _pid_alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, TypeError, ValueError):
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def lock_run_folder(run_dir: pathlib.Path) -> RunFolderLock:
    """Make ``run_dir`` this launcher's alone, or exit with one line. A lock file whose
    holder ran on this host and is gone (no process holds the flock, or the file system has
    none and its pid is gone) is stale and taken over with a note; one from another host
    (a shared file system) is refused: only the user can tell that run has ended."""
    import atexit
    import fcntl
    import json
    import socket
    host = socket.gethostname()
    path = run_dir / RUN_LOCK
    created = not run_dir.exists()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        while True:
            handle = open(path, 'a+')
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                flocked = True
            except BlockingIOError:
                holder = _lock_holder(handle)
                handle.close()
                raise SystemExit(_held_line(run_dir, holder, host)) from None
            except OSError:
                flocked = False  # no flock on this file system: the pid and host decide
            if path.exists() and os.path.samestat(os.fstat(handle.fileno()), path.stat()):
                break
            handle.close()  # its holder released (removed) it meanwhile: lock the new file
        holder = _lock_holder(handle)
        if holder and (holder.get('host') != host or not flocked and
                       holder.get('pid') != os.getpid() and _pid_alive(holder.get('pid'))):
            handle.close()
            raise SystemExit(_held_line(run_dir, holder, host))
        if holder:
            print(f'note: {path} named run_graph.py pid {holder.get("pid")} on this host, '
                  'which has ended; taking the run folder over', file=sys.stderr)
        handle.seek(0)
        handle.truncate()
        handle.write(json.dumps({'pid': os.getpid(), 'host': host}) + '\n')
        handle.flush()
    except OSError as error:
        raise SystemExit(f'cannot write the run folder {run_dir} ({error.strerror}); give a '
                         'writable --out') from None
    lock = RunFolderLock(handle, run_dir, created)
    atexit.register(lock.release)
    return lock


def _held_line(run_dir: pathlib.Path, holder: dict, host: str) -> str:
    """The refusal of a run folder another launcher holds (``holder``: what its lock file
    names)."""
    pid, path = holder.get('pid'), run_dir / RUN_LOCK
    if holder.get('host', host) != host:
        return (f'{run_dir} is being written by run_graph.py pid {pid} on host '
                f'{holder["host"]} (it holds {path}); one run folder has one writer. If no run '
                f'on {holder["host"]} writes this folder any more, remove {path} and try again')
    if pid is not None and not _pid_alive(pid):
        return (f'the nodes of run_graph.py pid {pid}, which has ended, still write {run_dir} '
                f'(they hold {path}); wait until they have exited, then try again')
    return (f'another run_graph.py{f" (pid {pid})" if pid else ""} is writing {run_dir}; one '
            'run folder has one writer. Wait for it to end, or give this run another folder')


def resume_point(run_dir: pathlib.Path, learned: int) -> tuple[int, int]:
    """(how many transitions of batches < ``learned`` the run folder's log lacks, the first
    batch a resumed run collects). That is the first from ``learned`` on that data/ does not
    hold whole: a complete batch whose update was cut short (with --overlap the executor runs
    ahead of the learner) is learned from the log, never collected again."""
    from mt_learner.run_store import RunStore
    store = RunStore(run_dir, log=lambda text: None)
    try:
        first = learned
        while store.batch_complete(first):
            first += 1
        return store.missing_transitions(learned), first
    finally:
        store.close()


def resume_parameters(run_dir: pathlib.Path, iterations: int | None) -> tuple[dict, int]:
    """(the parameters that continue the run in ``run_dir``, the batches it has done);
    ``iterations``: a new total. Refused if its transition log lacks learned batches."""
    from mt_learner.policy_folder import PolicyFolder
    from mt_run.parameters import check_resumed_total, share_max_batches
    params = yaml.safe_load((run_dir / 'params.yaml').read_text())
    rows = run_folder.read_curve(run_dir)
    done = int(rows[-1]['iteration']) if rows else 0  # the version, even after a gap
    missing, first = resume_point(run_dir, done)
    if missing:
        raise SystemExit(f'{run_dir / "data" / "transitions.jsonl"} lacks {missing} '
                         'transition(s) of the batches already learned (a truncated or '
                         'partial copy?); restore the file, or start a new run')
    executor = params['mt_executor']['ros__parameters']
    executor['first_batch'] = first
    # folders written before run-folder paths were relative named themselves absolutely
    params['mt_learner']['ros__parameters']['run_dir'] = '.'
    executor['rollout_dir'] = '.'
    if iterations is not None:
        executor['max_batches'] = iterations
        share_max_batches(params)
        check_resumed_total(params)
    # with a policy lag the first batch runs with an older version than the newest, which
    # is all the learner re-publishes: the executor reads it from its file
    executor.pop('first_policy_file', None)
    version = first - int(executor.get('policy_lag', 0))
    collects = not 0 <= executor['max_batches'] <= first  # else the evaluation comes next
    if collects and version < first and 1 <= version <= done:
        path = PolicyFolder(run_dir, params['/**']['ros__parameters']['task']).path(version)
        if not path.exists():
            raise SystemExit(f'{path} is missing: the resumed run\'s first batch ({first}) runs '
                             f'with policy version {version}; restore the file, or start a new '
                             'run')
        executor['first_policy_file'] = str(path.relative_to(run_dir))
    return params, done


#: [bytes] the free space a run needs on the disk of its folder, the one rule of every
#: launcher: a default swingup2 run keeps about 15 policy files of up to ~8 MB each
#: (`mt_learner.policy_folder`) besides its logs; a disk that fills mid-run stops the graph
MIN_FREE_BYTES = 200 * 10**6


def check_free_space(run_dir: pathlib.Path, need: int) -> None:
    """Exit with one line unless the disk of ``run_dir`` (of its nearest existing parent,
    if it is not made yet) has ``need`` bytes free."""
    place = pathlib.Path(run_dir).absolute()
    while not place.exists() and place != place.parent:
        place = place.parent
    free = shutil.disk_usage(place).free
    if free < need:
        raise SystemExit(f'only {free / 1e6:.0f} MB free on the disk of {run_dir}; a run '
                         f'needs {need / 1e6:.0f} MB: free some space, or give an --out on '
                         'another disk')


def check_writable(run_dir: pathlib.Path) -> None:
    """Exit with one line unless the run folder can be created and written, on a disk with
    room for the run (`check_free_space`)."""
    check_free_space(run_dir, MIN_FREE_BYTES)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / '.mt-write-test'
        probe.write_text('')
        probe.unlink()
    except OSError as error:
        raise SystemExit(f'cannot write the run folder {run_dir} ({error.strerror}); give a '
                         'writable --out') from None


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
    ends the run by exiting with status 0 (any other exit is a failure); ``pass_fds``: file
    descriptors the nodes inherit (the run folder's lock)."""

    def __init__(self, run_dir: pathlib.Path, params_file: pathlib.Path, env: dict,
                 namespace: str = '', nodes: dict = NODES, finisher: str = 'mt_executor',
                 pass_fds: tuple = ()):
        self.run_dir, self.params_file, self.env = run_dir, params_file, env
        self.namespace, self.nodes, self.pass_fds = namespace, nodes, tuple(pass_fds)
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
                                            pass_fds=self.pass_fds, preexec_fn=_die_with_parent)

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


def start_nodes(graph: Graph, names: list[str], bag: pathlib.Path | None) -> None:
    """Start the processes ``names`` in order; the recorder (first, into ``bag``) is waited
    for until it records, and matched with the others' publishers before the last starts."""
    # the nodes in the processes between the recorder and the last (a composed one holds two)
    before_last = [node for process in names[1:-1] for node in process.split('+')]
    for name in names:
        if graph.failed():
            break  # reported by the caller
        if name == RECORDER:
            graph.start(name, [sys.executable, '-m', 'mt_run.recorder',
                               str(bag), '--expect', *before_last])
            graph.wait_for_line(name, READY_MARK, RECORDER_READY_TIMEOUT)
            continue
        if bag is not None and name == names[-1]:
            wait_for_recorder(graph, before_last)
        graph.start(name)


def wait_for_recorder(graph: Graph, nodes: list[str]) -> None:
    """Wait until the recorder is matched with the publishers of ``nodes``. Called before the
    last node starts: the graph steps once that one is up (the executor waits for the
    learner; a replay, without learner, steps once the executor sees the simulator), and a
    volatile message sent before the recorder is matched is not in the bag."""
    for name in nodes:
        if not graph.wait_for_line(RECORDER, MATCHED_MARK + name,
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
