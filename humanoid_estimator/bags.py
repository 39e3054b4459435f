"""Bag I/O with rosbags: the topic contract, reading rosbag2 (sqlite3, MCAP), writing MCAP.

ROS-free: messages are rosbags' Jazzy message classes, whose fields have the same names as
rclpy's, so ``core.convert`` reads both.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from humanoid_estimator.core.errors import BagError

# Message types of the bag contract (README, "Bags").
JOINT_STATE = 'sensor_msgs/msg/JointState'
IMU = 'sensor_msgs/msg/Imu'
WRENCH = 'geometry_msgs/msg/WrenchStamped'
ODOMETRY = 'nav_msgs/msg/Odometry'
BOOL = 'std_msgs/msg/Bool'

# Simulator truth beyond the base pose (scoring only).
TRUE_CONTACT_TOPIC = '/ground_truth/{foot}_foot/contact'   # std_msgs/Bool, log time = stamp
TRUE_IMU_BIAS_TOPIC = '/ground_truth/imu_bias'   # sensor_msgs/Imu: gyro / accel bias fields


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """Return the ROS 2 Jazzy type store."""
    return get_typestore(Stores.ROS2_JAZZY)


class BagMessage(NamedTuple):
    """One message read from a bag.

    Attributes:
        topic: Topic name.
        msgtype: Message type, e.g. 'sensor_msgs/msg/Imu'.
        log_time: Bag log time [ns].
        msg: The deserialised message.

    """

    topic: str
    msgtype: str
    log_time: int
    msg: Any


def bag_topics(path: str | Path) -> dict[str, str]:
    """Return topic -> message type of a rosbag2 directory.

    Raises:
        BagError: Not a readable rosbag2 bag.

    """
    reader = _open_reader(path)
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def _open_reader(path: str | Path) -> Reader:
    path = Path(path)
    if not path.exists():
        raise BagError(f'bag not found: {path}')
    try:
        reader = Reader(path)
        reader.open()
    except Exception as err:  # rosbags raises several types for a broken bag
        raise BagError(f'cannot open bag {path}: {err}') from err
    return reader


def read_messages(path: str | Path, topics: Iterable[str] | None = None,
                  raw: Iterable[str] = ()) -> Iterator[BagMessage]:
    """Yield the messages of a bag in log-time order, deserialised.

    Args:
        path: rosbag2 directory (sqlite3 or MCAP storage) or its single storage file's folder.
        topics: Only these topics (all when None).
        raw: Topics whose messages are yielded as their serialised CDR bytes, not
            deserialised (for callers with their own fast decoder).

    Raises:
        BagError: The bag cannot be opened, or a record cannot be read or deserialised
            (truncated or corrupted file); the message says where.

    """
    store = typestore()
    reader = _open_reader(path)
    try:
        wanted = set(topics) if topics is not None else None
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not conns:
            return   # rosbags reads every connection when given none
        keep_raw = set(raw)
        count = 0
        try:
            for conn, log_time, data in reader.messages(connections=conns):
                if conn.topic in keep_raw:
                    count += 1
                    yield BagMessage(conn.topic, conn.msgtype, log_time, data)
                    continue
                try:
                    msg = store.deserialize_cdr(data, conn.msgtype)
                except Exception as err:
                    raise BagError(f'bag {path}: message {count} on {conn.topic} cannot be '
                                   f'deserialised: {err}') from err
                count += 1
                yield BagMessage(conn.topic, conn.msgtype, log_time, msg)
        except BagError:
            raise
        except Exception as err:
            raise BagError(f'bag {path} is truncated or corrupted after {count} messages: '
                           f'{err}') from err
    finally:
        reader.close()


class BagWriter:
    """Write a rosbag2 directory with MCAP storage and zstd-compressed chunks.

    Use as a context manager; connections are added on first use of a topic.

    Args:
        path: Output directory (must not exist).

    Raises:
        BagError: The directory exists or cannot be created.

    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'output bag {self.path} exists already')
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._conns: dict[str, Any] = {}
        self._store = typestore()

    def __enter__(self) -> BagWriter:
        try:
            self._writer.open()
        except Exception as err:
            raise BagError(f'cannot create bag {self.path}: {err}') from err
        return self

    def __exit__(self, *exc: object) -> None:
        self._writer.close()

    def write(self, topic: str, msgtype: str, msg: Any, log_time: int) -> None:
        """Serialise and write one message at ``log_time`` [ns]."""
        self.write_cdr(topic, msgtype, self._store.serialize_cdr(msg, msgtype), log_time)

    def write_cdr(self, topic: str, msgtype: str, data: bytes, log_time: int) -> None:
        """Write one message already serialised as CDR (little-endian) at ``log_time`` [ns]."""
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self._store)
            self._conns[topic] = conn
        self._writer.write(conn, log_time, data)

    def msg(self, msgtype: str) -> Any:
        """Return the rosbags message class of ``msgtype``."""
        return self._store.types[msgtype]
