"""Run a saved policy on a ros2_control robot, in real time: `python scripts/run_robot.py
swingup1 --policy runs/.../policy/best.npz`.

One greedy episode through the ros2_control contract (README, "Robots and real
hardware"): the robot node `mt_robot` reads ``joint_states`` (sensor_msgs/JointState) and
writes ``<controller>/commands`` (std_msgs/Float64MultiArray, torques [N m]). By default the
robot is `mt_sim` in free-running mode offering exactly that contract (one pendulum, a wall
clock timer at the control period), reset to the task's start condition first. With
``--no-sim`` only `mt_robot` starts, for a robot that is already up (Gazebo's
gz_ros2_control, a real arm): it starts from the state the robot is in.

The run folder (default runs/robot-TASK-<time>/) gets robot_result.json (return, template
sequence, or the fault), greedy_rollout*.csv, torques.png, angles.png, animation.gif,
params.yaml and logs/. Exit status 0 after the episode, 1 if a node failed (a fault: no
joint state for more than --state-timeout-ticks control periods, none at all within
--first-state-timeout seconds, a state that is not finite or stamped ahead of this clock;
zero torque was commanded), 2 for a refused input.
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

import yaml  # noqa: E402

from mt_run import animation, launcher, parameters, run_folder  # noqa: E402
from mt_executor.robot_node import command_topic  # noqa: E402
from mt_ros import topics  # noqa: E402

ROOT = _env.ROOT
CONFIG = ROOT / 'config'
NODES = {'mt_sim': 'mt_sim.sim_node', 'mt_robot': 'mt_executor.robot_node'}


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description='Run a saved motion-template policy on a ros2_control robot (joint_states '
                    'in, <controller>/commands out), by default against mt_sim in real time.')
    parser.add_argument('task', choices=parameters.task_names(CONFIG),
                        help='task (a file in config/)')
    parser.add_argument('--policy', type=pathlib.Path, metavar='FILE',
                        help='saved policy (RUN/policy/best.npz); default: the task\'s initial '
                             'distributions')
    parser.add_argument('--force', action='store_true',
                        help='run a --policy learned for another robot or task setting '
                             '(refused without; the differences are printed either way)')
    parser.add_argument('--controller', default='effort_controller',
                        help='forward effort controller taking <controller>/commands '
                             '(default effort_controller)')
    parser.add_argument('--joint-names', metavar='A,B',
                        help='the robot\'s names of the task\'s joints, in order (default: '
                             'mt_sim\'s, e.g. joint1,joint2)')
    parser.add_argument('--condition', help='start condition (balance2: F10, F15, F20, F25)')
    parser.add_argument('--state-timeout-ticks', type=int, default=5, metavar='N',
                        help='a fault after more than N control periods without a joint state')
    parser.add_argument('--first-state-timeout', type=float, metavar='S',
                        help='a fault without a first joint state within S seconds '
                             '(default 30)')
    parser.add_argument('--no-sim', action='store_true',
                        help='do not start mt_sim: drive the robot that is already running')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='a task parameter, e.g. --set balance_duration=5.0')
    parser.add_argument('--out', type=pathlib.Path, help='run folder (default runs/robot-TASK-<time>)')
    parser.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: the shell\'s, else 0)')
    args = parser.parse_args(argv)
    if args.force and not args.policy:
        parser.error('--force is for --policy: it runs a policy learned for another robot')
    if args.state_timeout_ticks < 1:
        parser.error(f'--state-timeout-ticks must be >= 1, got {args.state_timeout_ticks}')
    wait = args.first_state_timeout
    if wait is not None and not 0 <= wait <= 1e6:
        parser.error(f'--first-state-timeout must be 0 .. 1e6 s, got {wait}')
    for name in ('out', 'policy'):
        if getattr(args, name) is not None:
            setattr(args, name, getattr(args, name).resolve())
    return args


def build_parameters(args: argparse.Namespace) -> dict:
    """The task file's common parameters, the --set changes, and the two nodes' sections."""
    return parameters.robot_parameters(
        CONFIG, args.task, sets=args.set, condition=args.condition, policy=args.policy,
        controller=args.controller, joint_names=args.joint_names, no_sim=args.no_sim,
        state_timeout_ticks=args.state_timeout_ticks, force=args.force,
        first_state_timeout=args.first_state_timeout)


def run(args: argparse.Namespace) -> int:
    env, domain = launcher.ros_environment(args.domain_id)
    params = build_parameters(args)
    lock = None if args.no_sim else launcher.lock_domain(domain)  # noqa: F841 -- held
    run_dir = args.out or ROOT / 'runs' / f'robot-{args.task}-{time.strftime("%Y%m%d-%H%M%S")}'
    launcher.check_writable(run_dir)
    params_file = run_dir / 'params.yaml'
    params_file.write_text(yaml.safe_dump(params, sort_keys=False))

    launcher.interrupt_on_signals()
    graph = launcher.Graph(run_dir, params_file, env, nodes=NODES, finisher='mt_robot')
    names = ['mt_robot'] if args.no_sim else ['mt_sim', 'mt_robot']
    controller = command_topic(args.controller)
    print(f'run folder: {run_dir}\nstarting {", ".join(names)} in ROS_DOMAIN_ID {domain}: '
          f'{topics.JOINT_STATES} -> {controller} (logs in {run_dir / "logs"})', file=sys.stderr)
    code = 0
    try:
        for name in names:
            graph.start(name)
        while graph.procs['mt_robot'].poll() is None:
            failure = graph.failed()
            if failure:
                break
            time.sleep(0.2)
        failure = graph.failed()
        if failure:
            name, status = failure
            print(f'error: {name} exited with status {status}; last lines of its log:\n'
                  f'{graph.log_tail(name)}', file=sys.stderr)
            code = 1
    except KeyboardInterrupt:
        print('\ninterrupted: stopping (zero torque is commanded)', file=sys.stderr)
        code = 130
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        graph.stop()
    result_file = run_dir / 'robot_result.json'
    if not result_file.exists():
        return code or 1
    result = json.loads(result_file.read_text())
    for path in run_folder.write_plots(run_dir) + animation.write_animations(run_dir):
        print(f'plot: {path}', file=sys.stderr)
    print(json.dumps({k: result.get(k) for k in ('task', 'condition', 'return', 'ticks',
                                                 'fallen', 'fault')}), flush=True)
    return code


def main() -> int:
    return launcher.refusing_main('run_robot.py', run, parse_args)


if __name__ == '__main__':
    sys.exit(main())
