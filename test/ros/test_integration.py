"""The node over real middleware on the bundled walking bag, scored against its ground truth.

The node runs in its own process with config/talos.yaml; the player publishes the bag's sensor
topics at real speed; the recorder writes the node's Odometry to MCAP. The recorded estimate is
scored with the replay metrics against the bag's ground truth, with the bounds of the offline
replay test (test/replay/test_sample_bags.py; contact agreement is not in Odometry, so it is not
scored here). Inputs are reliable and keep-all on both ends (``qos.reliability:=reliable``,
``qos.history:=keep_all``, ``play --qos-history keep_all``): on a machine shared with other jobs
a descheduled node then holds the player back instead of losing samples, so the >= 99 % output
check tests the node, not the machine's load (real-time capacity is the latency benchmark's).
For the same reason ``time.tolerance:=1.0``: a node that fell behind receives DDS repairs of
samples its full queue refused out of order across topics, which the default 5 ms window would
drop as late; with all four streams flowing the window never delays an estimate.
"""

from __future__ import annotations

import time

import numpy as np

from humanoid_estimator import bags
from humanoid_estimator.core.config import load_config
from humanoid_estimator.core.convert import stamp_to_sec
from humanoid_estimator.replay import cdr
from humanoid_estimator.replay.groundtruth import TruthRecorder
from humanoid_estimator.replay.metrics import Estimates, evaluate

from ..conftest import BAG_DIR
from .conftest import CONFIG, SENSOR_TOPICS, read_odometry, wait_until_drained

WALK = BAG_DIR / 'walk'


def bag_truth_and_imu_stamps(path):
    """Return (Truth, IMU stamps [ns]) of a bag."""
    config = load_config(CONFIG)
    gt, imu = config['ground_truth.topic'], config['imu.topic']
    contact = {bags.TRUE_CONTACT_TOPIC.format(foot=f): f for f in ('left', 'right')}
    rec = TruthRecorder()
    stamps = []
    for m in bags.read_messages(path, [gt, imu, bags.TRUE_IMU_BIAS_TOPIC, *contact],
                                raw=[gt, imu]):
        if m.topic == imu:
            s = cdr.decode_imu(m.msg).header.stamp
            stamps.append(s.sec * 1_000_000_000 + s.nanosec)
        elif m.topic == gt:
            rec.add_odometry_values(*cdr.decode_odometry(m.msg))
        elif m.topic in contact:
            rec.add_contact(contact[m.topic], m.log_time, m.msg.data)
        else:
            rec.add_bias(m.msg)
    return rec.build(), np.array(stamps, dtype=np.int64)


def estimates(t, values):
    """Return the replay Estimates of recorded Odometry (stamp order)."""
    order = np.argsort(t, kind='stable')
    t, v = t[order], values[order]
    return Estimates(t=t, position=v[:, 0:3], quaternion=v[:, 3:7],
                     pose_covariance=v[:, 7:43].reshape(-1, 6, 6), linear_velocity=v[:, 43:46],
                     angular_velocity=v[:, 46:49], twist_covariance=v[:, 49:85].reshape(-1, 6, 6))


def test_walk_bag_live_matches_ground_truth(procs, tmp_path):
    node = procs.node('-p', 'qos.reliability:=reliable', '-p', 'qos.history:=keep_all',
                      '-p', 'time.tolerance:=1.0')
    node.wait_for('ready', 60)
    out = tmp_path / 'live'
    rec = procs.recorder(out, ['/estimator/odom', '/diagnostics'])
    rec.wait_for('recording /estimator/odom', 30)
    time.sleep(0.5)
    player = procs.play(WALK, '--topics', *SENSOR_TOPICS, '--qos-history', 'keep_all')
    assert player.wait(180) == 0, player.output()
    assert 'played 55204 messages' in player.output()
    wait_until_drained(node)
    time.sleep(0.5)
    assert rec.stop() == 0 and node.stop() == 0
    assert 'Traceback' not in node.output()

    t, values = read_odometry(out)
    truth, imu_ns = bag_truth_and_imu_stamps(WALK)
    odom_ns = {round(x * 1e9) for x in t}
    # Every IMU tick after the filter's initialisation (0.2 s at rest) produced an Odometry.
    first = min(odom_ns)
    assert (first - imu_ns[0]) * 1e-9 < 0.3
    ticks = imu_ns[imu_ns >= first]
    produced = np.isin(ticks, np.fromiter(odom_ns, dtype=np.int64))
    assert produced.mean() >= 0.99, f'{produced.sum()} of {ticks.size} IMU ticks'
    assert np.all(np.isfinite(values))

    m = evaluate(estimates(t, values), truth)
    print(f'live walk: {produced.sum()} of {ticks.size} ticks, ATE {m["ate_rmse_m"]:.4f} m, '
          f'drift {m["final_horizontal_drift_percent"]:.2f} %, tilt {m["tilt_rmse_deg"]:.3f} deg, '
          f'velocity {m["linear_velocity_rmse_mps"]:.4f} m/s, NEES pose '
          f'{m["nees"]["pose"]["mean"]:.2f}, velocity {m["nees"]["velocity"]["mean"]:.2f}')
    assert 1.5 < m['distance_m'] < 2.5
    assert m['final_horizontal_drift_percent'] < 1.0
    assert m['ate_rmse_m'] < 0.01
    assert abs(m['final_vertical_error_m']) < 0.01
    assert m['tilt_rmse_deg'] < 0.3
    assert abs(m['final_yaw_error_deg']) < 0.5
    assert m['linear_velocity_rmse_mps'] < 0.02
    assert 0.1 < m['nees']['pose']['mean'] < 20.0
    assert 0.3 < m['nees']['velocity']['mean'] < 10.0


def test_recorded_odometry_header_and_frames(tmp_path, procs, talos):
    """A short standing bag: the Odometry carries the configured frames and stamps."""
    from ..replay.synth import write_standing_bag

    bag = write_standing_bag(tmp_path / 'stand', talos, duration=1.0)
    node = procs.node()
    node.wait_for('ready', 60)
    out = tmp_path / 'out'
    rec = procs.recorder(out, ['/estimator/odom'])
    rec.wait_for('recording /estimator/odom', 30)
    time.sleep(0.5)
    assert procs.play(bag, '--topics', *SENSOR_TOPICS).wait(60) == 0
    time.sleep(0.5)
    assert rec.stop() == 0 and node.stop() == 0
    msgs = [m.msg for m in bags.read_messages(out, ['/estimator/odom'])]
    assert msgs
    assert {m.header.frame_id for m in msgs} == {'odom'}
    assert {m.child_frame_id for m in msgs} == {'base_link'}
    stamps = [stamp_to_sec(m.header.stamp) for m in msgs]
    assert 100.0 <= min(stamps) and max(stamps) <= 101.0
    cov = np.array(msgs[-1].pose.covariance).reshape(6, 6)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
