"""The replay's fast paths change nothing: bulk decoding and the reader process give the
per-message result (samples bit for bit, counters, warnings, output bytes, errors)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from humanoid_estimator.core.errors import BagError
from humanoid_estimator.replay import run

from .doubles import RecordingEstimator
from .synth import GT_TOPIC, IMU_TOPIC, JOINT_TOPIC, T0, WRENCH_TOPICS, write_standing_bag


class ValueRecorder(RecordingEstimator):
    """Record every sample with its values, as bytes (bit-exact comparison)."""

    def process_imu(self, imu):
        super().process_imu(imu)
        self.calls[-1] += (imu.gyro.tobytes(), imu.accel.tobytes())

    def process_joints(self, joints):
        super().process_joints(joints)
        tau = None if joints.tau is None else joints.tau.tobytes()
        self.calls[-1] += (joints.q.tobytes(), joints.v.tobytes(), tau)

    def process_wrench(self, wrench):
        super().process_wrench(wrench)
        self.calls[-1] += (wrench.force.tobytes(), wrench.torque.tobytes())


def odd_messages(topic, k, msg):
    """Faults and unusual layouts a bulk decoder must leave to the per-message path."""
    ns = int(round((T0 + k / 500.0) * 1e9))
    if topic == IMU_TOPIC:
        if k % 41 == 3:
            msg.angular_velocity.z = math.nan
        elif k % 53 == 5:
            msg.header.frame_id = 'another_imu'        # warned once, then accepted
        elif k == 90:
            return [(msg, ns), (msg, ns)]               # duplicated
    elif topic == JOINT_TOPIC:
        if k % 37 == 2:
            msg.velocity[4] = math.inf
        elif k % 29 == 1:                               # same joints, another order
            order = np.arange(len(msg.name))[::-1]
            msg.name = [msg.name[i] for i in order]
            msg.position, msg.velocity = msg.position[order], msg.velocity[order]
            msg.effort = msg.effort[order]
        elif k % 31 == 4:
            msg.effort = np.zeros(0)                    # no torques in this one
        elif k == 120:
            return [(msg, ns + 40_000_000)]             # out of order
    elif topic == WRENCH_TOPICS['left']:
        if k % 23 == 6:
            msg.header.frame_id = ''                    # empty: the sole frame
        elif k % 43 == 8:
            msg.wrench.force.x = 1e7                    # absurd
    elif topic == WRENCH_TOPICS['right'] and k % 19 == 7:
        msg.header.frame_id = 'leg_right_6_link'        # another frame of the foot
    elif topic == GT_TOPIC:
        if k % 17 == 9:
            msg.child_frame_id = 'base'                 # another layout
        elif k % 47 == 10:
            msg.pose.pose.position.x = math.nan
    return msg


@pytest.fixture(scope='module')
def odd_bags(tmp_path_factory, talos):
    root = tmp_path_factory.mktemp('odd')
    return {storage: write_standing_bag(root / storage, talos, duration=1.0, storage=storage,
                                        hook=odd_messages, hook_truth=True)
            for storage in ('mcap', 'sqlite3')}


def replay(bag, talos, talos_config, out, **kwargs):
    est = ValueRecorder(talos, talos_config)
    events = []
    result = run.run_bag(bag, talos_config, est, out_bag=out,
                         on_event=lambda *e: events.append(e), **kwargs)
    report = result.report()
    del report['timing'], report['out_bag']
    files = {p.name: p.read_bytes() for p in out.iterdir()}
    truth = result.truth
    return est.calls, events, report, files, (truth.t.tobytes(), truth.position.tobytes(),
                                              truth.rotation.tobytes())


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_bulk_decoding_and_helper_processes_change_nothing(odd_bags, tmp_path, talos,
                                                         talos_config, monkeypatch, storage):
    bag = odd_bags[storage]
    fast = replay(bag, talos, talos_config, tmp_path / 'a' / 'out', helpers=False)
    forked = replay(bag, talos, talos_config, tmp_path / 'b' / 'out', helpers=True)
    monkeypatch.setattr(run, '_BULK', False)
    single = replay(bag, talos, talos_config, tmp_path / 'c' / 'out', helpers=False)
    assert fast == single
    assert forked == single
    calls, events, report, _, _ = single
    # The faults really are in the bag (and were counted), so the paths were exercised.
    rejected = report['pipeline']['rejected']
    assert rejected['imu: NaN/Inf'] > 0 and rejected['joints: NaN/Inf'] > 0
    assert report['pipeline']['late'] == {'joints': 1}
    assert report['pipeline']['duplicate'] == {'imu': 1}
    assert any('another_imu' in msg for _, msg in events)
    assert any(kind == 'joints' and tau is None for kind, _, _, _, tau in
               (c for c in calls if c[0] == 'joints'))


def test_helper_processes_report_their_time_and_raise_where_the_bag_fails(tmp_path, talos,
                                                                       talos_config):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.4)
    result = run.run_bag(bag, talos_config, RecordingEstimator(talos, talos_config),
                         helpers=True)
    reader = result.timing.summary()['reader_process_s']
    assert set(reader) == {'cpu_s', 'read_s', 'decode_s'} and reader['cpu_s'] >= 0.0
    assert result.timing.writer_cpu_s is None          # no output bag, no writer
    alone = run.run_bag(bag, talos_config, RecordingEstimator(talos, talos_config),
                        helpers=False, out_bag=tmp_path / 'alone')
    assert alone.timing.reader is None and alone.timing.writer_cpu_s is None
    forked = run.run_bag(bag, talos_config, RecordingEstimator(talos, talos_config),
                         helpers=True, out_bag=tmp_path / 'forked')
    assert forked.timing.writer_cpu_s > 0.0
    assert forked.timing.cpu_s >= forked.timing.writer_cpu_s + forked.timing.reader['cpu_s']
    # An output bag that exists already: the same error, raised before the replay starts.
    for helpers in (False, True):
        with pytest.raises(BagError, match='exists already'):
            run.run_bag(bag, talos_config, RecordingEstimator(talos, talos_config),
                        helpers=helpers, out_bag=tmp_path / 'forked')
    # A truncated bag: the same one-line error as without the reader process.
    mcap = next(bag.glob('*.mcap'))
    mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size // 2])
    errors = []
    for forked in (False, True):
        with pytest.raises(BagError) as err:
            run.run_bag(bag, talos_config, RecordingEstimator(talos, talos_config),
                        out_bag=tmp_path / f'out{forked}', helpers=forked)
        errors.append(str(err.value))
        assert not (tmp_path / f'out{forked}').exists()
    assert errors[0] == errors[1] and str(bag) in errors[0]


def test_helper_processes_missing_joint_is_the_same_error(tmp_path, talos, talos_config):
    names = [n for n in talos.joint_names if n != 'leg_left_4_joint']
    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.2, joint_names=names)
    errors = []
    for forked in (False, True):
        with pytest.raises(BagError) as err:
            run.run_bag(bag, talos_config, RecordingEstimator(talos, talos_config),
                        helpers=forked)
        errors.append(str(err.value))
    assert errors[0] == errors[1] and 'leg_left_4_joint' in errors[0]


class Failing(RecordingEstimator):
    """Raise after ``after`` IMU samples (a bug, or Ctrl-C, in the middle of a replay)."""

    def __init__(self, robot, config, after, error):
        super().__init__(robot, config)
        self.after, self.error, self.n = after, error, 0

    def process_imu(self, imu):
        self.n += 1
        if self.n == self.after:
            raise self.error
        super().process_imu(imu)


@pytest.mark.parametrize('error', [KeyboardInterrupt(), RuntimeError('estimator bug')])
def test_a_replay_stopped_midway_stops_its_helpers_and_leaves_no_output(tmp_path, talos,
                                                                       talos_config, error,
                                                                       monkeypatch):
    import multiprocessing

    monkeypatch.setattr(run._Writer, 'BLOCK', 64)      # blocks in flight when it stops
    bag = write_standing_bag(tmp_path / 'b', talos, duration=2.0)
    out = tmp_path / 'out'
    with pytest.raises(type(error)):
        run.run_bag(bag, talos_config, Failing(talos, talos_config, 600, error), out_bag=out,
                    helpers=True)
    assert not out.exists()
    assert multiprocessing.active_children() == []


def test_batches_handed_to_the_pipeline_at_once_change_nothing(tmp_path, talos, talos_config,
                                                               monkeypatch):
    # Odd messages in the first batches only, an IMU silence (a gap warning) in a later one:
    # the other batches go to Pipeline.push_many whole.
    def early_faults(topic, k, msg):
        if topic == JOINT_TOPIC and 700 <= k < 705:
            return None             # a short silence, under the stream timeout
        return odd_messages(topic, k, msg) if k < 150 else msg

    bag = write_standing_bag(tmp_path / 'b', talos, duration=3.0, hook=early_faults,
                             silence={IMU_TOPIC: (1.5, 2.2)})
    monkeypatch.setattr(run._LocalSource, 'BATCH', 1000)
    batched = []
    push_many = run.Pipeline.push_many

    def counting(self, samples, *columns):
        batched.append(len(samples))
        return push_many(self, samples, *columns)

    monkeypatch.setattr(run.Pipeline, 'push_many', counting)
    at_once = replay(bag, talos, talos_config, tmp_path / 'a' / 'out', helpers=False)
    forked = replay(bag, talos, talos_config, tmp_path / 'b' / 'out', helpers=True)
    assert sum(batched) > 5000
    monkeypatch.setattr(run, '_BATCH', False)
    one_by_one = replay(bag, talos, talos_config, tmp_path / 'c' / 'out', helpers=False)
    monkeypatch.setattr(run, '_BULK', False)
    single = replay(bag, talos, talos_config, tmp_path / 'd' / 'out', helpers=False)
    assert at_once == one_by_one == single
    assert forked == single
    _, events, report, _, _ = single
    assert report['pipeline']['rejected'] and report['gaps'][0]['stream'] == 'imu'
    assert any('imu stream silent' in msg for _, msg in events)
    assert report['longest_gap_s']['joints'] == pytest.approx(0.012)


def test_the_writer_process_reads_the_shared_log_or_gets_the_rows(tmp_path, talos,
                                                                  talos_config, monkeypatch):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=1.0)
    monkeypatch.setattr(run._Writer, 'BLOCK', 64)
    alone = replay(bag, talos, talos_config, tmp_path / 'a' / 'out', helpers=False)
    shared = replay(bag, talos, talos_config, tmp_path / 'b' / 'out', helpers=True)
    # A log that outgrows its shared arrays: the later blocks are sent whole.
    init = run._EstimateLog.__init__
    logs = []

    def small(self, capacity, feet, shared=False):
        init(self, 100, feet, shared)
        logs.append(self)

    monkeypatch.setattr(run._EstimateLog, '__init__', small)
    grown = replay(bag, talos, talos_config, tmp_path / 'c' / 'out', helpers=True)
    assert shared == alone and grown == alone
    assert logs[0].cap > 100 and not logs[0].shared
