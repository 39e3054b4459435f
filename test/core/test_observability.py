"""Observability analysis: a toy system with a known answer, and the TORO-like Talos model."""

import numpy as np
import pytest

from humanoid_estimator.core import observability as obs
from humanoid_estimator.core.config import load_config
from humanoid_estimator.core.dynamics import DynamicsModel
from humanoid_estimator.core.robot import RobotModel

from ..conftest import CONFIG_DIR

ALL = ('joint_position', 'joint_velocity', 'gyro', 'accel', 'foot_velocity', 'foot_pose')
IMU_ENCODERS = ('joint_position', 'joint_velocity', 'gyro', 'accel')


def test_double_integrator():
    """Position measured: observable; velocity measured: position unobservable."""
    dt = 1e-3
    F = np.array([[1.0, dt], [0.0, 1.0]])
    pos = obs.LinearSystem(F, {'p': np.array([[1.0, 0.0]]), 'v': np.array([[0.0, 1.0]])},
                           dt, 2, ())
    N, gap = obs.unobservable_subspace(pos, ('p',))
    assert N.shape[1] == 0 and gap[0] > 1e-3
    N, _ = obs.unobservable_subspace(pos, ('v',))
    assert N.shape[1] == 1
    np.testing.assert_allclose(np.abs(N[:, 0]), [1.0, 0.0], atol=1e-12)


@pytest.fixture(scope='module')
def toro():
    config = load_config(CONFIG_DIR / 'toro_like.yaml')
    robot = RobotModel(config)
    dyn = DynamicsModel(robot)
    return config, robot, dyn, obs.standing_state(robot, dyn)


def test_toro_like_dimensions(toro):
    _, robot, _, _ = toro
    assert robot.nj == 25 and robot.nv == 31 and 2 * robot.nv == 62


def analyse(toro, groups, anchors):
    config, robot, dyn, state = toro
    system = obs.linear_system(dyn, *state, config, anchors=anchors)
    return system, obs.analyse(system, groups, obs.coordinate_names(robot, system.anchors))


def test_known_anchors_reach_full_rank(toro):
    system, res = analyse(toro, ALL, 'known')
    assert system.n == 62 and res.rank == 62 and res.unobservable == []
    assert res.gap[0] > 1e3 * max(res.gap[1], 1e-16)


def test_estimated_anchors_leave_position_and_yaw(toro):
    system, res = analyse(toro, ALL, 'estimated')
    assert system.n == 62 + 12 and res.rank == system.n - 4
    assert res.unobservable == ['world x', 'world y', 'world z', 'yaw about gravity']
    assert res.other == 0


def test_without_contacts_gravity_is_unobservable(toro):
    """A floating robot falls with gravity whatever its tilt: IMU + encoders see no tilt."""
    _, res = analyse(toro, IMU_ENCODERS, 'known')
    for name in ('world x', 'world y', 'world z', 'yaw about gravity',
                 'tilt about world x (roll)', 'tilt about world y (pitch)',
                 'base velocity world x', 'base velocity world y', 'base velocity world z'):
        assert name in res.unobservable
    assert res.rank == 62 - 9 and res.other == 0


def test_foot_velocity_makes_tilt_observable(toro):
    _, res = analyse(toro, IMU_ENCODERS + ('foot_velocity',), 'known')
    assert res.unobservable == ['world x', 'world y', 'world z', 'yaw about gravity']


def test_cli_prints_the_table(toro, capsys, tmp_path):
    from humanoid_estimator.cli import main
    out = tmp_path / 'obs.json'
    assert main(['observability', '--config', str(CONFIG_DIR / 'toro_like.yaml'),
                 '--anchors', 'known', '--json', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'x in R^62' in text and 'all groups: rank 62 of 62 (full rank)' in text
    assert out.stat().st_size > 0
    assert main(['observability', '--config', str(CONFIG_DIR / 'toro_like.yaml'),
                 '--state', 'from-bag']) == 2


def test_time_varying_test_at_a_moving_state(toro):
    """Walking-like motion: the symmetries hold along the trajectory, not in one frozen F."""
    config, robot, dyn, (q, v, tau, w, stance) = toro
    v = v.copy()
    v[0], v[5] = 0.3, 0.2  # forward and turning
    system = obs.trajectory_system(dyn, q, v, tau, w, stance, config, steps=60,
                                   anchors='estimated')
    res = obs.analyse(system, ALL, obs.coordinate_names(robot, system.anchors))
    assert res.unobservable == ['world x', 'world y', 'world z', 'yaw about gravity']
    assert res.rank == system.n - 4 and res.gap[0] > 1e6 * res.gap[1]
    known = obs.trajectory_system(dyn, q, v, tau, w, stance, config, steps=60,
                                  anchors='known')
    assert obs.analyse(known, ALL, obs.coordinate_names(robot, ())).rank == 62
