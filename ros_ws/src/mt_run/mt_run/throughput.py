"""Throughput of the simulator and of the graph's loop, in environment-steps per second.

What `scripts/bench_sim.py` prints, measured over consecutive WINDOW-long windows: the
dynamics core alone (`bench_core`), the lockstep loop through ROS 2 with the simulator node
and a minimal effort-replying node in this process (`bench_ros_one_process`) or the simulator
in a child process (`bench_ros_two_processes`), and the launcher's own loop: the task's
template batches through `BatchSim` and `BatchRollout` called directly (`bench_template_core`)
or through the simulator and executor nodes in one process (`bench_template_graph`).
"""
from __future__ import annotations

import array
import signal
import subprocess
import sys
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from mt_msgs.msg import EffortBatch, StateBatch

from mt_sim import dynamics as dyn
from mt_sim.sim_node import SimNode
from mt_ros.local_topics import connect, raise_failure
from mt_ros.spin import make_ros_executor
from mt_ros.topics import EFFORT_BATCH, STATE_BATCH, TICK_QOS, create_publisher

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
    n = dyn.make_robot(robot).num_joints
    initial = '[' + ', '.join(['0.1'] + ['0.0'] * (n - 1)) + ']'
    child = subprocess.Popen(
        [sys.executable, '-m', 'mt_sim.sim_node', '--ros-args', '-p', f'robot:={robot}',
         '-p', f'num_envs:={batch}', '-p', f'substeps:={substeps}', '-p', 'republish_period:=0.2',
         '-p', f'initial_position:={initial}', '--log-level', 'warn'],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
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
