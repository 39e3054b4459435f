"""A second robot from one YAML file: config/icub.yaml (iCub, example-robot-data's URDF).

The port changes only frames and sensor noise; both estimators then hold a synthetic
stand-still of that robot (test/replay/synth.py, with its own static torques and wrenches).
"""

import pytest

from humanoid_estimator.config_cli import ICUB_VALUES
from humanoid_estimator.core.config import load_config
from humanoid_estimator.core.robot import RobotModel
from humanoid_estimator.replay.run import run_bag

from .conftest import CONFIG_DIR
from .replay.synth import write_standing_bag


@pytest.fixture(scope='module')
def icub():
    config = load_config(CONFIG_DIR / 'icub.yaml')
    return config, RobotModel(config)


def test_icub_config_builds_its_model(icub):
    config, robot = icub
    for key, value in ICUB_VALUES.items():
        assert config[key] == value, key
    assert robot.nj == 29 and robot.mass == pytest.approx(28.4, abs=0.1)
    assert robot.model.frames[robot.imu_frame_id].name == 'imu_frame'
    assert {f.frame for f in robot.feet.values()} == {'l_sole', 'r_sole'}


@pytest.mark.parametrize('estimator', ['ins', 'dynamics'])
def test_both_estimators_hold_an_icub_standing_still(icub, estimator, tmp_path_factory):
    config, robot = icub
    bag = write_standing_bag(tmp_path_factory.mktemp('icub') / 'stand', robot, duration=3.0,
                             rate=1000.0, seed=3)
    m = run_bag(bag, config, estimator, robot=robot).metrics
    # Measured: ATE 0.01 / 0.02 mm, tilt 0.004 / 0.008 deg, velocity 1.9 / 1.2 mm/s
    # (dynamics: 0.072 deg and 1.5 mm/s on zero joint efforts, before its biases).
    assert m['ate_rmse_m'] < 1e-3, estimator
    assert m['tilt_rmse_deg'] < 0.3, estimator
    assert m['linear_velocity_rmse_mps'] < 0.01, estimator
    assert abs(m['final_vertical_error_m']) < 1e-3, estimator
