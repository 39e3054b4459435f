"""Bag I/O with rosbags: the topic contract, reading rosbag2 (sqlite3, MCAP), writing MCAP.

ROS-free: messages are rosbags' Jazzy message classes, whose fields have the same names as
rclpy's, so ``core.convert`` reads both.

Speed: :func:`read_batches` hands the replay harness the serialised messages of whole MCAP
chunks at once (one buffer, arrays of offsets, sizes and log times), in the order rosbags'
reader yields them, so that fixed-layout messages can be decoded with a few numpy calls per
chunk (``replay.cdr``); :meth:`BagWriter.write_cdr_many` writes many serialised messages with
one record-building pass. Both fall back to rosbags' per-message path for anything else
(sqlite3 storage, unindexed or message-compressed MCAP, another storage writer).
"""

from __future__ import annotations

import functools
import struct
from collections import defaultdict
from collections.abc import Iterable, Iterator, Sequence
from functools import lru_cache
from io import BytesIO
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from rosbags.rosbag2 import Reader, Writer, storage_mcap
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


class RawBatch(NamedTuple):
    """Serialised messages of a stretch of a bag, in the order :func:`read_messages` yields them.

    Attributes:
        buf: Bytes holding the payloads.
        topic: Index of each message's topic in the ``topics`` given to :func:`read_batches`
            (int64, (n,)).
        log_time: Bag log time of each message [ns] (int64, (n,)).
        start: Offset of each payload in ``buf`` (int64, (n,)).
        size: Length of each payload [bytes] (int64, (n,)).

    """

    buf: bytes
    topic: np.ndarray
    log_time: np.ndarray
    start: np.ndarray
    size: np.ndarray

    def payload(self, k: int) -> bytes:
        """Return the serialised bytes of message ``k``."""
        start = int(self.start[k])
        return self.buf[start:start + int(self.size[k])]


_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_RECORD = struct.Struct('<BQ')        # opcode, record length
_MESSAGE = struct.Struct('<HIQQ')     # channel id, sequence, log time, publish time
_MESSAGE_AT = 9                       # message fields after opcode and length
_MESSAGE_HEAD = _MESSAGE.size         # 22 bytes before the payload
_MESSAGE_RECORD = struct.Struct('<BQHIQQ')   # opcode, length, then the message fields
_RECORD_DTYPE = np.dtype([('op', 'u1'), ('length', '<u8'), ('channel', '<u2'),
                          ('sequence', '<u4'), ('log_time', '<u8'), ('publish_time', '<u8')])
_CHUNK_BYTES = 2**20                  # McapWriter closes a chunk once it holds more
_MCAP_WRITER_STATE = {'chunk', 'chunks', 'channel_stats', 'message_start_time',
                      'message_end_time', 'compressor', 'compression', 'bio'}
_INDEX_ENTRY = np.dtype([('t', '<u8'), ('offset', '<u8')])


def read_batches(path: str | Path, topics: Sequence[str],
                 batch: int = 2048) -> Iterator[RawBatch]:
    """Yield the serialised messages of ``topics`` in batches, in log-time order.

    The messages, their order (log time; ties in file order) and the errors are those of
    ``read_messages(path, topics, raw=topics)``. An indexed MCAP file is read a chunk at a time
    (or a run of chunks whose time ranges overlap), other storage through rosbags; batches hold
    at most ``batch`` messages.

    Args:
        path: rosbag2 directory (sqlite3 or MCAP storage) or its single storage file's folder.
        topics: Topics to read; ``RawBatch.topic`` indexes this sequence.
        batch: Messages per batch on the general path.

    Raises:
        BagError: The bag cannot be opened, or a record cannot be read (truncated or
            corrupted file); the message says where.

    """
    reader = _open_reader(path)
    try:
        index = {topic: k for k, topic in enumerate(topics)}
        conns = [c for c in reader.connections if c.topic in index]
        if not conns:
            return   # rosbags reads every connection when given none
        storages = getattr(reader.storage, 'storages', None)
        count = 0
        try:
            if storages is not None and reader.compression_mode != 'message' and all(
                    isinstance(s, storage_mcap.McapReader) and s.chunks for s in storages):
                for storage in storages:
                    for run in _mcap_batches(storage, _channel_topics(storage, conns, index)):
                        for at in range(0, run.topic.size, batch):
                            part = run if run.topic.size <= batch else RawBatch(
                                run.buf, *(a[at:at + batch] for a in run[1:]))
                            count += part.topic.size
                            yield part
                return
            topic_of = {c.id: index[c.topic] for c in conns}
            parts: list[bytes] = []
            meta: list[tuple[int, int, int]] = []
            for conn, log_time, data in reader.messages(connections=conns):
                parts.append(data)
                meta.append((topic_of[conn.id], log_time, len(data)))
                if len(parts) == batch:
                    count += len(parts)
                    yield _joined(parts, meta)
                    parts, meta = [], []
            if parts:
                yield _joined(parts, meta)
        except BagError:
            raise
        except Exception as err:
            raise BagError(f'bag {path} is truncated or corrupted after {count} messages: '
                           f'{err}') from err
    finally:
        reader.close()


def _joined(parts: list[bytes], meta: list[tuple[int, int, int]]) -> RawBatch:
    arr = np.array(meta, dtype=np.int64).reshape(-1, 3)
    size = arr[:, 2].copy()
    start = np.zeros(size.size, dtype=np.int64)
    np.cumsum(size[:-1], out=start[1:])
    return RawBatch(b''.join(parts), arr[:, 0].copy(), arr[:, 1].copy(), start, size)


def _channel_topics(storage: Any, conns: list[Any], index: dict[str, int]) -> dict[int, int]:
    """Return channel id -> topic index of a storage file (matched as rosbags' reader does)."""
    out = {}
    for x in storage.connections:
        for y in conns:
            if (y.topic == x.topic and y.msgtype == x.msgtype and y.ext == x.ext
                    and (not x.digest or not y.digest or y.digest == x.digest)):
                out[x.id] = index[y.topic]
                break
    return out


def _mcap_batches(storage: Any, channels: dict[int, int]) -> Iterator[RawBatch]:
    """Yield the wanted messages of an indexed MCAP file, a run of overlapping chunks at once.

    rosbags merges the chunks by (log time, chunk offset) and sorts each chunk by log time
    (stably): the same order is a stable sort of the run's messages by log time, in file order.
    """
    if not channels:
        return
    chunks = sorted((c for c in storage.chunks
                     if any(c.channel_count.get(cid, 0) for cid in channels)),
                    key=lambda c: (c.message_start_time, c.chunk_start_offset))
    run: list[Any] = []
    end = -1
    for chunk in chunks:
        if run and chunk.message_start_time > end:
            yield _read_run(storage, run, channels)
            run = []
        run.append(chunk)
        end = max(end, chunk.message_end_time) if len(run) > 1 else chunk.message_end_time
    if run:
        yield _read_run(storage, run, channels)


def _read_run(storage: Any, run: list[Any], channels: dict[int, int]) -> RawBatch:
    """Return the wanted messages of chunks whose time ranges overlap, merged in rosbags' order."""
    run = sorted(run, key=lambda c: c.chunk_start_offset)
    raws, topic, log_time, start, size = [], [], [], [], []
    base = 0
    for chunk in run:
        raw = _chunk_bytes(storage, chunk)
        found = _indexed_messages(storage, chunk, raw, channels)
        if found is None:
            found = _walk_messages(raw, chunk, channels)
        k, t, s, n = found
        topic.append(k)
        log_time.append(t)
        start.append(s + base)
        size.append(n)
        raws.append(raw)
        base += len(raw)
    topic_a, time_a = np.concatenate(topic), np.concatenate(log_time)
    start_a, size_a = np.concatenate(start), np.concatenate(size)
    order = np.argsort(time_a, kind='stable')
    if not np.array_equal(order, np.arange(order.size)):
        topic_a, time_a = topic_a[order], time_a[order]
        start_a, size_a = start_a[order], size_a[order]
    return RawBatch(raws[0] if len(raws) == 1 else b''.join(raws), topic_a, time_a, start_a,
                    size_a)


def _chunk_bytes(storage: Any, chunk: Any) -> bytes:
    """Return the decompressed records of a chunk (checked as rosbags checks them)."""
    bio = storage.bio
    bio.seek(chunk.chunk_start_offset + 9 + 24)
    (crc,) = _U32.unpack(storage_mcap.read_exact(bio, 4))
    bio.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
    data = storage_mcap.read_exact(bio, chunk.compressed_size)
    return storage_mcap.decompress(data, chunk.compression, chunk.uncompressed_size, crc)


def _walk_messages(raw: bytes, chunk: Any, channels: dict[int, int]
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return (topic, log time, payload start, size) of the wanted messages, record by record."""
    lo, hi = chunk.message_start_time, chunk.message_end_time
    topic, log_time, start, size = [], [], [], []
    n = len(raw)
    off = 0
    unpack_record, unpack_message = _RECORD.unpack_from, _MESSAGE.unpack_from
    while off < n:
        op, length = unpack_record(raw, off)
        body = off + 9
        off = body + length
        if off > n:
            raise storage_mcap.ReaderError(
                f'Truncated record at offset {body}: expected {length} bytes, got {n - body}.')
        if op == 0x05:
            if length < _MESSAGE_HEAD:
                raise storage_mcap.ReaderError(f'Invalid message record length {length}.')
            cid, _, t, _ = unpack_message(raw, body)
            k = channels.get(cid)
            if k is not None and lo <= t <= hi:
                topic.append(k)
                log_time.append(t)
                start.append(body + _MESSAGE_HEAD)
                size.append(length - _MESSAGE_HEAD)
    return (np.array(topic, dtype=np.int64), np.array(log_time, dtype=np.int64),
            np.array(start, dtype=np.int64), np.array(size, dtype=np.int64))


def _indexed_messages(storage: Any, chunk: Any, raw: bytes, channels: dict[int, int]
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Return what :func:`_walk_messages` returns, from the chunk's message indexes.

    The indexes of every channel are read and checked against the chunk: each entry must be a
    message record of that channel and log time, and the records must tile the chunk with
    nothing but non-message records (schemas, channels) between them, so no message escapes
    the index. None when an index is absent, unreadable or does not match: the caller then
    walks the records.
    """
    offsets = chunk.message_index_offsets
    if not offsets:
        return None
    n = len(raw)
    bio = storage.bio
    parts = []
    try:
        for cid, at in offsets.items():
            bio.seek(at)
            head = bio.read(15)
            if len(head) != 15 or head[0] != 0x07:
                return None
            length, channel, nbytes = struct.unpack_from('<QHI', head, 1)
            if channel != cid or nbytes % 16 or nbytes + 6 != length:
                return None
            entries = np.frombuffer(bio.read(nbytes), _INDEX_ENTRY)
            if entries.size * 16 != nbytes:
                return None
            parts.append((cid, entries['offset'].astype(np.int64), entries['t'].astype(np.int64)))
    except (OSError, ValueError, struct.error):
        return None
    if not parts:
        return None
    cid = np.concatenate([np.full(rec.size, c, np.int64) for c, rec, _ in parts])
    rec = np.concatenate([r for _, r, _ in parts])
    t = np.concatenate([x for _, _, x in parts])
    if not rec.size or rec.min() < 0 or rec.max() + 9 + _MESSAGE_HEAD > n:
        return None
    order = np.argsort(rec, kind='stable')          # file (record) order within the chunk
    cid, rec, t = cid[order], rec[order], t[order]
    buf = np.frombuffer(raw, np.uint8)
    length = _gather_le(buf, rec + 1, 8)
    end = rec + 9 + length
    if not ((buf[rec] == 0x05).all() and (length >= _MESSAGE_HEAD).all()
            and (end <= n).all() and (_gather_le(buf, rec + 9, 2) == cid).all()
            and (_gather_le(buf, rec + 15, 8) == t).all()):
        return None
    # Between indexed records (and around them) only non-message records may lie.
    gaps = np.flatnonzero(end[:-1] != rec[1:])
    for a, b in [(0, int(rec[0])), *((int(end[g]), int(rec[g + 1])) for g in gaps),
                 (int(end[-1]), n)]:
        if a != b and not _no_messages(raw, a, b):
            return None
    lo, hi = chunk.message_start_time, chunk.message_end_time
    topic = np.array([channels.get(c, -1) for c in range(int(cid.max()) + 1)],
                     dtype=np.int64)[cid]
    keep = (topic >= 0) & (t >= lo) & (t <= hi)
    return topic[keep], t[keep], rec[keep] + 9 + _MESSAGE_HEAD, length[keep] - _MESSAGE_HEAD


def _no_messages(raw: bytes, a: int, b: int) -> bool:
    """Return True when ``raw[a:b]`` is whole records, none of them a message."""
    off = a
    while off < b:
        if off + 9 > b:
            return False
        op, length = _RECORD.unpack_from(raw, off)
        if op == 0x05:
            return False
        off += 9 + length
    return off == b


def _empty4() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    e = np.zeros(0, dtype=np.int64)
    return e, e, e, e


def _gather_le(buf: np.ndarray, at: np.ndarray, nbytes: int) -> np.ndarray:
    """Return the little-endian unsigned integers of ``nbytes`` bytes at offsets ``at``."""
    b = buf[at[:, None] + np.arange(nbytes)].astype(np.uint64)
    shifts = (np.arange(nbytes, dtype=np.uint64) * np.uint64(8))
    return (b << shifts).sum(axis=1, dtype=np.uint64).astype(np.int64)


def _close_chunk(storage: Any) -> None:
    """Do what McapWriter.close_chunk does, with the message indexes packed by numpy.

    The bytes are rosbags' (a test compares them); rosbags packs each index entry with two
    Python calls, which cost more than the rest of writing a message.
    """
    chunk = storage.chunk
    size = chunk.bio.tell()
    compressed = storage.compressor(chunk.bio.getvalue())
    compression = storage.compression.encode()
    body = b''.join((struct.pack('<QQQI', chunk.message_start_time, chunk.message_end_time,
                                 size, 0), _U32.pack(len(compression)), compression,
                     _U64.pack(len(compressed)), compressed))
    bio = storage.bio
    chunk_start = bio.tell()
    bio.write(_RECORD.pack(0x06, len(body)))
    bio.write(body)
    chunk_end = bio.tell()
    offsets = []
    for cid, msgs in chunk.msgs.items():
        offsets.append((cid, bio.tell()))
        entries = np.array(msgs, dtype='<u8').tobytes()
        bio.write(_RECORD.pack(0x07, 6 + len(entries)) + struct.pack('<HI', cid, len(entries))
                  + entries)
    index = BytesIO()
    index.write(struct.pack('<QQQQI', chunk.message_start_time, chunk.message_end_time,
                            chunk_start, chunk_end - chunk_start, len(offsets) * 10))
    for cid, offset in offsets:
        index.write(struct.pack('<HQ', cid, offset))
    index.write(b''.join((_U64.pack(bio.tell() - chunk_end), _U32.pack(len(compression)),
                          compression, _U64.pack(len(compressed)), _U64.pack(size))))
    storage.chunks.append(index)
    storage.chunk = storage_mcap.PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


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
        storage = self._writer.storage
        if type(storage) is storage_mcap.McapWriter and _MCAP_WRITER_STATE <= set(vars(storage)):
            storage.close_chunk = functools.partial(_close_chunk, storage)
        return self

    def __exit__(self, *exc: object) -> None:
        self._writer.close()

    def write(self, topic: str, msgtype: str, msg: Any, log_time: int) -> None:
        """Serialise and write one message at ``log_time`` [ns]."""
        self.write_cdr(topic, msgtype, self._store.serialize_cdr(msg, msgtype), log_time)

    def write_cdr(self, topic: str, msgtype: str, data: bytes, log_time: int) -> None:
        """Write one message already serialised as CDR (little-endian) at ``log_time`` [ns]."""
        self._writer.write(self._connection(topic, msgtype), log_time, data)

    def _connection(self, topic: str, msgtype: str) -> Any:
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self._store)
            self._conns[topic] = conn
        return conn

    def write_cdr_many(self, topics: Sequence[tuple[str, str]], which: Sequence[int],
                       payloads: Sequence[bytes], log_times: Sequence[int]) -> None:
        """Write many serialised messages, in order; the bag is as if written one by one.

        Args:
            topics: (topic, message type) pairs.
            which: Per message, its index in ``topics``.
            payloads: Per message, its CDR bytes (little-endian).
            log_times: Per message, its log time [ns].

        """
        if not len(payloads):
            return
        writer = self._writer
        storage = writer.storage
        if type(storage) is not storage_mcap.McapWriter or not _MCAP_WRITER_STATE <= set(
                vars(storage)) or writer.compression_mode == CompressionMode.MESSAGE:
            for k, data, log_time in zip(which, payloads, log_times, strict=True):
                self.write_cdr(*topics[k], data, log_time)
            return
        # What Writer.write and McapWriter.write do per message, with numpy per chunk; a
        # connection is added at its first message, as writing one by one adds it.
        ids = np.array([self._conns[t].id if t in self._conns else -1 for t, _ in topics],
                       dtype=np.int64)
        kind = np.asarray(which, dtype=np.int64)
        times = np.asarray(log_times, dtype=np.int64)
        sizes = np.fromiter(map(len, payloads), np.int64, len(payloads))
        kinds, first = np.unique(kind, return_index=True)
        cuts = sorted(int(f) for k, f in zip(kinds.tolist(), first.tolist(), strict=True)
                      if ids[k] < 0)
        counts: dict[int, int] = {}
        for a, b in zip([0, *cuts], [*cuts, kind.size], strict=True):
            if ids[kind[a]] < 0:
                ids[kind[a]] = self._connection(*topics[kind[a]]).id
            if b > a:
                self._write_run(storage, ids[kind[a:b]], times[a:b], sizes[a:b],
                                payloads[a:b], counts)
        if log_times:
            first, last = min(log_times), max(log_times)
            storage.message_start_time = min(storage.message_start_time, first)
            storage.message_end_time = max(storage.message_end_time, last)
            writer.min_timestamp = min(writer.min_timestamp, first)
            writer.max_timestamp = max(writer.max_timestamp, last)
        for cid, n in counts.items():
            storage.channel_stats[cid] += n
            writer.counts[cid] += n

    @staticmethod
    def _write_run(storage: Any, cid: np.ndarray, times: np.ndarray, sizes: np.ndarray,
                   payloads: Sequence[bytes], counts: dict[int, int]) -> None:
        """Append message records to the pending chunks, closing each once over 1 MiB."""
        records = _MESSAGE_RECORD.size + sizes
        m = cid.size
        i = 0
        while i < m:
            chunk = storage.chunk
            ends = chunk.bio.tell() + np.cumsum(records[i:])
            over = np.flatnonzero(ends > _CHUNK_BYTES)
            j = i + (int(over[0]) + 1 if over.size else m - i)
            starts = (ends[:j - i] - records[i:j]).tolist()
            head = np.empty(j - i, dtype=_RECORD_DTYPE)
            head['op'] = 0x05
            head['length'] = _MESSAGE_HEAD + sizes[i:j]
            head['channel'] = cid[i:j]
            head['sequence'] = 0
            head['log_time'] = times[i:j]
            head['publish_time'] = times[i:j]
            blob = head.tobytes()
            w = _MESSAGE_RECORD.size
            parts: list[bytes] = [b''] * (2 * (j - i))
            parts[0::2] = [blob[k:k + w] for k in range(0, len(blob), w)]
            parts[1::2] = payloads[i:j]
            chunk.bio.write(b''.join(parts))
            piece, t = cid[i:j], times[i:j]
            ts = t.tolist()
            kinds, first = np.unique(piece, return_index=True)
            for c in kinds[np.argsort(first)].tolist():
                sel = np.flatnonzero(piece == c).tolist()
                chunk.msgs[c].extend((ts[k], starts[k]) for k in sel)
                counts[c] = counts.get(c, 0) + len(sel)
            chunk.message_start_time = min(chunk.message_start_time, int(t.min()))
            chunk.message_end_time = max(chunk.message_end_time, int(t.max()))
            if over.size:
                storage.close_chunk()
            i = j

    def msg(self, msgtype: str) -> Any:
        """Return the rosbags message class of ``msgtype``."""
        return self._store.types[msgtype]
