"""The ins base pose covariance carries the encoder noise of the IMU-to-base kinematics.

Talos's IMU sits on the torso, behind the torso yaw and pitch joints; the filter navigates the
IMU and composes the base pose with IMU-from-base of the latest joint sample, whose encoder
noise (5e-5 rad per joint) moves the base estimate directly. With a precise gyro the IMU
orientation averages many joint samples, so nearly all of that noise reaches the base pitch:
before the output covariance took it (and its cross-covariance with the state, which the same
joint sample's update put there), the base pitch error of this stand was 2.0 times its
standard deviation (squared normalised error 4.0); with it, 1.0.
"""

import numpy as np
import pytest

from humanoid_estimator.core.config import load_config
from humanoid_estimator.replay.metrics import score
from humanoid_estimator.replay.run import run_bag
from humanoid_estimator.sim.cli import main as sim_main

from ..conftest import CONFIG_DIR

GYRO_NOISE = 2e-4    # a tenth of the default (a tactical-grade gyro)


@pytest.fixture(scope='module')
def stand(tmp_path_factory, talos):
    bag = tmp_path_factory.mktemp('stand') / 'stand'
    assert sim_main(['stand', '--duration', '4', '--seed', '7', '--gyro-noise',
                     str(GYRO_NOISE), '--out', str(bag)]) == 0
    config = load_config(CONFIG_DIR / 'talos.yaml', {'imu.gyro_noise': GYRO_NOISE})
    res = run_bag(bag, config, 'ins', robot=talos)
    return score(res.estimates, res.truth)


def test_base_pitch_error_matches_its_variance(stand):
    e = stand.pose_error[:, 4]                      # rotation about the odom y axis
    var = stand.pose_covariance[:, 4, 4]
    ratio = float(np.mean(e * e / var))
    assert 0.6 < ratio < 1.6, ratio
    # The torso joints' noise is most of the pitch variance here: a filter that left it out
    # would report a fraction of it.
    assert np.sqrt(np.median(var)) > 4e-5, np.sqrt(np.median(var))
