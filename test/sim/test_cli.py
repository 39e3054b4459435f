"""The simulator command line: a short run writes a bag; bad input gives one clear line."""

import pytest

from humanoid_estimator.bags import bag_topics
from humanoid_estimator.sim.cli import main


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
