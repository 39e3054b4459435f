"""The compiled kernels of the ins EKF against Pinocchio and the straightforward formulas.

SO(3) functions against ``pin.exp3``/``Jexp3``/``log3``/``SE3ToXYZQUAT`` (1e-12) on random
inputs, small and large angles, and rotations near pi; the kinematics kernel against
Pinocchio's frame placements and ``getFrameJacobian`` (the reference's Kinematics object); the
kinematic update kernel against ``ekf.kalman_update`` for each set of feet in the state.
"""

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core import ins_kernels as k
from humanoid_estimator.core.ins import InsEstimator

from .ins_reference import ReferenceInsEstimator

TOL = 1e-12


def rotation_vectors(rng, n):
    """Return random rotation vectors: tiny, small, moderate angles and angles near pi."""
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    angles = np.concatenate([
        10.0 ** rng.uniform(-12, -6, n // 4), 10.0 ** rng.uniform(-6, -1, n // 4),
        rng.uniform(0.1, 3.0, n // 4), np.pi - 10.0 ** rng.uniform(-9, -2, n - 3 * (n // 4))])
    return axes * angles[:, None]


@pytest.fixture
def rng():
    return np.random.default_rng(11)


def test_exp3_and_its_jacobian_match_pinocchio(rng):
    out = np.empty((3, 3))
    for v in rotation_vectors(rng, 400):
        k.exp3(v, out)
        np.testing.assert_allclose(out, pin.exp3(v), rtol=0.0, atol=TOL)
        k.jexp3(v, out)
        np.testing.assert_allclose(out, pin.Jexp3(v), rtol=0.0, atol=TOL)
    k.exp3(np.zeros(3), out)
    np.testing.assert_array_equal(out, np.eye(3))


def log3_tolerance(v):
    """Return 1e-12, scaled up near pi where log3 is ill-conditioned.

    Near pi the logarithm's sensitivity to its input grows as 1 / (pi - angle) (in the acos
    branch as its square, down to pi - 3.5e-3): a last-bit difference in an intermediate
    (Eigen and numba sum some products in another order) moves the result by up to ~1e-13 /
    (pi - angle) (measured on 40000 rotations). Up to pi - 0.25 the tolerance is 1e-12 flat.
    """
    return TOL * max(1.0, 0.25 / max(np.pi - np.linalg.norm(v), 1e-12))


def test_log3_matches_pinocchio(rng):
    out = np.empty(3)
    for v in rotation_vectors(rng, 400):
        R = pin.exp3(v)
        k.log3(R, out)
        np.testing.assert_allclose(out, pin.log3(R), rtol=0.0, atol=log3_tolerance(v))
    # Angles up to 3 rad, the filter's residuals (milliradians) included: 1e-12 flat.
    for v in rotation_vectors(rng, 400)[:300]:
        R = pin.exp3(v)
        k.log3(R, out)
        np.testing.assert_allclose(out, pin.log3(R), rtol=0.0, atol=TOL)
    # Slightly non-orthonormal input (accumulated products): renormalised as Pinocchio does.
    for v in rotation_vectors(rng, 40):
        R = pin.exp3(v) + rng.normal(size=(3, 3)) * 1e-9
        k.log3(R, out)
        np.testing.assert_allclose(out, pin.log3(R), rtol=0.0, atol=log3_tolerance(v))


def test_quaternion_matches_se3_to_xyzquat(rng):
    out = np.empty(4)
    for v in rotation_vectors(rng, 400):
        R = pin.exp3(v)
        k.quaternion(R, out)
        expected = pin.SE3ToXYZQUAT(pin.SE3(R, np.zeros(3)))[3:]
        np.testing.assert_allclose(out, expected, rtol=0.0, atol=TOL)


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
        np.testing.assert_array_equal(mine.v, v)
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
    model = talos.model
    fids = (talos.imu_frame_id, talos.feet['left'].frame_id, talos.feet['right'].frame_id)
    arrays = fast._frame_arrays
    views = ((arrays[0], arrays[1]), (arrays[4], arrays[5]), (arrays[6], arrays[7]))
    rng = np.random.default_rng(6)
    for _ in range(3):
        q = rng.uniform(-0.5, 0.5, talos.nj)
        fast.kinematics(0.0, q, np.zeros(talos.nj))
        data = model.createData()
        qf = pin.neutral(model)
        qf[7:] = q
        pin.computeJointJacobians(model, data, qf)
        np.testing.assert_array_equal(fast._Jw, data.J)
        for fid, (R, t) in zip(fids, views, strict=True):
            M = pin.updateFramePlacement(model, data, fid)
            np.testing.assert_array_equal(R, M.rotation)
            np.testing.assert_array_equal(t, M.translation)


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
def test_kinematic_update_kernel_matches_kalman_update(talos, filters, active):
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
        r, S = np.empty(m), np.empty((m, m))
        x0, rot0 = fast.x.copy(), fast._rot.copy()
        status, nis = k.kinematic_update(fast._buf, fast._ibuf, r, S)
        rdiag[:] = saved
        np.testing.assert_allclose(r, r_ref, atol=TOL)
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
    kernels = (k.propagate, k.prepare_joints, k.kinematics, k.estimate)
    versions = [len(f.signatures) for f in kernels]
    strided = feed(InsEstimator(talos, cfg), True)
    assert [len(f.signatures) for f in kernels] == versions
    assert plain is not None and strided is not None
    np.testing.assert_array_equal(strided.position, plain.position)
    np.testing.assert_array_equal(strided.pose_covariance, plain.pose_covariance)
