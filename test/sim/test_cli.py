"""The simulator command line: a short run writes a bag; bad input gives one clear line."""

import numpy as np
import pytest

from humanoid_estimator.bags import bag_topics
from humanoid_estimator.core.errors import ConfigError
from humanoid_estimator.sim.cli import main
from humanoid_estimator.sim.run import check_joint_limits
from humanoid_estimator.sim.walking import half_sitting


def _one_line_error(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        status = main(argv)
        raise SystemExit(status)
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2
    assert len(err) == 1 and err[0].startswith('humanoid-estimator-sim: error: ')
    return err[0]


def test_short_stand_writes_a_bag(tmp_path, capsys):
    out = tmp_path / 'bag'
    assert main(['stand', '--duration', '0.5', '--rest-end', '0', '--out', str(out)]) == 0
    assert '/imu' in bag_topics(out)
    assert 'fell False' in capsys.readouterr().out


@pytest.mark.parametrize(('argv', 'words'), [
    (['jump', '--out', 'x'], "invalid choice: 'jump'"),
    (['walk', '--steps', 'many', '--out', 'x'], "--steps: invalid int value: 'many'"),
    (['walk', '--steps', '0', '--out', 'x'], 'steps=0 must be between 1 and 100'),
    (['walk', '--gyro-noise', '-1', '--out', 'x'], 'gyro_noise=-1.0 must be finite'),
    (['walk', '--mass-scale', '0', '--out', 'x'], '--mass-scale 0.0 must be between'),
    (['walk'], 'the following arguments are required: --out'),
])
def test_bad_options(capsys, argv, words):
    assert words in _one_line_error(capsys, argv)


def test_bad_config_and_existing_output(tmp_path, capsys):
    line = _one_line_error(capsys, ['stand', '--config', str(tmp_path / 'none.yaml'),
                                    '--out', str(tmp_path / 'b')])
    assert 'none.yaml' in line
    line = _one_line_error(capsys, ['stand', '--out', str(tmp_path)])
    assert 'exists already' in line


def test_check_compares_with_a_regenerated_bag(tmp_path, capsys):
    out = tmp_path / 'bag'
    argv = ['stand', '--duration', '0.5', '--rest-end', '0', '--out', str(out)]
    assert main([*argv, '--seed', '4']) == 0
    assert main([*argv, '--seed', '4', '--check']) == 0
    assert 'identical' in capsys.readouterr().out
    assert main([*argv, '--seed', '5', '--check']) == 1
    assert 'differs' in capsys.readouterr().out


def test_motion_beyond_joint_limits_is_refused(talos):
    q = np.tile(half_sitting(talos), (3, 1))
    check_joint_limits(talos, q, 1e-3)
    q[2, 7 + talos.joint_index['leg_left_4_joint']] = -0.1   # knee beyond its lower limit 0
    with pytest.raises(ConfigError, match='leg_left_4_joint at -0.100 rad at t = 0.002 s'):
        check_joint_limits(talos, q, 1e-3)
