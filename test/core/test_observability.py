"""Observability analysis: a toy system with a known answer, and the TORO-like Talos model."""

import json

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core import observability as obs
from humanoid_estimator.core.config import load_config
from humanoid_estimator.core.dynamics import DynamicsModel
from humanoid_estimator.core.robot import RobotModel

from ..conftest import BAG_DIR, CONFIG_DIR, head_of_bag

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
    # toro_like.yaml sets dynamics.base_wrench_bias and dynamics.accel_bias: the default
    # analyses x and both biases, as the filter carries them.
    assert main(['observability', '--config', str(CONFIG_DIR / 'toro_like.yaml'),
                 '--anchors', 'known', '--json', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'x in R^62 + base wrench bias b in R^6 + accelerometer bias b_a in R^3;' in text
    assert 'all groups: rank 71 of 71 (full rank)' in text
    report = json.loads(out.read_text())
    assert report['bias'] is True and report['accel_bias'] is True
    rows = report['tables']['known']
    assert all(row['bias_unobservable'] == 0 for row in rows
               if 'joint_position' in row['groups'])
    assert all(row['accel_bias_unobservable'] == 0 for row in rows
               if {'joint_position', 'accel'} <= set(row['groups']))
    assert all(row['accel_bias_unobservable'] == 3 for row in rows
               if 'accel' not in row['groups'])
    assert main(['observability', '--config', str(CONFIG_DIR / 'toro_like.yaml'),
                 '--anchors', 'known', '--no-bias']) == 0
    text = capsys.readouterr().out
    assert 'x in R^62 + accelerometer bias b_a in R^3;' in text
    assert 'all groups: rank 65 of 65 (full rank)' in text
    assert main(['observability', '--config', str(CONFIG_DIR / 'toro_like.yaml'),
                 '--anchors', 'known', '--no-bias', '--no-accel-bias']) == 0
    text = capsys.readouterr().out
    assert 'x in R^62;' in text and 'all groups: rank 62 of 62 (full rank)' in text
    assert main(['observability', '--config', str(CONFIG_DIR / 'toro_like.yaml'),
                 '--state', 'from-bag']) == 2


def test_cli_from_bag_carries_both_biases(tmp_path, capsys):
    """The filter's snapshot: wrench bias (6) and accelerometer bias (3) kept apart."""
    from humanoid_estimator.cli import main
    bag, out = tmp_path / 'head', tmp_path / 'obs.json'
    head_of_bag(BAG_DIR / 'walk', bag, 0.6)
    assert main(['observability', '--config', str(CONFIG_DIR / 'toro_like.yaml'),
                 '--state', 'from-bag', str(bag), '--at', '0.3', '--method', 'lti',
                 '--anchors', 'known', '--json', str(out)]) == 0
    report = json.loads(out.read_text())
    assert len(report['bias_value']) == 6 and len(report['accel_bias_value']) == 3
    assert np.any(report['accel_bias_value']) and np.any(report['bias_value'])
    assert report['tables']['known'][-1]['rank'] == 71
    assert 'accelerometer bias of the filter there' in capsys.readouterr().out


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


# --- the accelerometer bias (dynamics.accel_bias): 3 states after the wrench bias ---

ACCEL_BIAS = ('accelerometer bias x (IMU frame)', 'accelerometer bias y (IMU frame)',
              'accelerometer bias z (IMU frame)')
TILT = ('tilt about world x (roll)', 'tilt about world y (pitch)')


def analyse_accel(toro, groups, anchors='estimated', method='lti', bias=True):
    config, robot, dyn, (q, v, tau, w, stance) = toro
    if method == 'lti':
        system = obs.linear_system(dyn, q, v, tau, w, stance, config, anchors=anchors,
                                   bias=bias, accel_bias=True)
    else:
        system = obs.trajectory_system(dyn, q, v, tau, w, stance, config, steps=60,
                                       anchors=anchors, bias=bias, accel_bias=True)
    coords = obs.coordinate_names(robot, system.anchors, system.n_b, system.n_ab)
    return system, obs.analyse(system, groups, coords)


def test_accel_bias_layout(toro):
    """x, wrench bias, accelerometer bias, anchors: the filter's nw, nb, na; I_3 in acc only."""
    from humanoid_estimator.core.dynamics import DynamicsEstimator
    config, robot, dyn, state = toro
    nx = 2 * robot.nv
    est = DynamicsEstimator(robot, config)     # toro_like.yaml: both biases on
    system = obs.linear_system(dyn, *state, config, bias=True, accel_bias=True)
    assert (system.n_b, system.n_b + system.n_ab) == (est.nw, est.nb) == (6, 9)
    assert system.n_x + system.n_b + system.n_ab == est.na and system.n == est.na + 12
    coords = obs.coordinate_names(robot, system.anchors, system.n_b, system.n_ab)
    assert len(coords) == system.n
    assert coords[nx + 5:nx + 10] == ['bias tz', 'accel bias x', 'accel bias y', 'accel bias z',
                                      'left anchor x']
    ab = slice(nx + 6, nx + 9)
    sd = np.sqrt(config['imu.accel_noise'] ** 2 / system.dt
                 + config['dynamics.accel_model_noise'] ** 2)
    np.testing.assert_allclose(system.C['accel'][:, ab] * sd, np.eye(3), rtol=1e-12)
    for group in ('joint_position', 'joint_velocity', 'gyro', 'foot_velocity', 'foot_pose'):
        np.testing.assert_array_equal(system.C[group][:, ab], 0.0)
    # A random walk that does not move the robot.
    np.testing.assert_array_equal(system.F[:, ab], np.eye(system.n)[:, ab])
    np.testing.assert_array_equal(system.F[ab], np.eye(system.n)[ab])
    for i, name in enumerate(ACCEL_BIAS):
        np.testing.assert_array_equal(system.directions[name], np.eye(system.n)[nx + 6 + i])
    # Everything else is the system without it, the anchors shifted by 3.
    off = obs.linear_system(dyn, *state, config, bias=True)
    keep = np.r_[0:nx + 6, nx + 9:system.n]
    np.testing.assert_array_equal(system.F[np.ix_(keep, keep)], off.F)
    for group, rows in off.C.items():
        np.testing.assert_array_equal(system.C[group][:, keep], rows)
    np.testing.assert_array_equal(system.directions['world x'][ab], 0.0)
    np.testing.assert_allclose(system.directions['world x'][keep], off.directions['world x'])
    # Without the wrench bias it follows x directly.
    alone = obs.linear_system(dyn, *state, config, accel_bias=True)
    assert (alone.n_b, alone.n_ab, alone.n) == (0, 3, nx + 3 + 12)
    np.testing.assert_allclose(alone.C['accel'][:, nx:nx + 3] * sd, np.eye(3), rtol=1e-12)


def test_accel_bias_all_groups(toro):
    """The filter's full state: still only world x, y, z and yaw; both biases observable."""
    for method in ('lti', 'ltv'):
        system, res = analyse_accel(toro, ALL, method=method)
        assert system.n == 62 + 6 + 3 + 12 and res.rank == system.n - 4
        assert res.unobservable == ['world x', 'world y', 'world z', 'yaw about gravity']
        assert res.other == 0 and res.bias_unobservable == res.accel_bias_unobservable == 0
        assert res.gap[0] > 1e6 * res.gap[1]
    system, res = analyse_accel(toro, ALL, 'known')
    assert system.n == 71 and res.rank == 71 and res.gap[0] > 1e6 * res.gap[1]


def test_accel_bias_needs_the_accelerometer(toro):
    """No other group reads b_a: without the accelerometer it is unobservable, alone."""
    groups = tuple(g for g in ALL if g != 'accel')
    system, res = analyse_accel(toro, groups)
    _, without = analyse_bias(toro, groups, 'estimated')
    assert res.rank == without.rank and res.accel_bias_unobservable == 3
    assert [n for n in res.unobservable if n in ACCEL_BIAS] == list(ACCEL_BIAS)
    assert all(text.endswith('alone)') for text in res.accel_bias_directions)


def test_accel_bias_is_not_tilt(toro):
    """Free floating, tilt is unobservable and the accelerometer bias is not.

    The accelerometer is predicted from the measured wrenches: the specific force of a body
    is its non-gravitational force per mass, whatever gravity's direction, so the
    accelerometer rows do not read a tilt at all, and b_a is the residual's mean. The
    classical tilt/bias ambiguity (f = -R^T g + b_a at rest) needs the accelerometer to read
    gravity; here a tilt is read by the dynamics (the robot would accelerate by g per rad),
    i.e. by the stance constraints, which then fix it.
    """
    system, res = analyse_accel(toro, IMU_ENCODERS, 'known')
    assert res.rank == 71 - 9 and res.accel_bias_unobservable == 0
    assert all(name in res.unobservable for name in TILT)
    assert res.gap[0] > 1e6 * res.gap[1]
    C = system.C['accel']
    for tilt in TILT:
        assert (np.linalg.norm(C @ system.directions[tilt])
                < 1e-12 * np.linalg.norm(C @ system.directions[ACCEL_BIAS[0]]))
    _, res = analyse_accel(toro, IMU_ENCODERS + ('foot_velocity',), 'known')
    assert res.unobservable == ['world x', 'world y', 'world z', 'yaw about gravity']
    assert res.accel_bias_unobservable == 0


def test_accel_bias_against_the_force_bias(toro):
    """The accelerometer reads f + J M^-1 b + b_a: b_a is separable from the force bias
    only through a group that sees the force bias's motion (joint positions: the limbs lag;
    the stance constraints: the robot would leave its feet)."""
    groups = ('joint_velocity', 'accel')
    system, res = analyse_accel(toro, groups)
    assert res.accel_bias_unobservable == 1 and res.gap[0] > 1e6 * res.gap[1]
    N, _ = obs.unobservable_subspace(system, groups)
    nx = system.n_x
    U, s, Wt = np.linalg.svd(N[nx + 6:nx + 9], full_matrices=False)
    partner = N @ Wt[0] / s[0]          # the state direction whose b_a part is U[:, 0]
    # What compensates 1 m/s^2 of b_a is a force bias of the order of the robot's weight
    # per g (a torque bias of a fraction of a N m), with a posture the encoders do not fix.
    mass = pin.computeTotalMass(toro[1].model)
    assert 0.5 * mass < np.linalg.norm(partner[nx:nx + 3]) < 5.0 * mass
    assert np.linalg.norm(partner[nx + 3:nx + 6]) < 0.01 * np.linalg.norm(partner[nx:nx + 3])
    # Without the wrench bias in the state, or with a group that sees it, b_a is observable.
    _, res = analyse_accel(toro, groups, bias=False)
    assert res.accel_bias_unobservable == 0
    for extra in ('joint_position', 'foot_velocity', 'foot_pose'):
        _, res = analyse_accel(toro, groups + (extra,))
        assert res.accel_bias_unobservable == 0 and res.gap[0] > 1e6 * res.gap[1], extra
