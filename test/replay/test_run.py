"""The replay harness on small fixture bags: ordering, output bag, counters and bad input."""

import math

import numpy as np
import pytest

from humanoid_estimator import bags
from humanoid_estimator.core.errors import BagError
from humanoid_estimator.replay.run import BIAS_TOPIC, CONTACT_TOPIC, run_bag

from ..conftest import BAG_DIR
from .doubles import RecordingEstimator
from .synth import (
    GT_TOPIC,
    IMU_TOPIC,
    JOINT_TOPIC,
    T0,
    WRENCH_TOPICS,
    with_stamp,
    write_standing_bag,
)


@pytest.fixture(scope='module')
def standing_bag(tmp_path_factory, talos):
    return write_standing_bag(tmp_path_factory.mktemp('bags') / 'stand', talos)


def _replay(bag, talos, talos_config, **kwargs):
    est = RecordingEstimator(talos, talos_config)
    return run_bag(bag, talos_config, est, **kwargs), est


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_replay_feeds_every_sample_in_stamp_order(tmp_path, talos, talos_config, storage):
    # Joint states logged 3 ms after their stamp (transport latency): still within tolerance.
    def late_joints(topic, k, msg):
        if topic == JOINT_TOPIC:
            return [(msg, int(round((T0 + k / 500.0 + 0.003) * 1e9)))]
        return msg

    bag = write_standing_bag(tmp_path / 'b', talos, storage=storage, duration=0.5,
                             hook=late_joints)
    result, est = _replay(bag, talos, talos_config)
    stamps = [t for _, t in est.calls]
    assert stamps == sorted(stamps)
    kinds = {k for k, _ in est.calls}
    assert kinds == {'imu', 'joints', 'left', 'right'}
    assert result.pipeline.processed == {'imu': 250, 'joints': 250, 'left': 250, 'right': 250}
    assert sum(result.pipeline.late.values()) == 0
    assert len(result.estimates) == 250
    # At one stamp the IMU comes first.
    first = [k for k, t in est.calls if t == est.calls[0][1]]
    assert first[0] == 'imu'


def test_output_bag_topics_and_fields(tmp_path, standing_bag, talos, talos_config):
    out = tmp_path / 'out'
    result, _ = _replay(standing_bag, talos, talos_config, out_bag=out)
    msgs = list(bags.read_messages(out))
    by_topic = {}
    for m in msgs:
        by_topic.setdefault(m.topic, []).append(m)
    odom = by_topic[talos_config['output.topic']]
    assert len(odom) == len(result.estimates) == 750
    first = odom[0].msg
    assert odom[0].msgtype == bags.ODOMETRY
    assert first.header.frame_id == 'odom' and first.child_frame_id == 'base_link'
    assert odom[0].log_time == first.header.stamp.sec * 10**9 + first.header.stamp.nanosec
    assert first.pose.pose.position.z == pytest.approx(1.0)
    assert np.allclose(np.reshape(first.pose.covariance, (6, 6)), 1e-4 * np.eye(6))
    assert np.allclose(np.reshape(first.twist.covariance, (6, 6)), 1e-4 * np.eye(6))
    # Contacts: written at the first tick and on change only (the double's force test).
    for foot in ('left', 'right'):
        contact = by_topic[CONTACT_TOPIC.format(foot=foot)]
        assert contact[0].msg.data is True and len(contact) == 1
    bias = by_topic[BIAS_TOPIC]
    assert 140 <= len(bias) <= 151           # 100 Hz over 1.5 s
    assert bias[0].msg.angular_velocity.x == pytest.approx(1e-3)
    assert bias[0].msg.linear_acceleration.z == pytest.approx(1e-2)
    assert bias[0].msg.orientation_covariance[0] == -1.0


def test_output_bag_reads_with_mcap_ros2(tmp_path, standing_bag, talos, talos_config):
    # Foxglove decodes with the ROS 2 schemas stored in the MCAP: mcap_ros2 does the same.
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = tmp_path / 'out'
    result, _ = _replay(standing_bag, talos, talos_config, out_bag=out)
    seen = {}
    with next(out.glob('*.mcap')).open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, _, ros_msg in reader.iter_decoded_messages():
            seen[channel.topic] = schema.name
            if channel.topic == '/estimator/odom':
                assert ros_msg.header.frame_id == 'odom'
                assert ros_msg.child_frame_id == 'base_link'
                assert len(ros_msg.pose.covariance) == 36
    assert seen == {'/estimator/odom': 'nav_msgs/msg/Odometry',
                    '/estimator/contacts/left': 'std_msgs/msg/Bool',
                    '/estimator/contacts/right': 'std_msgs/msg/Bool',
                    '/estimator/imu_bias': 'sensor_msgs/msg/Imu'}


def test_report_has_metrics_counters_and_timing(standing_bag, talos, talos_config):
    result, _ = _replay(standing_bag, talos, talos_config)
    rep = result.report()
    assert set(rep) >= {'metrics', 'pipeline', 'estimator_stats', 'gaps', 'longest_gap_s',
                        'timing', 'warnings', 'streams'}
    m = rep['metrics']
    assert m['contacts']['overall'] == 1.0
    assert m['ate_rmse_m'] == pytest.approx(0.0, abs=1e-12)
    tim = rep['timing']
    assert tim['ticks'] == 750 and tim['tick_median_us'] > 0
    assert tim['bag_duration_s'] == pytest.approx(1.498, abs=1e-6)
    assert tim['realtime_factor'] == pytest.approx(tim['bag_duration_s'] / tim['wall_s'])
    assert set(tim['stages_s']) == {'setup', 'read', 'decode', 'convert', 'estimate',
                                 'write', 'score'}
    assert rep['longest_gap_s']['imu'] == pytest.approx(0.002, abs=1e-6)


def test_joint_order_and_extra_joints_do_not_matter(tmp_path, talos, talos_config):
    names = list(reversed(talos.joint_names)) + ['gripper_left_joint_extra', 'head_cam']
    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.2, joint_names=names)
    result, _ = _replay(bag, talos, talos_config)
    assert result.pipeline.processed['joints'] == 100
    assert not result.pipeline.rejected


def test_missing_joint_is_one_clear_error(tmp_path, talos, talos_config):
    names = [n for n in talos.joint_names if n not in ('leg_left_4_joint', 'arm_right_2_joint')]
    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.2, joint_names=names)
    out = tmp_path / 'out'
    with pytest.raises(BagError) as err:
        _replay(bag, talos, talos_config, out_bag=out)
    text = str(err.value)
    assert '\n' not in text and JOINT_TOPIC in text
    assert 'leg_left_4_joint' in text and 'arm_right_2_joint' in text
    assert not out.exists()        # no half-written output left behind


@pytest.mark.parametrize('topic', [IMU_TOPIC, JOINT_TOPIC])
def test_missing_required_topic_names_it(tmp_path, talos, talos_config, topic):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.1, omit=(topic,))
    with pytest.raises(BagError, match=f'no topic {topic} '):
        _replay(bag, talos, talos_config)


def test_missing_foot_topic_warns_and_runs_without_it(tmp_path, talos, talos_config):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.2,
                             omit=(WRENCH_TOPICS['right'],))
    events = []
    result, est = _replay(bag, talos, talos_config, on_event=lambda *e: events.append(e))
    assert result.streams == ('imu', 'joints', 'left')
    assert any(level == 'warn' and WRENCH_TOPICS['right'] in msg for level, msg in events)
    assert {k for k, _ in est.calls} == {'imu', 'joints', 'left'}
    assert len(result.estimates) == 100


def test_empty_bag_is_a_clear_error(tmp_path, talos, talos_config):
    bag = write_standing_bag(tmp_path / 'b', talos, connect_only=True)
    with pytest.raises(BagError, match='empty'):
        _replay(bag, talos, talos_config)


def test_not_a_bag_and_missing_bag(tmp_path, talos, talos_config):
    with pytest.raises(BagError, match='not found'):
        _replay(tmp_path / 'nothing', talos, talos_config)
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'metadata.yaml').write_text('this: is not a bag\n')
    with pytest.raises(BagError, match='cannot open'):
        _replay(tmp_path / 'junk', talos, talos_config)


def test_truncated_bag_is_one_line_error(tmp_path, talos, talos_config):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=1.0)
    mcap = next(bag.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    with pytest.raises(BagError) as err:
        _replay(bag, talos, talos_config)
    assert '\n' not in str(err.value) and str(bag) in str(err.value)


def test_nan_and_absurd_values_are_counted_rejections(tmp_path, talos, talos_config):
    def corrupt(topic, k, msg):
        if topic == IMU_TOPIC and k % 50 == 7:
            msg.angular_velocity.y = math.nan
        if topic == JOINT_TOPIC and k % 40 == 3:
            msg.position[5] = math.inf
        if topic == JOINT_TOPIC and k == 11:
            msg.velocity = msg.velocity[:-1]
        if topic == WRENCH_TOPICS['left'] and k in (20, 21):
            msg.wrench.force.z = 1e6
        if topic == IMU_TOPIC and k == 30:
            msg.linear_acceleration.x = 1e3       # beyond imu.saturation_accel
        return msg

    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.5, hook=corrupt, rate=200.0)
    out = tmp_path / 'out'
    result, _ = _replay(bag, talos, talos_config, out_bag=out)
    rej = result.pipeline.rejected
    assert rej[('imu', 'NaN/Inf')] == 2
    assert rej[('imu', 'Imu saturated')] == 1
    assert rej[('joints', 'NaN/Inf')] == 3
    assert rej[('joints', 'arrays do not match the names')] == 1
    assert rej[('left', 'left foot force beyond 10000 N')] == 2
    assert result.pipeline.processed['imu'] == 100 - 3
    rep = result.report()
    assert rep['pipeline']['rejected']['imu: NaN/Inf'] == 2
    for m in bags.read_messages(out, [talos_config['output.topic']]):
        p = m.msg.pose.pose.position
        assert np.isfinite([p.x, p.y, p.z]).all()
        assert np.isfinite(m.msg.pose.covariance).all()


def test_late_and_duplicate_stamps_are_counted(tmp_path, talos, talos_config):
    rate = 200.0

    def disorder(topic, k, msg):
        if topic == JOINT_TOPIC and k == 30:
            return [(msg, int((T0 + 30 / rate) * 1e9)), (msg, int((T0 + 30 / rate) * 1e9))]
        if topic == IMU_TOPIC and k == 60:
            # Logged 50 ms late, with its own (old) stamp: behind the release point.
            return [(msg, int((T0 + 70 / rate) * 1e9))]
        return msg

    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.5, rate=rate, hook=disorder)
    result, est = _replay(bag, talos, talos_config)
    assert result.pipeline.duplicate['joints'] == 1
    assert result.pipeline.late['imu'] == 1
    assert any('raise time.tolerance' in msg for _, msg in result.warnings)
    stamps = [t for _, t in est.calls]
    assert stamps == sorted(stamps)


def test_clock_jump_back_resets(tmp_path, talos, talos_config):
    rate = 200.0

    def loop(topic, k, msg):
        if k >= 50:       # the second half restarts 10 s earlier (a bag played in a loop)
            with_stamp(msg, T0 - 10.0 + k / rate)
        return msg

    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.5, rate=rate, hook=loop)
    events = []
    result, est = _replay(bag, talos, talos_config, on_event=lambda *e: events.append(e))
    assert result.pipeline.resets == 1 and est.resets == 1
    assert any('clock jumped back' in msg for _, msg in events)


def test_stream_gap_is_reported(tmp_path, talos, talos_config):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=2.0, rate=200.0,
                             silence={JOINT_TOPIC: (0.5, 1.5)})
    events = []
    result, _ = _replay(bag, talos, talos_config, on_event=lambda *e: events.append(e))
    assert result.longest_gap['joints'] == pytest.approx(1.0, abs=0.01)
    (gap,) = result.gaps
    assert gap.stream == 'joints' and gap.resumed
    assert gap.start == pytest.approx(T0 + 0.495, abs=1e-6)
    assert gap.sigma_position is not None
    assert any('joints stream silent' in msg for _, msg in events)
    rep = result.report()
    assert rep['gaps'][0]['duration_s'] == pytest.approx(1.0, abs=0.01)


def test_stream_that_stops_for_good_is_reported(tmp_path, talos, talos_config):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=2.0, rate=200.0,
                             silence={WRENCH_TOPICS['left']: (1.0, 9.0)})
    result, _ = _replay(bag, talos, talos_config)
    (gap,) = result.gaps
    assert gap.stream == 'left' and not gap.resumed
    assert gap.duration == pytest.approx(1.0, abs=0.01)


def test_bag_without_ground_truth_is_not_scored(tmp_path, talos, talos_config):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.2,
                             omit=(talos_config['ground_truth.topic'],))
    result, _ = _replay(bag, talos, talos_config)
    assert result.metrics is None and len(result.estimates) == 100
    assert any('no ground truth' in msg for _, msg in result.warnings)


def test_joint_gap_grows_the_ins_covariance(tmp_path, talos, talos_config):
    # Without leg kinematics the filter only integrates the IMU: its covariance must grow over
    # the gap, and the report must say so.
    bag = write_standing_bag(tmp_path / 'b', talos, duration=2.5, rate=200.0,
                             silence={JOINT_TOPIC: (1.0, 2.0)})
    result = run_bag(bag, talos_config, 'ins', robot=talos)
    (gap,) = result.gaps
    assert gap.stream == 'joints' and gap.duration == pytest.approx(1.0, abs=0.01)
    before, after = gap.sigma_position
    assert after > 1.2 * before
    v_before, v_after = gap.sigma_velocity
    # IMU-only over 1 s: velocity sigma grows by about accel_noise * sqrt(1 s) = 20 mm/s.
    assert v_after > 1.4 * v_before and v_after - v_before > 0.005
    assert result.report()['gaps'][0]['sigma_position_m'] == [before, after]
    assert np.isfinite(result.estimates.position).all()
    # Standing still: the pose is held through the gap by the IMU alone (to within cm).
    assert result.metrics['ate_rmse_m'] < 0.02


def test_non_finite_ground_truth_rows_are_dropped(tmp_path, talos, talos_config):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.3, rate=200.0)
    result, _ = _replay(bag, talos, talos_config)
    n_truth = len(result.truth)
    # Same bag with NaN in some ground-truth poses: they are dropped, the rest is scored.
    def corrupt(topic, k, msg):
        if topic == GT_TOPIC and k % 10 == 0:
            msg.pose.pose.position.x = math.nan
        return msg

    bag2 = write_standing_bag(tmp_path / 'c', talos, duration=0.3, rate=200.0, hook=corrupt,
                              hook_truth=True)
    result2, _ = _replay(bag2, talos, talos_config)
    assert len(result2.truth) == n_truth - 6
    assert np.isfinite(result2.metrics['ate_rmse_m'])


def test_non_finite_estimates_are_neither_written_nor_scored(tmp_path, standing_bag, talos,
                                                             talos_config):
    class Flaky(RecordingEstimator):
        n = 0
        bad = 0

        def estimate(self):
            state = super().estimate()
            self.n += 1
            if state is not None and self.n % 10 == 0:
                state.position[1] = math.nan
                self.bad += 1
            return state

    out = tmp_path / 'out'
    est = Flaky(talos, talos_config)
    result = run_bag(standing_bag, talos_config, est, out_bag=out)
    # The pipeline's health check catches each one first (a divergence: reset, re-initialised
    # at rest); the output sink's own check is the last line of defence behind it.
    health = result.pipeline.health
    assert health.divergences == est.bad >= 3
    assert health.reinitialisations >= health.divergences - 1
    assert result.non_finite_estimates == 0
    assert len(result.estimates) == result.pipeline.outputs
    assert np.isfinite(result.estimates.position).all()
    assert any('filter diverged (non-finite' in msg for _, msg in result.warnings)
    n = 0
    for m in bags.read_messages(out, [talos_config['output.topic']]):
        assert math.isfinite(m.msg.pose.pose.position.y)
        n += 1
    assert n == len(result.estimates)



def test_dynamics_on_a_bag_without_torques_is_one_clear_error(tmp_path, talos_config, talos):
    # Strip the efforts from the first 1.5 s of the walk (as on a robot that logs no torques).
    store = bags.typestore()
    dst = tmp_path / 'no_torques'
    start = None
    with bags.BagWriter(dst) as out:
        for topic, msgtype, log_time, msg in bags.read_messages(BAG_DIR / 'walk'):
            start = log_time if start is None else start
            if log_time - start > 1.5e9:
                break
            if msgtype == bags.JOINT_STATE:
                msg = store.types[msgtype](msg.header, msg.name, msg.position, msg.velocity,
                                           np.zeros(0))
            out.write(topic, msgtype, msg, log_time)
    with pytest.raises(BagError, match='carries no joint torques.*use --estimator ins'):
        run_bag(dst, talos_config, 'dynamics', robot=talos)
    # ins needs no torques and runs on the same bag
    assert run_bag(dst, talos_config, 'ins', robot=talos).metrics['ate_rmse_m'] < 0.005
