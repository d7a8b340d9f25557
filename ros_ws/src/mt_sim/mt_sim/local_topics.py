"""In-process delivery of a topic between nodes that share one rclpy executor.

rclcpp hands a message to the subscribers in its own process without DDS (intra-process
communication); rclpy has nothing of the kind, so two rclpy nodes in one process still pay
DDS's publish and take on every message. For the lockstep loop's state and torque batches
that is about 90 us a control tick more than handing them over in the process (a bare
ping-pong of the two: 135 us a round trip through DDS, 45 us this way).

`connect` links the named topics among the given nodes the way rclcpp's intra-process
communication does. A publish on a linked topic reaches each subscription of the same
executor as a task of that executor (a shallow copy of the message, so the publisher may
reuse its object; the executor's queue keeps the other callbacks interleaved, as with
DDS). It also goes over DDS, but only while someone else subscribes (``ros2 topic echo``,
a bag recorder). The publishers and subscriptions stay as they are, so the ros2 CLI sees
the same graph, and a message from outside the process arrives through DDS as before.
A message that reaches a subscription both ways (while someone else subscribes) is handled
once.

An exception in a callback run this way is kept and raised by `raise_failure`, which the
spin loop calls after every callback (`mt_sim.spin.spin`): raised inside a task, it crashes
the EventsExecutor of the Jazzy wheels (a segfault, no traceback), where one raised by a
DDS subscription's callback leaves spin_once as usual.
"""
from __future__ import annotations

import collections

__all__ = ['LocalTopic', 'connect', 'raise_failure']

#: How many messages that went both ways a subscription remembers, to handle each once.
RECENT = 8


def _shallow_copy(msg, _get=object.__getattribute__, _set=object.__setattr__):
    """A new message with the same field objects (rclpy messages keep their fields in
    __slots__; copy.copy takes twice as long)."""
    cls = type(msg)
    out = cls.__new__(cls)
    for slot in cls.__slots__:
        _set(out, slot, _get(msg, slot))
    return out


def _snapshot(msg):
    """A copy that the publisher's next changes to ``msg`` do not reach: its fields are
    rebound, not changed in place (arrays are new objects each time), except the header."""
    out = _shallow_copy(msg)
    if hasattr(out, 'header'):
        out.header = _shallow_copy(msg.header)
    return out


class _Twin:
    """A message handed over locally that also went over DDS: handled by whichever copy
    comes first."""

    __slots__ = ('msg', 'handled')

    def __init__(self, msg):
        self.msg, self.handled = msg, False


class _Receiver:
    """One subscription of a linked topic."""

    def __init__(self, callback, failures):
        self.callback = callback
        self.failures = failures
        self.twins = collections.deque(maxlen=RECENT)  # empty while nobody else listens

    def local(self, msg, twin) -> None:
        """The task that hands ``msg`` over (see the module doc for the exceptions)."""
        if twin is not None:
            if twin.handled:
                return
            twin.handled = True
        try:
            self.callback(msg)
        except BaseException as error:  # noqa: BLE001 -- raised by raise_failure instead
            self.failures.append(error)

    def dds(self, msg) -> None:
        """What DDS brings: from outside the process, or the copy of a twin."""
        for twin in self.twins:
            if msg == twin.msg:
                self.twins.remove(twin)
                if not twin.handled:
                    twin.handled = True
                    self.callback(msg)
                return
        self.callback(msg)


class LocalTopic:
    """A publisher linked to subscriptions on the same executor (see the module doc)."""

    def __init__(self, executor, publisher, subscriptions, failures=None):
        self.executor = executor
        self.publisher = publisher
        self.topic_name = publisher.topic_name
        #: exceptions of the callbacks run in the process, for `raise_failure`
        self.failures = [] if failures is None else failures
        self._publish_dds = publisher.publish
        self._receivers = []
        for subscription in subscriptions:
            receiver = _Receiver(subscription.callback, self.failures)
            subscription.callback = receiver.dds
            self._receivers.append(receiver)
        publisher.publish = self.publish
        #: messages handed over in the process, and those that also went over DDS
        self.local_count = self.dds_count = 0

    def publish(self, msg) -> None:
        local = _snapshot(msg)
        # our own subscriptions are DDS subscribers too: anyone beyond them is someone else
        both = self.publisher.get_subscription_count() > len(self._receivers)
        for receiver in self._receivers:
            twin = None
            if both:
                twin = _Twin(local)
                receiver.twins.append(twin)
            self.executor.create_task(receiver.local, local, twin)
        self.local_count += 1
        if both:
            self._publish_dds(msg)
            self.dds_count += 1


def connect(executor, nodes, topics) -> list[LocalTopic]:
    """Link each of ``topics`` (names relative to the nodes' namespace, e.g.
    ``'mt/state_batch'``) between its publisher and the subscriptions with the same resolved
    name and type among ``nodes``, which ``executor`` spins. Returns the links made (none for
    a topic without both ends here)."""
    wanted = {name.strip('/') for name in topics}
    subscriptions = collections.defaultdict(list)
    for node in nodes:
        for subscription in node.subscriptions:
            subscriptions[(subscription.topic_name, subscription.msg_type)].append(subscription)
    links = []
    for node in nodes:
        for publisher in node.publishers:
            name = publisher.topic_name
            relative = name[len(node.get_namespace()):].strip('/')
            ends = subscriptions.get((name, publisher.msg_type))
            if relative in wanted and ends:
                links.append(LocalTopic(executor, publisher, ends))
    return links


def raise_failure(links) -> None:
    """Raise the first exception a callback of ``links`` raised in the process, if any."""
    for link in links:
        if link.failures:
            raise link.failures.pop(0)
