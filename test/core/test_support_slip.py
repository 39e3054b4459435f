"""The slip of a single support: process noise on world x, y and yaw only, at each lift-off.

Both estimators add it when a foot lifts off (core.contact.support_variance). It must move the
base and the stance soles together: the world position and yaw of the robot become uncertain
by the configured amounts, while the pose of the base relative to the sole left on the ground,
which the leg kinematics measure, and the height and tilt gain nothing.
"""

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core.contact import support_variance
from humanoid_estimator.core.dynamics import DynamicsEstimator, standing_configuration
from humanoid_estimator.core.ins import FOOT_SLOT, IP, ITH, NSTATE, InsEstimator

SLIP, TWIST = 2.0e-4, 3.0e-4


@pytest.fixture(scope='module')
def config(talos_config):
    return talos_config.replace(**{'contact.support_slip_std': SLIP,
                                   'contact.support_twist_std': TWIST})


def test_support_variance_reads_the_config(config):
    np.testing.assert_allclose(support_variance(config), [SLIP ** 2, SLIP ** 2, TWIST ** 2])


def _rel_ins(slot_pose: int, R: np.ndarray, p: np.ndarray, Rf: np.ndarray,
             pf: np.ndarray) -> np.ndarray:
    """Rows mapping the ins error state to the IMU pose relative to a sole (sole frame)."""
    J = np.zeros((6, NSTATE))
    # Position of the IMU in the sole frame: Rf^T (p - pf); rotation Rf^T R.
    J[0:3, IP:IP + 3] = Rf.T
    J[0:3, slot_pose:slot_pose + 3] = -Rf.T
    J[0:3, slot_pose + 3:slot_pose + 6] = pin.skew(Rf.T @ (p - pf))
    J[3:6, ITH:ITH + 3] = Rf.T @ R
    J[3:6, slot_pose + 3:slot_pose + 6] = -np.eye(3)
    return J


def test_ins_lift_off_moves_the_robot_not_its_shape(talos, config):
    est = InsEstimator(talos, config)
    rng = np.random.default_rng(2)
    est.R = pin.exp3(rng.normal(0.0, 0.2, 3))
    est.p[:] = [0.1, 0.2, 1.0]
    est.v[:] = [0.3, -0.1, 0.0]
    for k, foot in enumerate(('left', 'right')):
        est._set_active(k, True)
        est.foot_p[foot][:] = [0.05 * k, 0.1 - 0.2 * k, 0.0]
        est.foot_R[foot][:] = pin.exp3(np.array([0.0, 0.0, 0.1 * k]))
    A = rng.normal(size=(NSTATE, NSTATE))
    est.P[:] = 1e-8 * (A @ A.T) + 1e-8 * np.eye(NSTATE)
    before = est.P.copy()
    est._lift_off('right')
    slot = FOOT_SLOT['right']
    assert not est.P[slot:slot + 6].any() and not est.P[:, slot:slot + 6].any()
    dP = est.P - before
    dP[slot:slot + 6] = 0.0
    dP[:, slot:slot + 6] = 0.0
    left = FOOT_SLOT['left']
    J = _rel_ins(left, est.R, est.p, est.foot_R['left'], est.foot_p['left'])
    np.testing.assert_allclose(J @ dP @ J.T, 0.0, atol=1e-15)
    # World x, y of the IMU and the sole: the slip (the yaw pivots about the sole).
    np.testing.assert_allclose(np.diag(dP)[left:left + 3], [SLIP ** 2, SLIP ** 2, 0.0],
                               atol=1e-15)
    lever = est.p - est.foot_p['left']
    np.testing.assert_allclose(np.diag(dP)[IP:IP + 2],
                               SLIP ** 2 + TWIST ** 2 * np.array([lever[1], lever[0]]) ** 2)
    # Yaw about world z; no tilt, no height.
    ez_imu = est.R.T @ np.array([0.0, 0.0, 1.0])
    assert ez_imu @ dP[ITH:ITH + 3, ITH:ITH + 3] @ ez_imu == pytest.approx(TWIST ** 2)
    assert dP[IP + 2, IP + 2] == pytest.approx(0.0, abs=1e-18)
    assert np.allclose(dP, dP.T, rtol=0.0, atol=0.0)


def test_dynamics_lift_off_moves_the_robot_not_its_shape(talos, config):
    est = DynamicsEstimator(talos, config)
    q = standing_configuration(talos)
    q[3:7] = pin.Quaternion(pin.exp3(np.array([0.02, -0.01, 0.7]))).coeffs()
    est.q = q
    M = pin.XYZQUATToSE3(q[:7])
    anchor = pin.SE3(pin.exp3(np.array([0.0, 0.0, 0.65])), np.array([0.02, 0.09, 0.0]))
    est.anchors = {'left': anchor, 'right': None}
    rng = np.random.default_rng(3)
    A = rng.normal(size=(est.n, est.n))
    est.P = 1e-8 * (A @ A.T)
    before = est.P.copy()
    est._support_slip()
    dP = est.P - before
    k = est.na   # the left anchor's error (after x and the base wrench bias)
    # Relative pose of the root in the anchor frame, to first order in the local errors.
    J = np.zeros((6, est.n))
    Ra, Rb = anchor.rotation, M.rotation
    J[0:3, 0:3] = Ra.T @ Rb
    J[0:3, k:k + 3] = -np.eye(3)
    J[0:3, k + 3:k + 6] = pin.skew(Ra.T @ (M.translation - anchor.translation))
    J[3:6, 3:6] = Ra.T @ Rb
    J[3:6, k + 3:k + 6] = -np.eye(3)
    np.testing.assert_allclose(J @ dP @ J.T, 0.0, atol=1e-15)
    # The anchor's world position: the slip in x and y, nothing vertical.
    world = Ra @ dP[k:k + 3, k:k + 3] @ Ra.T
    np.testing.assert_allclose(np.diag(world), [SLIP ** 2, SLIP ** 2, 0.0], atol=1e-15)
    # Yaw about world z of the base; no tilt; twist and joints untouched.
    rot = Rb @ dP[3:6, 3:6] @ Rb.T
    assert rot[2, 2] == pytest.approx(TWIST ** 2)
    np.testing.assert_allclose(rot[:2, :2], 0.0, atol=1e-18)
    assert not dP[6:est.nx].any()
