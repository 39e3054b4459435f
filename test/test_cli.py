from humanoid_estimator.cli import main
from humanoid_estimator.config_cli import shipped_configs
from humanoid_estimator.core.config import load_config

from .conftest import CONFIG_DIR


def test_template_is_a_valid_config(tmp_path, capsys):
    assert main(['config', 'template', '--urdf', 'robot.urdf']) == 0
    path = tmp_path / 'robot.yaml'
    path.write_text(capsys.readouterr().out)
    assert load_config(path)['urdf'] == 'robot.urdf'


def test_check_prints_resolved_frames(capsys):
    assert main(['config', 'check', str(CONFIG_DIR / 'talos.yaml')]) == 0
    out = capsys.readouterr().out
    assert 'imu_link (on joint torso_2_joint)' in out and '90.27 kg' in out


def test_check_names_a_bad_frame_in_one_line(tmp_path, capsys):
    text = (CONFIG_DIR / 'talos.yaml').read_text().replace('frame: imu_link', 'frame: imu')
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    assert main(['config', 'check', str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "frame 'imu' is not in the URDF" in err[0]


def test_unknown_subcommand_fails(capsys):
    try:
        main(['frobnicate'])
    except SystemExit as exc:
        assert exc.code == 2
    assert 'invalid choice' in capsys.readouterr().err


def test_shipped_configs_are_current():
    # A schema default changed without `humanoid-estimator config regenerate` fails here.
    for name, text in shipped_configs().items():
        assert (CONFIG_DIR / name).read_text() == text, f'config/{name} is stale'
