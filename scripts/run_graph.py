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
    run_graph.lock       while it runs: the launcher that writes the folder (pid, host); a
                         second launcher on the folder is refused, whatever its ROS domain
    *.png                learning curve, torque trajectory with template segments, angles

First use sets everything up (see scripts/_env.py). `--help` lists the options.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import signal
import sys
import time

import _env

_env.ensure()

import yaml  # noqa: E402  (importable once the environment is set up)

from mt_run import animation, launcher, parameters, run_folder  # noqa: E402
from mt_run.bag import bag_dir  # noqa: E402
from mt_run.launcher import COMPOSED, RECORDER, Graph  # noqa: E402

ROOT = _env.ROOT
CONFIG = ROOT / 'config'


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description='Learn a task by sequencing motion templates (optimized LAWER) '
                    'on a ROS 2 graph of simulator, executor and learner nodes.')
    parser.add_argument('task', choices=parameters.task_names(CONFIG),
                        help='task (a parameter file in config/)')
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
    parser.add_argument('--force', action='store_true',
                        help='replay a --policy learned for another robot or task setting '
                             '(refused without; the differences are printed either way)')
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
    changes = (args.out, args.policy, args.set, args.flat, args.episodes, args.seed, args.kernel,
               args.overlap)
    if args.resume and any(changes):
        parser.error('--resume continues a run with its own parameters (DIR/params.yaml, '
                     '--overlap or not included); only --iterations may change the total')
    if args.force and not args.policy:
        parser.error('--force is for --policy: it replays a policy learned for another robot')
    try:
        parameters.check_choices(args.iterations, args.episodes, args.seed)
        launcher.check_domain_id(args.domain_id)
        if args.namespace is not None:
            args.namespace = launcher.normal_namespace(args.namespace)
    except ValueError as error:
        parser.error(str(error))
    # paths are the user's, relative to where they typed them (the nodes run elsewhere)
    for name in ('out', 'resume', 'policy'):
        if getattr(args, name) is not None:
            setattr(args, name, getattr(args, name).resolve())
    return args


def node_parameters(args: argparse.Namespace) -> dict:
    """The task's parameter file with the command-line choices applied."""
    return parameters.build_parameters(
        CONFIG, args.task, seed=args.seed, episodes=args.episodes, kernel=args.kernel,
        iterations=args.iterations, flat=args.flat, overlap=args.overlap, sets=args.set,
        policy=args.policy, force=args.force)


def run(args: argparse.Namespace) -> int:
    env, domain = launcher.ros_environment(args.domain_id)
    namespace = launcher.run_namespace(args.namespace, args.resume)
    lock = launcher.claim_domain(domain, namespace)  # noqa: F841 -- held until the launcher exits
    run_dir = launcher.run_dir_for(ROOT / 'runs', args.task, args.out, args.flat, args.resume)
    folder_lock = launcher.lock_run_folder(run_dir)  # one writer; released when the launcher exits
    launcher.check_run_dir(run_dir, args.task, bool(args.resume))
    if args.resume:
        params, done = launcher.resume_parameters(run_dir, args.iterations)
        print(f'resuming {run_dir}: {done} batches done', file=sys.stderr)
    else:
        params = node_parameters(args)
    params.pop(parameters.LAUNCHER, None)
    if namespace:
        params[parameters.LAUNCHER] = {'ros__parameters': {'namespace': namespace}}
    try:  # params.yaml is all that makes a run resumable: replaced whole, or kept
        run_folder.write_atomic(run_dir / 'params.yaml', yaml.safe_dump(params, sort_keys=False))
        node_params_file = parameters.nodes_parameter_file(run_dir, params, namespace)
    except OSError as error:
        raise SystemExit(f'cannot write {error.filename} ({error.strerror}); the run folder '
                         'is as it was: free some space, then try again') from None
    flat_params = parameters.flat_parameters(params)
    iterations = int(flat_params.get('max_batches', 0))
    overlap = int(flat_params.get('policy_lag', 0)) > 0

    launcher.interrupt_on_signals()
    # a recorded replay starts the simulator first: the executor steps as soon as it sees the
    # simulator, and the recorder must see both before (a learning run waits for the learner)
    separate = args.separate or (args.record and args.policy is not None)
    pair = ['mt_sim', 'mt_executor'] if separate else [COMPOSED]
    graph = Graph(run_dir, node_params_file, env, namespace, finisher=pair[-1],
                  pass_fds=(folder_lock.fileno(),))  # the folder stays locked while nodes live
    names = pair + ([] if args.policy else ['mt_learner'])
    bag = None
    if args.record:  # first, so that it misses nothing
        bag = bag_dir(run_dir)
        names.insert(0, RECORDER)
    inspect = f' --namespace {namespace[1:]}' if namespace else ''
    print(f'run folder: {run_dir}\nstarting nodes: {", ".join(names)} in '
          f'{launcher.where(domain, namespace)} (logs in {run_dir / "logs"}; inspect with '
          f'ROS_DOMAIN_ID={domain} python scripts/topics.py list{inspect}, or ros2 topic list: '
          f'{namespace}/mt/state_batch, {namespace}/joint_states, ...)', file=sys.stderr)
    started = time.monotonic()
    progress = launcher.Progress(iterations if not args.policy else 1)
    code = 0
    failure = None
    try:
        launcher.start_nodes(graph, names, bag)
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
            rows = run_folder.read_curve(run_dir)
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
        code = launcher.report_bag(bag, graph, reported=bool(failure) and failure[0] == RECORDER) \
            or code
    refused = graph.refusals()
    if refused:
        print(f'refused messages: {refused} (details in {run_dir / "logs"})', file=sys.stderr)
    wall = time.monotonic() - started
    try:  # a full disk: one line, the old files kept (each is replaced whole)
        report(args, run_dir, params, flat_params, graph, wall, overlap, namespace)
    except OSError as error:
        again = 'replay the policy again' if args.policy else f'write them with run_graph.py ' \
            f'{args.task} --resume {run_dir}, which repeats the final evaluation'
        print(f'error: cannot write {error.filename or run_dir} ({error.strerror}); the old '
              f'file is kept and the data and policies are in {run_dir}: free some space, '
              f'then {again}', file=sys.stderr)
        return code or 1
    return code


def report(args: argparse.Namespace, run_dir: pathlib.Path, params: dict, flat_params: dict,
           graph: Graph, wall: float, overlap: bool, namespace: str) -> None:
    """summary.json, the plots and the closing lines of a run; OSError if a write fails."""
    summary = run_folder.write_summary(run_dir, task=params['/**']['ros__parameters']['task'],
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
    for path in run_folder.write_plots(run_dir) + animation.write_animations(run_dir):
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


def main() -> int:
    return launcher.refusing_main('run_graph.py', run, parse_args)


if __name__ == '__main__':
    sys.exit(main())
