import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from humanoid_estimator import bags
from humanoid_estimator.bags import IMU, BagWriter, bag_topics, read_messages
from humanoid_estimator.core.errors import BagError


def write_imu_bag(path, n=50):
    with BagWriter(path) as bag:
        Imu = bag.msg(IMU)
        Header = bag.msg('std_msgs/msg/Header')
        Time = bag.msg('builtin_interfaces/msg/Time')
        Vector3 = bag.msg('geometry_msgs/msg/Vector3')
        Quaternion = bag.msg('geometry_msgs/msg/Quaternion')
        cov = np.zeros(9)
        for k in range(n):
            ns = 5_000_000_000 + k * 1_000_000
            msg = Imu(Header(Time(ns // 10**9, ns % 10**9), 'imu_link'),
                      Quaternion(0.0, 0.0, 0.0, 1.0), np.r_[-1.0, cov[1:]],
                      Vector3(0.0, 0.0, 0.01 * k), cov, Vector3(0.0, 0.0, 9.81), cov)
            bag.write('/imu', IMU, msg, ns)


def test_round_trip(tmp_path):
    write_imu_bag(tmp_path / 'bag')
    assert bag_topics(tmp_path / 'bag') == {'/imu': IMU}
    msgs = list(read_messages(tmp_path / 'bag'))
    assert len(msgs) == 50
    assert msgs[7].msg.angular_velocity.z == pytest.approx(0.07)
    assert msgs[7].msg.header.stamp.nanosec == 7_000_000
    assert list(read_messages(tmp_path / 'bag', ['/not_in_the_bag'])) == []


def test_missing_and_corrupt_bags(tmp_path):
    with pytest.raises(BagError, match='bag not found'):
        list(read_messages(tmp_path / 'nothing'))
    write_imu_bag(tmp_path / 'bag', n=3000)
    mcap = next((tmp_path / 'bag').glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError) as err:
        list(read_messages(tmp_path / 'bag'))
    assert str(tmp_path / 'bag') in str(err.value)
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'bag')


TOPICS = ['/imu', '/b', '/c']


def write_mixed_bag(path, n=6000, storage='mcap'):
    """Three topics, the second logged 2 ms late at first (MCAP chunks that overlap in time,
    then ones that do not), payloads of several lengths."""
    rng = np.random.default_rng(5)
    if storage == 'mcap':
        writer = BagWriter(path)
    else:
        from rosbags.rosbag2 import Writer
        writer = None
        raw = Writer(path, version=9)
    store = bags.typestore()
    Bool = store.types[bags.BOOL]
    msgs = []
    for k in range(n):
        ns = 1_000_000_000 + k * 1_000_000
        imu = bytes(rng.integers(0, 256, 200 + (k % 3), dtype=np.uint8))
        msgs.append(('/imu', bags.IMU, imu, ns))
        msgs.append(('/b', bags.BOOL, store.serialize_cdr(Bool(data=bool(k % 2)), bags.BOOL),
                     ns + (2_000_000 if k < n // 3 else 250_000)))
        if k % 7 == 0:
            msgs.append(('/c', bags.BOOL, b'\x00\x01\x00\x00\x01' + b'x' * (k % 11),
                         ns + 500_000))
    if writer is not None:
        with writer:
            for topic, msgtype, data, ns in msgs:
                writer.write_cdr(topic, msgtype, data, ns)
    else:
        with raw:
            conns = {}
            for topic, msgtype, data, ns in msgs:
                if topic not in conns:
                    conns[topic] = raw.add_connection(topic, msgtype, typestore=store)
                raw.write(conns[topic], ns, data)
    return path


def flat(batches):
    return [(TOPICS[b.topic[k]], int(b.log_time[k]), b.payload(k)) for b in batches
            for k in range(b.topic.size)]


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_read_batches_yields_what_read_messages_yields(tmp_path, storage):
    bag = write_mixed_bag(tmp_path / 'bag', storage=storage)
    ref = [(m.topic, m.log_time, bytes(m.msg)) for m in read_messages(bag, TOPICS, raw=TOPICS)]
    assert len(ref) == 12000 + 6000 // 7 + 1
    batches = list(bags.read_batches(bag, TOPICS, batch=1000))
    assert len(batches) > 1 and (storage == 'sqlite3' or len(batches[0].buf) > 2**20)
    assert flat(batches) == ref
    only = [(t, n, d) for t, n, d in ref if t == '/b']
    assert [(t, n, d) for t, n, d in flat(bags.read_batches(bag, ['/imu', '/b']))
            if t == '/b'] == only
    assert list(bags.read_batches(bag, ['/not_in_the_bag'])) == []


def test_read_batches_walks_the_records_when_an_index_is_unusable(tmp_path, monkeypatch):
    bag = write_mixed_bag(tmp_path / 'bag')
    ref = flat(bags.read_batches(bag, TOPICS))
    monkeypatch.setattr(bags, '_indexed_messages', lambda *args: None)
    assert flat(bags.read_batches(bag, TOPICS)) == ref
    monkeypatch.undo()
    # A message index pointing at the wrong record is detected (then the records are walked).
    real = bags._indexed_messages
    calls = []

    def check(storage, chunk, raw, channels):
        found = real(storage, chunk, raw, channels)
        calls.append(found is not None)
        bio = storage.bio
        try:
            storage.bio = _Shifted(bio)
            assert real(storage, chunk, raw, channels) is None
        finally:
            storage.bio = bio
        return found

    monkeypatch.setattr(bags, '_indexed_messages', check)
    assert flat(bags.read_batches(bag, TOPICS)) == ref
    assert calls and all(calls)


class _Shifted:
    """A file whose message-index entries read 16 bytes further (wrong record offsets)."""

    def __init__(self, bio):
        self.bio = bio
        self.at = 0

    def seek(self, at):
        self.at = at
        return self.bio.seek(at)

    def read(self, n):
        data = self.bio.read(n)
        if n != 15 and len(data) >= 16:
            entries = np.frombuffer(data, '<u8').copy()
            entries[1::2] += 16
            return entries.tobytes()
        return data


def test_read_batches_of_a_truncated_bag_is_a_bag_error(tmp_path):
    write_imu_bag(tmp_path / 'bag', n=3000)
    mcap = next((tmp_path / 'bag').glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError) as err:
        list(bags.read_batches(tmp_path / 'bag', ['/imu']))
    assert str(tmp_path / 'bag') in str(err.value)


def test_write_cdr_many_writes_the_same_bag_as_one_by_one(tmp_path):
    rng = np.random.default_rng(6)
    topics = [('/a', bags.IMU), ('/b', bags.BOOL)]
    which = (rng.random(9000) < 0.8).astype(int).tolist()       # ~2 MiB: several chunks
    payloads = [bytes(rng.integers(0, 256, 900 if k == 0 else 5, dtype=np.uint8))
                for k in which]
    times = (10**9 + np.arange(9000) * 10**6).tolist()
    with BagWriter(tmp_path / 'one' / 'bag') as w:
        for k, data, t in zip(which, payloads, times, strict=True):
            w.write_cdr(*topics[k], data, t)
    with BagWriter(tmp_path / 'many' / 'bag') as w:
        w.write_cdr_many(topics, which[:100], payloads[:100], times[:100])
        w.write_cdr_many(topics, which[100:], payloads[100:], times[100:])
    one, many = ((tmp_path / d / 'bag' / 'bag.mcap').read_bytes() for d in ('one', 'many'))
    assert one == many
    with Reader(tmp_path / 'many' / 'bag') as r:
        assert len(r.storage.storages[0].chunks) >= 2
    meta = [(tmp_path / d / 'bag' / 'metadata.yaml').read_text() for d in ('one', 'many')]
    assert meta[0] == meta[1]


def test_bag_writer_writes_the_bytes_rosbags_writes(tmp_path):
    # BagWriter packs the MCAP message indexes itself (faster): the file is rosbags' own.
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

    rng = np.random.default_rng(8)
    msgs = [('/a' if k % 3 else '/b', bytes(rng.integers(0, 256, 300 + k % 7, dtype=np.uint8)),
             10**9 + k * 10**6) for k in range(8000)]                  # ~2.5 MiB: 3 chunks
    with BagWriter(tmp_path / 'ours' / 'bag') as w:
        for topic, data, t in msgs:
            w.write_cdr(topic, IMU, data, t)
    raw = Writer(tmp_path / 'theirs' / 'bag', version=9, storage_plugin=StoragePlugin.MCAP)
    raw.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with raw:
        conns = {}
        for topic, data, t in msgs:
            if topic not in conns:
                conns[topic] = raw.add_connection(topic, IMU, typestore=bags.typestore())
            raw.write(conns[topic], t, data)
    ours, theirs = ((tmp_path / d / 'bag' / 'bag.mcap').read_bytes() for d in ('ours', 'theirs'))
    assert ours == theirs
    with Reader(tmp_path / 'ours' / 'bag') as r:
        assert len(r.storage.storages[0].chunks) >= 3
