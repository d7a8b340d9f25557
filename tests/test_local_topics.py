"""In-process delivery of the lockstep topics (mt_ros.local_topics), as the launcher's
composed simulator + executor process uses it.

The real simulator and executor nodes on one rclpy executor, with a stand-in learner; one
batch with the lockstep topics linked within the process, against the same batch over DDS.
Needs the built workspace: `python scripts/run_tests.py tests/test_local_topics.py`.
"""
import time

import numpy as np
import pytest

from conftest import spin_until, task_sim_node

import rclpy  # noqa: F401  (the node tests need the built workspace)
from rclpy.node import Node
from rclpy.parameter import Parameter

from mt_msgs.msg import EffortBatch, StateBatch, Transition
from mt_executor.executor_node import ExecutorNode
from mt_executor.tasks import make_task
from mt_ros import topics
from mt_ros.local_topics import connect
from mt_sim.sim_node import SimNode
from mt_ros.spin import make_ros_executor

LOCKSTEP = (topics.STATE_BATCH, topics.EFFORT_BATCH)


def run_batch(context, local, outsider=False, events=True):
    """One swingup1 batch (3 episodes, seed 4); returns (transitions, links, nodes)."""
    task = make_task('swingup1', episodes=2, balance_duration=0.3)
    sim = task_sim_node(context, task)
    node = ExecutorNode(context=context, parameter_overrides=[
        Parameter('task', value='swingup1'), Parameter('episodes', value=2),
        Parameter('balance_duration', value=0.3), Parameter('seed', value=4),
        Parameter('wait_for_policy', value=False), Parameter('max_batches', value=1)])
    learner = Node('stand_in_learner', context=context)
    transitions, states = [], []
    learner.create_subscription(Transition, '/mt/transitions', transitions.append,
                                topics.DATA_QOS)
    if outsider:  # someone else listening to the lockstep (ros2 topic echo, a bag recorder)
        learner.create_subscription(StateBatch, '/mt/state_batch', states.append,
                                    topics.TICK_QOS)
    executor = make_ros_executor(context=context, events=events)
    for n in (sim, node, learner):
        executor.add_node(n)
    links = connect(executor, [sim, node], LOCKSTEP) if local else []
    try:
        assert spin_until(executor, node.finished.done) and node.finished.result() == 0
        # the last transitions, and the outsider's states
        spin_until(executor, lambda: False, timeout=0.5)
        return transitions, links, dict(sim=sim, executor=node, states=states)
    finally:
        executor.shutdown()
        for n in (sim, node, learner):
            n.destroy_node()


def linked_on_one_executor(context, nodes):
    """An executor spinning ``nodes``, with the lockstep topics linked among them."""
    executor = make_ros_executor(context=context)
    for n in nodes:
        executor.add_node(n)
    return executor, connect(executor, nodes, LOCKSTEP)


def as_rows(transitions):
    return sorted((t.episode_id, t.decision_index, t.template_id, t.reward, t.duration,
                   tuple(t.state), tuple(t.params), tuple(t.next_position))
                  for t in transitions)


@pytest.mark.parametrize('events', [True, False], ids=['events', 'single-threaded'])
def test_a_batch_over_local_topics_is_the_batch_over_dds(context, events):
    over_dds, _, _ = run_batch(context, local=False, events=events)
    local, links, nodes = run_batch(context, local=True, events=events)
    assert len(over_dds) > 3 and as_rows(local) == as_rows(over_dds)  # exactly
    assert sorted(link.topic_name for link in links) == \
        ['/mt/effort_batch', '/mt/state_batch']
    state_link, effort_link = sorted(links, key=lambda link: link.topic_name != '/mt/state_batch')
    ticks = nodes['executor'].diagnostics.counts['state']
    assert state_link.local_count >= ticks > 100
    assert effort_link.local_count == nodes['sim'].counts['applied'] >= ticks - 2
    assert [link.dds_count for link in links] == [0, 0]  # nobody else listened
    assert nodes['sim'].counts['stale'] == 0


def test_someone_else_listening_gets_every_state_and_each_is_handled_once(context):
    over_dds, _, _ = run_batch(context, local=False)
    local, links, nodes = run_batch(context, local=True, outsider=True)
    assert as_rows(local) == as_rows(over_dds)
    [state_link] = [link for link in links if link.topic_name == '/mt/state_batch']
    assert state_link.dds_count == state_link.local_count  # every state went out as well
    steps = [m.step for m in nodes['states']]
    assert steps == sorted(set(steps)) and len(steps) >= state_link.local_count - 1
    # the executor answered each state once, though its subscription got it both ways
    assert nodes['executor'].diagnostics.counts['state'] <= len(set(steps)) + 1
    assert nodes['sim'].counts['stale'] == 0


def test_a_listener_in_another_process_causes_no_stale_refusals(context):
    """A bag recorder listens from another process: each torque batch then also reaches the
    simulator over DDS, after the in-process copy and several ticks late (the executor takes
    DDS messages only between runs of local deliveries). Each is handled once: no stale
    refusals (`--record` printed `mt_sim: stale 163` on a healthy run). A stale command from
    that other process is still refused."""
    from rclpy.context import Context
    sim = SimNode(context=context, parameter_overrides=[
        Parameter('robot', value='pendulum1'), Parameter('num_envs', value=2)])
    stepper = Node('stepper', context=context)
    efforts = stepper.create_publisher(EffortBatch, 'mt/effort_batch', topics.TICK_PUB_QOS)
    ticks, answered = 600, [None]  # None: not linked yet

    def answer(state):  # each step once, as the executor does (a new subscriber gets a repeat)
        if answered[0] is not None and answered[0] < state.step < ticks:
            answered[0] = state.step
            efforts.publish(EffortBatch(step=state.step, num_envs=2, num_joints=1,
                                        effort=[0.1, -0.1]))
    stepper.create_subscription(StateBatch, 'mt/state_batch', answer, topics.TICK_QOS)
    elsewhere = Context()  # stands for the recorder's process: a participant of its own
    rclpy.init(context=elsewhere)
    recorder = Node('recorder', context=elsewhere)
    recorder.create_subscription(EffortBatch, '/mt/effort_batch', lambda m: None,
                                 topics.TICK_QOS)
    outside = recorder.create_publisher(EffortBatch, '/mt/effort_batch', topics.TICK_QOS)
    executor = make_ros_executor(context=context)
    for n in (sim, stepper):
        executor.add_node(n)
    try:
        assert spin_until(executor, lambda: efforts.get_subscription_count() >= 2
                          and outside.get_subscription_count() >= 1)
        [effort_link] = [link for link in connect(executor, [sim, stepper], LOCKSTEP)
                         if link.topic_name == '/mt/effort_batch']
        answered[0] = -1
        sim.publish_state()  # the first state again, now that the topics are linked
        assert spin_until(executor, lambda: sim.sim.step == ticks)
        spin_until(executor, lambda: False, timeout=0.5)  # the last DDS copies
        assert effort_link.dds_count > ticks / 2, 'the torques went over DDS as well'
        assert sim.counts['applied'] == ticks and sim.counts['stale'] == 0
        outside.publish(EffortBatch(step=3, num_envs=2, num_joints=1, effort=[0.0, 0.0]))
        assert spin_until(executor, lambda: sim.counts['stale'] == 1), \
            'a stale command from elsewhere is still refused'
    finally:
        executor.shutdown()
        for n in (sim, stepper, recorder):
            n.destroy_node()
        rclpy.try_shutdown(context=elsewhere)


def test_a_message_from_outside_the_link_still_arrives(context):
    """A linked subscription still takes what others publish on its topic over DDS: here a
    malformed torque batch, which the simulator rejects and counts."""
    task = make_task('swingup1')
    sim = SimNode(context=context, parameter_overrides=[
        Parameter('robot', value=task.robot), Parameter('num_envs', value=3)])
    node = ExecutorNode(context=context, parameter_overrides=[
        Parameter('task', value='swingup1'), Parameter('max_batches', value=1)])
    other = Node('someone_else', context=context)
    pub = other.create_publisher(EffortBatch, '/mt/effort_batch', topics.TICK_QOS)
    executor = make_ros_executor(context=context)
    for n in (sim, node, other):
        executor.add_node(n)
    connect(executor, [sim, node], LOCKSTEP)
    try:
        spin_until(executor, lambda: pub.get_subscription_count() >= 1)
        pub.publish(EffortBatch(step=0, num_envs=3, num_joints=1, effort=[np.nan] * 2))
        spin_until(executor, lambda: sim.counts['malformed'] >= 1)
        assert sim.counts['malformed'] == 1
    finally:
        executor.shutdown()
        for n in (sim, node, other):
            n.destroy_node()


def test_an_exception_in_a_callback_run_locally_leaves_the_spin_loop(context):
    """Raised inside an executor task, an exception crashes the EventsExecutor (a segfault);
    the link keeps it and the spin loop raises it, as for a callback that DDS ran."""
    from rclpy.task import Future
    from std_msgs.msg import Int32
    from mt_ros.spin import spin

    def broken(msg):
        raise RuntimeError(f'broken callback got {msg.data}')
    a, b = Node('a', context=context), Node('b', context=context)
    pub = a.create_publisher(Int32, 'mt/state_batch', topics.TICK_QOS)
    b.create_subscription(Int32, 'mt/state_batch', broken, topics.TICK_QOS)
    executor, links = linked_on_one_executor(context, [a, b])
    try:
        assert len(links) == 1
        pub.publish(Int32(data=7))
        give_up = Future()  # ends the spin if nothing is raised
        a.create_timer(5.0, lambda: give_up.set_result(None))
        with pytest.raises(RuntimeError, match='broken callback got 7'):
            spin(executor, context, finished=give_up, links=links)
    finally:
        executor.shutdown()
        a.destroy_node()
        b.destroy_node()


def test_topics_are_linked_within_a_namespace_and_only_those_named(context):
    """run_graph.py --namespace a: /a/mt/state_batch is linked; a topic not named is not."""
    from std_msgs.msg import Int32
    a = Node('a', namespace='a', context=context)
    b = Node('b', namespace='a', context=context)
    for name in ('mt/state_batch', 'mt/other'):
        a.create_publisher(Int32, name, topics.TICK_QOS)
        b.create_subscription(Int32, name, lambda msg: None, topics.TICK_QOS)
    executor = make_ros_executor(context=context)
    try:
        links = connect(executor, [a, b], LOCKSTEP)
        assert [link.topic_name for link in links] == ['/a/mt/state_batch']
    finally:
        executor.shutdown()
        a.destroy_node()
        b.destroy_node()


def test_other_callbacks_run_while_the_lockstep_runs_in_the_process(context):
    """A ping-pong that never waits (the lockstep) runs in one executor task for at most
    DRAIN_SECONDS at a time: a timer of the same executor still fires."""
    from std_msgs.msg import Int32
    from mt_ros import local_topics
    a, b = Node('a', context=context), Node('b', context=context)
    ping = a.create_publisher(Int32, 'mt/state_batch', topics.TICK_QOS)
    pong = b.create_publisher(Int32, 'mt/effort_batch', topics.TICK_QOS)
    b.create_subscription(Int32, 'mt/state_batch',
                          lambda msg: pong.publish(Int32(data=msg.data + 1)), topics.TICK_QOS)
    end = time.monotonic() + 1.0

    def answer(msg):  # until `end`, so that a delivery that never yields fails, not hangs
        if time.monotonic() < end:
            ping.publish(Int32(data=msg.data + 1))
    a.create_subscription(Int32, 'mt/effort_batch', answer, topics.TICK_QOS)
    fired = []
    timer_period = 0.01
    a.create_timer(timer_period, lambda: fired.append(time.monotonic()))
    executor, links = linked_on_one_executor(context, [a, b])
    try:
        assert len(links) == 2
        ping.publish(Int32(data=0))
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        hand_overs = sum(link.local_count for link in links)
        assert hand_overs > 2000  # the ping-pong ran on ...
        # ... and the timer got its turns: every one or two runs of DRAIN_SECONDS (the
        # EventsExecutor: two), a quarter of that as the bound
        assert len(fired) >= 0.25 / max(timer_period, local_topics.DRAIN_SECONDS)
    finally:
        executor.shutdown()
        a.destroy_node()
        b.destroy_node()
