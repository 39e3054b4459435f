"""The committed sample bags hold what the data contract promises (regeneration: --check)."""

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.bags import TRUE_CONTACT_TOPIC, bag_topics, read_messages

from ..conftest import BAG_DIR

SAMPLES = ('walk', 'sway')
MAX_BYTES = 6 * 2 ** 20


@pytest.mark.parametrize('name', SAMPLES)
def test_sample_size_and_topics(name):
    path = BAG_DIR / name
    size = sum(p.stat().st_size for p in path.iterdir())
    assert size <= MAX_BYTES
    topics = bag_topics(path)
    for topic in ('/joint_states', '/imu', '/left_foot/wrench', '/right_foot/wrench',
                  '/ground_truth/odom', TRUE_CONTACT_TOPIC.format(foot='left')):
        assert topic in topics


def _odom(name):
    stamps, pos, yaw = [], [], []
    for m in read_messages(BAG_DIR / name, ['/ground_truth/odom']):
        p, o = m.msg.pose.pose.position, m.msg.pose.pose.orientation
        stamps.append(m.log_time)
        pos.append([p.x, p.y, p.z])
        rot = pin.Quaternion(o.w, o.x, o.y, o.z).normalized().toRotationMatrix()
        yaw.append(np.arctan2(rot[1, 0], rot[0, 0]))
    return np.array(stamps), np.array(pos), np.array(yaw)


def test_walk_sample_walks_a_metre_at_1khz():
    stamps, pos, yaw = _odom('walk')
    assert np.all(np.diff(stamps) == 1_000_000)
    assert stamps[0] == 100 * 10 ** 9
    assert pos[-1, 0] - pos[0, 0] >= 1.0
    assert np.max(np.abs(pos[:, 2] - pos[0, 2])) < 0.02   # no fall
    assert np.max(np.abs(yaw)) < 0.02
    # At rest for the first second.
    assert np.max(np.abs(pos[:1000] - pos[0])) < 5e-4


def test_sway_sample_stays_in_place():
    _, pos, _ = _odom('sway')
    assert np.max(np.linalg.norm(pos[:, :2] - pos[0, :2], axis=1)) < 0.1
    assert np.ptp(pos[:, 2]) > 0.03   # the squats move the base down and up
