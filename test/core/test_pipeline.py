import numpy as np
import pytest

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.estimator import Estimator
from humanoid_estimator.core.measurements import BaseState, ImuSample, JointSample, WrenchSample
from humanoid_estimator.core.pipeline import Pipeline


class Recorder(Estimator):
    """Records the order of calls; estimates carry the time of the last IMU sample."""

    name = 'recorder'

    def __init__(self):  # noqa: D107 - no robot needed to test ordering
        self.calls = []
        self.t = None
        self.resets = 0

    def process_imu(self, imu):
        self.calls.append(('imu', imu.t))
        self.t = imu.t

    def process_joints(self, joints):
        self.calls.append(('joints', joints.t))

    def process_wrench(self, wrench):
        self.calls.append((wrench.foot, wrench.t))

    def estimate(self):
        if self.t is None:
            return None
        z = np.zeros(3)
        return BaseState(self.t, z, np.array([0, 0, 0, 1.0]), z, z, np.eye(6), np.eye(6))

    def reset(self):
        self.resets += 1
        self.t = None


def imu(t):
    return ImuSample(t, np.zeros(3), np.zeros(3))


def joints(t):
    return JointSample(t, np.zeros(2), np.zeros(2), None)


def wrench(t, foot):
    return WrenchSample(t, foot, np.zeros(3), np.zeros(3))


def make(tolerance=0.005, streams=('imu', 'joints', 'left', 'right')):
    events = []
    est = Recorder()
    pipe = Pipeline(est, Config({'time.tolerance': tolerance}), streams,
                    on_event=lambda level, msg: events.append((level, msg)))
    return est, pipe, events


def test_tick_waits_for_all_streams_then_orders_imu_first():
    est, pipe, _ = make()
    out = []
    # Arrival order scrambled within one stamp; IMU must be processed first.
    for sample in (joints(1.0), wrench(1.0, 'left'), imu(1.0), wrench(1.0, 'right')):
        out += pipe.push(sample)
    assert [s.t for s in out] == [1.0]
    assert est.calls[0] == ('imu', 1.0) and len(est.calls) == 4
    for sample in (imu(1.001), joints(1.001), wrench(1.001, 'left')):
        assert pipe.push(sample) == []   # right foot not there yet
    out = pipe.push(wrench(1.001, 'right'))
    assert [s.t for s in out] == [1.001]


def test_stalled_stream_is_overtaken_after_tolerance_and_late_sample_dropped():
    est, pipe, _ = make(tolerance=0.005)
    outputs = []
    for k in range(20):
        t = 1.0 + k * 0.001
        outputs += pipe.push(imu(t))
        outputs += pipe.push(joints(t))
        outputs += pipe.push(wrench(t, 'left'))
        # the right foot stream stops after the first sample
        if k == 0:
            outputs += pipe.push(wrench(t, 'right'))
    # Ticks older than newest - tolerance were released without the right foot.
    assert len(outputs) >= 14
    assert pipe.push(wrench(1.002, 'right')) == []
    assert pipe.stats.late['right'] == 1


def test_duplicates_and_out_of_order_counted():
    est, pipe, _ = make(streams=('imu',))
    pipe.push(imu(1.0))
    pipe.push(imu(1.0))
    pipe.push(imu(1.002))
    pipe.push(imu(1.001))
    assert pipe.stats.duplicate['imu'] == 1
    assert pipe.stats.late['imu'] == 1
    assert [c for c in est.calls] == [('imu', 1.0), ('imu', 1.002)]


def test_lagging_stream_within_tolerance_is_reordered():
    est, pipe, _ = make(streams=('imu', 'joints'))
    for sample in (imu(1.0), imu(1.001), imu(1.002), joints(1.0), joints(1.001)):
        pipe.push(sample)
    pipe.flush()
    assert est.calls == [('imu', 1.0), ('joints', 1.0), ('imu', 1.001), ('joints', 1.001),
                         ('imu', 1.002)]
    assert not pipe.stats.late


def test_out_of_order_within_a_stream_is_dropped_as_late():
    est, pipe, _ = make(streams=('imu', 'joints'))
    for sample in (imu(1.0), imu(1.001), joints(1.001), joints(1.0)):
        pipe.push(sample)
    assert pipe.stats.late['joints'] == 1


def test_clock_jump_back_resets_with_warning():
    est, pipe, events = make(streams=('imu',))
    for k in range(10):
        pipe.push(imu(100.0 + k * 0.1))
    out = pipe.push(imu(5.0))
    assert est.resets == 1 and pipe.stats.resets == 1
    assert events and events[0][0] == 'warn' and 'clock jumped back' in events[0][1]
    assert [s.t for s in out] == [5.0]


def test_flush_releases_everything():
    est, pipe, _ = make()
    pipe.push(imu(1.0))
    out = pipe.flush()
    assert [s.t for s in out] == [1.0]


@pytest.mark.parametrize('reason', ['NaN', 'missing joint'])
def test_rejections_are_counted(reason):
    _, pipe, _ = make()
    pipe.count_rejection('joints', reason)
    assert pipe.stats.rejected[('joints', reason)] == 1
    assert pipe.stats.as_dict()['rejected'] == {f'joints: {reason}': 1}
