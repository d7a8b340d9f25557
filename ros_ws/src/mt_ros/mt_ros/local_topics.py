"""In-process delivery of a topic between nodes that share one rclpy executor.

rclcpp hands a message to the subscribers in its own process without DDS (intra-process
communication); rclpy has nothing of the kind, so two rclpy nodes in one process still pay
DDS's publish and take on every message. For the lockstep loop's state and torque batches
that cost about 240 us a control tick of the launcher's loop on top of the simulation and
the templates; handed over this way, 40-55 us (`scripts/bench_sim.py`).

`connect` links the named topics among the given nodes the way rclcpp's intra-process
communication does. A publish on a linked topic puts a shallow copy of the message (so the
publisher may reuse its object) in one queue for all the links, and one executor task
hands the queue's messages to their subscriptions' callbacks in the order published
(`_Courier`): a lockstep ping-pong of state, torques, next state... runs without a trip
through the executor per message. After ``DRAIN_SECONDS`` the task leaves the rest to a new
task, so that the executor's other callbacks (timers, services, other topics) get their
turn: they wait at most that long, twice that with the EventsExecutor, whose timers come
after the next task. A message also goes over DDS, but only while someone else subscribes
(``ros2 topic echo``, a bag recorder); if one of them is a node of this process's executor,
the task ends after such a message, so that the executor gives that node its turn. The
publishers and subscriptions stay as they are, so the ros2 CLI sees the same graph, and a
message from outside the process arrives through DDS as before. A message that reaches a
subscription both ways (while someone else subscribes) is handled once: the subscription
remembers what it took in the process until DDS brings the copy (`_Receiver`), which comes
late, after the ticks of a whole run of local deliveries.

An exception in a callback run this way stops the delivery; it is kept and raised by
`raise_failure`, which the spin loop calls after every callback (`mt_ros.spin.spin`):
raised inside a task, it crashes the EventsExecutor of the Jazzy wheels (a segfault, no
traceback), where one raised by a DDS subscription's callback leaves spin_once as usual.
"""
from __future__ import annotations

import collections
import math
import time

__all__ = ['LocalTopic', 'connect', 'raise_failure']

#: [s] longest run of local deliveries before the executor's other callbacks get a turn
DRAIN_SECONDS = 0.01
#: [s] how often a publish looks whether someone else subscribes (a look costs a few us, as
#: much as the rest of the hand-over; a new subscriber waits for discovery anyway)
LISTENERS_CHECK = 0.05


_COPIERS = {}  #: message class -> its shallow copy function


def _shallow_copy(msg):
    """A new message with the same field objects. rclpy messages keep their fields in
    ``__slots__``; a function that sets each slot by name, made once per class, takes a tenth
    of a loop over the slots (copy.copy: twice the loop)."""
    cls = type(msg)
    copier = _COPIERS.get(cls)
    if copier is None:
        body = ''.join(f'    out.{slot} = msg.{slot}\n' for slot in cls.__slots__)
        namespace = {'cls': cls}
        exec(f'def copy(msg):\n    out = cls.__new__(cls)\n{body}    return out\n', namespace)
        copier = _COPIERS[cls] = namespace['copy']
    return copier(msg)


def _snapshot(msg):
    """A copy that the publisher's next changes to ``msg`` do not reach: its fields are
    rebound, not changed in place (arrays are new objects each time), except the header."""
    out = _shallow_copy(msg)
    if hasattr(out, 'header'):
        out.header = _shallow_copy(msg.header)
    return out


class _Twin:
    """A message handed over locally that also went over DDS: handled by whichever copy
    comes first. ``number``: which publish of its link it was."""

    __slots__ = ('msg', 'handled', 'number')

    def __init__(self, msg, number: int):
        self.msg, self.handled, self.number = msg, False, number


class _Receiver:
    """One subscription of a linked topic. ``late``: how many publishes later the DDS copy
    of a message can still come: the publisher keeps its last ``depth`` messages for
    delivery, the subscription's queue the last ``depth`` delivered; older ones are dropped."""

    def __init__(self, callback, late: int):
        self.callback = callback
        self.late = late
        self.twins = collections.deque()  # oldest first; empty while nobody else listens

    def expect(self, twin) -> None:
        self.forget(twin.number)
        self.twins.append(twin)

    def forget(self, number: int) -> None:
        """Let go of the twins whose copy cannot come any more, now at publish ``number``."""
        twins = self.twins
        while twins and twins[0].number <= number - self.late:
            twins.popleft()

    def dds(self, msg) -> None:
        """What DDS brings: from outside the process, or the copy of a twin. DDS brings
        one publisher's messages in order, so the twins before the one it brings lost their
        copies (a full queue dropped them) and are let go."""
        twins = self.twins
        for k, twin in enumerate(twins):
            if msg == twin.msg:
                for _ in range(k + 1):
                    twins.popleft()
                if not twin.handled:
                    twin.handled = True
                    self.callback(msg)
                return
        self.callback(msg)


class _Courier:
    """The queue of the messages handed over among the nodes of one `connect`, and the
    executor task that delivers them (see the module doc)."""

    def __init__(self, executor, failures):
        self.executor = executor
        self.failures = failures
        self.queue = collections.deque()
        self.scheduled = False

    def post(self, receiver, msg, twin, pause: bool) -> None:
        """Queue ``msg`` for ``receiver``; ``pause``: end the task after it."""
        self.queue.append((receiver.callback, msg, twin, pause))
        if not self.scheduled:
            self.scheduled = True
            self.executor.create_task(self.deliver)

    def deliver(self) -> None:
        """The task that hands the queued messages over (see the module doc for the
        exceptions: the first one stops the delivery and is kept for `raise_failure`)."""
        queue = self.queue
        end = time.perf_counter() + DRAIN_SECONDS
        try:
            while queue:
                callback, msg, twin, pause = queue.popleft()
                if twin is not None:
                    if twin.handled:
                        continue
                    twin.handled = True
                callback(msg)
                if pause or time.perf_counter() > end:
                    break
        except BaseException as error:  # noqa: BLE001 -- raised by raise_failure instead
            self.failures.append(error)
        finally:
            self.scheduled = False
            if queue and not self.failures:
                self.scheduled = True
                self.executor.create_task(self.deliver)


class LocalTopic:
    """A publisher linked to subscriptions on the same executor (see the module doc)."""

    def __init__(self, courier, publisher, subscriptions, listener_here: bool = False):
        self.courier = courier
        self.publisher = publisher
        self.topic_name = publisher.topic_name
        #: exceptions of the callbacks run in the process, for `raise_failure`
        self.failures = courier.failures
        self._publish_dds = publisher.publish
        self._receivers = []
        for subscription in subscriptions:
            late = publisher.qos_profile.depth + subscription.qos_profile.depth
            receiver = _Receiver(subscription.callback, late)
            subscription.callback = receiver.dds
            self._receivers.append(receiver)
        publisher.publish = self.publish
        #: messages handed over in the process, and those that also went over DDS
        self.local_count = self.dds_count = 0
        self._someone_else = False
        self._listeners_checked = -math.inf  # [s] time.monotonic() of the last look
        #: a subscription of this process that is not linked (a monitor node) takes what goes
        #: over DDS from the executor: the delivery pauses after such a message for its turn
        self._listener_here = listener_here

    def publish(self, msg) -> None:
        local = _snapshot(msg)
        now = time.monotonic()
        if now >= self._listeners_checked + LISTENERS_CHECK:
            # our own subscriptions are DDS subscribers too: anyone beyond them is someone else
            self._someone_else = self.publisher.get_subscription_count() > len(self._receivers)
            self._listeners_checked = now
        both = self._someone_else
        number = self.local_count
        for receiver in self._receivers:
            twin = None
            if both:
                twin = _Twin(local, number)
                receiver.expect(twin)
            elif receiver.twins:
                receiver.forget(number)
            self.courier.post(receiver, local, twin, both and self._listener_here)
        self.local_count += 1
        if both:
            self._publish_dds(msg)
            self.dds_count += 1


def connect(executor, nodes, topics) -> list[LocalTopic]:
    """Link each of ``topics`` (names relative to the nodes' namespace, e.g.
    ``'mt/state_batch'``) between its publisher and the subscriptions with the same resolved
    name and type among ``nodes``, which ``executor`` spins. Returns the links made (none for
    a topic without both ends here). Other nodes of ``executor`` that subscribe to a linked
    topic (when `connect` is called) get its messages over DDS, and their turn to take each."""
    wanted = {name.strip('/') for name in topics}
    elsewhere = {subscription.topic_name for node in executor.get_nodes() if node not in nodes
                 for subscription in node.subscriptions}
    subscriptions = collections.defaultdict(list)
    for node in nodes:
        for subscription in node.subscriptions:
            subscriptions[(subscription.topic_name, subscription.msg_type)].append(subscription)
    links = []
    courier = _Courier(executor, [])
    for node in nodes:
        for publisher in node.publishers:
            name = publisher.topic_name
            relative = name[len(node.get_namespace()):].strip('/')
            ends = subscriptions.get((name, publisher.msg_type))
            if relative in wanted and ends:
                links.append(LocalTopic(courier, publisher, ends, name in elsewhere))
    return links


def raise_failure(links) -> None:
    """Raise the first exception a callback of ``links`` raised in the process, if any."""
    for link in links:
        if link.failures:
            raise link.failures.pop(0)
