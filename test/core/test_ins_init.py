"""The ins filter starts linearised about level soles, not about the accelerometer's tilt.

At rest the accelerometer gives the tilt only up to its bias: on bags/sway the bias put the
initial pitch 17 mrad off. The flat-ground prior on the soles corrected it at once, but the
sole and base positions, derived from that tilt just before, kept second-order errors the
linearised update cannot remove: the base height was 45 um off 2 ms after the start, 78 um
after 5 ms, and stayed 40 um off (a third of the sway's height RMSE): 40 um at most over the
first second. Now the initial tilt and accelerometer bias are those that put the soles level
(``ins.level_soles``): 24 um at most (17 um with the height rows' own kinematic noise,
contact.kinematics_vertical_noise), the rest being the encoder noise of the first samples.
"""

import numpy as np
import pytest

from humanoid_estimator.replay.metrics import score
from humanoid_estimator.replay.run import run_bag

from ..conftest import BAG_DIR, head_of_bag


@pytest.fixture(scope='module')
def start(tmp_path_factory, talos_config, talos):
    if not (BAG_DIR / 'sway').is_dir():
        pytest.skip('bags/sway is not in the checkout')
    bag = tmp_path_factory.mktemp('sway') / 'head'
    head_of_bag(BAG_DIR / 'sway', bag, 1.2)
    return run_bag(bag, talos_config, 'ins', robot=talos)


def test_initial_height_error_stays_small(start):
    s = score(start.estimates, start.truth)
    t = start.estimates.t[s.index]
    first = t < t[0] + 1.0
    height = np.abs(s.pose_error[first, 2])
    assert height.max() < 3e-5, height.max()
    tilt = np.hypot(s.pose_error[first, 3], s.pose_error[first, 4])
    assert tilt.max() < 3e-4, tilt.max()


def test_the_start_says_how_the_tilt_was_set(start):
    inits = [text for _, text in start.estimator_stats.events if text.startswith('initialised')]
    assert len(inits) == 1 and inits[0].endswith('(tilt linearised about level soles)'), inits
