"""The dynamics EKF on synthetic standing data: stays put, levels itself, gates outliers."""

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core.dynamics import (
    DynamicsEstimator,
    DynamicsModel,
    standing_configuration,
)
from humanoid_estimator.core.estimator import make_estimator
from humanoid_estimator.core.measurements import ImuSample, JointSample, WrenchSample
from humanoid_estimator.core.robot import FEET

DT = 1e-3


class Standing:
    """Noisy sensor readings of Talos standing still on both feet (seeded)."""

    def __init__(self, robot, config, q=None, seed=0):
        self.robot = robot
        self.rng = np.random.default_rng(seed)
        dyn = DynamicsModel(robot)
        self.q = standing_configuration(robot) if q is None else q
        self.tau, self.wrenches = dyn.static_torques(self.q)
        pin.framesForwardKinematics(robot.model, dyn.data, self.q)
        self.f_imu = -dyn.data.oMf[robot.imu_frame_id].rotation.T @ dyn.gravity
        self.sd = {k: config[k] for k in ('imu.gyro_noise', 'imu.accel_noise',
                                          'joints.position_noise', 'joints.velocity_noise',
                                          'joints.torque_noise', 'feet.force_noise',
                                          'feet.torque_noise')}

    def feed(self, est, k, accel_offset=None):
        rng, sd, nj = self.rng, self.sd, self.robot.nj
        t = k * DT
        accel = self.f_imu + rng.normal(0, sd['imu.accel_noise'] / np.sqrt(DT), 3)
        if accel_offset is not None:
            accel = accel + accel_offset
        est.process_imu(ImuSample(t, rng.normal(0, sd['imu.gyro_noise'] / np.sqrt(DT), 3),
                                  accel))
        est.process_joints(JointSample(
            t, self.q[7:] + rng.normal(0, sd['joints.position_noise'], nj),
            rng.normal(0, sd['joints.velocity_noise'], nj),
            self.tau + rng.normal(0, sd['joints.torque_noise'], nj)))
        for foot in FEET:
            w = self.wrenches[foot] + rng.normal(0, 1, 6) * (
                [sd['feet.force_noise']] * 3 + [sd['feet.torque_noise']] * 3)
            est.process_wrench(WrenchSample(t, foot, w[:3], w[3:]))
        return est.estimate()


@pytest.fixture(scope='module')
def config(talos_config):
    return talos_config.replace(**{'init.position': [0.0, 0.0, -1.0]})


@pytest.fixture(scope='module')
def standing_run(talos, config):
    est = make_estimator('dynamics', talos, config)
    sim = Standing(talos, config)
    states = [sim.feed(est, k) for k in range(1500)]
    return est, sim, states


def test_factory_builds_it(standing_run):
    assert isinstance(standing_run[0], DynamicsEstimator)


def test_standing_still_stays_put(standing_run, talos, talos_config):
    est, sim, states = standing_run
    assert states[0] is None  # initialising at rest (init.duration)
    last = states[-1]
    np.testing.assert_allclose(last.position, sim.q[:3], atol=2e-3)
    err = pin.log3(pin.Quaternion(last.quaternion).toRotationMatrix().T
                   @ pin.Quaternion(sim.q[3:7]).toRotationMatrix())
    assert np.linalg.norm(err) < np.deg2rad(0.5)
    tail = np.array([s.linear_velocity for s in states[-500:]])
    assert np.sqrt(np.mean(tail ** 2)) < 0.01
    assert last.contacts == {'left': True, 'right': True}
    # Position and yaw are not observable: their sigma must not collapse below the prior.
    sd = np.sqrt(np.diag(last.pose_covariance))
    assert sd[0] >= 0.9 * talos_config['dynamics.init_position_sigma']
    assert sd[5] >= 0.9 * talos_config['dynamics.init_yaw_sigma']


def test_updates_are_consistent(standing_run):
    est, _, _ = standing_run
    for group in ('joint_position', 'joint_velocity', 'gyro', 'accel', 'foot_velocity',
                  'foot_pose'):
        assert est.stats.accepted[group] > 1000, group
        assert est.stats.rejected[group] == 0, group
    # Marginal NIS of the last IMU updates: chi-square with 3 dof, mean 3.
    assert est.stats.last['gyro'].nis < 30 and est.stats.last['accel'].nis < 30


def test_outlier_rejected_and_counted(talos, config):
    est = DynamicsEstimator(talos, config)
    sim = Standing(talos, config, seed=1)
    for k in range(400):
        sim.feed(est, k)
    before = est.estimate()
    sim.feed(est, 400, accel_offset=np.array([0.0, 60.0, 0.0]))
    after = sim.feed(est, 401)
    assert est.stats.rejected['accel'] == 1
    np.testing.assert_allclose(after.position, before.position, atol=2e-4)
    # Bad input is counted, not raised.
    est.process_wrench(WrenchSample(0.402, 'left', np.array([np.nan, 0, 0]), np.zeros(3)))
    est.process_wrench(WrenchSample(0.402, 'left', np.array([0, 0, 1e6]), np.zeros(3)))
    est.process_imu(ImuSample(0.402, np.array([np.inf, 0, 0]), np.zeros(3)))
    assert est.stats.rejected['wrench_input'] == 2 and est.stats.rejected['imu_input'] == 1
    assert np.all(np.isfinite(est.estimate().position))


def test_initial_tilt_and_yaw(talos, config):
    """Tilt from the accelerometer through the IMU's kinematics, yaw from init.yaw."""
    yaw = 0.7
    cfg = config.replace(**{'init.yaw': yaw})
    q = standing_configuration(talos)
    R = pin.rpy.rpyToMatrix(0.05, -0.08, 1.9)  # the true yaw is not observable at rest
    q[3:7] = pin.Quaternion(R).coeffs()
    est = DynamicsEstimator(talos, cfg)
    sim = Standing(talos, cfg, q=q, seed=2)
    state = None
    for k in range(260):
        state = sim.feed(est, k) or state
    R_est = pin.Quaternion(state.quaternion).toRotationMatrix()
    np.testing.assert_allclose(R_est[2], R[2], atol=5e-3)  # gravity direction in the base
    assert pin.rpy.matrixToRpy(R_est)[2] == pytest.approx(yaw, abs=5e-3)
    # z < 0 in init.position: the lower sole starts at z = 0.
    data = talos.model.createData()
    q_est = talos.configuration(pin.SE3(R_est, state.position), sim.q[7:])
    pin.framesForwardKinematics(talos.model, data, q_est)
    assert min(data.oMf[f.frame_id].translation[2] for f in talos.feet.values()) == (
        pytest.approx(0.0, abs=3e-3))


def test_reset_forgets(standing_run, talos, config):
    est = DynamicsEstimator(talos, config)
    sim = Standing(talos, config, seed=3)
    for k in range(300):
        sim.feed(est, k)
    assert est.estimate() is not None
    est.reset()
    assert est.estimate() is None


def test_relinearised_process_jacobian_agrees(talos, config):
    """Evaluating F at the corrected state changes the estimate only at rounding level."""
    states = []
    for relin in (False, True):
        est = DynamicsEstimator(talos, config.replace(**{'dynamics.relinearise_process': relin}))
        sim = Standing(talos, config, seed=4)
        for k in range(400):
            state = sim.feed(est, k)
        states.append(state)
    np.testing.assert_allclose(states[0].position, states[1].position, atol=1e-5)
    np.testing.assert_allclose(states[0].linear_velocity, states[1].linear_velocity, atol=1e-4)


def test_sensor_gap_is_bridged(talos, config):
    """0.2 s without samples: bridged at constant velocity, no fall, no NaN."""
    est = DynamicsEstimator(talos, config)
    sim = Standing(talos, config, seed=5)
    for k in range(400):
        before = sim.feed(est, k)
    for k in range(600, 800):
        after = sim.feed(est, k)
    assert any('bridged' in text for _, text in est.stats.events)
    # Bridged blind for 0.2 s, the position is uncertain by ~50 mm (dynamics.gap_accel_noise)
    # and the soles are re-anchored where it is: the estimate then wanders in world x, y, the
    # directions no measurement sees, by the corrections the linearisation leaks into them
    # (while its velocity stays under 0.2 mm/s): 5.7 mm here over the next 0.2 s with the
    # model noise at 0.005 and the base wrench bias, 1.5 mm with 0.02 and no bias (0.7 mm
    # with the vertical kinematic noise at 5e-5, 2e-5 since): 0.11-0.15 of its sigma.
    sigma = np.sqrt(np.diag(after.pose_covariance)[:3])
    assert np.all(sigma > 0.01)
    np.testing.assert_allclose(after.position, before.position, atol=7.5e-3)
    assert np.all(np.abs(after.position - before.position) < 0.2 * sigma)
    assert np.linalg.norm(after.linear_velocity) < 0.01
    # The first update after the gap may gate one group; the filter must recover at once.
    assert sum(est.stats.rejected.values()) <= 2


def test_dense_propagation_agrees_with_the_block_propagation(talos, config):
    """The dense transition (any joint types) and the free-flyer block structure agree."""
    runs = []
    for structured in (True, False):
        est = DynamicsEstimator(talos, config)
        est._structured = structured
        sim = Standing(talos, config, seed=6)
        for k in range(320):
            state = sim.feed(est, k)
        runs.append((state, est.P.copy()))
    (a, Pa), (b, Pb) = runs
    np.testing.assert_allclose(Pa, Pb, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(a.position, b.position, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(a.linear_velocity, b.linear_velocity, rtol=0.0, atol=1e-12)


def test_dynamics_inputs_follow_the_samples(talos, config):
    """The torques and foot forces kept for Pinocchio are those of the last valid samples."""
    est = DynamicsEstimator(talos, config)
    sim = Standing(talos, config, seed=7)
    for k in range(50):
        sim.feed(est, k)
    est.process_wrench(WrenchSample(0.05, 'left', np.array([np.nan, 0.0, 0.0]), np.zeros(3)))
    dyn = DynamicsModel(talos)
    tau, fext = dyn._inputs(est.tau, est.wrenches)
    np.testing.assert_array_equal(est._tau_in, tau)
    for mine, expect in zip(est._fext, fext, strict=True):
        np.testing.assert_allclose(mine.vector, expect.vector, rtol=1e-15, atol=1e-12)
    est.reset()
    assert not est._tau_in.any()
    assert not any(f.vector.any() for f in est._fext)
    # After a reset the samples still reach Pinocchio's inputs.
    w = np.array([3.0, -2.0, 400.0, 1.0, -0.5, 0.2])
    est.process_wrench(WrenchSample(0.0, 'right', w[:3], w[3:]))
    _, fext = dyn._inputs(np.zeros(talos.nj), {'right': w})
    for mine, expect in zip(est._fext, fext, strict=True):
        np.testing.assert_allclose(mine.vector, expect.vector, rtol=1e-15, atol=1e-12)
