"""The compiled kernels of the ins EKF against Pinocchio and the straightforward formulas.

The kinematics kernel against Pinocchio's frame placements and ``getFrameJacobian`` (the
reference's Kinematics object); the kinematic update (residual kernel, ``pin.log3``, update
kernel, ``pin.exp3`` and the correction kernel) against ``ekf.kalman_update`` for each set of
feet in the state; the strapdown step against ``pin.exp3``; one compiled version per kernel
with Pinocchio's arrays and the estimator's buffers as inputs.
"""

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core import ins_kernels as k
from humanoid_estimator.core.ins import InsEstimator

from .ins_reference import ReferenceInsEstimator

TOL = 1e-12


@pytest.fixture(scope='module')
def filters(talos, talos_config):
    return InsEstimator(talos, talos_config), ReferenceInsEstimator(talos, talos_config)


def test_kinematics_kernel_matches_pinocchio_frame_jacobians(talos, filters):
    # The reference forms placements with SE3 products and Jacobians with getFrameJacobian.
    fast, ref = filters
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.uniform(-0.5, 0.5, talos.nj)
        v = rng.normal(size=talos.nj)
        mine, theirs = fast.kinematics(0.1, q, v), ref.kinematics(0.1, q, v.copy())
        for M_mine, M_ref in ((mine.iMb, theirs.iMb), *(
                (mine.iMf[f], theirs.iMf[f]) for f in ('left', 'right'))):
            np.testing.assert_allclose(M_mine.homogeneous, M_ref.homogeneous, atol=TOL)
        np.testing.assert_allclose(mine.Ji, theirs.Ji, atol=TOL)
        np.testing.assert_array_equal(mine.v, v[mine.cols])
        for foot in ('left', 'right'):
            np.testing.assert_allclose(mine.foot_jacobian(foot), theirs.foot_jacobian(foot),
                                       atol=TOL)
        bXi, Cq, _ = theirs.twist_terms(fast._sqd2)
        np.testing.assert_allclose(mine.twist[0], bXi, atol=TOL)
        np.testing.assert_allclose(mine.twist[1], Cq, atol=TOL)
        for i, foot in enumerate(('left', 'right')):
            rate, var = theirs.stance_rate((foot,), fast._sqd2, fast._rate2)
            np.testing.assert_allclose(mine.rate[i, :3], rate, atol=TOL)
            assert mine.rate[i, 3] == pytest.approx(1.0 / var, rel=1e-12)


def test_kinematics_views_follow_pinocchio_data(talos, filters):
    # The kernel reads data.J and data.oMf through views taken once: they must stay live.
    fast, _ = filters
    model = fast.model
    fids = (fast._imu_id, *fast._foot_ids)
    arrays = fast._frame_arrays
    views = ((arrays[0], arrays[1]), (arrays[4], arrays[5]), (arrays[6], arrays[7]))
    rng = np.random.default_rng(6)
    for _ in range(3):
        q = rng.uniform(-0.5, 0.5, talos.nj)
        fast.kinematics(0.0, q, np.zeros(talos.nj))
        data = model.createData()
        qf = pin.neutral(model)
        qf[7:] = q[fast._kin_cols]
        pin.computeJointJacobians(model, data, qf)
        np.testing.assert_array_equal(fast._Jw, data.J)
        for fid, (R, t) in zip(fids, views, strict=True):
            M = pin.updateFramePlacement(model, data, fid)
            np.testing.assert_array_equal(R, M.rotation)
            np.testing.assert_array_equal(t, M.translation)


def test_kinematic_model_keeps_the_frames_of_the_full_model(talos, filters):
    # The kinematics run on the legs and torso only (RobotModel.frame_support_model): the
    # IMU and sole placements and their Jacobians are those of the full model, whose other
    # joints (arms, grippers, head) do not move these frames.
    fast, _ = filters
    kept = [talos.joint_names[c] for c in fast._kin_cols]
    assert kept == [n for n in talos.joint_names if n.startswith(('leg_', 'torso_'))]
    full, data = talos.model, talos.model.createData()
    cols = np.r_[np.arange(6), 6 + fast._kin_cols]
    others = np.setdiff1d(np.arange(talos.nv), cols)
    rng = np.random.default_rng(7)
    for _ in range(3):
        q = rng.uniform(-0.5, 0.5, talos.nj)
        fast.kinematics(0.0, q, np.zeros(talos.nj))
        qf = pin.neutral(full)
        qf[7:] = q
        pin.computeJointJacobians(full, data, qf)
        for fid_full, fid in zip((talos.imu_frame_id, talos.feet['left'].frame_id,
                                  talos.feet['right'].frame_id),
                                 (fast._imu_id, *fast._foot_ids), strict=True):
            M = pin.updateFramePlacement(full, data, fid_full)
            np.testing.assert_allclose(fast.data.oMf[fid].homogeneous, M.homogeneous,
                                       atol=TOL)
            J = pin.getFrameJacobian(full, data, fid_full, pin.LOCAL)
            assert not J[:, others].any()
            np.testing.assert_allclose(
                pin.getFrameJacobian(fast.model, fast.data, fid, pin.LOCAL), J[:, cols],
                atol=TOL)


def test_stance_rate_takes_the_soles_twist_creep(talos, talos_config):
    # A stance sole creeps about its normal at -k_z tau_z (SoleCompliance): the IMU rate it
    # implies is that turn plus the IMU's rate relative to the sole, R_is (e_z yaw - J_rot v),
    # R_is the IMU-from-sole rotation as the joints give it (not the patch's).
    fast, ref = InsEstimator(talos, talos_config), ReferenceInsEstimator(talos, talos_config)
    k_z = float(talos_config['contact.sole_twist_creep'])
    assert fast.compliance.creep_enabled and k_z > 0.0
    rng = np.random.default_rng(8)
    q, v = rng.uniform(-0.3, 0.3, talos.nj), rng.normal(size=talos.nj) * 0.1
    torques = {'left': 2.0, 'right': -1.5}
    for foot, tz in torques.items():
        fast.compliance.set_wrench_values(foot, 3.0, -2.0, 400.0, 0.0, 0.0, tz)
    kin, theirs = fast.kinematics(0.0, q, v), ref.kinematics(0.0, q, v.copy())
    for i, (foot, tz) in enumerate(torques.items()):
        R = theirs.iMs[foot].rotation
        Jr = theirs.foot_jacobian(foot)[3:]
        assert abs(k_z * tz) > 1e-3      # the creep term is not negligible here
        np.testing.assert_allclose(kin.rate[i, :3], R @ (-Jr @ v) + R[:, 2] * (-k_z * tz),
                                   atol=1e-12)


def _random_state(est, rng, active):
    """Put a random state and covariance (feet out of the state: zero rows) into ``est``."""
    n = 27
    A = rng.normal(size=(n, n)) * 0.05
    P = A @ A.T + 1e-4 * np.eye(n)
    for i, on in enumerate(active):
        if not on:
            s = 15 + 6 * i
            P[s:s + 6] = 0.0
            P[:, s:s + 6] = 0.0
    est.P[:] = P
    est.x[:] = rng.normal(size=n) * 0.1
    for i in range(3):
        est._rot[i] = pin.exp3(rng.normal(size=3))
    est.active = dict(zip(('left', 'right'), active, strict=True))


@pytest.mark.parametrize('active', [(True, False), (False, True), (True, True)])
def test_kinematic_update_matches_kalman_update(talos, filters, active):
    from humanoid_estimator.core.ekf import kalman_update
    fast, _ = filters
    rng = np.random.default_rng(8)
    # Into the estimator's own kinematics (the kernel reads them from its buffer).
    kin = fast.kinematics(0.0, rng.uniform(-0.3, 0.3, talos.nj), np.zeros(talos.nj),
                          fast._kin_buffer)
    stance = tuple(f for f, on in zip(('left', 'right'), active, strict=True) if on)
    for case in ('accepted', 'gated', 'indefinite'):
        _random_state(fast, rng, active)
        # Measured soles near the predicted ones (accepted) or far away (gated).
        for i, foot in enumerate(('left', 'right')):
            if active[i]:
                R, t = fast.R, kin.se3[1 + i, 3]
                scale = 1e-3 if case != 'gated' else 1.0
                fast.foot_p[foot][:] = fast.p + R @ t + rng.normal(size=3) * scale
                fast.foot_R[foot][:] = R @ kin.se3[1 + i, :3] @ pin.exp3(
                    rng.normal(size=3) * scale)
        r_ref, H = fast.kinematic_residual(stance, kin)
        Rn = fast._foot_noise(stance, kin)
        rdiag = fast._buf[k.B_RDIAG:k.B_RDIAG + 12]
        saved = rdiag.copy()
        if case == 'indefinite':
            Rn -= 1e3 * np.eye(Rn.shape[0])
            rdiag -= 1e3
        P_ref = fast.P.copy()
        dx, info = kalman_update(P_ref, H, r_ref, Rn, 'kinematics', fast._gate)
        m = r_ref.size
        x0, rot0 = fast.x.copy(), fast._rot.copy()
        status, nis, r, S = fast._kinematic_step(m)
        rdiag[:] = saved
        np.testing.assert_allclose(r, r_ref, atol=TOL)
        o = 0
        for i in range(2):
            if active[i]:   # measured minus predicted sole pose, relative to the IMU
                R0, t_if, R_if = rot0[0], kin.se3[1 + i, 3], kin.se3[1 + i, :3]
                np.testing.assert_allclose(r[o:o + 3], t_if - R0.T @ (x0[15 + 6 * i:18 + 6 * i]
                                                                      - x0[:3]), atol=TOL)
                np.testing.assert_allclose(r[o + 3:o + 6],
                                           pin.log3(rot0[1 + i].T @ R0 @ R_if), atol=TOL)
                o += 6
        if case == 'indefinite':
            assert status == 2 and nis == np.inf and dx is None
            continue
        np.testing.assert_allclose(S, info.covariance, rtol=1e-12, atol=TOL)
        assert nis == pytest.approx(info.nis, rel=1e-10)
        assert (status == 0) == info.accepted == (case == 'accepted')
        if case == 'gated':
            assert status == 1
            np.testing.assert_array_equal(fast.x, x0)
            continue
        np.testing.assert_allclose(fast.P, P_ref, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(fast.x, x0 + dx, atol=TOL)
        np.testing.assert_allclose(fast._rot[0], rot0[0] @ pin.exp3(dx[3:6]), atol=TOL)
        for i, on in enumerate(active):
            s = 15 + 6 * i + 3
            expected = rot0[1 + i] @ pin.exp3(dx[s:s + 3]) if on else rot0[1 + i]
            np.testing.assert_allclose(fast._rot[1 + i], expected, atol=TOL)


def test_strided_or_list_inputs_reuse_the_compiled_kernels(talos, talos_config):
    # Samples given as lists or strided views are made contiguous float64: same estimates,
    # and no second compiled version of a kernel (a compile would stall a real-time loop).
    from humanoid_estimator.core.measurements import ImuSample, JointSample

    def feed(est, strided):
        rng = np.random.default_rng(9)
        q0 = rng.uniform(-0.2, 0.2, talos.nj)
        for i in range(400):
            t = i * 1e-3
            gyro = rng.normal(size=3) * 1e-3
            accel = np.array([0.0, 0.0, talos.gravity]) + rng.normal(size=3) * 1e-2
            q = q0 + rng.normal(size=talos.nj) * 1e-4
            v = rng.normal(size=talos.nj) * 1e-3
            if strided:
                gyro = np.repeat(gyro, 2)[::2]
                accel = list(accel)
                q = np.repeat(q, 2)[::2]
            est.process_imu(ImuSample(t, gyro, accel))
            est.process_joints(JointSample(t, q, v, None))
        return est.estimate()

    cfg = talos_config.replace(**{'init.duration': 0.1})
    plain = feed(InsEstimator(talos, cfg), False)
    # Pinocchio's exp3/Jexp3 results and the buffer's views go straight into the kernels:
    # one compiled version each (a read-only or Fortran-ordered array would add another).
    kernels = (k.propagate, k.prepare_joints, k.kinematics, k.stance_residual,
               k.kinematic_update, k.apply_correction, k.estimate)
    assert [len(f.signatures) for f in kernels] == [1] * len(kernels)
    strided = feed(InsEstimator(talos, cfg), True)
    assert [len(f.signatures) for f in kernels] == [1] * len(kernels)
    assert plain is not None and strided is not None
    np.testing.assert_array_equal(strided.position, plain.position)
    np.testing.assert_array_equal(strided.pose_covariance, plain.pose_covariance)


def test_propagation_steps_use_pinocchio_exp3(talos, talos_config):
    # One step: R <- R exp3((gyro - bg) dt); an interval over time.max_dt is split in equal
    # steps, each the same as a single step of that length.
    rng = np.random.default_rng(12)
    ests = [InsEstimator(talos, talos_config) for _ in range(2)]
    R0, bg = pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 1e-2
    for est in ests:
        est.R = R0
        est.bg[:] = bg
        est.P[:15, :15] = np.eye(15) * 1e-3
    gyro, accel = np.array([0.4, -0.3, 0.2]), np.array([0.3, -0.2, 9.7])
    dt = 4e-3
    assert ests[0]._step(gyro, accel, dt, 1e-3)
    np.testing.assert_allclose(ests[0].R, R0 @ np.linalg.matrix_power(
        pin.exp3((gyro - bg) * dt / 4), 4), atol=TOL)
    for _ in range(4):
        assert ests[1]._step(gyro, accel, dt / 4, 1.0)
    np.testing.assert_allclose(ests[0].R, ests[1].R, atol=TOL)
    np.testing.assert_allclose(ests[0].x, ests[1].x, atol=TOL)
    np.testing.assert_allclose(ests[0].P, ests[1].P, atol=TOL)
    # A non-finite sample changes nothing.
    x, P = ests[0].x.copy(), ests[0].P.copy()
    assert not ests[0]._step(np.array([np.nan, 0.0, 0.0]), accel, dt, 1e-3)
    np.testing.assert_array_equal(ests[0].x, x)
    np.testing.assert_array_equal(ests[0].P, P)
