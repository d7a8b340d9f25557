"""Simulator throughput: `python scripts/bench_sim.py` prints environment-steps per second.

For each batch size (default B = 1 and B = 51) it measures, in one run:

1. core      `mt_sim.dynamics.step` alone in a loop (PD torque computed in numpy);
2. ros 1-proc the full lockstep loop through ROS 2: the simulator node and a minimal
             effort-replying node (same PD) on one executor in this process;
3. ros 2-proc the same with the simulator node in a child process (`python -m mt_sim.sim_node`);

and the ratio ROS/core; then the launcher's own loop (simulator and executor nodes running
the task's template batches in one process) against the same cores called directly, with
the lockstep topics handed over within the process (the default, `mt_ros.local_topics`)
and over DDS, all three measured in turns, and the microseconds a control tick of the batch
costs in the cores and in ROS on top. The ROS cost of a tick is about fixed (two messages),
so the ratios fall as the cores get faster. The default run
takes well under a minute; `--seconds` sets the time per measurement. A benchmark prints
figures; no test asserts wall-clock times.
"""
from __future__ import annotations

import argparse
import array
import os
import pathlib
import signal
import subprocess
import sys
import time

import _env

_env.ensure()

ROOT = pathlib.Path(__file__).resolve().parents[1]
SIM_SRC = ROOT / 'ros_ws' / 'src' / 'mt_sim'
try:
    import mt_sim  # noqa: F401  (the overlay provides it when its develop path is set)
except ImportError:
    sys.path.insert(0, str(SIM_SRC))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from mt_msgs.msg import EffortBatch, StateBatch  # noqa: E402

from mt_sim import dynamics as dyn  # noqa: E402
from mt_sim.sim_node import SimNode  # noqa: E402
from mt_ros.local_topics import connect, raise_failure  # noqa: E402
from mt_ros.spin import make_ros_executor  # noqa: E402
from mt_ros.topics import EFFORT_BATCH, STATE_BATCH, TICK_QOS, create_publisher  # noqa: E402

KP, KD = 40.0, 8.0  #: [N m/rad], [N m s/rad] the replier's PD gains (any bounded torque will do)


def pd_torque(state: np.ndarray, n: int) -> np.ndarray:
    return -KP * state[:, :n] - KD * state[:, n:]


WINDOW = 0.5  #: [s] length of one timing window
ROUNDS = 3  #: the launcher's loop: cores and both graphs measured in turns, this many times


def _rates(count, advance, batch: int, seconds: float) -> list[float]:
    """env-steps/s of consecutive WINDOW-long windows over ``seconds``; ``advance()`` does work."""
    rates = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        start_count, start = count(), time.perf_counter()
        while time.perf_counter() - start < WINDOW:
            advance()
        rates.append(batch * (count() - start_count) / (time.perf_counter() - start))
    return rates


def bench_core(model, batch: int, seconds: float, substeps: int) -> list[float]:
    n = model.num_joints
    box = {'state': dyn.zero_state(model, batch), 'steps': 0}
    box['state'][:, 0] = 0.1

    def advance():
        for _ in range(10):
            box['state'], _ = dyn.step(model, box['state'], pd_torque(box['state'], n),
                                       dyn.CONTROL_PERIOD, substeps)
        box['steps'] += 10
    return _rates(lambda: box['steps'], advance, batch, seconds)


class Replier(Node):
    """Answers every new StateBatch with a PD torque for the same step (repeats ignored)."""

    def __init__(self, **kwargs):
        super().__init__('mt_bench_replier', **kwargs)
        self.pub = create_publisher(self, EffortBatch, EFFORT_BATCH)
        self.sub = self.create_subscription(StateBatch, STATE_BATCH, self.on_state, TICK_QOS)
        self.answered = -1
        self.replies = 0
        self.msg = EffortBatch()

    def on_state(self, msg: StateBatch) -> None:
        if msg.step <= self.answered:  # a republished state already answered
            return
        n = msg.num_joints
        q = np.frombuffer(msg.position, dtype=np.float64).reshape(-1, n)
        dq = np.frombuffer(msg.velocity, dtype=np.float64).reshape(-1, n)
        out = self.msg
        out.step, out.num_envs, out.num_joints = msg.step, msg.num_envs, n
        out.effort = array.array('d', (-KP * q - KD * dq).tobytes())
        self.pub.publish(out)
        self.answered = msg.step
        self.replies += 1


def _spin_for(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


def _measure(executor, replier: Replier, batch: int, seconds: float, what: str) -> list[float]:
    deadline = time.monotonic() + 20.0
    while replier.replies < 20:  # discovery done and the loop running
        if time.monotonic() > deadline:
            raise SystemExit(f'{what}: the lockstep loop did not start within 20 s')
        executor.spin_once(timeout_sec=0.05)
    _spin_for(executor, 0.2)  # warm-up
    return _rates(lambda: replier.replies, lambda: executor.spin_once(timeout_sec=0.05),
                  batch, seconds)


def bench_ros_one_process(robot: str, batch: int, seconds: float, substeps: int,
                          events: bool) -> list[float]:
    context = Context()
    rclpy.init(context=context)
    try:
        sim = SimNode(context=context, parameter_overrides=[
            Parameter('robot', value=robot), Parameter('num_envs', value=batch),
            Parameter('substeps', value=substeps), Parameter('republish_period', value=0.0),
            Parameter('initial_position', value=[0.1] + [0.0] * (dyn.make_robot(robot).num_joints - 1))])
        replier = Replier(context=context)
        executor = make_ros_executor(context=context, events=events)
        executor.add_node(sim)
        executor.add_node(replier)
        try:
            rate = _measure(executor, replier, batch, seconds, 'ros 1-proc')
            if sim.counts['stale'] or sim.counts['malformed']:
                print(f'  note: {dict(sim.counts)}', file=sys.stderr)
            return rate
        finally:
            executor.shutdown()
            sim.destroy_node()
            replier.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def bench_ros_two_processes(robot: str, batch: int, seconds: float, substeps: int,
                            events: bool) -> list[float]:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(SIM_SRC), env.get('PYTHONPATH')) if p)
    n = dyn.make_robot(robot).num_joints
    initial = '[' + ', '.join(['0.1'] + ['0.0'] * (n - 1)) + ']'
    child = subprocess.Popen(
        [sys.executable, '-m', 'mt_sim.sim_node', '--ros-args', '-p', f'robot:={robot}',
         '-p', f'num_envs:={batch}', '-p', f'substeps:={substeps}', '-p', 'republish_period:=0.2',
         '-p', f'initial_position:={initial}', '--log-level', 'warn'],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    context = Context()
    rclpy.init(context=context)
    try:
        replier = Replier(context=context)
        executor = make_ros_executor(context=context, events=events)
        executor.add_node(replier)
        try:
            return _measure(executor, replier, batch, seconds, 'ros 2-proc')
        finally:
            executor.shutdown()
            replier.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        child.send_signal(signal.SIGINT)
        try:
            _, err = child.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            child.kill()
            _, err = child.communicate()
        if child.returncode not in (0, -signal.SIGINT):
            print(f'  simulator child exited with {child.returncode}:\n{err[-2000:]}', file=sys.stderr)


def bench_template_core(task_name: str, seconds: float) -> list[float]:
    """The launcher's loop without ROS: `BatchSim` and `BatchRollout` of the task's batches
    (the initial policy), called directly. env-steps/s."""
    from mt_executor.rollout import BatchRollout, InitialPolicy, batch_rng
    from mt_executor.tasks import make_task
    from mt_sim.batch import BatchSim
    task = make_task(task_name)
    sim = BatchSim(dyn.make_robot(task.robot, torque_limit=tuple(task.torque_limit)),
                   task.batch_size(), task.control_period, dyn.DEFAULT_SUBSTEPS)
    box = {'rollout': None, 'ticks': 0, 'batch': 0}
    n = task.num_joints

    def advance():
        rollout = box['rollout']
        if rollout is None or rollout.done:
            rollout = box['rollout'] = BatchRollout(task, InitialPolicy(task),
                                                    task.episode_specs(),
                                                    batch_rng(0, box['batch']))
            box['batch'] += 1
            req = rollout.reset_request()
            sim.reset((), req.position.ravel(), req.velocity.ravel(), ())
        u = rollout.act(sim.state[:, :n], sim.state[:, n:], sim.fallen, sim.applied)
        if not rollout.done:
            sim.advance(u)
        box['ticks'] += 1
    return _rates(lambda: box['ticks'], advance, task.batch_size(), seconds)


def bench_template_graph(task_name: str, seconds: float, events: bool,
                         local: bool = True) -> list[float]:
    """The same batches through the launcher's default layout: the simulator node and the
    executor node on one executor in one process (`mt_executor.composed`), the lockstep
    topics delivered within the process (``local``, `mt_ros.local_topics`) or over DDS.
    env-steps/s."""
    from mt_executor.executor_node import ExecutorNode
    from mt_executor.tasks import make_task
    task = make_task(task_name)
    context = Context()
    rclpy.init(context=context)
    try:
        sim = SimNode(context=context, parameter_overrides=[
            Parameter('robot', value=task.robot), Parameter('num_envs', value=task.batch_size()),
            Parameter('torque_limit', value=[float(v) for v in task.torque_limit])])
        node = ExecutorNode(context=context, parameter_overrides=[
            Parameter('task', value=task_name), Parameter('max_batches', value=-1),
            Parameter('wait_for_policy', value=False)])
        executor = make_ros_executor(context=context, events=events)
        executor.add_node(sim)
        executor.add_node(node)
        links = connect(executor, [sim, node], (STATE_BATCH, EFFORT_BATCH)) if local else []

        def spin_once():
            executor.spin_once(timeout_sec=0.05)
            raise_failure(links)  # as the launcher's spin loop does
        states = lambda: node.diagnostics.counts['state']  # noqa: E731
        try:
            deadline = time.monotonic() + 20.0
            while states() < 20:
                if time.monotonic() > deadline:
                    raise SystemExit('graph loop: the first batch did not start within 20 s')
                spin_once()
            return _rates(states, spin_once, task.batch_size(), seconds)
        finally:
            executor.shutdown()
            node.destroy_node()
            sim.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--robot', default='pendulum2', choices=dyn.ROBOT_NAMES)
    parser.add_argument('--batch', type=int, nargs='+', default=[1, 51], help='batch sizes B')
    parser.add_argument('--seconds', type=float, default=3.0, help='[s] per measurement')
    parser.add_argument('--substeps', type=int, default=dyn.DEFAULT_SUBSTEPS)
    parser.add_argument('--task', default='swingup2',
                        help='task whose template batches the launcher\'s loop runs ('' : skip)')
    parser.add_argument('--executor', choices=('events', 'single'), default='events',
                        help='rclpy executor of the ROS loops (events falls back to single)')
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    events = args.executor == 'events'
    model = dyn.make_robot(args.robot)
    print(f'{args.robot}, control period {dyn.CONTROL_PERIOD * 1e3:g} ms, {args.substeps} RK4 substeps, '
          f'{args.executor} executor, {args.seconds:g} s per figure, ROS_DOMAIN_ID {os.environ["ROS_DOMAIN_ID"]}')
    print(f'env-steps/s, best {WINDOW:g} s window (median in brackets; the machine may be shared)')
    print(f'{"B":>4} {"core":>18} {"ros 1-proc":>18} {"ros 2-proc":>18} {"1-proc/core":>12} '
          f'{"2-proc/core":>12}')
    for batch in args.batch:
        core = bench_core(model, batch, args.seconds, args.substeps)
        one = bench_ros_one_process(args.robot, batch, args.seconds, args.substeps, events)
        two = bench_ros_two_processes(args.robot, batch, args.seconds, args.substeps, events)
        best = [max(r) for r in (core, one, two)]
        med = [float(np.median(r)) for r in (core, one, two)]
        cells = ' '.join(f'{b:>9,.0f} [{m:>6,.0f}]' for b, m in zip(best, med))
        print(f'{batch:>4} {cells} {best[1] / best[0]:>5.2f} [{med[1] / med[0]:.2f}] '
              f'{best[2] / best[0]:>5.2f} [{med[2] / med[0]:.2f}]   core {1e6 * batch / best[0]:.0f} us/step',
              flush=True)
    if args.task:
        print(f'\nthe launcher\'s default loop on {args.task} (B = batch of the task, initial '
              'policy): simulator + executor nodes in one process against the same cores '
              'called directly')
        # in turns, so that a change of the machine's speed (it may be shared) hits all three
        runs = {'core': [], True: [], False: []}
        for _ in range(ROUNDS):
            runs['core'] += bench_template_core(args.task, args.seconds / ROUNDS)
            for local in (True, False):
                runs[local] += bench_template_graph(args.task, args.seconds / ROUNDS, events, local)
        from mt_executor.tasks import make_task
        B = make_task(args.task).batch_size()
        print(f'{"":>4} {"cores":>18} {"graph":>18} {"graph/cores":>12}  us a tick: cores, ROS on top')
        core = runs['core']
        for local, label in ((True, 'the default: lockstep topics within the process'),
                             (False, 'the same over DDS (MT_LOCAL_TOPICS=off)')):
            graph = runs[local]
            best, med = (max(core), max(graph)), (float(np.median(core)), float(np.median(graph)))
            tick_us = [1e6 * B / r for r in best]  # [us] a control tick of the whole batch
            print(f'{"":>4} {best[0]:>9,.0f} [{med[0]:>6,.0f}] {best[1]:>9,.0f} [{med[1]:>6,.0f}] '
                  f'{best[1] / best[0]:>5.2f} [{med[1] / med[0]:.2f}]  {tick_us[0]:.0f} + '
                  f'{tick_us[1] - tick_us[0]:.0f}   {label}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
