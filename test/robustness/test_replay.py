"""Bad-input catalogue, replay rows: fixture bags with every kind of fault, both estimators.

The fixture bag (test/replay/synth.py: Talos standing, 500 Hz, seeded noise) carries every
message-level fault of the catalogue at once; the replay must count each where documented,
write no NaN or Inf, and still score within bounds against the ground truth.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from humanoid_estimator import bags
from humanoid_estimator.core.errors import BagError
from humanoid_estimator.replay import cdr
from humanoid_estimator.replay.run import run_bag

from ..replay.synth import (
    IMU_TOPIC,
    JOINT_TOPIC,
    T0,
    WRENCH_TOPICS,
    with_stamp,
    write_standing_bag,
)
from .conftest import ESTIMATORS

RATE = 500.0
TILT = {'ins': 0.3, 'dynamics': 1.0}     # [deg] (the dynamics EKF has no accelerometer bias)
DURATION = 2.5


class Catalogue:
    """Hook of write_standing_bag that injects the faults; counts what a replay must report."""

    def __init__(self, saturation_accel: float):
        self.sat = saturation_accel
        self.stuck = None
        self.expect = {'imu: NaN/Inf': 0, 'joints: NaN/Inf': 0, 'left: NaN/Inf': 0}

    def __call__(self, topic, k, msg):
        ns = int(round((T0 + k / RATE) * 1e9))
        if topic == IMU_TOPIC:
            if k % 100 == 11:
                msg.angular_velocity.x = math.nan
                self.expect['imu: NaN/Inf'] += 1
            elif k % 100 == 23:
                msg.linear_acceleration.z = math.inf
                self.expect['imu: NaN/Inf'] += 1
            elif k == 150:
                msg.linear_acceleration.x = self.sat        # clipped at the sensor's range
            elif k == 300:
                with_stamp(msg, T0 + k / RATE + 3600.0)      # one stamp an hour ahead
            elif k == 400:
                return [(msg, ns), (msg, ns)]                # duplicated
            elif k % 100 == 37:
                msg.orientation.x = math.nan                 # a field the package ignores
        elif topic == JOINT_TOPIC:
            if k % 100 == 31:
                msg.position[3] = math.nan
                self.expect['joints: NaN/Inf'] += 1
            elif k % 100 == 41:
                msg.velocity[0] = -math.inf
                self.expect['joints: NaN/Inf'] += 1
            elif k % 100 == 51:
                msg.effort[2] = math.nan
                self.expect['joints: NaN/Inf'] += 1
            elif k == 210:
                msg.velocity = msg.velocity[:-1]             # mismatched lengths
            elif k == 250:
                msg.name = [*msg.name, 'ghost_joint']        # an unknown joint: ignored
                msg.position = np.r_[msg.position, 0.0]
                msg.velocity = np.r_[msg.velocity, 0.0]
                msg.effort = np.r_[msg.effort, 0.0]
            elif k == 350:
                return [(msg, ns + 50_000_000)]              # out of order: 50 ms late
        elif topic == WRENCH_TOPICS['left']:
            if k % 100 == 61:
                msg.wrench.force.z = 1e6                     # absurd
            elif k % 100 == 71:
                msg.wrench.torque.y = math.nan
                self.expect['left: NaN/Inf'] += 1
        elif topic == WRENCH_TOPICS['right'] and 500 <= k < 900:   # stuck for 0.8 s
            if self.stuck is None:
                self.stuck = copy.deepcopy(msg.wrench)
            msg.wrench = copy.deepcopy(self.stuck)
        return msg


@pytest.fixture(scope='module')
def catalogue_bag(tmp_path_factory, talos, talos_config):
    hook = Catalogue(talos_config['imu.saturation_accel'])
    bag = write_standing_bag(tmp_path_factory.mktemp('rb') / 'catalogue', talos,
                             duration=DURATION, rate=RATE, hook=hook)
    return bag, hook


def finite_odometry(path, topic):
    n = 0
    for m in bags.read_messages(path, [topic], raw=[topic]):
        t, values = cdr.decode_odometry(m.msg)
        assert math.isfinite(t) and np.isfinite(values).all()
        n += 1
    return n


@pytest.mark.parametrize('name', ESTIMATORS)
def test_every_message_fault_is_counted_and_nothing_non_finite_is_written(
        name, catalogue_bag, tmp_path, talos, talos_config):
    bag, hook = catalogue_bag
    out = tmp_path / 'out'
    result = run_bag(bag, talos_config, name, robot=talos, out_bag=out)
    rep = result.report()
    p = rep['pipeline']
    rejected = p['rejected']
    for key, n in hook.expect.items():
        assert rejected[key] == n, (key, rejected)
    assert rejected['imu: Imu saturated'] == 1
    assert rejected['joints: arrays do not match the names'] == 1
    assert rejected['left: left foot force beyond 10000 N'] == DURATION * RATE // 100
    stuck = rejected['right: stuck constant']
    assert stuck == pytest.approx(400 - talos_config['time.stuck_timeout'] * RATE, abs=2)
    assert p['future'] == {'imu': 1}
    assert p['duplicate'] == {'imu': 1}
    assert p['late'] == {'joints': 1}
    assert p['resets'] == 0 and p['health']['divergences'] == 0
    assert any('right foot wrench stuck' in w for w in rep['warnings'])
    assert rep['non_finite_estimates'] == 0
    n = finite_odometry(out, talos_config['output.topic'])
    assert n == rep['estimates'] and n >= 0.97 * (DURATION - 0.2) * RATE
    m = result.metrics
    assert m is not None
    assert m['ate_rmse_m'] < 0.005
    assert m['tilt_rmse_deg'] < TILT[name]
    # The unknown joint name is ignored, not rejected.
    assert not [k for k in rejected if 'ghost' in k]


def test_empty_joint_state_is_one_line_error_naming_the_topic(tmp_path, talos, talos_config):
    def empty(topic, k, msg):
        if topic == JOINT_TOPIC and k == 40:
            msg.name, msg.position, msg.velocity, msg.effort = [], np.zeros(0), np.zeros(0), \
                np.zeros(0)
        return msg

    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.3, rate=RATE, hook=empty)
    with pytest.raises(BagError) as err:
        run_bag(bag, talos_config, 'ins', robot=talos, out_bag=tmp_path / 'out')
    text = str(err.value)
    assert '\n' not in text and JOINT_TOPIC in text and 'lacks configured joint' in text
    assert not (tmp_path / 'out').exists()       # no half-written output


def test_urdf_whose_joints_do_not_match_the_joint_states(tmp_path, talos, talos_config):
    renamed = [f'robot_{n}' for n in talos.joint_names]      # another robot's naming
    bag = write_standing_bag(tmp_path / 'b', talos, duration=0.3, rate=RATE,
                             joint_names=renamed)
    with pytest.raises(BagError) as err:
        run_bag(bag, talos_config, 'ins', robot=talos)
    text = str(err.value)
    assert '\n' not in text and talos.joint_names[0] in text and '(32 in all)' in text


@pytest.mark.parametrize('where', [0.1, 0.3, 0.5, 0.9])   # 0.1, 0.5: in JointState names
def test_corrupted_bag_is_one_line_error_or_counted_never_a_crash(tmp_path, talos,
                                                                 talos_config, where):
    bag = write_standing_bag(tmp_path / 'b', talos, duration=1.0, rate=RATE)
    mcap = next(bag.glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    rng = np.random.default_rng(int(where * 10))
    start = int(len(data) * where)
    data[start:start + 64] = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
    mcap.write_bytes(bytes(data))
    out = tmp_path / 'out'
    try:
        result = run_bag(bag, talos_config, 'ins', robot=talos, out_bag=out)
    except BagError as err:
        assert '\n' not in str(err) and str(bag) in str(err)
        assert not out.exists()
    else:
        assert finite_odometry(out, talos_config['output.topic']) == len(result.estimates)
