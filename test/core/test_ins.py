"""Tests of the inertial-kinematic EKF on synthetic Talos data built with Pinocchio.

The synthetic robot stands on both feet (base fixed in the world) while its torso joints may
move, so the IMU on torso_2_link moves relative to the base: the IMU reads the exact angular
velocity and specific force of its frame (from Pinocchio's frame velocity and classical
acceleration), plus seeded white noise and constant biases of the configured magnitudes.
"""

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core.estimator import make_estimator
from humanoid_estimator.core.ins import FOOT_SLOT, ITH, NCORE, InsEstimator
from humanoid_estimator.core.measurements import ImuSample, JointSample, WrenchSample

RATE = 1000.0
GYRO_BIAS = np.array([2.0e-3, -3.0e-3, 1.5e-3])
ACCEL_BIAS = np.array([0.02, -0.03, 0.05])


@dataclass
class Tick:
    imu: ImuSample
    joints: JointSample
    wrenches: tuple[WrenchSample, WrenchSample]
    oMb: pin.SE3  # noqa: N815 (true base pose, Pinocchio naming)
    v_base: np.ndarray    # true base linear velocity, base frame (zero: the base is fixed)


def standing_joints(robot):
    qj = np.zeros(robot.nj)
    for side in ('left', 'right'):
        qj[robot.joint_index[f'leg_{side}_3_joint']] = -0.4
        qj[robot.joint_index[f'leg_{side}_4_joint']] = 0.8
        qj[robot.joint_index[f'leg_{side}_5_joint']] = -0.4
    return qj


def _ramp(t, t0, t1):
    """Return a smoothstep from 0 (t <= t0) to 1 (t >= t1) and its two time derivatives."""
    if t <= t0 or t >= t1:
        return (0.0 if t <= t0 else 1.0), 0.0, 0.0
    d = t1 - t0
    x = (t - t0) / d
    return 3 * x * x - 2 * x ** 3, (6 * x - 6 * x * x) / d, (6 - 12 * x) / (d * d)


def scenario(robot, config, duration, *, torso=0.0, rpy=(0.0, 0.0, 0.0), seed=0,
             biases=True, lift=None):
    """Return the ticks of a standing robot whose torso joints swing with amplitude ``torso``.

    Args:
        rpy: Base orientation (the ground is a slope when roll/pitch are not zero).
        lift: (t0, t1): the right foot carries no load in this interval.

    """
    model, data = robot.model, robot.create_data()
    rng = np.random.default_rng(seed)
    qj0 = standing_joints(robot)
    i1 = robot.joint_index['torso_1_joint']
    i2 = robot.joint_index['torso_2_joint']
    oMb = pin.SE3(pin.rpy.rpyToMatrix(np.array(rpy)), np.zeros(3))
    q = robot.configuration(oMb, qj0)
    pin.framesForwardKinematics(model, data, q)
    oMb.translation[2] = -min(data.oMf[robot.feet[f].frame_id].translation[2]
                              for f in ('left', 'right'))
    sg = config['imu.gyro_noise'] * np.sqrt(RATE)
    sa = config['imu.accel_noise'] * np.sqrt(RATE)
    sq, sv = config['joints.position_noise'], config['joints.velocity_noise']
    bg, ba = (GYRO_BIAS, ACCEL_BIAS) if biases else (np.zeros(3), np.zeros(3))
    up = np.array([0.0, 0.0, robot.gravity])
    half_weight = 0.5 * robot.mass * robot.gravity
    ticks = []
    for k in range(int(duration * RATE)):
        t = k / RATE
        qj, vj, aj = qj0.copy(), np.zeros(robot.nj), np.zeros(robot.nj)
        qj[i2] += 0.1
        # At rest for the initialisation, then a smooth ramp into the swing.
        e, de, dde = _ramp(t, 0.4, 1.0)
        for j, w in ((i1, 2 * np.pi * 0.5), (i2, 2 * np.pi * 0.8)):
            s, c = np.sin(w * t), np.cos(w * t)
            qj[j] += torso * e * s
            vj[j] = torso * (de * s + e * w * c)
            aj[j] = torso * (dde * s + 2 * de * w * c - e * w * w * s)
        q = robot.configuration(oMb, qj)
        v = np.r_[np.zeros(6), vj]
        a = np.r_[np.zeros(6), aj]
        pin.forwardKinematics(model, data, q, v, a)
        pin.updateFramePlacements(model, data)
        fid = robot.imu_frame_id
        oMi = data.oMf[fid]
        gyro = pin.getFrameVelocity(model, data, fid, pin.LOCAL).angular
        accel = (pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL).linear
                 + oMi.rotation.T @ up)
        imu = ImuSample(t, gyro + bg + rng.normal(0, sg, 3), accel + ba + rng.normal(0, sa, 3))
        joints = JointSample(t, qj + rng.normal(0, sq, robot.nj),
                             vj + rng.normal(0, sv, robot.nj), None)
        right = 0.0 if lift and lift[0] <= t < lift[1] else half_weight
        wrenches = (WrenchSample(t, 'left', np.array([0.0, 0.0, half_weight]), np.zeros(3)),
                    WrenchSample(t, 'right', np.array([0.0, 0.0, right]), np.zeros(3)))
        ticks.append(Tick(imu, joints, wrenches, oMb.copy(), np.zeros(3)))
    return ticks


def run(est, ticks, hook=None):
    """Feed ticks in order (IMU, joints, wrenches) and return one estimate per tick."""
    out = []
    for k, tick in enumerate(ticks):
        est.process_imu(tick.imu)
        est.process_joints(hook(k, tick.joints) if hook else tick.joints)
        for w in tick.wrenches:
            est.process_wrench(w)
        out.append(est.estimate())
    return out


def errors(states, ticks):
    """Return position errors [m], tilt errors [rad] and velocity errors [m/s] per estimate."""
    pos, tilt, vel, nees = [], [], [], []
    for s, tick in zip(states, ticks, strict=True):
        if s is None:
            continue
        R = pin.Quaternion(s.quaternion[3], *s.quaternion[:3]).matrix()
        e_p = s.position - tick.oMb.translation
        e_r = tick.oMb.rotation @ pin.log3(tick.oMb.rotation.T @ R)   # about the odom axes
        pos.append(e_p)
        z_est, z_true = R[:, 2], tick.oMb.rotation[:, 2]
        tilt.append(np.arccos(np.clip(z_est @ z_true, -1.0, 1.0)))
        vel.append(s.linear_velocity - tick.v_base)
        e = np.r_[e_p, e_r]
        nees.append(e @ np.linalg.solve(s.pose_covariance, e))
    return np.array(pos), np.array(tilt), np.array(vel), np.array(nees)


# Margins of the contact keys for this file's synthetic standing robot: its soles stay level
# at z = 0 whatever they carry, which the sole models of config/talos.yaml (fitted to the
# simulated Talos: they sink and tilt under load) do not expect.
TUNED = {'contact.kinematics_noise': 5.0e-4, 'contact.kinematics_vertical_noise': 5.0e-4,
         'contact.foot_position_walk': 5.0e-5, 'contact.foot_orientation_walk': 1.0e-4}


@pytest.fixture(scope='module')
def cfg(talos_config):
    # Height from the leg kinematics (soles at z = 0), as the simulator's ground truth.
    return talos_config.replace(**{'init.position': [0.0, 0.0, -1.0], **TUNED})


@pytest.fixture(scope='module')
def standing(talos, cfg):
    return scenario(talos, cfg, 4.0, seed=1)


def test_factory_builds_ins(talos, cfg):
    assert isinstance(make_estimator('ins', talos, cfg), InsEstimator)


def test_init_tilt_from_accel(talos, cfg):
    rpy = (0.05, -0.08, 0.3)
    ticks = scenario(talos, cfg, 0.3, rpy=rpy, seed=2, biases=False)
    z_true = float(ticks[0].oMb.translation[2])
    est = InsEstimator(talos, cfg.replace(**{'init.yaw': rpy[2],
                                             'init.position': [0.0, 0.0, z_true]}))
    states = run(est, ticks)
    first = next(k for k, s in enumerate(states) if s is not None)
    # Initialised after init.duration of rest, not before.
    assert ticks[first].imu.t == pytest.approx(cfg['init.duration'], abs=2e-3)
    s = states[first]
    R = pin.Quaternion(s.quaternion[3], *s.quaternion[:3]).matrix()
    est_rpy = pin.rpy.matrixToRpy(R)
    # Tilt from 0.2 s of accelerometer at 0.02 m/s^2/sqrt(Hz): ~0.005 rad (1 sigma).
    assert np.abs(est_rpy[:2] - rpy[:2]).max() < 0.015
    assert est_rpy[2] == pytest.approx(rpy[2], abs=1e-3)
    # Base placed at init.position (the IMU is not at the base: this goes through FK).
    assert s.position[2] == pytest.approx(z_true, abs=1e-3)
    assert np.linalg.norm(s.position[:2]) < 1e-4
    assert 'initialised' in est.stats.events[-1][1] or any(
        'initialised' in text for _, text in est.stats.events)
    # Covariance of the tilt reflects the accel noise and bias prior (not zero, not huge).
    sig = np.sqrt(np.diag(s.pose_covariance))
    assert 1e-3 < sig[3] < 0.05 and 1e-3 < sig[4] < 0.05


def test_standing_still_stays_put(talos, cfg, standing):
    est = InsEstimator(talos, cfg)
    states = run(est, standing)
    pos, tilt, vel, nees = errors(states, standing)
    assert np.abs(pos).max() < 5e-3
    assert np.degrees(tilt[-1]) < 0.4
    assert np.sqrt(np.mean(vel ** 2)) < 0.02
    # The pose covariance is consistent with the errors (6 dof; loose: one correlated run).
    assert 0.2 < nees.mean() < 20.0
    assert est.stats.rejected['kinematics'] < 0.01 * est.stats.accepted['kinematics']
    # Gyro bias observed through the stance feet' orientation.
    assert np.abs(states[-1].gyro_bias - GYRO_BIAS).max() < 2e-3
    P = est.P
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P[:NCORE + 12, :NCORE + 12]).min() > 0


def test_torso_motion_moves_the_imu_not_the_base(talos, cfg):
    ticks = scenario(talos, cfg, 4.0, torso=0.15, seed=3)
    imu_speed = []
    est = InsEstimator(talos, cfg)
    states = run(est, ticks)
    for tick in ticks[::50]:
        imu_speed.append(np.linalg.norm(tick.imu.gyro))
    assert max(imu_speed) > 0.3   # the IMU really rotates
    pos, tilt, vel, _ = errors(states, ticks)
    assert np.abs(pos).max() < 8e-3
    assert np.degrees(np.sqrt(np.mean(tilt[1000:] ** 2))) < 0.5
    assert np.sqrt(np.mean(vel ** 2)) < 0.03
    s = states[-1]
    assert np.linalg.norm(s.angular_velocity) < 0.3


def test_imu_on_the_base_link(talos, cfg):
    cfg_base = cfg.replace(**{'imu.frame': 'base_link'})
    from humanoid_estimator.core.robot import RobotModel
    robot = RobotModel(cfg_base)
    ticks = scenario(robot, cfg_base, 2.0, seed=4)
    est = InsEstimator(robot, cfg_base)
    pos, tilt, vel, _ = errors(run(est, ticks), ticks)
    assert np.abs(pos).max() < 5e-3 and np.degrees(tilt[-1]) < 0.4


def test_gated_outlier_is_rejected_and_counted(talos, cfg, standing):
    est = InsEstimator(talos, cfg)
    knee = talos.joint_index['leg_left_4_joint']

    def corrupt(k, joints):
        if k == 2000:
            q = joints.q.copy()
            q[knee] += 0.2   # a 0.2 rad encoder glitch: the foot moves by centimetres
            return JointSample(joints.t, q, joints.v, None)
        return joints

    states = run(est, standing, corrupt)
    assert est.stats.rejected['kinematics'] == 1
    assert est.stats.last['kinematics'].accepted
    pos, tilt, _, _ = errors(states, standing)
    assert np.abs(pos[1990:2010]).max() < 5e-3


def _knee_offset(talos, sides, offset=0.05, ticks=(1500, 2000)):
    """Return a joint-sample filter adding ``offset`` [rad] to these knees over ``ticks``."""
    knees = [talos.joint_index[f'leg_{side}_4_joint'] for side in sides]

    def corrupt(k, joints):
        if ticks[0] <= k < ticks[1]:
            q = joints.q.copy()
            q[knees] += offset
            return JointSample(joints.t, q, joints.v, None)
        return joints
    return corrupt


def test_sustained_rejection_re_anchors_the_feet(talos, cfg, standing):
    # A 0.05 rad offset on both knees lasting 0.5 s looks like both feet sliding by
    # centimetres: the kinematic updates are gated (each sole alone fails too), then the
    # stance feet are re-anchored at their measured pose.
    est = InsEstimator(talos, cfg)
    states = run(est, standing, _knee_offset(talos, ('left', 'right')))
    texts = [text for _, text in est.stats.events]
    assert any('re-anchored (slip)' in x for x in texts)
    assert est.stats.rejected['slip'] == 0
    assert est.stats.rejected['kinematics'] >= 0.1 * RATE * cfg['contact.slip_timeout']
    assert est.stats.last['kinematics'].accepted
    pos, tilt, _, _ = errors(states, standing)
    assert np.isfinite(pos).all() and np.abs(pos).max() < 0.05


def test_one_slipping_sole_is_re_anchored_at_once(talos, cfg, standing):
    # The same offset on the left knee only: the right sole alone passes the gate, so the
    # left one slipped. It is re-anchored at once and the right sole keeps holding the base,
    # so the base does not run on the IMU alone for contact.slip_timeout.
    est = InsEstimator(talos, cfg)
    states = run(est, standing, _knee_offset(talos, ('left',)))
    texts = [text for _, text in est.stats.events]
    assert any('left foot slipped' in x and 'on the right foot' in x for x in texts)
    assert not any('re-anchored (slip)' in x for x in texts)
    assert 1 <= est.stats.rejected['slip'] <= 4      # at the offset's start and end
    # contact.slip_confirm (2 ms) of rejected updates before each re-anchoring
    assert est.stats.rejected['kinematics'] <= 4 * (1 + RATE * cfg['contact.slip_confirm'])
    assert est.stats.last['kinematics'].accepted
    pos, tilt, _, _ = errors(states, standing)
    assert np.abs(pos).max() < 2e-3
    assert np.degrees(np.abs(tilt).max()) < 0.1


def test_non_finite_input_never_propagates(talos, cfg, standing):
    est = InsEstimator(talos, cfg)
    nan3 = np.array([np.nan, 0.0, 0.0])
    out = []
    for k, tick in enumerate(standing[:2500]):
        if k % 200 == 100:
            est.process_imu(ImuSample(tick.imu.t, nan3, tick.imu.accel))
            est.process_joints(JointSample(tick.joints.t, tick.joints.q * np.inf,
                                           tick.joints.v, None))
            est.process_wrench(WrenchSample(tick.imu.t, 'left', nan3, np.zeros(3)))
            out.append(est.estimate())
            continue
        est.process_imu(tick.imu)
        est.process_joints(tick.joints)
        for w in tick.wrenches:
            est.process_wrench(w)
        out.append(est.estimate())
    n_bad = len(range(100, 2500, 200))
    assert est.stats.rejected['imu_input'] == n_bad
    assert est.stats.rejected['joints_input'] == n_bad
    assert est.stats.rejected['wrench_input'] == n_bad
    good = [s for s in out if s is not None]
    for s in good:
        for arr in (s.position, s.quaternion, s.linear_velocity, s.pose_covariance,
                    s.twist_covariance):
            assert np.isfinite(arr).all()
    pos, _, _, _ = errors(out, standing[:2500])
    assert np.abs(pos).max() < 5e-3


def test_foot_leaving_contact_is_marginalised(talos, cfg):
    ticks = scenario(talos, cfg, 3.0, seed=5, lift=(1.0, 2.0))
    est = InsEstimator(talos, cfg)
    slot = FOOT_SLOT['right']
    seen_out = seen_back = False
    for tick in ticks:
        run(est, [tick])
        t = tick.imu.t
        if 1.1 < t < 1.9:
            seen_out = True
            assert not est.active['right'] and est.active['left']
            assert not est.P[slot:slot + 6].any() and not est.P[:, slot:slot + 6].any()
        if t > 2.1:
            seen_back = True
            assert est.active['right']
            # Added with its cross-covariance to the core state.
            assert np.abs(est.P[slot:slot + 6, ITH:ITH + 3]).max() > 0
    assert seen_out and seen_back
    texts = [text for _, text in est.stats.events]
    assert any('right foot contact off' in x for x in texts)
    assert any('right foot contact on' in x for x in texts)
    pos, _, _, _ = errors([est.estimate()], ticks[-1:])
    assert np.abs(pos).max() < 5e-3


def _state_copy(est):
    return est.R.copy(), est.x.copy(), {f: r.copy() for f, r in est.foot_R.items()}


def _restore(est, state):
    R, x, foot_R = state
    est.R[:] = R        # the state's arrays, written in place (the kernels hold them)
    est.x[:] = x
    for f, r in foot_R.items():
        est.foot_R[f][:] = r


def _difference(a, b):
    """Error state b - a (the filter's layout: vector parts subtract, rotations by log3)."""
    Ra, xa, fa = a
    Rb, xb, fb = b
    d = xb - xa
    d[ITH:ITH + 3] = pin.log3(Ra.T @ Rb)
    for foot, slot in FOOT_SLOT.items():
        d[slot + 3:slot + 6] = pin.log3(fa[foot].T @ fb[foot])
    return d


def test_jacobians_match_finite_differences(talos, cfg, standing):
    est = InsEstimator(talos, cfg)
    run(est, standing[:400])
    rng = np.random.default_rng(7)
    base = _state_copy(est)
    kin = est._kin
    # Measurement Jacobian: r(x + dx) = r(x) - H dx to first order.
    r0, H = est.kinematic_residual(('left', 'right'), kin)
    H = H.copy()
    eps = 1e-6
    for _ in range(5):
        dx = rng.normal(size=27) * eps
        _restore(est, base)
        est.active = {'left': True, 'right': True}
        est._apply(dx)
        r1, _ = est.kinematic_residual(('left', 'right'), kin)
        # First order in dx; the rotation rows neglect Jlog3 of the (mrad) residual.
        np.testing.assert_allclose(r1 - r0, -H @ dx, atol=3e-3 * eps)
    # Transition: the error after one step from x + dx is F dx.
    _restore(est, base)
    imu = ImuSample(0.0, np.array([0.3, -0.2, 0.5]), np.array([0.5, 1.0, 9.0]))
    dt = 0.01
    est._propagate(imu.gyro, imu.accel, dt)
    F = est._F.copy()
    after = _state_copy(est)
    for _ in range(5):
        dx = rng.normal(size=27) * eps
        _restore(est, base)
        est._apply(dx)
        est._propagate(imu.gyro, imu.accel, dt)
        got = _difference(after, _state_copy(est))[:NCORE]
        np.testing.assert_allclose(got, F @ dx[:NCORE], atol=1e-3 * eps)
    # Relative sole Jacobian w.r.t. the joints: of the sole, not of the patch under a loaded
    # one (that differs by the sinking offset, < 0.1 mm, turned with the sole: ~1e-4 of J);
    # it maps the encoder noise. A rigid sole is its own patch.
    est = InsEstimator(talos, cfg.replace(**{'contact.sole_roll_compliance': 0.0,
                                             'contact.sole_pitch_compliance': 0.0,
                                             'contact.sole_normal_compliance': 0.0}))
    q0 = standing[400].joints.q
    k0 = est.kinematics(0.0, q0, np.zeros(talos.nj))
    J = k0.foot_jacobian('left')
    for j in (talos.joint_index['leg_left_4_joint'], talos.joint_index['torso_2_joint']):
        q1 = q0.copy()
        q1[j] += eps
        k1 = est.kinematics(0.0, q1, np.zeros(talos.nj))
        M0, M1 = k0.iMf['left'], k1.iMf['left']
        fd = np.r_[M1.translation - M0.translation, pin.log3(M0.rotation.T @ M1.rotation)]
        np.testing.assert_allclose(fd / eps, J[:, j], atol=1e-5)


# ---------------------------------------------------------------- bundled simulated bags

# Contact thresholds that match the simulator's geometric contacts (recommended for Talos).
BAG_TUNED = {**TUNED, 'contact.on_threshold': 0.02, 'contact.off_threshold': 0.01,
             'contact.min_dwell': 0.005}

# Bounds per bag: generous against the measured figures (walk: drift 0.01 %, ATE 0.12 mm,
# roll/pitch 0.0039/0.0042 deg, velocity 5.8 mm/s, pose NEES 0.39, conservative as in
# test/replay/test_sample_bags.py; sway: ATE 0.10 mm, roll/pitch 0.003/0.004 deg, NEES
# 0.47), tight enough to catch a broken filter.
BAG_BOUNDS = {
    'walk': {'drift_percent': 0.5, 'ate': 5e-3, 'z': 5e-3, 'tilt_deg': 0.15, 'vel': 0.01,
             'nees': (0.1, 15.0)},
    'sway': {'drift_percent': None, 'ate': 3e-3, 'z': 3e-3, 'tilt_deg': 0.1, 'vel': 0.01,
             'nees': (0.2, 15.0)},
}


@pytest.mark.parametrize('name', sorted(BAG_BOUNDS))
def test_bundled_bag_accuracy(name, talos, talos_config):
    from humanoid_estimator.replay.run import run_bag

    from ..conftest import BAG_DIR
    bag = BAG_DIR / name
    if not bag.is_dir():
        pytest.skip(f'sample bag {bag} not generated')
    cfg = talos_config.replace(**{'init.position': [0.0, 0.0, -1.0], **BAG_TUNED})
    result = run_bag(bag, cfg, InsEstimator(talos, cfg))
    m = result.metrics
    b = BAG_BOUNDS[name]
    assert result.non_finite_estimates == 0
    if b['drift_percent'] is not None:
        assert m['distance_m'] > 0.5
        assert m['final_horizontal_drift_percent'] < b['drift_percent']
    assert m['ate_rmse_m'] < b['ate']
    assert abs(m['final_vertical_error_m']) < b['z']
    assert m['roll_rmse_deg'] < b['tilt_deg'] and m['pitch_rmse_deg'] < b['tilt_deg']
    assert m['linear_velocity_rmse_mps'] < b['vel']
    low, high = b['nees']
    assert low < m['nees']['pose']['mean'] < high
    assert m['contacts']['overall'] > 0.985
    st = result.estimator_stats
    assert st.rejected['kinematics'] <= 0.01 * st.accepted['kinematics']
