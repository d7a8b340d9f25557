"""The rosbag2 side of `run_graph.py --record`: where the bag goes, the message definitions it
embeds, the QoS it names, and a writer whose every error names the bag. No rclpy here: the
recorder node (mt_run/recorder.py) only moves the raw bytes it receives into `Bag.write`.

The bag is what Jazzy's `ros2 bag record` writes by default: a folder with `metadata.yaml`
(version 9) and one MCAP file with zstd-compressed chunks, each topic's message definition
embedded as a `ros2msg` schema with its type hash (RIHS01), so `ros2 bag info/play`, Foxglove
and the `rosbags` and `mcap` readers open it without this project's code.
"""
from __future__ import annotations

import pathlib

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import (CompressionFormat, CompressionMode, StoragePlugin, Writer,
                             WriterError)
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

#: the rosbag2 metadata version that Jazzy's rosbag2 (0.26) writes and reads
BAG_VERSION = 9
#: the line the recorder prints once its subscriptions exist (run_graph.py waits for it)
READY_MARK = 'recording '
#: ... and once every publisher of a node is matched with its subscriptions: MATCHED_MARK + name
MATCHED_MARK = 'matched '


class BagError(RuntimeError):
    """The bag cannot be written; the message names the bag and the reason."""


def bag_dir(run_dir: pathlib.Path) -> pathlib.Path:
    """RUN/bag, or RUN/bag-2, bag-3, ... when a resumed run records again: rosbag2 bags are
    never appended to, and the first recording stays as it was."""
    path, n = run_dir / 'bag', 1
    while path.exists():
        n += 1
        path = run_dir / f'bag-{n}'
    return path


def make_typestore(msg_dir: pathlib.Path, package: str = 'mt_msgs'):
    """Jazzy's standard message types plus every ``msg_dir/*.msg`` as ``package/msg/NAME``."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(pathlib.Path(msg_dir).glob('*.msg')):
        types.update(get_types_from_msg(path.read_text(), f'{package}/msg/{path.stem}'))
    if not types:
        raise BagError(f'no message definitions (*.msg) in {msg_dir}')
    store.register(types)
    return store


def offered_qos(profile) -> Qos:
    """A QoS profile (rclpy's QoSProfile, or anything with its attributes) as rosbag2's
    metadata records it. rclpy's policy enums carry rmw's values, as rosbags' do."""
    def duration(value) -> QosTime:  # [s, ns]; rmw's "infinite" stays 2^63 - 1 ns
        return QosTime(*divmod(int(value.nanoseconds), 10 ** 9))
    return Qos(history=QosHistory(int(profile.history)), depth=int(profile.depth),
               reliability=QosReliability(int(profile.reliability)),
               durability=QosDurability(int(profile.durability)),
               deadline=duration(profile.deadline), lifespan=duration(profile.lifespan),
               liveliness=QosLiveliness(int(profile.liveliness)),
               liveliness_lease_duration=duration(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def _reason(error: Exception) -> str:
    return getattr(error, 'strerror', None) or str(error)


class Bag:
    """One rosbag2 bag being written: ``Bag(path, typestore, {topic: (msgtype, Qos)})``, then
    ``write(topic, time_ns, cdr_bytes)`` for each message and ``close()`` once.

    Every topic is in the bag from the start (with 0 messages if none arrives). Raises
    `BagError` when the bag cannot be created, written or closed (disk full, unwritable
    folder, an existing bag); after a failed write ``abort()`` leaves what reached the disk.
    """

    def __init__(self, path: pathlib.Path, typestore, topics: dict[str, tuple[str, Qos]]):
        self.path = pathlib.Path(path)
        self.messages = 0
        self._writer = None
        try:
            self._writer = Writer(self.path, version=BAG_VERSION,
                                  storage_plugin=StoragePlugin.MCAP)
            # chunks compressed inside the MCAP file, as rosbag2's MCAP storage does by default
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            self._writer.open()
            self._connections = {
                topic: self._writer.add_connection(topic, msgtype, typestore=typestore,
                                                   offered_qos_profiles=[qos])
                for topic, (msgtype, qos) in topics.items()}
        except (OSError, WriterError) as error:
            self.abort()
            raise BagError(f'cannot create the bag {self.path}: {_reason(error)}') from None

    def write(self, topic: str, time_ns: int, data: bytes) -> None:
        """Append one message: its CDR bytes as received, stamped with the receive time."""
        try:
            self._writer.write(self._connections[topic], time_ns, data)
        except (OSError, WriterError) as error:
            raise BagError(f'cannot write the bag {self.path} after {self.messages} '
                           f'messages: {_reason(error)}') from None
        self.messages += 1

    def close(self) -> None:
        """Write the last chunk, the MCAP summary and metadata.yaml."""
        try:
            self._writer.close()
        except (OSError, WriterError) as error:
            self.abort()
            raise BagError(f'cannot close the bag {self.path}: {_reason(error)}') from None

    def abort(self) -> None:
        """Stop writing without metadata: the chunks on disk stay (readable with
        `mcap recover`, or `ros2 bag reindex` for a metadata.yaml)."""
        try:
            if self._writer is not None:
                self._writer.abort()
        except Exception:  # noqa: BLE001 -- the disk may refuse even this; nothing more to do
            pass

    def size_bytes(self) -> int:
        return sum(p.stat().st_size for p in self.path.rglob('*') if p.is_file())
