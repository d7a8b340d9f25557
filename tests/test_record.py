"""run_graph.py --record: the recorder's pure parts (mt_run/bag.py), the recorder node in
process, and real recorded runs read back with an independent reader (Foxglove's `mcap` with
its ROS 2 decoder, not the `rosbags` code that wrote the bag)."""
import errno
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest
import yaml

from conftest import spin_until
from mt_run import bag as _bag
from mt_ros import topics

ROOT = pathlib.Path(__file__).resolve().parents[1]

MSG_DIR = ROOT / 'ros_ws' / 'src' / 'mt_msgs' / 'msg'
GRAPH_TOPICS = {name: value for name, value in vars(topics).items()
                if name.isupper() and isinstance(value, str) and value != topics.RESET_ENVS}


def read_bag(bag: pathlib.Path):
    """{topic: [decoded message, ...]} in log-time order, and the MCAP summary."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    (mcap_file,) = bag.glob('*.mcap')
    messages = {}
    with open(mcap_file, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for _, channel, _, decoded in reader.iter_decoded_messages(log_time_order=True):
            messages.setdefault(channel.topic, []).append(decoded)
    return messages, summary


def channel_counts(summary) -> dict:
    return {channel.topic: summary.statistics.channel_message_counts.get(channel.id, 0)
            for channel in summary.channels.values()}


def bag_metadata(bag: pathlib.Path) -> dict:
    return yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def jsonl(path: pathlib.Path) -> list:
    return [json.loads(line) for line in path.read_text().splitlines()]


# --- the pure parts ---------------------------------------------------------------------

def test_the_bag_module_needs_no_rclpy():
    code = ('import sys; from mt_run import bag; '
            'assert "rclpy" not in sys.modules, "rclpy imported"')
    result = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr[-2000:]


def test_every_topic_of_the_graph_has_a_type_and_a_qos():
    assert set(topics.TOPIC_TYPES) == set(GRAPH_TOPICS.values()) == set(topics.TOPIC_QOS)
    for topic, msgtype in topics.TOPIC_TYPES.items():
        package, kind, name = msgtype.split('/')
        module = __import__(f'{package}.msg', fromlist=[name])
        assert kind == 'msg' and hasattr(module, name), (topic, msgtype)


def test_the_embedded_definitions_hash_as_the_built_interfaces_do():
    """rosbags' type hash of each mt_msgs type (from the .msg files) equals the RIHS01 that
    rosidl generated at the build: the bag describes exactly the types the nodes use."""
    store = _bag.make_typestore(MSG_DIR)
    built = ROOT / 'ros_ws' / 'install' / 'mt_msgs' / 'share' / 'mt_msgs' / 'msg'
    hashes = {}
    for path in built.glob('*.json'):
        for entry in json.loads(path.read_text())['type_hashes']:
            hashes[entry['type_name']] = entry['hash_string']
    names = [f'mt_msgs/msg/{p.stem}' for p in MSG_DIR.glob('*.msg')]
    assert names and all(name in hashes for name in names), sorted(hashes)
    for name in names:
        assert store.hash_rihs01(name) == hashes[name], name
    # and the standard types come from Jazzy's store
    assert store.hash_rihs01('sensor_msgs/msg/JointState').startswith('RIHS01_')


def test_offered_qos_keeps_every_policy_of_an_rclpy_profile():
    from rclpy.duration import Duration
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                           ReliabilityPolicy)
    from rosbags.interfaces import (QosDurability, QosHistory, QosLiveliness,
                                    QosReliability)
    for ours, theirs in ((HistoryPolicy, QosHistory), (ReliabilityPolicy, QosReliability),
                         (DurabilityPolicy, QosDurability), (LivelinessPolicy, QosLiveliness)):
        for member in ours:
            assert theirs(int(member)).name == member.name, member
    profile = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         deadline=Duration(seconds=1, nanoseconds=5))
    qos = _bag.offered_qos(profile)
    assert (qos.depth, qos.reliability.name, qos.durability.name) == \
        (7, 'BEST_EFFORT', 'TRANSIENT_LOCAL')
    assert (qos.deadline.sec, qos.deadline.nsec) == (1, 5)
    assert _bag.offered_qos(topics.TOPIC_QOS[topics.POLICY]).durability.name == 'TRANSIENT_LOCAL'


def test_a_resumed_run_records_into_a_new_bag(tmp_path):
    assert _bag.bag_dir(tmp_path) == tmp_path / 'bag'
    (tmp_path / 'bag').mkdir()
    assert _bag.bag_dir(tmp_path) == tmp_path / 'bag-2'
    (tmp_path / 'bag-2').mkdir()
    assert _bag.bag_dir(tmp_path) == tmp_path / 'bag-3'


def small_bag(path, store=None):
    store = store or _bag.make_typestore(MSG_DIR)
    qos = _bag.offered_qos(topics.TOPIC_QOS[topics.CLOCK])
    return _bag.Bag(path, store, {topics.CLOCK: ('rosgraph_msgs/msg/Clock', qos)})


def test_bag_errors_name_the_bag_and_the_reason(tmp_path, monkeypatch):
    store = _bag.make_typestore(MSG_DIR)
    (tmp_path / 'file').write_text('')
    with pytest.raises(_bag.BagError, match='cannot create the bag .*file/bag: Not a directory'):
        small_bag(tmp_path / 'file' / 'bag', store)
    (tmp_path / 'old').mkdir()
    with pytest.raises(_bag.BagError, match='cannot create the bag .*old: .*exists already'):
        small_bag(tmp_path / 'old', store)

    bag = small_bag(tmp_path / 'full', store)
    clock = store.serialize_cdr(store.types['rosgraph_msgs/msg/Clock'](
        clock=store.types['builtin_interfaces/msg/Time'](sec=1, nanosec=2)),
        'rosgraph_msgs/msg/Clock')
    bag.write(topics.CLOCK, 1, bytes(clock))

    def disk_full(*args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(bag._writer, 'write', disk_full)
    with pytest.raises(_bag.BagError, match='full after 1 messages: No space left on device'):
        bag.write(topics.CLOCK, 2, bytes(clock))
    monkeypatch.setattr(bag._writer, 'close', disk_full)
    with pytest.raises(_bag.BagError, match='cannot close the bag .*full: No space left'):
        bag.close()


def test_the_recorder_refuses_an_unwritable_bag_with_one_line(tmp_path):
    (tmp_path / 'file').write_text('')
    result = subprocess.run([sys.executable, '-m', 'mt_run.recorder',
                             str(tmp_path / 'file' / 'bag')],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 1, result.stderr[-2000:]
    assert result.stderr.strip().splitlines()[-1].startswith(
        '[mt_recorder] error: cannot create the bag'), result.stderr[-2000:]


def test_a_recorder_with_nothing_to_record_still_closes_a_valid_bag_on_ctrl_c(tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID=str(40 + (os.getpid() + 5) % 10))
    proc = subprocess.Popen([sys.executable, '-m', 'mt_run.recorder',
                             str(tmp_path / 'bag')], stderr=subprocess.PIPE, text=True,
                            env=env)
    deadline = time.monotonic() + 60
    while not (tmp_path / 'bag').exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err[-2000:]
    info = bag_metadata(tmp_path / 'bag')
    assert len(info['topics_with_message_count']) == len(topics.TOPIC_TYPES)
    assert info['message_count'] <= 1, 'at most its own /diagnostics'
    assert 'closed' in err.strip().splitlines()[-1]


# --- the node in process ----------------------------------------------------------------

def test_the_recorder_node_writes_raw_messages_and_gets_the_latched_one(context, tmp_path):
    from mt_run import recorder as _record
    from mt_msgs.msg import TaskTemplates, TemplateSpec, Transition
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    source = Node('source', context=context)
    templates = source.create_publisher(TaskTemplates, topics.TEMPLATES, topics.LATCHED_QOS)
    templates.publish(TaskTemplates(task='swingup1', beta=0.2,
                                    templates=[TemplateSpec(name='m0', state_dim=2)]))
    transitions = source.create_publisher(Transition, topics.TRANSITIONS, topics.DATA_QOS)
    recorder = _record.RecorderNode(
        _bag.Bag(tmp_path / 'bag', _bag.make_typestore(MSG_DIR), _record.bag_topics()),
        context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(source)
    executor.add_node(recorder)
    try:
        assert recorder.get_fully_qualified_name() == '/mt_recorder'
        assert spin_until(executor, lambda: transitions.get_subscription_count() > 0)
        for k in range(3):
            transitions.publish(Transition(episode_id=7, decision_index=k, reward=-0.5 * k))
        assert spin_until(executor, lambda: recorder.diagnostics.counts[topics.TRANSITIONS] == 3
                          and recorder.diagnostics.counts[topics.TEMPLATES] == 1)
        recorder.bag.close()
    finally:
        executor.shutdown()
        recorder.destroy_node()
        source.destroy_node()
    messages, summary = read_bag(tmp_path / 'bag')
    assert [m.decision_index for m in messages['/' + topics.TRANSITIONS]] == [0, 1, 2]
    assert messages['/' + topics.TRANSITIONS][2].reward == -1.0
    assert messages['/' + topics.TEMPLATES][0].templates[0].name == 'm0'
    assert channel_counts(summary)['/' + topics.STATE_BATCH] == 0, 'every topic is in the bag'
    assert {t['topic_metadata']['name'] for t in bag_metadata(tmp_path / 'bag')[
        'topics_with_message_count']} == {'/' + t for t in topics.TOPIC_TYPES}


def test_a_write_failure_stops_the_recording_and_is_kept(context, tmp_path):
    from mt_run import recorder as _record
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    bag = _bag.Bag(tmp_path / 'bag', _bag.make_typestore(MSG_DIR), _record.bag_topics())

    def disk_full(topic, time_ns, data):
        raise _bag.BagError(f'cannot write the bag {bag.path} after 0 messages: '
                            'No space left on device')
    bag.write = disk_full
    recorder = _record.RecorderNode(bag, context=context)
    source = Node('source', context=context)
    clock = source.create_publisher(Clock, topics.CLOCK, topics.TOPIC_QOS[topics.CLOCK])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(source)
    executor.add_node(recorder)
    try:
        assert spin_until(executor, lambda: clock.get_subscription_count() > 0)
        for _ in range(3):
            clock.publish(Clock())
            executor.spin_once(timeout_sec=0.05)
        assert spin_until(executor, lambda: recorder.error is not None)
        assert 'No space left on device' in recorder.error
        assert recorder.diagnostics.counts[topics.CLOCK] == 0
    finally:
        executor.shutdown()
        recorder.destroy_node()
        source.destroy_node()
        bag.abort()


def test_every_node_publishes_with_the_qos_the_bag_records(context, tmp_path):
    """The recorder writes topics.TOPIC_QOS into the bag as the publishers' offered QoS:
    the simulator, executor and learner nodes publish with exactly those profiles."""
    from rclpy.parameter import Parameter
    from mt_executor.executor_node import ExecutorNode
    from mt_learner.learner_node import LearnerNode
    from mt_sim.sim_node import SimNode
    task = [Parameter('task', value='swingup1'), Parameter('episodes', value=2)]
    nodes = [SimNode(context=context, parameter_overrides=[Parameter('num_envs', value=3)]),
             ExecutorNode(context=context, parameter_overrides=[
                 *task, Parameter('wait_for_policy', value=False)]),
             LearnerNode(context=context, parameter_overrides=[
                 *task, Parameter('run_dir', value=str(tmp_path / 'run'))])]
    try:
        seen = set()
        for node in nodes:
            for pub in node.publishers:
                topic = pub.topic_name.lstrip('/')
                if topic in ('rosout', 'parameter_events'):
                    continue
                offered, expected = pub.qos_profile, topics.TOPIC_QOS[topic]
                for policy in ('history', 'depth', 'reliability', 'durability'):
                    assert getattr(offered, policy) == getattr(expected, policy), (topic, policy)
                seen.add(topic)
        assert {topics.STATE_BATCH, topics.EFFORT_BATCH, topics.JOINT_STATES, topics.CLOCK,
                topics.TRANSITIONS, topics.POLICY, topics.DIAGNOSTICS} <= seen
    finally:
        for node in nodes:
            node.destroy_node()


STALLED_LISTENER = """
import sys, time
import rclpy
from mt_run import recorder as _record
from mt_msgs.msg import StateBatch
from mt_ros import topics
rclpy.init()
node = rclpy.create_node('stalled_listener')
steps = set()
node.create_subscription(StateBatch, sys.argv[1], lambda msg: steps.add(msg.step),
                         _record.subscription_qos(topics.TOPIC_QOS[topics.STATE_BATCH]))
print('ready', flush=True)
end = time.monotonic() + 20
while len(steps) < int(sys.argv[2]) and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
print(len(steps), flush=True)
"""


def test_a_listener_stopped_for_a_moment_still_gets_every_tick(context):
    """A recorder whose process gets no CPU for a while (SIGSTOP here; busy cores in a run)
    has the ticks it missed resent: the publishers keep the last 1000 (topics.TICK_PUB_QOS).
    With the earlier depth of 10 the listener lost about the ticks of its stop."""
    from rclpy.node import Node
    from mt_msgs.msg import StateBatch
    name, total, stop, resume = '/stall_check/mt/state_batch', 1000, 200, 800
    listener = subprocess.Popen([sys.executable, '-c', STALLED_LISTENER, name, str(total)],
                                stdout=subprocess.PIPE, text=True, cwd=ROOT)
    source = Node('ticker', context=context)
    try:
        assert listener.stdout.readline().strip() == 'ready'
        pub = source.create_publisher(StateBatch, name, topics.TOPIC_QOS[topics.STATE_BATCH])
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # the listener's reader matched too
        values = [0.1] * 2 * 51  # a swingup2 batch: 51 environments of 2 joints
        for step in range(total):
            if step == stop:
                os.kill(listener.pid, signal.SIGSTOP)
            if step == resume:
                os.kill(listener.pid, signal.SIGCONT)
            pub.publish(StateBatch(step=step, num_envs=51, num_joints=2, position=values,
                                   velocity=values, effort=values, fallen=[False] * 51))
            time.sleep(0.0005)
        out, _ = listener.communicate(timeout=90)
        assert out.split()[-1] == str(total), f'the listener got {out.split()[-1]} of {total}'
    finally:
        if listener.poll() is None:
            os.kill(listener.pid, signal.SIGCONT)
            listener.kill()
        source.destroy_node()


# --- real recorded runs -----------------------------------------------------------------

@pytest.fixture(scope='module')
def recorded_run(short_run):
    """conftest.py's short run, recorded: swingup1, 2 batches of 3 + 1 episodes, seed 1."""
    out, result = short_run
    messages, summary = read_bag(out / 'bag')
    return out, result, messages, summary


def test_the_bag_holds_every_topic_with_metadata_counts_and_qos(recorded_run):
    out, result, messages, summary = recorded_run
    info = bag_metadata(out / 'bag')
    assert info['version'] == _bag.BAG_VERSION and info['storage_identifier'] == 'mcap'
    listed = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    # the names as they resolve: /mt/state_batch, ... (this graph has no namespace)
    assert set(listed) == {'/' + t for t in topics.TOPIC_TYPES}
    counts = channel_counts(summary)
    for topic, entry in listed.items():
        assert entry['topic_metadata']['type'] == topics.TOPIC_TYPES[topic[1:]]
        assert entry['message_count'] == counts[topic] == len(messages.get(topic, [])), topic
        assert entry['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    assert info['message_count'] == sum(counts.values())
    policy_qos = listed['/' + topics.POLICY]['topic_metadata']['offered_qos_profiles'][0]
    assert policy_qos['durability'] == 'transient_local' and policy_qos['reliability'] == 'reliable'
    # every schema is a ros2msg definition a reader without this project can parse
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert f'bag: {out / "bag"}' in result.stderr
    # a healthy recorded run refuses nothing (the recorder's copies of the lockstep torques
    # once made the simulator refuse some as stale)
    assert 'refused messages' not in result.stderr


def test_the_learning_data_in_the_bag_is_what_the_learner_logged(recorded_run):
    out, _, messages, _ = recorded_run
    logged = jsonl(out / 'data' / 'transitions.jsonl')
    episodes = jsonl(out / 'data' / 'episodes.jsonl')
    recorded = messages['/' + topics.TRANSITIONS]
    assert len(recorded) == len(logged) > 0
    key = lambda t: (t['episode_id'], t['decision_index'])  # noqa: E731
    by_key = {key(t): t for t in logged}
    for msg in recorded:
        row = by_key[(msg.episode_id, msg.decision_index)]
        assert (msg.template_id, msg.reward, list(msg.params)) == \
            (row['template_id'], row['reward'], row['params'])
    assert len(messages['/' + topics.EPISODES]) == len(episodes) == 2 * (3 + 1)
    assert sorted(m.episode_id for m in messages['/' + topics.EPISODES]) == \
        sorted(e['episode_id'] for e in episodes)
    assert [m.version for m in messages['/' + topics.POLICY]] == [1, 2]
    assert {m.task for m in messages['/' + topics.POLICY]} == {'swingup1'}
    assert [m.iteration for m in messages['/' + topics.LEARNER_PROGRESS]] == [1, 2]
    (templates,) = messages['/' + topics.TEMPLATES]
    assert templates.task == 'swingup1' and len(templates.templates) == 6


def test_the_tick_topics_decode_with_the_run_s_sizes_from_the_first_step(recorded_run):
    _, _, messages, _ = recorded_run
    states = messages['/' + topics.STATE_BATCH]
    assert all(s.num_envs == 4 and len(s.position) == 4 for s in states)
    # the launcher waited for the recorder to be matched before the graph began stepping
    assert min(s.step for s in states) == 0
    assert all(e.num_envs == 4 and len(e.effort) == 4 for e in messages['/' + topics.EFFORT_BATCH])
    joints = messages['/' + topics.JOINT_STATES]
    assert all(list(j.name) == ['joint1'] and len(j.position) == 1 for j in joints)
    clock = [c.clock.sec * 10 ** 9 + c.clock.nanosec for c in messages['/' + topics.CLOCK]]
    assert clock == sorted(clock) and clock[-1] > 0, 'simulated time never runs backwards'
    last = states[-1].header.stamp
    assert clock[-1] == last.sec * 10 ** 9 + last.nanosec
    assert messages['/' + topics.MARKERS][0].markers[0].header.frame_id == 'world'
    # the recorder is a node of the graph: its own counts are on /diagnostics
    names = {status.name for d in messages['/' + topics.DIAGNOSTICS] for status in d.status}
    assert {'/mt_recorder', '/mt_sim', '/mt_executor', '/mt_learner'} <= names


def test_rosbags_opens_the_bag_too(recorded_run):
    from rosbags.rosbag2 import Reader
    out, _, messages, _ = recorded_run
    with Reader(out / 'bag') as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts['/' + topics.TRANSITIONS] == len(messages['/' + topics.TRANSITIONS])


def test_a_replay_is_recorded_without_a_learner(graph_runs):
    replay, result = graph_runs['replay']  # the short run's best.npz, --record
    assert result.returncode == 0, result.stderr[-4000:]
    messages, summary = read_bag(replay / 'bag')
    counts = channel_counts(summary)
    # a replay is an evaluation: no learner, and no learning data is published
    for topic in (topics.POLICY, topics.LEARNER_PROGRESS, topics.TRANSITIONS, topics.EPISODES):
        assert counts['/' + topic] == 0, topic
    rollout = (replay / 'greedy_rollout.csv').read_text().splitlines()[1:]
    steps = {s.step for s in messages['/' + topics.STATE_BATCH]}
    assert len(steps) >= len(rollout) > 100, 'every tick of the replayed episode'
    assert counts['/' + topics.JOINT_STATES] >= len(rollout)


def test_ctrl_c_closes_the_bag(graph_runs):
    out, result = graph_runs['interrupted']  # recorded, Ctrl-C after the first batch
    assert result.returncode == 130, result.stderr[-3000:]
    info = bag_metadata(out / 'bag')
    messages, summary = read_bag(out / 'bag')
    assert info['message_count'] == sum(channel_counts(summary).values()) > 0
    assert len(messages['/' + topics.POLICY]) >= 1


def test_a_namespaced_graph_is_recorded_under_its_resolved_names():
    from mt_run import recorder as _record
    assert _record.namespace_of(['x', '--ros-args', '-r', '__ns:=/a', '-r', '__node:=r']) == '/a'
    assert _record.namespace_of(['x', '--ros-args']) == '/'
    names = set(_record.bag_topics('/a'))
    assert '/a/mt/state_batch' in names and '/a/joint_states' in names
    assert len(names) == len(topics.TOPIC_TYPES)
