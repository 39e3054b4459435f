"""The multibody-dynamics EKF: the whole robot's rigid-body dynamics as the process model.

State x = (q, v): q the free-flyer pose (root joint, xyz + quaternion xyzw) and the joint
positions, v the root twist in the root-joint frame and the joint velocities (Pinocchio's
convention). The error state is dx = (dq, dv) with q_true = pin.integrate(q, dq) and
v_true = v + dv (2 nv), augmented by the base wrench bias b (6, ``dynamics.base_wrench_bias``),
the accelerometer bias b_a (3, ``dynamics.accel_bias``) and one 6-d anchor error per stance
foot (see below): dx = (dq, dv, db, db_a, anchors).

Process model, per IMU interval dt (semi-implicit Euler)::

    a  = ABA(q, v, tau, fext)          tau: measured joint torques, b on the base coordinates
    v+ = v + a dt                      fext: measured foot wrenches in the foot joints' frames
    q+ = integrate(q, v+ dt)
    b+ = b (random walk dynamics.base_{force,torque}_walk), b_a+ = b_a (imu.accel_bias_walk)

The base wrench bias is a force and torque on the root joint (its frame) that the URDF's
inertias and the measured torques and wrenches leave out: a robot 5 % heavier than its URDF
is held up by feet that carry 5 % more than the model weighs, and the base accelerates upward
in the model. It enters a like a torque, d a / d b = M^-1[:, :6] (the columns Pinocchio's
ABA derivatives give), so F's dynamics rows get 6 more columns and the accelerometer rows
J_imu M^-1[:, :6]. The joint encoders and the stance constraints tell it apart from the
base's motion (core/observability.py). The accelerometer's own bias adds to the predicted
specific force (rows of I): without it the wrench bias takes that offset for a force, which
the stance constraints contradict, and a standing robot's velocity settles millimetres per
second off. With both, the white model noise of the base (``filter.dynamics_model_noise``)
need only cover what the model errs beyond them: 0.005 instead of 0.02, which nearly halves
the velocity error on the nominal robot; the joints keep ``dynamics.joint_model_noise``.

The measured foot wrenches are applied whether or not the detector reports contact: they are
the external force the sensors see, and dropping the loading and unloading phases below the
contact threshold (a quarter of the weight) would make the model wrong exactly when forces
change fastest. Contact state gates only the kinematic constraints.

Measurements (each with an analytic Jacobian, batched into one Kalman update per tick):
``joint_position``, ``joint_velocity`` (encoders), ``gyro`` (angular velocity of the IMU frame
in the IMU frame), ``accel`` (specific force at the IMU frame: classical linear acceleration
minus gravity, in the IMU frame; it depends on a(q, v, tau, fext), so its Jacobian chains the
ABA derivatives), ``foot_velocity`` (zero spatial velocity of a stance sole) and ``foot_pose``
(a stance sole stays where its contact began).

Each group is gated on its NIS (``filter.nis_gate``). An encoder group that fails its gate is
isolated channel by channel: the joints whose own NIS passes the 1-dof quantile of the same
gate are applied, the others dropped and counted (``EstimatorStats.isolated``). A glitching
encoder then costs the filter one joint, not 32; and as the NIS of 32 rows scales with the
ratio of actual to assumed noise (a torque noise set to half the true one about doubles it,
past the 99.99 % gate of 70 on many ticks), rejecting the encoders whole locks the filter out
of its most reliable sensors exactly when its prediction is off, and it diverges.

Foot anchors: once a foot in contact is loaded (``ContactDetector.loaded``: a sole touching
down rolls flat while its load builds up) and its sole has been at rest for
``dynamics.anchor_settle_time`` (``dynamics.anchor_at_rest``: a sole landing hard crosses the
load threshold in the impact and bounces on its heel edge for tens of milliseconds; at rest
means that its estimated velocity passes the gate of the stance velocity constraint), the pose
of the ground patch under its sole in the current estimate is stored as the foot's anchor
(``core.contact.SoleCompliance``: the sole is predicted at anchor X^-1, tilted by its torque
and sunk by its normal force, X = (exp3(c tau), (0, 0, c_n f_n)), and the anchor moves by the
creep the tangential load drives, a known input; the
stance sole's velocity is measured as that creep). The anchor ends with the contact, or when
the load falls below ``dynamics.anchor_release_threshold`` (an unloading sole rolls onto its
toe a dozen milliseconds before its force leaves the contact threshold). The anchor is
uncertain (it inherits the estimate's error at onset), so it is kept as an estimated constant
with its own 6-d error (a slow random walk ``dynamics.anchor_*_walk``: creep and elastic twist
of a loaded sole) and its cross-covariance with x; treating it as exactly
known would make world x, y, z and yaw look observable and the covariance overconfident after
every step (see core/observability.py). The walk is smaller in tilt than about the sole normal
(a flat sole twists more easily than it rocks). The slip of a single support, when one sole
carries the robot, is the larger error of a walk: at each lift-off the directions the filter
cannot observe (world x, y, and yaw about the stance sole) get the process noise of
``core.contact.support_variance``, base and anchors moved together (``_support_slip``).
At touch-down the new anchor also gets the flat-ground prior of the ``ins`` estimator
(``contact.ground_tilt_std``: the sole lands level, gated, so that a floor sloped by more than
a few ``dynamics.init_attitude_sigma`` is not forced level), as a sequential update after the
tick's batch; the initial stance's anchors get it too, which corrects the levelling error of
the accelerometer's unknown bias.
The accelerometer says little about tilt in this filter, because its prediction carries the
torque noise through M^-1: the tilt comes from the anchors.

While the joint encoders are silent for more than ``dynamics.encoder_gap`` the filter has no
joint states and no torques (both come in JointState): the forward dynamics with held torques
diverges within a second or two, so the interval is bridged at constant velocity, as an IMU
gap is, and the accelerometer, whose prediction needs the joint accelerations, gets the gap's
noise. When they return the encoders re-seed the joint coordinates.

Every Jacobian comes from Pinocchio's analytic derivatives (computeABADerivatives with external
forces, computeForwardKinematicsDerivatives, getFrame{Velocity,Acceleration}Derivatives,
dIntegrate, Jlog6); test/core/test_dynamics_jacobians.py checks each against central finite
differences.

Speed (structure the filter exploits, identical results): the per-tick arithmetic runs in four
compiled kernels (core/dynamics_kernels.py: numba over scipy's BLAS and LAPACK), one call each.
With a free-flyer root and one-coordinate joints, dIntegrate is the identity on the joints, so
P is propagated by blocks (only the nv rows of F that carry the dynamics are full products);
the dense measurement rows (IMU, stance-foot velocities and poses) are written into one stacked
H; the encoder groups are selections of error-state coordinates, so their S and gains take
rows of P, never products; the accepted groups are fused in exact sequential Joseph-form
stages (the dense rows, then the joint positions, then the joint velocities: 32-row stages
cost less than one of 64), with the n x m factors kept transposed (BLAS's right-side
triangular solve is the faster one at these sizes). The dense rows' products (H P, H P H^T,
H A) run over each group's nonzero columns only: a sole's rows touch the base and one leg,
the gyro's the base and the torso; each stage's Joseph correction is multiplied on its lower
block triangle and mirrored, so the posterior is exactly symmetric without another pass.
Pinocchio's results are read in place (its derivative matrices) or copied once into the
kernels' buffers (the sole rows), the measured torques and foot wrenches are written into
Pinocchio's tau and fext as they arrive, and each group's diagnostics (UpdateInfo) are views
of the kernels' outputs, built only when ``stats.last`` is read (``DeferredStats``). An IMU
or joint sample is checked by one compiled call, a wrench on its six values as Python floats;
the step's v+ and u are one compiled pass, and the stance soles' creep is added to their
velocity residuals in the measurement kernel. What is left per tick is mostly Pinocchio
(computeABADerivatives, the frame-derivative calls, ABA at the corrected state), BLAS at
sizes where it runs well below its peak (a triangular solve of 32 rows on 88 columns takes
~6 us; an update has two per stage), and Python around the calls.
test/core/dynamics_reference.py keeps the straightforward filter, and
test_dynamics_equivalence.py checks that every output agrees with it within 1e-9;
test_dynamics_kernels.py checks each kernel against the numpy and Pinocchio
formulas.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.contact import (
    ContactDetector,
    SoleCompliance,
    kinematics_sd,
    support_variance,
)
from humanoid_estimator.core.dynamics_kernels import (
    STATUS_NON_FINITE,
    STATUS_SINGULAR,
    STATUS_UPDATED,
    all_finite,
    finite,
    fuse,
    innovation_nis,
    input_covariance,
    measure,
    output_covariances,
    propagate_covariance,
    velocity_step,
)
from humanoid_estimator.core.ekf import chi2_gate, kalman_update
from humanoid_estimator.core.estimator import DeferredStats, Estimator
from humanoid_estimator.core.linalg import contiguous_pair, plain_vector
from humanoid_estimator.core.measurements import (
    BaseState,
    ImuSample,
    JointSample,
    UpdateInfo,
    WrenchSample,
)
from humanoid_estimator.core.robot import FEET, RobotModel

GROUPS = ('joint_position', 'joint_velocity', 'gyro', 'accel', 'foot_velocity', 'foot_pose')
TIMING_PHASES = ('dynamics_derivatives', 'measurement_jacobians', 'linear_algebra', 'total')
_LOCAL = pin.ReferenceFrame.LOCAL
_SHAPE3 = (3,)


def skew(w: np.ndarray) -> np.ndarray:
    """Return the 3x3 cross-product matrix of ``w`` (skew(w) @ u == cross(w, u))."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


_EZ = np.array([0.0, 0.0, 1.0])
_SKEW_EZ = skew(_EZ)


@dataclass
class Linearisation:
    """Dynamics and frame kinematics of one state, with their analytic derivatives.

    All frame quantities are in the frame's own (LOCAL) coordinates; derivatives with respect
    to q are along the tangent space (q (+) dq = pin.integrate(q, dq)).

    Attributes:
        q: Configuration (nq,).
        v: Generalised velocity (nv,).
        a: Generalised acceleration from ABA [m/s^2, rad/s^2] (nv,).
        a_dq: d a / d q (nv, nv).
        a_dv: d a / d v (nv, nv).
        minv: M(q)^-1 = d a / d tau (nv, nv).
        oMi: World placement of the IMU frame.
        imu_v: IMU frame spatial velocity (linear, angular) (6,).
        imu_a: IMU frame spatial acceleration (6,).
        imu_v_dq: d imu_v / d q (6, nv).
        imu_a_dq: d imu_a / d q (6, nv).
        imu_a_dv: d imu_a / d v (6, nv).
        imu_jac: IMU frame Jacobian (= d imu_v / d v = d imu_a / d a) (6, nv).
        oMf: World placement of each sole.
        foot_v: Spatial velocity of each sole (6,).
        foot_v_dq: d foot_v / d q per foot (6, nv).
        foot_jac: Sole frame Jacobian per foot (6, nv).

    """

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    a_dq: np.ndarray
    a_dv: np.ndarray
    minv: np.ndarray
    oMi: pin.SE3  # noqa: N815 (Pinocchio naming: world-from-IMU)
    imu_v: np.ndarray
    imu_a: np.ndarray
    imu_v_dq: np.ndarray
    imu_a_dq: np.ndarray
    imu_a_dv: np.ndarray
    imu_jac: np.ndarray
    oMf: dict[str, pin.SE3]  # noqa: N815 (world-from-sole)
    foot_v: dict[str, np.ndarray]
    foot_v_dq: dict[str, np.ndarray]
    foot_jac: dict[str, np.ndarray]


class Evaluation:
    """Work buffers of one fast linearisation (DynamicsModel.evaluate), reused every tick.

    Same quantities as :class:`Linearisation` (LOCAL frames, tangent-space derivatives), kept
    where the compiled kernels read them: Pinocchio's own result arrays (valid until the next
    Pinocchio call on the same data) and per-foot rows stacked in foot order.

    Attributes:
        a_dq: d a / d q (nv, nv), Pinocchio's ``data.ddq_dq``.
        a_dv: d a / d v (nv, nv), ``data.ddq_dv``.
        minv: M(q)^-1 (nv, nv), ``data.Minv``.
        R_oi: World-from-IMU rotation (3, 3).
        imu_a: IMU frame spatial acceleration (6,).
        imu_v_dq: d imu_v / d q (6, nv).
        imu_a_dq: d imu_a / d q (6, nv).
        imu_a_dv: d imu_a / d v (6, nv).
        imu_jac: IMU frame Jacobian (6, nv).
        oMf: World placement of each sole (valid until the next evaluation).
        foot_v_dq: d foot_v / d q of every foot, stacked in FEET order (6 nfeet, nv).
        foot_jac: Sole frame Jacobians, stacked in FEET order (6 nfeet, nv).
        foot_rows: (foot, sole frame id, its rows of foot_v_dq, its rows of foot_jac) per
            foot: Pinocchio's results are copied into those views.

    Args:
        data: The Pinocchio data the evaluations run on.
        nv: Velocity dimension.
        soles: Foot -> sole frame id, in FEET order (DynamicsModel.sole_frames).

    """

    def __init__(self, data: pin.Data, nv: int, soles: dict[str, int]):
        # Row-major views of Pinocchio's matrices (its Data never reallocates them).
        self.a_dq = data.ddq_dq
        self.a_dv = data.ddq_dv
        self.minv = data.Minv
        self.R_oi = np.eye(3)
        self.imu_a = np.zeros(6)
        self.imu_v_dq = self.imu_a_dq = self.imu_a_dv = self.imu_jac = np.zeros((6, nv))
        self.oMf: dict[str, pin.SE3] = {}
        nfeet = len(soles)
        self.foot_v_dq = np.zeros((6 * nfeet, nv))
        self.foot_jac = np.zeros((6 * nfeet, nv))
        # (foot, sole frame id, its rows of foot_v_dq and of foot_jac), in foot order.
        self.foot_rows = [(foot, fid, self.foot_v_dq[6 * k:6 * k + 6],
                           self.foot_jac[6 * k:6 * k + 6])
                          for k, (foot, fid) in enumerate(soles.items())]


class DynamicsModel:
    """Process and measurement functions of the dynamics EKF, with analytic Jacobians.

    Stateless apart from Pinocchio's work data: the estimator, the tests and the observability
    analysis all use it.

    Args:
        robot: The robot model (gravity, IMU and sole frames).

    """

    def __init__(self, robot: RobotModel):
        self.robot = robot
        self.model = robot.model
        self.data = robot.create_data()
        self.nv = robot.nv
        self.nj = robot.nj
        self.gravity = self.model.gravity.linear.copy()
        # Wrench (force, torque) in the sole frame -> force in the foot joint's frame.
        self._sole_to_joint = {
            foot: self.model.frames[f.frame_id].placement.toDualActionMatrix().copy()
            for foot, f in robot.feet.items()}
        self._zero_forces = [pin.Force.Zero() for _ in range(self.model.njoints)]
        # Work buffers of the per-tick kernels (Pinocchio copies its inputs).
        self._tau = np.zeros(self.nv)
        self._fext = pin.StdVec_Force()
        self._fext.extend(self._zero_forces)
        self._foot_joints = {foot: f.joint_id for foot, f in robot.feet.items()}
        self.sole_frames = {foot: f.frame_id for foot, f in robot.feet.items()}
        self._noise_input: np.ndarray | None = None
        self._ddq = self.data.ddq    # a view of Pinocchio's result (its Data never reallocates)

    def generalised_torque(self, tau_joints: np.ndarray) -> np.ndarray:
        """Return tau (nv,) from joint torques (nj,): zero on the six base coordinates."""
        tau = np.zeros(self.nv)
        tau[6:] = tau_joints
        return tau

    def _inputs(self, tau_joints: np.ndarray, wrenches: dict[str, np.ndarray],
                base_wrench: np.ndarray | None = None) -> tuple[np.ndarray, pin.StdVec_Force]:
        """Return tau (nv,) and fext in reused work buffers (the kernels copy their inputs).

        Same values as generalised_torque and external_forces, without allocating; the
        base coordinates of tau are ``base_wrench`` (zero when None).
        """
        tau = self._tau
        tau[6:] = tau_joints
        tau[:6] = 0.0 if base_wrench is None else base_wrench
        fext = self._fext
        feet = self._foot_joints
        if len(set(feet.values())) != len(feet):
            for jid, force in enumerate(self.external_forces(wrenches)):
                fext[jid] = force
            return tau, fext
        for foot, jid in feet.items():
            w = wrenches.get(foot)
            fext[jid] = (pin.Force(self._sole_to_joint[foot] @ w) if w is not None
                         else self._zero_forces[jid])
        return tau, fext

    def external_forces(self, wrenches: dict[str, np.ndarray]) -> list[pin.Force]:
        """Return Pinocchio's fext (one force per joint, in the joint frame).

        Args:
            wrenches: Foot -> ground-on-foot wrench (force [N], torque [N m]) in the sole
                frame (6,). Feet left out exert nothing.

        """
        fext = list(self._zero_forces)
        for foot, w in wrenches.items():
            jid = self.robot.feet[foot].joint_id
            fext[jid] = fext[jid] + pin.Force(self._sole_to_joint[foot] @ w)
        return fext

    def acceleration(self, q: np.ndarray, v: np.ndarray, tau_joints: np.ndarray,
                     wrenches: dict[str, np.ndarray], base_wrench: np.ndarray | None = None
                     ) -> np.ndarray:
        """Return the forward-dynamics acceleration a = ABA(q, v, tau, fext) (nv,)."""
        tau, fext = self._inputs(tau_joints, wrenches, base_wrench)
        return pin.aba(self.model, self.data, q, v, tau, fext).copy()

    def linearise(self, q: np.ndarray, v: np.ndarray, tau_joints: np.ndarray,
                  wrenches: dict[str, np.ndarray], base_wrench: np.ndarray | None = None
                  ) -> Linearisation:
        """Evaluate the dynamics and the IMU and sole kinematics at (q, v) with derivatives.

        Args:
            q: Configuration (nq,).
            v: Generalised velocity (nv,).
            tau_joints: Joint torques [N m] (nj,).
            wrenches: Foot -> ground-on-foot wrench in the sole frame (6,).
            base_wrench: Generalised torque on the base coordinates (6,) (the estimator's
                base wrench bias); None: zero.

        Returns:
            The linearisation (copies; valid after later calls).

        """
        model, data = self.model, self.data
        pin.computeABADerivatives(model, data, q, v,
                                  *self._inputs(tau_joints, wrenches, base_wrench))
        a = data.ddq.copy()
        a_dq = data.ddq_dq.copy()
        a_dv = data.ddq_dv.copy()
        minv = data.Minv.copy()
        pin.computeForwardKinematicsDerivatives(model, data, q, v, a)
        robot = self.robot
        iid = robot.imu_frame_id
        imu_v_dq, imu_a_dq, imu_a_dv, imu_jac = pin.getFrameAccelerationDerivatives(
            model, data, iid, _LOCAL)
        oMi = pin.updateFramePlacement(model, data, iid).copy()
        imu_v = pin.getFrameVelocity(model, data, iid, _LOCAL).vector.copy()
        imu_a = pin.getFrameAcceleration(model, data, iid, _LOCAL).vector.copy()
        oMf, foot_v, foot_v_dq, foot_jac = {}, {}, {}, {}
        for foot, frames in robot.feet.items():
            fid = frames.frame_id
            foot_v_dq[foot], foot_jac[foot] = pin.getFrameVelocityDerivatives(
                model, data, fid, _LOCAL)
            oMf[foot] = pin.updateFramePlacement(model, data, fid).copy()
            foot_v[foot] = pin.getFrameVelocity(model, data, fid, _LOCAL).vector.copy()
        return Linearisation(q.copy(), v.copy(), a, a_dq, a_dv, minv, oMi, imu_v, imu_a,
                             imu_v_dq, imu_a_dq, imu_a_dv, imu_jac, oMf, foot_v, foot_v_dq,
                             foot_jac)

    def evaluate(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, fext: pin.StdVec_Force,
                 ev: Evaluation) -> None:
        """Run the Pinocchio kernels of a linearisation into ``ev`` (the filter's fast path).

        The same calls as :meth:`linearise`, without copies: the results stay in Pinocchio's
        data and in ``ev`` until the next call on this model's data.

        Args:
            q: Configuration (nq,).
            v: Generalised velocity (nv,).
            tau: Generalised torque (nv,) (zero on the base).
            fext: External force on each joint, in the joint frame.
            ev: The buffers to fill (built once with ``Evaluation(self.data, nv, soles)``).

        """
        model, data = self.model, self.data
        pin.computeABADerivatives(model, data, q, v, tau, fext)
        pin.computeForwardKinematicsDerivatives(model, data, q, v, self._ddq)
        iid = self.robot.imu_frame_id
        ev.imu_v_dq, ev.imu_a_dq, ev.imu_a_dv, ev.imu_jac = pin.getFrameAccelerationDerivatives(
            model, data, iid, _LOCAL)
        ev.R_oi = pin.updateFramePlacement(model, data, iid).rotation
        ev.imu_a = pin.getFrameAcceleration(model, data, iid, _LOCAL).vector
        oMf = ev.oMf
        for foot, fid, dq_rows, jac_rows in ev.foot_rows:
            dq, jac = pin.getFrameVelocityDerivatives(model, data, fid, _LOCAL)
            dq_rows[:] = dq
            jac_rows[:] = jac
            oMf[foot] = pin.updateFramePlacement(model, data, fid)

    # --- process model ---

    def step(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, dt: float
             ) -> tuple[np.ndarray, np.ndarray]:
        """Return (q+, v+) of one semi-implicit Euler step of length ``dt`` [s]."""
        v1 = v + a * dt
        return pin.integrate(self.model, q, v1 * dt), v1

    def transition(self, lin: Linearisation, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Return the step's error-state Jacobian F (2nv, 2nv) and noise map L (2nv, nv).

        L maps a perturbation of v+ (the integrated acceleration) into the error state.
        """
        return self.transition_at(lin.q, lin.v, lin.a, lin.a_dq, lin.a_dv, dt)

    def transition_at(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, a_dq: np.ndarray,
                      a_dv: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Return F and L of ``transition`` from the state, a and its derivatives."""
        nv = self.nv
        v1 = v + a * dt
        dq_dq = pin.dIntegrate(self.model, q, v1 * dt, pin.ArgumentPosition.ARG0)
        dq_du = pin.dIntegrate(self.model, q, v1 * dt, pin.ArgumentPosition.ARG1)
        dv_dq = a_dq * dt
        dv_dv = a_dv * dt
        dv_dv[np.diag_indices(nv)] += 1.0
        F = np.empty((2 * nv, 2 * nv))
        L = np.empty((2 * nv, nv))
        L[:nv] = dq_du * dt
        L[nv:] = np.eye(nv)
        F[:nv, :nv] = dq_dq + L[:nv] @ dv_dq
        F[:nv, nv:] = L[:nv] @ dv_dv
        F[nv:, :nv] = dv_dq
        F[nv:, nv:] = dv_dv
        return F, L

    def input_covariance(self, lin: Linearisation, torque_sigma: float, force_sigma: float,
                         torque_sigma_foot: float) -> np.ndarray:
        """Return the covariance (nv, nv) of the acceleration caused by input noise.

        Joint-torque noise enters through M^-1 S^T, foot-wrench noise through M^-1 J_sole^T
        (J_sole in the sole frame, matching the wrench's frame).
        """
        # One product: cov = G G^T with G = M^-1 [sigma_tau S^T, J_left^T W, J_right^T W].
        nv, nj = self.nv, self.nj
        feet = self.robot.feet
        B = self._noise_input
        if B is None or B.shape[1] != nj + 6 * len(feet):
            B = self._noise_input = np.zeros((nv, nj + 6 * len(feet)))
        B.reshape(-1)[6 * B.shape[1]::B.shape[1] + 1][:nj] = torque_sigma
        w_sd = np.array([force_sigma] * 3 + [torque_sigma_foot] * 3)
        for k, foot in enumerate(feet):
            np.multiply(lin.foot_jac[foot].T, w_sd, out=B[:, nj + 6 * k:nj + 6 * k + 6])
        G = lin.minv @ B
        return G @ G.T

    # --- measurement models: h(x) and dh/dx = (dh/dq, dh/dv) ---

    def gyro(self, lin: Linearisation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the IMU-frame angular velocity [rad/s] and its Jacobians (3, nv) x 2."""
        return lin.imu_v[3:], lin.imu_v_dq[3:], lin.imu_jac[3:]

    def accel(self, lin: Linearisation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the IMU specific force [m/s^2, IMU frame] and its Jacobians (3, nv) x 2.

        f = a_lin + w x v_lin - R^T g (classical acceleration minus gravity), with
        a = ABA(q, v, tau, fext) chained in through d a / d (q, v).
        """
        vl, w = lin.imu_v[:3], lin.imu_v[3:]
        R = lin.oMi.rotation
        g_i = R.T @ self.gravity
        Sv, Sw = skew(vl), skew(w)
        f = lin.imu_a[:3] + Sw @ vl - g_i
        J_lin = lin.imu_jac[:3]
        # Partial derivatives at fixed a, then the chain through a(q, v).
        h_q = (lin.imu_a_dq[:3] - Sv @ lin.imu_v_dq[3:] + Sw @ lin.imu_v_dq[:3]
               - skew(g_i) @ lin.imu_jac[3:])
        h_v = lin.imu_a_dv[:3] - Sv @ lin.imu_jac[3:] + Sw @ J_lin
        return f, h_q + J_lin @ lin.a_dq, h_v + J_lin @ lin.a_dv

    def foot_velocity(self, lin: Linearisation, foot: str
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the sole's spatial velocity (linear, angular; sole frame) and Jacobians."""
        return lin.foot_v[foot], lin.foot_v_dq[foot], lin.foot_jac[foot]

    @staticmethod
    def foot_pose(lin: Linearisation, foot: str, anchor: pin.SE3, patch: pin.SE3 | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the sole pose in its anchor, log6(anchor^-1 oMf), and its Jacobians.

        Args:
            lin: Linearisation of the state.
            foot: The stance foot.
            anchor: Where the contact began (the ground patch under a compliant sole).
            patch: Sole-to-patch placement X of a compliant sole (``SoleCompliance``): the
                sole is predicted at anchor X^-1, so h = log6(X anchor^-1 oMf). None: X = I.

        Returns:
            h (6,) (translation [m], rotation [rad]), dh/dq (6, nv) and dh/d(anchor error)
            (6, 6), the anchor error being delta in anchor_true = anchor * exp6(delta).

        """
        E0 = anchor.actInv(lin.oMf[foot])
        E = E0 if patch is None else patch * E0
        Jl = pin.Jlog6(E)
        return (pin.log6(E).vector, Jl @ lin.foot_jac[foot],
                -Jl @ E0.inverse().toActionMatrix())

    def static_torques(self, q: np.ndarray, feet: tuple[str, ...] = FEET
                       ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Return joint torques and foot wrenches that hold ``q`` at rest (least-norm wrenches).

        Solves g(q) = S^T tau + sum J_sole^T w for the stance ``feet``.

        Returns:
            Joint torques [N m] (nj,), and foot -> wrench in the sole frame (6,).

        """
        model, data = self.model, self.data
        g = pin.computeGeneralizedGravity(model, data, q).copy()
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        Js = [pin.getFrameJacobian(model, data, self.robot.feet[f].frame_id, _LOCAL)
              for f in feet]
        if not Js:
            return g[6:].copy(), {}
        JT = np.hstack([J.T for J in Js])
        w = np.linalg.lstsq(JT[:6], g[:6], rcond=None)[0]
        tau = g[6:] - JT[6:] @ w
        return tau, {f: w[6 * i:6 * i + 6] for i, f in enumerate(feet)}


@dataclass
class TickTimings:
    """Wall-clock time per phase of recent ticks [s] (bounded history).

    Attributes:
        samples: Phase name -> recent durations [s].

    """

    maxlen: int = 20_000     # 20 s at 1 kHz: ~2.6 MB of history at most, whatever the run length
    samples: dict[str, deque[float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.samples = {p: deque(maxlen=self.maxlen) for p in TIMING_PHASES}

    def add(self, phases: dict[str, float]) -> None:
        """Append one tick's durations (phase -> seconds; missing phases count 0)."""
        for p in TIMING_PHASES:
            self.samples[p].append(phases.get(p, 0.0))

    def summary(self) -> dict[str, dict[str, float]]:
        """Return phase -> {'median', 'p99', 'mean'} in microseconds."""
        out = {}
        for p, s in self.samples.items():
            if s:
                arr = np.fromiter(s, float) * 1e6
                out[p] = {'median': float(np.median(arr)), 'p99': float(np.percentile(arr, 99)),
                          'mean': float(arr.mean())}
        return out


class DynamicsEstimator(Estimator):
    """Multibody-dynamics EKF on (q, v) with stance-foot anchors (``--estimator dynamics``).

    Each IMU sample propagates the state through the forward dynamics; the IMU, encoder and
    contact measurements of one stamp are fused in one batched Kalman update, gated per group
    on its marginal NIS. The update runs when the next IMU sample arrives or when
    ``estimate()`` is asked, whichever comes first (the result is the same either way).

    Args:
        robot: The robot model.
        config: The estimator config (noise keys, contact thresholds, init keys, dynamics.*).

    Attributes:
        timings: Per-tick wall-clock time of each phase (see ``TickTimings.summary``).
        contacts: The shared contact detector.

    """

    name = 'dynamics'
    requires_torques = True

    def __init__(self, robot: RobotModel, config: Config):
        super().__init__(robot, config)
        # stats.last is built when read: a tick's six UpdateInfo are skipped when nobody looks.
        self.stats = DeferredStats()
        self.dyn = DynamicsModel(robot)
        self.contacts = ContactDetector(robot, config)
        self.compliance = SoleCompliance(config)
        self.nv = robot.nv
        self.nx = 2 * robot.nv
        c = config
        # The biases (after x, before the anchors): the base wrench (nw = 6,
        # dynamics.base_wrench_bias), then the accelerometer's (3, dynamics.accel_bias).
        self.nw = 6 if bool(c['dynamics.base_wrench_bias']) else 0
        self.nb = self.nw + (3 if bool(c['dynamics.accel_bias']) else 0)
        self.na = self.nx + self.nb          # first anchor coordinate
        self.n = self.na + 6 * len(FEET)
        self.gate = float(c['filter.nis_gate'])
        self.max_dt = min(float(c['time.max_dt']), float(c['dynamics.max_step']))
        self.max_gap = float(c['dynamics.max_gap'])
        self.gap_noise = float(c['dynamics.gap_accel_noise'])
        self.model_noise = float(c['filter.dynamics_model_noise'])
        self.torque_sigma = float(c['joints.torque_noise'])
        self.force_sigma = float(c['feet.force_noise'])
        self.foot_torque_sigma = float(c['feet.torque_noise'])
        self.max_force = float(c['feet.max_force'])
        self.gyro_density = float(c['imu.gyro_noise'])
        self.gyro_floor = float(c['imu.gyro_bias_prior'])
        self.accel_density = float(c['imu.accel_noise'])
        self.accel_model = float(c['dynamics.accel_model_noise'])
        self.jq_sigma = float(c['joints.position_noise'])
        self.jv_sigma = float(c['joints.velocity_noise'])
        self.foot_v_sd = np.array([c['dynamics.foot_velocity_noise']] * 3
                                  + [c['dynamics.foot_angular_velocity_noise']] * 3)
        self.foot_pose_var = kinematics_sd(c) ** 2
        # While the encoders are silent the soles come from bridged legs, not from encoders.
        self._outage_pose_var = np.maximum(self.foot_pose_var,
                                           float(c['dynamics.outage_pose_noise']) ** 2)
        def bias_variances(force: str, torque: str, accel: str) -> np.ndarray:
            """Per bias coordinate: the squares of these keys' values (force, torque, accel)."""
            sd = [c[force]] * 3 + [c[torque]] * 3
            return np.square(sd[:self.nw] + [c[accel]] * (self.nb - self.nw))

        self._bias_walk_var = bias_variances('dynamics.base_force_walk',
                                             'dynamics.base_torque_walk', 'imu.accel_bias_walk')
        self._bias_var = bias_variances('dynamics.base_force_sigma', 'dynamics.base_torque_sigma',
                                        'imu.accel_bias_prior')
        self.anchor_walk_var = np.array([c['dynamics.anchor_position_walk'] ** 2] * 2
                                        + [c['dynamics.anchor_height_walk'] ** 2]
                                        + [c['dynamics.anchor_orientation_walk'] ** 2] * 2
                                        + [c['dynamics.anchor_yaw_walk'] ** 2])
        self.ground_tilt_var = float(c['contact.ground_tilt_std']) ** 2
        # Slip of the robot over a single support (world x, y, yaw), added at each lift-off.
        self.support_var = support_variance(c)
        self._att_var = float(c['dynamics.init_attitude_sigma']) ** 2
        self._vel_var = float(c['dynamics.init_velocity_sigma']) ** 2
        self.encoder_gap = float(c['dynamics.encoder_gap'])
        self.outage_walk_var = float(c['dynamics.outage_anchor_walk']) ** 2
        self.use_foot_pose = bool(c['dynamics.foot_pose'])
        # A stance anchor starts once the loaded sole is at rest (its foot_velocity NIS).
        self.anchor_at_rest = bool(c['dynamics.anchor_at_rest'])
        self._rest_gate = chi2_gate(self.gate, 6)
        # An encoder group failing its gate is isolated channel by channel (core.
        # dynamics_kernels.fuse): each row against the 1-dof quantile of the same gate.
        self._row_gate = chi2_gate(self.gate, 1)
        self.settle_time = float(c['dynamics.anchor_settle_time'])
        # Below this normal force a stance anchor ends (the sole rolls onto its toe).
        self.release_force = (float(c['dynamics.anchor_release_threshold']) * robot.mass
                              * robot.gravity)
        self.relinearise = bool(c['dynamics.relinearise_process'])
        self.init_duration = float(c['init.duration'])
        nv, nj = robot.nv, robot.nj
        self._joint_shape = (nj,)
        self._sole_to_joint = self.dyn._sole_to_joint
        # Sole-to-patch placement of each foot (SoleCompliance.patch_se3), reused per update.
        self._patch_X = {f: pin.SE3.Identity() for f in FEET}
        self._all_joints = np.arange(robot.nj)
        self._jq_sel = np.arange(6, nv)
        self._jv_sel = np.arange(nv + 6, 2 * nv)
        self._jq_var = np.full(nj, self.jq_sigma ** 2)
        self._jv_var = np.full(nj, self.jv_sigma ** 2)
        self._index_cache: dict[tuple[str, ...], np.ndarray] = {}
        self._layouts: dict[tuple, _Layout] = {}
        self._last_layout: _Layout | None = None
        # Structure of the transition: a free-flyer root and one-coordinate joints make
        # dIntegrate the identity on the joints, so F is propagated by blocks.
        joints = robot.model.joints
        self._structured = (joints[1].shortname() == 'JointModelFreeFlyer'
                            and joints[1].idx_v == 0
                            and all(j.nq == 1 and j.nv == 1 for j in joints[2:]))
        # The root joint alone, for its 6x6 dIntegrate blocks (the joints' blocks are I).
        self._root_model = pin.Model()
        self._root_model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), 'root')
        self._bXj = robot.jMb.inverse().toActionMatrix()  # root-joint twist -> base twist
        self._root_is_base = robot.jMb.isIdentity(0.0)   # base frame = root joint frame
        # Work buffers of the compiled kernels (core/dynamics_kernels.py), reused every tick.
        nf = len(FEET)
        self._ev = Evaluation(self.dyn.data, nv, self.dyn.sole_frames)
        self._a_dq = np.zeros((nv, nv))        # ABA derivatives kept for the next propagation
        self._a_dv = np.zeros((nv, nv))
        self._q_in_buf = np.zeros((nv, nv))
        # d a / d bias: the base columns of M^-1 for the wrench, zero for the accelerometer's.
        self._a_db = np.zeros((nv, self.nb))
        self._Hd = np.zeros((6 + 12 * nf, self.n))
        self._Ra = np.zeros((3, 3))
        self._dx = np.zeros(self.n)
        self._u = np.zeros(nv)                 # the propagation step's v+ dt
        self._zero3 = np.zeros(3)
        self._pose_h = np.zeros((nf, 6))
        self._pose_Jl = np.zeros((nf, 6, 6))
        self._pose_Ad = np.zeros((nf, 6, 6))
        self._wrench_sd = np.array([self.force_sigma] * 3 + [self.foot_torque_sigma] * 3)
        self._foot_v_var = self.foot_v_sd ** 2
        self._enc_var = np.concatenate([self._jq_var, self._jv_var])
        # Per coordinate: the base's (filter.dynamics_model_noise), the joints'.
        self._model_var = np.array([self.model_noise ** 2] * 6
                                   + [float(c['dynamics.joint_model_noise']) ** 2] * (nv - 6))
        # Random walk of the bias and of each set of active anchors (zero for an inactive one).
        self._walk = {}
        for mask in range(2 ** nf):
            walk = np.zeros(self.nb + 6 * nf)
            walk[:self.nb] = self._bias_walk_var
            for i in range(nf):
                if mask >> i & 1:
                    walk[self.nb + 6 * i:self.nb + 6 * i + 6] = self.anchor_walk_var
            self._walk[mask] = walk
        # Dynamics inputs, updated as samples arrive: tau (nv,) and fext in the joint frames.
        self._tau_in = np.zeros(nv)
        self._fext = pin.StdVec_Force()
        self._fext.extend([pin.Force.Zero() for _ in range(robot.model.njoints)])
        joint_ids = [f.joint_id for f in robot.feet.values()]
        # Views of each foot joint's force (a StdVec element's vector aliases it); with two
        # feet on one joint their forces add up, and fext is rebuilt as a whole instead.
        self._fext_views = ({foot: self._fext[f.joint_id].vector for foot, f in
                             robot.feet.items()} if len(set(joint_ids)) == len(joint_ids)
                            else None)
        self.timings = TickTimings()
        # Clock of the per-phase timings: wall time; time.thread_time gives CPU time (useful
        # on a machine shared with other work).
        self.clock = time.perf_counter
        self.reseeded = 0        # joints re-seeded after a lock-out (_reseed_locked_out), ever
        self.reset()

    # --- Estimator interface ---

    def reset(self) -> None:
        """Forget the state; the filter re-initialises from the next samples at rest."""
        self.q: np.ndarray | None = None
        self.v = np.zeros(self.nv)
        self.P = np.zeros((self.n, self.n))
        self.t = -math.inf
        self.anchors: dict[str, pin.SE3 | None] = {f: None for f in FEET}
        # Loaded soles found at rest after the last update (dynamics.anchor_at_rest).
        self._at_rest = dict.fromkeys(FEET, False)
        self._rest_since: dict[str, float | None] = dict.fromkeys(FEET)
        self._tau_in[:] = 0.0
        # The biases (nb,): the base wrench (written into the base coordinates of _tau_in),
        # then the accelerometer's (a view of it for the measurement kernel).
        self.bias = np.zeros(self.nb)
        self._accel_bias = self.bias[self.nw:]
        # The last valid joint torques (nj,): a view of the dynamics input tau (updated in
        # place by process_joints).
        self.tau = self._tau_in[6:]
        self._have_tau = False   # no initialisation before the first measured torques
        self.wrenches = {f: np.zeros(6) for f in FEET}
        for jid in range(len(self._fext)):
            self._fext[jid] = pin.Force.Zero()
        self._joints: JointSample | None = None
        self._outage = False     # the joint encoders silent for over encoder_gap
        self._pending_imu: ImuSample | None = None
        self._pending_joints: JointSample | None = None
        self._dt_imu = 1e-3
        self._init_acc: list[np.ndarray] = []
        self._init_t0: float | None = None
        self._lin: Linearisation | None = None
        self._q_in: np.ndarray | None = None
        self._warned_tau = False
        # Since when each joint's encoder rows have been dropped by the isolation (NaN: not).
        self._isolated_since = np.full(self.robot.nj, np.nan)
        self._any_isolated = False
        self._phases = dict.fromkeys(TIMING_PHASES, 0.0)
        self.contacts.reset()
        self.compliance.reset()
        self.stats.contacts = dict(self.contacts.state)

    def process_imu(self, imu: ImuSample) -> None:
        """Fuse the previous tick's measurements, then propagate the dynamics to ``imu.t``."""
        gyro, accel = imu.gyro, imu.accel
        if plain_vector(gyro) and plain_vector(accel):
            sample_ok = all_finite(gyro, accel)    # one compiled check
        else:
            sample_ok = bool(np.isfinite(gyro).all() and np.isfinite(accel).all())
        if not (sample_ok and math.isfinite(imu.t)):
            self.stats.rejected['imu_input'] += 1
            return
        if self.q is None:
            self._accumulate_init(imu)
            return
        t0 = self.clock()
        phases = self._phases
        self._fuse_pending(phases)
        dt_total = imu.t - self.t
        if dt_total > 0.0:
            # Whether P's diagonal is finite, when the propagation knows (else None).
            p_finite: bool | None = None
            steps = max(1, math.ceil(dt_total / self.max_dt - 1e-9))
            outage = self._encoders_silent(imu.t)
            if outage and not self._outage:
                self.stats.events.append(
                    (imu.t, f'joint encoders silent for {imu.t - self._joints.t:.3f} s: the '
                            'dynamics is bridged at constant velocity until they return'))
            self._outage = outage
            if dt_total > self.max_gap or outage:
                # Torques and wrenches are stale (an IMU gap), or the torques and the joint
                # states are (the encoders' JointState is silent): without them the dynamics
                # of a standing robot is an unstable pendulum, so the interval is bridged at
                # constant velocity, with the gap's acceleration noise.
                if dt_total > self.max_gap:
                    self.stats.events.append((imu.t, f'IMU interval of {dt_total:.3f} s '
                                              'bridged at constant velocity'))
                for _ in range(steps):
                    self._bridge(dt_total / steps)
                self._lin = None
                self._q_in = None
            else:
                self._dt_imu = dt_total
                p_finite = True
                for _ in range(steps):
                    ok = self._propagate(dt_total / steps, phases)
                    p_finite = None if ok is None or p_finite is None else p_finite and ok
            self.t = imu.t
            if p_finite is None:
                p_finite = bool(np.isfinite(self.P.diagonal()).all())
            # (self.v is always a contiguous float64 vector of the filter's own.)
            if not (p_finite and finite(self.v)):
                self.stats.events.append((imu.t, 'non-finite state after propagation: filter '
                                          'reset'))
                self.reset()
                return
        self._pending_imu = imu
        phases['total'] += self.clock() - t0
        self.timings.add(phases)
        for p in TIMING_PHASES:     # TickTimings.add copied the values
            phases[p] = 0.0

    def process_joints(self, joints: JointSample) -> None:
        """Take encoder readings: torques become the dynamics input, q and v measurements."""
        shape = self._joint_shape
        jq, jv, tau = joints.q, joints.v, joints.tau
        if jq.shape != shape or jv.shape != shape or not (
                all_finite(jq, jv) if plain_vector(jq) and plain_vector(jv)
                else np.isfinite(jq).all() and np.isfinite(jv).all()):
            self.stats.rejected['joints_input'] += 1
            return
        if (tau is not None and tau.shape == shape
                and (finite(tau) if plain_vector(tau) else np.isfinite(tau).all())):
            self.tau[:] = tau      # self.tau is a view of the dynamics input _tau_in
            self._have_tau = True
        else:
            self.stats.rejected['joint_torques'] += 1
            if not self._warned_tau:
                self._warned_tau = True
                self.stats.events.append((joints.t, 'joint torques missing or invalid: the '
                                          'dynamics model holds the last valid torques (and '
                                          'does not initialise before it has some)'))
        last = self._joints
        self._joints = joints
        if self.q is not None:
            if last is not None and joints.t - last.t > self.encoder_gap:
                self._reseed_joints(joints, joints.t - last.t)
            self._pending_joints = joints

    def covariance_sizes(self) -> tuple[int, int, int, int, tuple[int, ...], int] | None:
        """Return the sizes of the last tick's covariance work (None before an update).

        (n, nv, nb, active, stages, dense_reads): the error-state size that the propagation
        carries, nv, the bias coordinates (which the dynamics rows of F read too), the active
        error-state size of the update, the rows of each of its sequential stages (the dense
        rows, then each encoder group), as ``fuse`` applies them when every group passes its
        gate, and the dense rows' reads: the sum over the dense groups of rows x the active
        columns where the group's Jacobian is nonzero in the last update (``fuse`` multiplies
        H P, H P H^T and H A over those columns only). The benchmark times the
        linear-algebra floor at these sizes.
        """
        lay = self._last_layout
        if lay is None:
            return None
        nsel = lay.sel_start.size
        sel = [int(lay.sel_off[g + 1] - lay.sel_off[g]) for g in range(nsel)]
        dense = lay.m - lay.ms
        a = int(lay.idx.size)
        off = lay.dense_off
        reads = sum(int(off[g + 1] - off[g])
                    * int(np.count_nonzero(self._Hd[off[g]:off[g + 1], :a].any(axis=0)))
                    for g in range(off.size - 1))
        return (self.n, self.nv, self.nb, a, tuple(([dense] if dense else []) + sel), reads)

    def _encoders_silent(self, t: float) -> bool:
        """Return whether the joint encoders have been silent at ``t`` for over encoder_gap."""
        return self._joints is not None and t - self._joints.t > self.encoder_gap

    def _reseed_joints(self, joints: JointSample, silence: float) -> None:
        """Restart the joint coordinates from encoders that return after a silence.

        Without encoders the joints follow the forward dynamics with held torques, which for
        a standing robot drifts away within a second; gating the returning encoders against
        that prediction would reject them for hundreds of ticks. The joint positions and
        velocities are set to the readings with the encoder noise as their covariance and no
        correlation. The anchors, which followed the drifting legs meanwhile, are dropped: the
        next update starts them again from the base estimate and the encoders, as at a
        touch-down (flat-ground prior included). The base estimate is kept, its attitude and
        twist variances grow by their initial ones.
        """
        nv = self.nv
        self._reseed_joint_states(joints, self._all_joints)
        P = self.P
        for i, foot in enumerate(FEET):
            if self.anchors[foot] is not None:
                self.anchors[foot] = None
                k = self.na + 6 * i
                P[k:k + 6, :] = 0.0
                P[:, k:k + 6] = 0.0
            # The soles stood still under the silent legs: no impact to wait out, the loaded
            # ones anchor again at the next update (dynamics.anchor_at_rest).
            self._at_rest[foot] = True
            self._rest_since[foot] = -math.inf
        # The base followed those legs too: its attitude and twist get their initial
        # uncertainty back, so that the new anchors' ground prior and the encoders can
        # correct them instead of being gated out.
        P.reshape(-1)[3 * (self.n + 1):6 * (self.n + 1):self.n + 1] += self._att_var
        P.reshape(-1)[nv * (self.n + 1):(nv + 6) * (self.n + 1):self.n + 1] += self._vel_var
        self._outage = False     # the encoders are back: the accelerometer counts again
        self.stats.events.append((joints.t, f'joint encoders back after {silence:.3f} s: '
                                  'joint positions and velocities re-seeded from them, feet '
                                  're-anchored'))

    def _reseed_joint_states(self, joints: JointSample, idx: np.ndarray) -> None:
        """Set joints ``idx`` to their encoder readings, with the encoder noise, uncorrelated."""
        nv, P = self.nv, self.P
        self.q[7 + idx] = joints.q[idx]
        self.v[6 + idx] = joints.v[idx]
        for cols, var in ((6 + idx, self.jq_sigma ** 2), (nv + 6 + idx, self.jv_sigma ** 2)):
            P[cols, :] = 0.0
            P[:, cols] = 0.0
            P[cols, cols] = var

    def _fuse_pending(self, phases: dict[str, float]) -> None:
        """Fuse the pending measurements, then the flat-ground prior of new anchors."""
        if self._pending_imu is None and self._pending_joints is None:
            return
        unanchored = [f for f in FEET if self.anchors[f] is None]
        self._update(phases)
        if not unanchored or self.q is None or self.ground_tilt_var <= 0.0:
            return
        new = [f for f in unanchored if self.anchors[f] is not None]
        if new:
            t0 = self.clock()
            self._ground_prior(new)
            phases['linear_algebra'] += self.clock() - t0

    def _ground_prior(self, feet: list[str]) -> None:
        """Apply the flat-ground prior to anchors started at this touch-down: soles level.

        A sequential update after the tick's batch (exact for independent measurements). The
        sole normal n = R exp3(d) e_z ~ R e_z - R [e_z]x d, d the anchor's rotation error; its
        horizontal part is measured as 0 with ``contact.ground_tilt_std``, gated like any
        group, so a sole landing on a slope is not forced level.
        """
        na, n = self.na, self.n
        H = np.zeros((2 * len(feet), n))
        res = np.empty(2 * len(feet))
        for k, foot in enumerate(feet):
            R = self.anchors[foot].rotation
            c = na + 6 * FEET.index(foot) + 3
            H[2 * k:2 * k + 2, c:c + 3] = -(R @ _SKEW_EZ)[:2]
            res[2 * k:2 * k + 2] = -R[:2, 2]
        dx, info = kalman_update(self.P, H, res, np.diag(np.full(res.size, self.ground_tilt_var)),
                                 'ground', self.gate)
        self.stats.record(info)
        if dx is not None:
            active = [f for f in FEET if self.anchors[f] is not None]
            self._apply(dx[self._active_index(active)], active)

    def process_wrench(self, wrench: WrenchSample) -> None:
        """Take a foot wrench: dynamics input and contact detection.

        A wrench that is not two 3-vectors, not finite, of an unknown foot or with a force
        above ``feet.max_force`` is rejected and counted under 'wrench_input'.
        """
        force, torque = wrench.force, wrench.torque
        if (plain_vector(force) and plain_vector(torque)
                and force.shape == _SHAPE3 and torque.shape == _SHAPE3):
            # As Python floats from here on (cheaper than numpy scalars and slices).
            fx, fy, fz = force.tolist()
            tx, ty, tz = torque.tolist()
        elif np.shape(force) != _SHAPE3 or np.shape(torque) != _SHAPE3:
            self.stats.rejected['wrench_input'] += 1
            return
        else:
            w = np.empty(6)
            w[:3] = force
            w[3:] = torque
            fx, fy, fz, tx, ty, tz = w.tolist()
        foot = wrench.foot
        # A sum of finite values is finite unless it overflows: then each value is checked.
        if (foot not in self.wrenches
                or not (math.isfinite(fx + fy + fz + tx + ty + tz)
                        or all(map(math.isfinite, (fx, fy, fz, tx, ty, tz))))
                or not math.sqrt(fx * fx + fy * fy + fz * fz) <= self.max_force):
            self.stats.rejected['wrench_input'] += 1
            return
        w = self.wrenches[foot] = np.array((fx, fy, fz, tx, ty, tz))
        sole = self.compliance
        if sole.enabled or sole.creep_enabled:
            sole.set_wrench_values(foot, fx, fy, fz, tx, ty, tz)
        views = self._fext_views
        if views is not None:
            # (ndarray.dot: np.dot's product without its dispatch, a third of a microsecond)
            self._sole_to_joint[foot].dot(w, out=views[foot])
        else:
            for jid, f in enumerate(self.dyn.external_forces(self.wrenches)):
                self._fext[jid] = f
        if self.contacts.update_force(foot, wrench.t, fz):
            state = self.contacts.in_contact(foot)
            self.stats.events.append(
                (wrench.t, f'{foot} foot {"touch-down" if state else "lift-off"}'))
            self.stats.contacts = self.contacts.state

    def estimate(self) -> BaseState | None:
        """Return the base estimate after fusing the measurements received so far."""
        if self.q is None:
            return None
        if self._pending_imu is not None or self._pending_joints is not None:
            # The update's time counts towards the tick that the next IMU sample closes.
            t0 = self.clock()
            self._fuse_pending(self._phases)
            self._phases['total'] += self.clock() - t0
        if self.q is None:
            return None
        return self._base_state()

    # --- initialisation ---

    def _accumulate_init(self, imu: ImuSample) -> None:
        if self._joints is None or not self._have_tau:
            return
        if self._init_t0 is None:
            self._init_t0 = imu.t
        self._init_acc.append(np.asarray(imu.accel, float))
        if imu.t - self._init_t0 + self._dt_imu * 0.5 < self.init_duration:
            if len(self._init_acc) >= 2:
                self._dt_imu = (imu.t - self._init_t0) / (len(self._init_acc) - 1)
            return
        self.initialise(imu.t, self._joints.q, np.mean(self._init_acc, axis=0))

    def initialise(self, t: float, joint_q: np.ndarray, accel: np.ndarray) -> None:
        """Initialise at rest: tilt from the specific force, yaw and position from the config.

        Args:
            t: Stamp [s].
            joint_q: Joint positions [rad] (nj,).
            accel: Mean specific force at rest [m/s^2, IMU frame] (3,).

        """
        robot, model, data = self.robot, self.robot.model, self.dyn.data
        cfg = self.config
        q = robot.configuration(pin.SE3.Identity(), joint_q)
        pin.framesForwardKinematics(model, data, q)
        bMi = robot.base_placement(q).actInv(data.oMf[robot.imu_frame_id])
        up_b = bMi.rotation @ accel
        norm = np.linalg.norm(up_b)
        if not math.isfinite(norm) or norm < 0.5 * robot.gravity:
            self.stats.events.append((t, 'initialisation: specific force too small '
                                      'to level the base; waiting'))
            self._init_acc.clear()
            self._init_t0 = None
            return
        up_b /= norm
        roll = math.atan2(up_b[1], up_b[2])
        pitch = math.atan2(-up_b[0], math.hypot(up_b[1], up_b[2]))
        R = pin.rpy.rpyToMatrix(roll, pitch, float(cfg['init.yaw']))
        pos = np.array(cfg['init.position'], float)
        oMb = pin.SE3(R, np.zeros(3) if pos[2] < 0 else pos)
        q = robot.configuration(oMb, joint_q)
        if pos[2] < 0:
            pin.framesForwardKinematics(model, data, q)
            z = min(data.oMf[f.frame_id].translation[2] for f in robot.feet.values())
            oMb.translation = np.array([pos[0], pos[1], -z])
            q = robot.configuration(oMb, joint_q)
        nv = self.nv
        c = cfg
        var = np.zeros(self.n)
        var[0:3] = c['dynamics.init_position_sigma'] ** 2
        var[3:5] = c['dynamics.init_attitude_sigma'] ** 2
        var[5] = c['dynamics.init_yaw_sigma'] ** 2
        var[6:nv] = self.jq_sigma ** 2
        var[nv:nv + 6] = c['dynamics.init_velocity_sigma'] ** 2
        var[nv + 6:2 * nv] = max(self.jv_sigma, 1e-4) ** 2
        var[self.nx:self.na] = self._bias_var
        self.bias[:] = 0.0
        self._tau_in[:6] = 0.0
        self.q = q
        self.v = np.zeros(nv)
        self.P = np.diag(var)
        self.t = t
        self.anchors = {f: None for f in FEET}
        # The robot stood still over init.duration: its loaded soles have settled.
        self._at_rest = dict.fromkeys(FEET, True)
        self._rest_since = dict.fromkeys(FEET, -math.inf)
        self._pending_imu = None
        self._pending_joints = None
        self.stats.events.append((t, 'initialised at rest'))

    # --- propagation and update ---

    def _propagate(self, dt: float, phases: dict[str, float]) -> bool | None:
        """Propagate the state and P by one step; return whether P's diagonal is finite."""
        t0 = self.clock()
        q, v = self.q, self.v
        dyn = self.dyn
        if self.relinearise or self._lin is None or self._q_in is None:
            ev = self._ev
            dyn.evaluate(q, v, self._tau_in, self._fext, ev)
            a = dyn.data.ddq.copy()
            np.copyto(self._a_dq, ev.a_dq)
            np.copyto(self._a_dv, ev.a_dv)
            np.copyto(self._a_db[:, :self.nw], ev.minv[:, :self.nw])
            input_covariance(self._q_in_buf, ev.minv, ev.foot_jac, self.torque_sigma,
                             self._wrench_sd)
            q_in = self._q_in_buf
        else:
            # ABA derivatives of the predicted state (from this tick's update), the mean and
            # dIntegrate at the corrected one: the difference is of the order of one correction.
            a = pin.aba(dyn.model, dyn.data, q, v, self._tau_in, self._fext)
            q_in = self._q_in
        t1 = self.clock()
        v1 = np.empty(self.nv)
        u = self._u
        velocity_step(v, a, dt, v1, u)     # v + a dt and its step (v + a dt) dt
        if self._structured:
            root = self._root_model
            # Both of the root's dIntegrate blocks (d/dq, d/du) from one call.
            dq_root, du_root = pin.dIntegrate(root, q[:7], u[:6])
            finite = propagate_covariance(self.P, self._a_dq, self._a_dv, self._a_db, q_in,
                                          dq_root, du_root, dt, self._model_var,
                                          self._walk_now())
        else:
            # Noise of v+ (inputs through M^-1 and J^T, plus model noise), mapped by L = [B; I].
            Qv = (dt * dt) * q_in
            Qv.reshape(-1)[::self.nv + 1] += self._model_var * dt
            self._propagate_dense(q, v, a, Qv, dt)
            self._add_walk(dt)
            finite = None
        self.q = pin.integrate(dyn.model, q, u)
        self.v = v1
        self._lin = None
        if self.compliance.creep_enabled:
            self._creep_anchors(dt)
        phases['dynamics_derivatives'] += t1 - t0
        phases['linear_algebra'] += self.clock() - t1
        return finite

    def _propagate_dense(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, Qv: np.ndarray,
                         dt: float) -> None:
        """Propagate P through the dense transition F (any joint types)."""
        F, L = self.dyn.transition_at(q, v, a, self._a_dq, self._a_dv, dt)
        nv, nx, na, P = self.nv, self.nx, self.na, self.P
        B = L[:nv]
        BQ = B @ Qv
        # The bias reaches v+ through M^-1 dt, and q+ through B: columns L M^-1_b dt.
        F = np.hstack((F, L @ (self._a_db * dt)))
        FP = F @ P[:na]
        Pxx = FP[:, :na] @ F.T
        Pxx[:nv, :nv] += BQ @ B.T
        Pxx[:nv, nv:] += BQ
        Pxx[nv:, :nv] += BQ.T
        Pxx[nv:, nv:] += Qv
        P[:nx, :nx] = 0.5 * (Pxx + Pxx.T)
        P[:nx, nx:] = FP[:, nx:]
        P[nx:, :nx] = FP[:, nx:].T

    def _bridge(self, dt: float) -> None:
        """Propagate one step at constant velocity with the gap's acceleration noise."""
        model, nv, nx, P = self.robot.model, self.nv, self.nx, self.P
        u = self.v * dt
        B = pin.dIntegrate(model, self.q, u, pin.ArgumentPosition.ARG1) * dt
        F = np.eye(nx)
        F[:nv, :nv] = pin.dIntegrate(model, self.q, u, pin.ArgumentPosition.ARG0)
        F[:nv, nv:] = B
        self.q = pin.integrate(model, self.q, u)
        qv = self.gap_noise ** 2 * dt
        FP = F @ P[:nx]
        Pxx = FP[:, :nx] @ F.T
        Pxx[:nv, :nv] += qv * (B @ B.T)
        Pxx[:nv, nv:] += qv * B
        Pxx[nv:, :nv] += qv * B.T
        Pxx[nv:, nv:][np.diag_indices(nv)] += qv
        P[:nx, :nx] = 0.5 * (Pxx + Pxx.T)
        P[:nx, nx:] = FP[:, nx:]
        P[nx:, :nx] = FP[:, nx:].T
        self._add_walk(dt)
        if self.compliance.creep_enabled:
            self._creep_anchors(dt)

    def _walk_now(self) -> np.ndarray:
        """Return the random-walk densities of the bias and anchors for the active anchors."""
        # The mask of __init__'s table: bit i for FEET[i] = ('left', 'right')[i] anchored.
        return self._walk[(self.anchors['left'] is not None)
                          + 2 * (self.anchors['right'] is not None)]

    def _add_walk(self, dt: float) -> None:
        """Add the random walk of the bias and of the active anchors over ``dt`` to P."""
        k = self.nx
        self.P.reshape(-1)[k * (self.n + 1)::self.n + 1] += self._walk_now() * dt

    def _creep_anchors(self, dt: float) -> None:
        """Move the stance anchors by their soles' creep over ``dt`` [s] (``SoleCompliance``).

        A known input in the anchor's own frame, anchor <- anchor exp6(creep dt): the anchor
        error (a right perturbation) is carried along, so P is left as it is.
        """
        anchors, creep = self.anchors, self.compliance.creep
        for foot, anchor in anchors.items():
            if anchor is not None:
                anchors[foot] = anchor * pin.exp6(creep(foot) * dt)

    def _update(self, phases: dict[str, float]) -> None:
        imu, joints = self._pending_imu, self._pending_joints
        if imu is None and joints is None:
            return
        self._pending_imu = self._pending_joints = None
        t0 = self.clock()
        ev = self._ev
        self.dyn.evaluate(self.q, self.v, self._tau_in, self._fext, ev)
        self._q_in = None
        if self.nw:
            np.copyto(self._a_db[:, :self.nw], ev.minv[:, :self.nw])
        t1 = self.clock()
        self._update_anchors(ev)
        anchors = self.anchors
        active = [f for f in FEET if anchors[f] is not None]
        stance = active       # the anchored soles are the ones held still
        pose_feet = active if stance and self.use_foot_pose else []
        key = (joints is not None, imu is not None, tuple(stance), tuple(active),
               len(pose_feet))
        lay = self._layouts.get(key)
        if lay is None:
            lay = self._layouts[key] = self._layout(joints is not None, imu is not None, stance,
                                                    active, pose_feet)
        self._last_layout = lay
        r = np.empty(lay.m)     # fresh: the groups' UpdateInfo keep views of r and S_out
        var = lay.var
        nj = self.robot.nj
        if joints is not None:
            # Encoders measure error-state coordinates directly (H = rows of I): slices.
            np.subtract(joints.q, self.q[7:], out=r[:nj])
            np.subtract(joints.v, self.v[6:], out=r[nj:2 * nj])
            # (var[:2 nj], the encoders' noise, is constant: written with the layout.)
        sole = self.compliance
        for k, foot in enumerate(pose_feet):
            E = anchors[foot].actInv(ev.oMf[foot])
            self._pose_Ad[k] = E.toActionMatrixInverse()
            if sole.enabled:
                # The anchor is the ground patch; the sole is tilted on it by its torque:
                # predicted sole anchor X^-1, so E = X anchor^-1 oMf (and d/d anchor as above).
                E = sole.patch_se3(foot, self._patch_X[foot]) * E
            self._pose_h[k] = pin.log6(E).vector
            self._pose_Jl[k] = pin.Jlog6(E)
        ms = lay.ms
        if imu is not None:
            rate = 1.0 / self._dt_imu
            gyro, accel = contiguous_pair(imu.gyro, imu.accel)   # one compiled kernel
            gyro_var = self.gyro_density ** 2 * rate + self.gyro_floor ** 2
            accel_var = self.accel_density ** 2 * rate + self.accel_model ** 2
            if self._outage:
                # The predicted specific force needs the joint accelerations, which the
                # bridged dynamics does not know: the accelerometer says next to nothing.
                accel_var += self.gap_noise ** 2 * rate
        else:
            gyro = accel = self._zero3
            gyro_var = accel_var = 0.0
        measure(self._Hd, r[ms:], var[ms:], self._Ra, self._q_in_buf, imu is not None,
                gyro, accel, gyro_var, accel_var, self.v, ev.imu_a, ev.R_oi, self.dyn.gravity,
                ev.imu_v_dq, ev.imu_a_dq, ev.imu_a_dv, ev.imu_jac, ev.a_dq, ev.a_dv, ev.minv,
                ev.foot_v_dq, ev.foot_jac, self.nw, self._accel_bias, lay.stance,
                lay.pose_feet, lay.pose_col,
                self._pose_h, self._pose_Jl, self._pose_Ad, self._foot_v_var,
                self._outage_pose_var if self._outage else self.foot_pose_var,
                self.torque_sigma, self._wrench_sd, self._a_dq, self._a_dv,
                # A stance sole's measured velocity is its creep, not zero.
                sole.creep_enabled, sole.rates)
        if imu is not None:
            # Input noise of this state, for the next propagation (with the ABA derivatives).
            self._q_in = self._q_in_buf
        t2 = self.clock()
        dx = self._dx
        S_out = np.empty(lay.s_size)
        nis, ok, rows = lay.nis, lay.ok, lay.rows
        status = fuse(self.P, lay.idx, lay.full, r, var, lay.thr, self._row_gate,
                      lay.sel_start, lay.sel_off, self._Hd, lay.dense_off, self._Ra, lay.ra_row,
                      dx, nis, ok, rows, S_out)
        stats = self.stats
        # EstimatorStats.record, inlined: the Counters now, the groups' last updates (views of
        # this tick's r and S_out) when stats.last is read (DeferredStats).
        nis_l, ok_l, rows_l = nis.tolist(), ok.tolist(), rows.tolist()
        whole = rows_l == lay.sizes              # every group applied with all its rows
        if whole and False not in ok_l:
            stats.accepted.update(lay.names)      # every group applied whole
        else:
            accepted, rejected = stats.accepted, stats.rejected
            for name, g_ok, g_rows, m in zip(lay.names, ok_l, rows_l, lay.sizes, strict=True):
                (accepted if g_ok else rejected)[name] += 1
                if g_ok and g_rows < m:
                    stats.isolated[name] += m - g_rows
        stats.defer_last(lay.names, _group_infos, (lay.spans, r, S_out, nis_l, ok_l))
        if status == STATUS_SINGULAR:
            self.stats.rejected['batch'] += 1
        t3 = self.clock()
        if status == STATUS_UPDATED or status == STATUS_NON_FINITE:
            self._apply(dx[:lay.idx.size], active, status == STATUS_UPDATED)
        if joints is not None and self.q is not None and not whole:
            self._reseed_locked_out(self._isolated_joints(lay, r, S_out, rows_l), joints)
        elif self._any_isolated:
            self._isolated_since[:] = np.nan
            self._any_isolated = False
        if self.anchor_at_rest and self.q is not None:
            self._check_rest(ev.foot_v_dq, ev.foot_jac)
        phases['dynamics_derivatives'] += t1 - t0
        phases['measurement_jacobians'] += t2 - t1
        phases['linear_algebra'] += t3 - t2
        self._lin = ev

    def _isolated_joints(self, lay: _Layout, r: np.ndarray, S_out: np.ndarray,
                         rows: list[int]) -> np.ndarray:
        """Return which joints had an encoder row dropped by the isolation this update (nj,)."""
        out = np.zeros(self.robot.nj, dtype=np.bool_)
        for g in range(2):       # the encoder groups lead the layout
            _, ro, re, so, se, _, m = lay.spans[g]
            if rows[g] < m:
                prior = S_out[so:se].reshape(m, m).diagonal()
                out |= r[ro:re] * r[ro:re] > self._row_gate * prior
        return out

    def _reseed_locked_out(self, out: np.ndarray, joints: JointSample) -> None:
        """Re-seed the joints whose encoder rows the isolation has dropped for encoder_gap.

        A row dropped because its encoder glitched passes again when the glitch ends; a row
        dropped because the joint's state has left the encoder (a process noise set too
        small) never does: its residual keeps growing, its variance only by the process
        noise. Such a joint runs open loop on the forward dynamics, as during an encoder
        outage, and is restarted from its encoder as after one (``_reseed_joints``, this
        joint only): position and velocity set to the readings, their covariance the encoder
        noise, uncorrelated.

        Args:
            out: Which joints had an encoder row dropped in this update (nj,).
            joints: The encoder sample of this update.

        """
        since = self._isolated_since
        since[~out] = np.nan
        since[out & np.isnan(since)] = joints.t
        self._any_isolated = bool(out.any())
        due = np.flatnonzero(out & (joints.t - since > self.encoder_gap))
        if due.size == 0:
            return
        self._reseed_joint_states(joints, due)
        since[due] = np.nan
        if not self.reseeded:
            names = [self.robot.joint_names[i] for i in due.tolist()]
            self.stats.events.append((joints.t, f'joints {names} locked out of their encoders '
                                      '(rows isolated for longer than dynamics.encoder_gap): '
                                      're-seeded from them (a process noise set too small, '
                                      'e.g. joints.torque_noise?); counted in reseeded'))
        self.reseeded += due.size

    def _layout(self, joints: bool, imu: bool, stance: list[str], active: list[str],
                pose_feet: list[str]) -> _Layout:
        """Return the row and group layout of an update with these measurements (cached)."""
        nv, nj = self.nv, self.robot.nj
        groups: list[tuple[str, int]] = []
        sel_start = []
        if joints:
            groups += [('joint_position', nj), ('joint_velocity', nj)]
            sel_start = [6, nv + 6]
        dense = []
        if imu:
            dense += [('gyro', 3), ('accel', 3)]
        if stance:
            dense.append(('foot_velocity', 6 * len(stance)))
        if pose_feet:
            dense.append(('foot_pose', 6 * len(pose_feet)))
        groups += dense
        sizes = [m for _, m in groups]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        s_off = np.concatenate([[0], np.cumsum([m * m for m in sizes])]).astype(np.int64)
        nsel = len(sel_start)
        ms = int(offsets[nsel])
        idx = self._active_index(active)
        var = np.empty(int(offsets[-1]))
        if joints:
            var[:2 * nj] = self._enc_var      # constant; measure writes the dense rows' noise
        spans = [(name, int(offsets[g]), int(offsets[g]) + m, int(s_off[g]), int(s_off[g]) + m * m,
                  (m, m), m) for g, (name, m) in enumerate(groups)]
        return _Layout(
            spans=spans, names=tuple(name for name, _ in groups), sizes=sizes,
            m=int(offsets[-1]), ms=ms, ng=len(groups), s_size=int(s_off[-1]),
            idx=idx, full=idx.size == self.n,
            thr=np.array([chi2_gate(self.gate, m) for m in sizes]),
            sel_start=np.array(sel_start, dtype=np.int64),
            sel_off=offsets[:nsel + 1].copy(),
            dense_off=(offsets[nsel:] - ms).astype(np.int64),
            ra_row=3 if imu else -1,
            stance=np.array([FEET.index(f) for f in stance], dtype=np.int64),
            pose_feet=np.array([FEET.index(f) for f in pose_feet], dtype=np.int64),
            pose_col=np.array([self.na + 6 * k for k in range(len(pose_feet))], dtype=np.int64),
            var=var, nis=np.empty(len(groups)),
            ok=np.empty(len(groups), dtype=np.bool_),
            rows=np.empty(len(groups), dtype=np.int64))

    def _active_index(self, active: list[str]) -> np.ndarray:
        """Return the error-state indices in use: x, the bias, the anchors of ``active`` feet."""
        key = tuple(active)
        idx = self._index_cache.get(key)
        if idx is None:
            idx = np.concatenate([np.arange(self.na)] + [
                self.na + 6 * FEET.index(f) + np.arange(6) for f in active]).astype(np.int64)
            self._index_cache[key] = idx
        return idx

    def _update_anchors(self, ev: Evaluation) -> None:
        """Start anchors at touch-down (from the current estimate) and drop them at lift-off.

        A lift-off adds the slip of the single support that starts (``_support_slip``).
        """
        na, P = self.na, self.P
        lifted = False
        contacts = self.contacts
        for i, foot in enumerate(FEET):
            # An anchor starts once the foot is loaded (ContactDetector.loaded) and stays
            # while the foot is in contact.
            anchored = self.anchors[foot] is not None
            stance = contacts.in_contact(foot) and (anchored or contacts.loaded(foot))
            if stance and not anchored and self.anchor_at_rest:
                stance = self._at_rest[foot]
            elif stance and anchored and contacts.normal_force(foot) < self.release_force:
                stance = False      # unloading: the sole rolls onto its toe and lifts
            if stance == anchored:
                continue
            k = na + 6 * i
            if stance:
                self.anchors[foot] = (ev.oMf[foot] * self.compliance.patch_se3(foot)
                                      if self.compliance.enabled else ev.oMf[foot].copy())
                # The anchor error is the sole-pose error now: delta = J dq.
                T = ev.foot_jac[6 * i:6 * i + 6]
                TP = T @ P[:self.nv, :]
                P[k:k + 6, :] = TP
                P[:, k:k + 6] = TP.T
                P[k:k + 6, k:k + 6] = TP[:, :self.nv] @ T.T + np.diag(self.foot_pose_var)
            else:
                self.anchors[foot] = None
                P[k:k + 6, :] = 0.0
                P[:, k:k + 6] = 0.0
                lifted = True
        if lifted:
            self._support_slip()
        self._outage_compliance()

    def _check_rest(self, v_dq: np.ndarray, jac: np.ndarray) -> None:
        """Note, after an update, which loaded soles without an anchor are at rest.

        The next update starts their anchors (``_update_anchors``). The test runs on the
        posterior: before the update, the swing leg's joint velocities carry a tick of
        process noise through the light links' M^-1 (a tenth of a rad/s at the sole), and
        the encoders take it out.

        Args:
            v_dq: d (sole velocity) / d q of every foot, stacked in FEET order (6 k, nv).
            jac: Sole frame Jacobians, stacked (6 k, nv).

        """
        contacts, since = self.contacts, self._rest_since
        for i, foot in enumerate(FEET):
            if (self.anchors[foot] is None and contacts.loaded(foot)
                    and self._sole_at_rest(foot, v_dq[6 * i:6 * i + 6], jac[6 * i:6 * i + 6])):
                if since[foot] is None:
                    since[foot] = self.t
                self._at_rest[foot] = self.t - since[foot] >= self.settle_time - 1e-9
            else:
                since[foot] = None
                self._at_rest[foot] = False

    def _sole_at_rest(self, foot: str, v_dq: np.ndarray, jac: np.ndarray) -> bool:
        """Return whether a loaded sole is at rest: its velocity passes the foot_velocity gate.

        A sole that lands hard crosses contact.anchor_threshold in the impact while it still
        rolls or bounces (a millirad of tilt that settles within tens of milliseconds); an
        anchor started then holds the sole, the base and the legs to a pose the sole leaves at
        once. So the anchor waits until the sole's predicted velocity (its creep when the
        sole model is on; zero otherwise) is consistent with the stance constraint that will
        hold it: the NIS of the sole's velocity in the current (posterior) estimate,
        S = H P H^T + R with R the dynamics.foot_*velocity_noise, below the filter.nis_gate
        quantile (6 dof), for dynamics.anchor_settle_time.

        Args:
            foot: The foot.
            v_dq: d (sole velocity) / d q (6, nv) at the state.
            jac: Sole frame Jacobian (6, nv) (= d (sole velocity) / d v).

        """
        r = -(jac @ self.v)
        if self.compliance.creep_enabled:
            r += self.compliance.creep(foot)
        H = np.hstack((v_dq, jac))
        cols = np.flatnonzero(np.any(H != 0.0, axis=0))
        Hc = H[:, cols]
        S = Hc @ self.P[np.ix_(cols, cols)] @ Hc.T
        S[np.diag_indices(6)] += self._foot_v_var
        return innovation_nis(S, r) <= self._rest_gate     # inf when S is not positive definite

    def _outage_compliance(self) -> None:
        """Let the anchors follow the legs while the joint encoders are silent.

        Without encoders the joints follow the forward dynamics with held torques and drift
        within a second; the anchors' position then walks at ``dynamics.outage_anchor_walk``
        (per IMU interval), until the encoders return and re-seed the legs and the anchors.
        """
        if not self._encoders_silent(self.t):
            return
        n, var = self.n, self.outage_walk_var * self._dt_imu
        for i, foot in enumerate(FEET):
            if self.anchors[foot] is not None:
                k = self.na + 6 * i
                self.P.reshape(-1)[k * (n + 1):(k + 3) * (n + 1):n + 1] += var

    def _support_slip(self) -> None:
        """Add the slip of a single support to P (``core.contact.support_variance``).

        Process noise on the directions leg-inertial odometry cannot observe, moving the base
        and the anchors left together: a horizontal translation, and a rotation about the
        vertical through the stance soles. The errors are local (q (+) dq = q exp6(dq) for the
        root, anchor exp6(delta)), so a world displacement d of a pose (R, t) is R^T d; the
        base twist, in the base frame, and the joints do not change.
        """
        stance = [(i, self.anchors[f]) for i, f in enumerate(FEET) if self.anchors[f] is not None]
        if not stance:
            return
        pivot = np.mean([a.translation for _, a in stance], axis=0)
        G = np.zeros((self.n, 3))
        poses = [(0, pin.XYZQUATToSE3(self.q[:7]))]
        poses += [(self.na + 6 * i, a) for i, a in stance]
        for k, M in poses:
            Rt = M.rotation.T
            G[k:k + 3, 0:2] = Rt[:, 0:2]
            G[k:k + 3, 2] = Rt @ np.cross(_EZ, M.translation - pivot)
            G[k + 3:k + 6, 2] = Rt[:, 2]
        Q = (G * self.support_var) @ G.T
        self.P += 0.5 * (Q + Q.T)

    def _apply(self, dx: np.ndarray, active: list[str], finite: bool | None = None) -> None:
        """Add a correction to the state and the active anchors (reset on non-finite).

        Args:
            dx: Correction of the active error state.
            active: Feet whose anchors are in the active state, in order.
            finite: Whether dx and P's diagonal are all finite, when the caller knows (then
                the finite state stays finite); None to check the corrected state and P.

        """
        nv = self.nv
        q = pin.integrate(self.robot.model, self.q, dx[:nv])
        v = self.v + dx[nv:2 * nv]
        if finite is None:
            finite = bool(np.isfinite(q).all() and np.isfinite(v).all()
                          and np.isfinite(self.P.diagonal()).all())
        if not finite:
            self.stats.events.append((self.t, 'non-finite state after update: filter reset'))
            self.reset()
            return
        self.q, self.v = q, v
        if self.nb:
            self.bias += dx[self.nx:self.na]
            self._tau_in[:self.nw] = self.bias[:self.nw]
        o = self.na
        for f in active:
            self.anchors[f] = self.anchors[f] * pin.exp6(dx[o:o + 6])
            o += 6

    # --- output ---

    def _base_state(self) -> BaseState:
        q = self.q
        oMb = pin.XYZQUATToSE3(q[:7]) if self._root_is_base else self.robot.base_placement(q)
        R = oMb.rotation
        pose_cov = np.empty((6, 6))
        twist_cov = np.empty((6, 6))
        twist = np.empty(6)
        # Root error (local twist) -> base local -> world (position, rotation).
        output_covariances(self.P, self.nv, R, self._bXj, self.v, pose_cov, twist_cov, twist)
        # Position and quaternion (x, y, z, w) of oMb in one new array: pin.Quaternion(R).
        xyzquat = pin.SE3ToXYZQUAT(oMb)
        return BaseState(self.t, xyzquat[:3], xyzquat[3:], twist[:3], twist[3:], pose_cov,
                         twist_cov, self.contacts.state)


def _group_infos(spans: list[tuple[str, int, int, int, int, tuple[int, int], int]],
                 r: np.ndarray, S_out: np.ndarray, nis: list[float], ok: list[bool]
                 ) -> list[UpdateInfo]:
    """Return the UpdateInfo of each group of one update: views of its r and S blocks.

    Args:
        spans: The layout's groups (``_Layout.spans``).
        r: The update's residuals (m,).
        S_out: The groups' innovation covariances, end to end (``_Layout.s_size``,).
        nis: NIS per group.
        ok: Whether each group was applied.

    """
    return [UpdateInfo(name, r[ro:re], S_out[so:se].reshape(shape), g_nis, g_ok)
            for (name, ro, re, so, se, shape, _), g_nis, g_ok in zip(spans, nis, ok, strict=True)]


@dataclass
class _Layout:
    """Rows and groups of one kind of update (which measurements, stance and anchors).

    Attributes:
        spans: (name, first and end row in the residual, first and end entry in the S
            blocks, S's shape, rows) per group: the encoder selections first, then the dense
            groups.
        names: Group names, in the order of ``spans``.
        sizes: Rows per group, in the same order.
        m: Rows in all.
        ms: Rows of the selection groups.
        ng: Number of groups.
        s_size: Size of all groups' S blocks together.
        idx: Active error-state indices.
        full: Whether every index is active.
        thr: Chi-square gate per group.
        sel_start: First error-state column of each selection group.
        sel_off: Offsets of the selection groups' rows.
        dense_off: Offsets of the dense groups' rows (from the first dense row).
        ra_row: First dense row of the accelerometer (full 3x3 R), or -1.
        stance: Foot indices (FEET order) with a velocity row.
        pose_feet: Foot indices with a pose row.
        pose_col: Active-state column of each pose foot's anchor error.
        var: Work buffer of the rows' noise variances (m,); the encoder rows' are written
            here once.
        nis: Work buffer of the groups' NIS (ng,).
        ok: Work buffer of whether each group is applied (ng,).
        rows: Work buffer of the rows applied per group (ng,).

    """

    spans: list[tuple[str, int, int, int, int, tuple[int, int], int]]
    names: tuple[str, ...]
    sizes: list[int]
    m: int
    ms: int
    ng: int
    s_size: int
    idx: np.ndarray
    full: bool
    thr: np.ndarray
    sel_start: np.ndarray
    sel_off: np.ndarray
    dense_off: np.ndarray
    ra_row: int
    stance: np.ndarray
    pose_feet: np.ndarray
    pose_col: np.ndarray
    var: np.ndarray
    nis: np.ndarray
    ok: np.ndarray
    rows: np.ndarray


def profile_tick(robot: RobotModel, config: Config, ticks: int = 2000, seed: int = 0,
                 cpu_time: bool = False) -> dict[str, dict[str, float]]:
    """Time the dynamics EKF's ticks on a synthetic double-support stance (benchmark helper).

    The robot stands still with torques and wrenches from static equilibrium; the sensors get
    seeded white noise at the configured levels; every tick has an IMU, a joint and two wrench
    samples at 1 kHz.

    Args:
        robot: The robot model.
        config: The config (noise levels, thresholds).
        ticks: Number of timed ticks (after 300 warm-up ticks).
        seed: Seed of the sensor noise.
        cpu_time: Time with the thread's CPU clock instead of the wall clock.

    Returns:
        Phase -> {'median', 'p99', 'mean'} [us] over the timed ticks; phases are
        dynamics_derivatives, measurement_jacobians, linear_algebra and total.

    """
    rng = np.random.default_rng(seed)
    est = DynamicsEstimator(robot, config)
    if cpu_time:
        est.clock = time.thread_time
    dyn = est.dyn
    q = standing_configuration(robot)
    tau, wrenches = dyn.static_torques(q)
    pin.framesForwardKinematics(robot.model, dyn.data, q)
    R_oi = dyn.data.oMf[robot.imu_frame_id].rotation
    f_i = -R_oi.T @ dyn.gravity
    dt = 1e-3
    warm = 300
    for k in range(warm + ticks):
        t = k * dt
        est.process_imu(ImuSample(t, rng.normal(0.0, 1e-3, 3), f_i + rng.normal(0, 1e-2, 3)))
        est.process_joints(JointSample(t, q[7:] + rng.normal(0, 1e-5, robot.nj),
                                       rng.normal(0, 1e-3, robot.nj), tau))
        for foot in FEET:
            w = wrenches[foot] + rng.normal(0.0, 1.0, 6)
            est.process_wrench(WrenchSample(t, foot, w[:3], w[3:]))
        est.estimate()
        if k == warm:
            est.timings = TickTimings()
    return est.timings.summary()


def profile_report(robot: RobotModel, config: Config, ticks: int = 2000) -> str:
    """Return a printable per-tick breakdown (wall and CPU time) of the dynamics EKF.

    Phases: dynamics_derivatives (ABA and kinematics derivatives), measurement_jacobians
    (measurement models, noise, anchors), linear_algebra (covariance propagation, gating and
    the Joseph-form update), total (the whole tick, bookkeeping included).
    """
    lines = [f'dynamics EKF per tick, {robot.nv} dof (error state {2 * robot.nv} + anchors), '
             f'{ticks} ticks, double support [us]',
             f'{"phase":<24}{"wall median":>12}{"wall p99":>10}{"cpu median":>12}'
             f'{"cpu p99":>10}{"share":>8}']
    wall = profile_tick(robot, config, ticks)
    cpu = profile_tick(robot, config, ticks, cpu_time=True)
    total = cpu['total']['mean']
    for phase in TIMING_PHASES:
        w, c = wall[phase], cpu[phase]
        lines.append(f'{phase:<24}{w["median"]:>12.1f}{w["p99"]:>10.1f}{c["median"]:>12.1f}'
                     f'{c["p99"]:>10.1f}{100.0 * c["mean"] / total:>7.0f}%')
    return '\n'.join(lines)


def standing_configuration(robot: RobotModel) -> np.ndarray:
    """Return a standing q: neutral joints, level base, lowest sole at z = 0 (nq,)."""
    model = robot.model
    q = pin.neutral(model)
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    z = min(data.oMf[f.frame_id].translation[2] for f in robot.feet.values())
    q[2] -= z
    return q
