import subprocess
import sys

import numpy as np
import pytest

from humanoid_estimator.core.config import SCHEMA, Config, load_config, render_yaml
from humanoid_estimator.core.errors import ConfigError, ModelError
from humanoid_estimator.core.robot import RobotModel

from ..conftest import CONFIG_DIR, ROOT


def test_talos_model(talos):
    assert talos.nq == 39 and talos.nv == 38 and talos.nj == 32
    assert talos.mass == pytest.approx(90.27, abs=0.01)
    assert talos.model.gravity.linear[2] == pytest.approx(-9.81)
    assert talos.model.frames[talos.imu_frame_id].name == 'imu_link'


def test_every_config_key_is_documented():
    for path in CONFIG_DIR.glob('*.yaml'):
        text = path.read_text().splitlines()
        cfg = load_config(path)
        assert set(cfg) == {p.name for p in SCHEMA}
        for i, line in enumerate(text):
            stripped = line.strip()
            if stripped.endswith(':') or not stripped or stripped.startswith('#'):
                continue
            if stripped.split(':')[0] in ('humanoid_estimator', 'ros__parameters'):
                continue
            assert text[i - 1].strip().startswith('#'), f'{path.name}:{i + 1} has no comment'


def test_rendered_template_round_trips(tmp_path):
    path = tmp_path / 'robot.yaml'
    path.write_text(render_yaml({'imu.frame': 'x_imu', 'init.position': [1.0, 2.0, 0.5]}))
    cfg = load_config(path)
    assert cfg['imu.frame'] == 'x_imu' and cfg['init.position'] == [1.0, 2.0, 0.5]


@pytest.mark.parametrize(('key', 'value', 'words'), [
    ('imu.gyro_noise', 'loud', 'expected float'),
    ('imu.gyro_noise', -1.0, 'below the minimum'),
    ('estimator', 'ukf', 'not one of'),
    ('init.position', [0.0, 1.0], 'expected 3 elements'),
    ('imu.frme', 'x', 'unknown config key'),
])
def test_bad_values_name_the_key(key, value, words):
    with pytest.raises(ConfigError, match=words) as err:
        Config({key: value})
    assert key in str(err.value)


def test_bad_file(tmp_path):
    with pytest.raises(ConfigError, match='cannot read'):
        load_config(tmp_path / 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('other_node:\n  ros__parameters: {}\n')
    with pytest.raises(ConfigError, match='ros__parameters'):
        load_config(bad)
    twice = tmp_path / 'twice.yaml'
    twice.write_text('humanoid_estimator:\n  ros__parameters:\n    imu: {topic: /a}\n'
                     '    imu: {frame: b}\n')
    with pytest.raises(ConfigError, match="'imu' appears twice"):
        load_config(twice)


@pytest.mark.parametrize(('key', 'value', 'words'), [
    ('urdf', '/nonexistent/robot.urdf', 'URDF file not found'),
    ('urdf', 'package://no_such_pkg/robot.urdf', "package 'no_such_pkg'"),
    ('imu.frame', 'imu_lnk', "frame 'imu_lnk'"),
    ('feet.left.frame', 'left_foot', "frame 'left_foot'"),
    ('locked_joints', ['head_9_joint'], "'head_9_joint'"),
])
def test_model_errors_name_the_problem(talos_config, key, value, words):
    with pytest.raises(ModelError, match=words):
        RobotModel(talos_config.replace(**{key: value}))


def test_wrench_transform_moves_torque_to_sole(talos):
    X = talos.wrench_to_foot('leg_left_6_link', 'left')
    w = X @ np.array([10.0, 0.0, 100.0, 0.0, 0.0, 0.0])
    # Ankle 0.107 m above the sole: a forward force at the ankle is a pitch torque at the sole.
    np.testing.assert_allclose(w, [10.0, 0.0, 100.0, 0.0, 1.07, 0.0], atol=1e-12)
    with pytest.raises(ModelError):
        talos.wrench_to_foot('right_sole_link', 'left')


def test_core_never_imports_rclpy():
    code = ('import sys, pkgutil, importlib, humanoid_estimator.core as c\n'
            'for m in pkgutil.walk_packages(c.__path__, c.__name__ + "."):\n'
            '    importlib.import_module(m.name)\n'
            'import humanoid_estimator.bags\n'
            'assert "rclpy" not in sys.modules, "core imported rclpy"\n')
    subprocess.run([sys.executable, '-c', code], check=True, cwd=ROOT)
