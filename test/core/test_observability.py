"""Observability analysis: a toy system with a known answer, and the TORO-like Talos model."""

import json

import numpy as np
import pinocchio as pin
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
    # toro_like.yaml sets dynamics.base_wrench_bias: the default analyses x and the bias.
    assert main(['observability', '--config', str(CONFIG_DIR / 'toro_like.yaml'),
                 '--anchors', 'known', '--json', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'x in R^62 + base wrench bias' in text
    assert 'all groups: rank 68 of 68 (full rank)' in text
    report = json.loads(out.read_text())
    assert report['bias'] is True
    assert all(row['bias_unobservable'] == 0 for row in report['tables']['known']
               if 'joint_position' in row['groups'])
    assert main(['observability', '--config', str(CONFIG_DIR / 'toro_like.yaml'),
                 '--anchors', 'known', '--no-bias']) == 0
    text = capsys.readouterr().out
    assert 'x in R^62;' in text and 'all groups: rank 62 of 62 (full rank)' in text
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


# --- the base wrench bias (dynamics.base_wrench_bias): 6 states after x, before the anchors ---

BIAS = ('base force bias x (root frame)', 'base force bias y (root frame)',
        'base force bias z (root frame)', 'base torque bias x (root frame)',
        'base torque bias y (root frame)', 'base torque bias z (root frame)')
NO_JOINT_POSITIONS = ('joint_velocity', 'gyro', 'accel', 'foot_velocity', 'foot_pose')


def analyse_bias(toro, groups, anchors, method='lti', v=None):
    config, robot, dyn, (q, v0, tau, w, stance) = toro
    v = v0 if v is None else v
    if method == 'lti':
        system = obs.linear_system(dyn, q, v, tau, w, stance, config, anchors=anchors,
                                   bias=True)
    else:
        system = obs.trajectory_system(dyn, q, v, tau, w, stance, config, steps=60,
                                       anchors=anchors, bias=True)
    coords = obs.coordinate_names(robot, system.anchors, system.n_b)
    return system, obs.analyse(system, groups, coords)


def test_bias_layout(toro):
    """Bias after x, anchors after the bias; names and directions for each coordinate."""
    config, robot, dyn, state = toro
    system = obs.linear_system(dyn, *state, config, bias=True)
    nx = 2 * robot.nv
    assert (system.n_x, system.n_b, system.n) == (nx, 6, nx + 6 + 12)
    coords = obs.coordinate_names(robot, system.anchors, system.n_b)
    assert len(coords) == system.n and coords[nx] == 'bias fx' and coords[nx + 5] == 'bias tz'
    assert coords[nx + 6] == 'left anchor x'
    for i, name in enumerate(BIAS):
        np.testing.assert_array_equal(system.directions[name], np.eye(system.n)[nx + i])
    # The anchor columns of the foot-pose rows moved with the bias.
    off = obs.linear_system(dyn, *state, config)
    np.testing.assert_array_equal(system.C['foot_pose'][:, nx + 6:], off.C['foot_pose'][:, nx:])
    np.testing.assert_array_equal(system.C['foot_pose'][:, nx:nx + 6], 0.0)
    # A rigid motion of the robot leaves the bias (a root-frame wrench) alone.
    np.testing.assert_array_equal(system.directions['world x'][nx:nx + 6], 0.0)
    np.testing.assert_allclose(system.directions['world x'][nx + 6:],
                               off.directions['world x'][nx:])


def test_bias_columns_against_differences(toro):
    """F's bias columns are d x+ / d b of one step, the accelerometer's d f / d b; others 0."""
    config, robot, dyn, (q, v, tau, w, stance) = toro
    v = np.random.default_rng(3).normal(0.0, 0.2, robot.nv)
    b0 = np.array([5.0, -3.0, 8.0, 0.5, -0.4, 0.2])
    dt = 1e-3
    system = obs.linear_system(dyn, q, v, tau, w, stance, config, dt, bias=True,
                               base_wrench=b0)
    nx, nv = system.n_x, robot.nv
    q_ref, v_ref = dyn.step(q, v, dyn.acceleration(q, v, tau, w, b0), dt)
    f_ref = dyn.accel(dyn.linearise(q, v, tau, w, b0))[0]
    sd = np.sqrt(config['imu.accel_noise'] ** 2 / dt
                 + config['dynamics.accel_model_noise'] ** 2)
    dx, df = [], []
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1.0    # [N, N m]: a is affine in b; x+ nearly so over one step
        cols = []
        for s in (1.0, -1.0):
            q1, v1 = dyn.step(q, v, dyn.acceleration(q, v, tau, w, b0 + s * e), dt)
            cols.append(np.concatenate([pin.difference(robot.model, q_ref, q1), v1 - v_ref]))
        dx.append((cols[0] - cols[1]) / 2.0)
        fp = dyn.accel(dyn.linearise(q, v, tau, w, b0 + e))[0]
        fm = dyn.accel(dyn.linearise(q, v, tau, w, b0 - e))[0]
        df.append((fp - fm) / 2.0)
    dx, df = np.column_stack(dx), np.column_stack(df)
    np.testing.assert_allclose(system.F[:nx, nx:nx + 6], dx, rtol=1e-6,
                               atol=1e-9 * np.abs(dx).max())
    np.testing.assert_allclose(system.C['accel'][:, nx:nx + 6] * sd, df, rtol=1e-6,
                               atol=1e-9 * np.abs(df).max())
    assert np.abs(df).max() > 1e-3 and np.abs(dx[nv:]).max() > 1e-6   # not vacuous
    np.testing.assert_array_equal(system.F[nx:nx + 6], np.eye(system.n)[nx:nx + 6])
    for group in ('joint_position', 'joint_velocity', 'gyro', 'foot_velocity', 'foot_pose'):
        np.testing.assert_array_equal(system.C[group][:, nx:nx + 6], 0.0)
    # The linearisation point carries the bias: the prediction differs from b = 0.
    assert not np.allclose(f_ref, dyn.accel(dyn.linearise(q, v, tau, w))[0], atol=1e-4)


def test_bias_estimated_anchors_leave_position_and_yaw(toro):
    """The filter's state, bias included: still only world x, y, z and yaw unobservable."""
    for method in ('lti', 'ltv'):
        system, res = analyse_bias(toro, ALL, 'estimated', method)
        assert system.n == 62 + 6 + 12 and res.rank == system.n - 4
        assert res.unobservable == ['world x', 'world y', 'world z', 'yaw about gravity']
        assert res.other == 0 and res.bias_unobservable == 0
        assert res.gap[0] > 1e6 * res.gap[1]


def test_bias_known_anchors_reach_full_rank(toro):
    system, res = analyse_bias(toro, ALL, 'known')
    assert system.n == 68 and res.rank == 68 and res.gap[0] > 1e6 * res.gap[1]


def test_bias_free_floating(toro):
    """IMU and encoders without contacts: tilt stays unobservable, the bias does not.

    A root wrench is not a uniform field: it accelerates the root and the limbs lag, which
    the encoders see; a tilt changes gravity for every body alike (equivalence principle).
    """
    _, res = analyse_bias(toro, IMU_ENCODERS, 'known')
    _, off = analyse(toro, IMU_ENCODERS, 'known')
    assert res.rank == 68 - 9 and res.unobservable == off.unobservable
    assert res.bias_unobservable == 0 and res.gap[0] > 1e6 * res.gap[1]
    _, res = analyse_bias(toro, ('joint_position',), 'known')
    assert res.bias_unobservable == 0 and res.gap[0] > 1e6 * res.gap[1]


def test_bias_at_rest_without_joint_positions(toro):
    """At rest, a CoM shift from a joint error and a horizontal torque bias look alike.

    Without joint-position encoders the posture is seen only through the torques that hold
    it still; the moment of gravity of a horizontal CoM shift is what a torque bias about
    the horizontal axes exerts. The force bias and the vertical torque have no such double
    (gravity's resultant is fixed and has no moment about the vertical). Moving breaks it.
    """
    system, res = analyse_bias(toro, NO_JOINT_POSITIONS, 'estimated')
    assert res.rank == system.n - 9 and res.bias_unobservable == 2
    assert res.gap[0] > 1e6 * res.gap[1]
    N, _ = obs.unobservable_subspace(system, NO_JOINT_POSITIONS)
    nx = system.n_x
    U = np.linalg.svd(N[nx:nx + 6], full_matrices=False)[0][:, :2]
    # The unobservable bias plane is the torque about the root's x and y axes.
    np.testing.assert_allclose(np.linalg.svd(U[[3, 4]], compute_uv=False), 1.0, atol=1e-2)
    # With joint positions, or once the robot moves, every bias direction is observable.
    _, res = analyse_bias(toro, NO_JOINT_POSITIONS + ('joint_position',), 'estimated')
    assert res.bias_unobservable == 0
    v = np.zeros(31)
    v[0], v[5] = 0.3, 0.2
    system, res = analyse_bias(toro, NO_JOINT_POSITIONS, 'estimated', 'ltv', v)
    assert res.rank == system.n - 4 and res.bias_unobservable == 0
    assert res.gap[0] > 1e6 * res.gap[1]
