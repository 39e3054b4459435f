"""Inertial-kinematic error-state EKF (``--estimator ins``): strapdown IMU plus leg kinematics.

ROS-free (numpy, numba and Pinocchio). The filter navigates the IMU frame, where strapdown
integration is exact whatever the joints do: on Talos the IMU sits on the torso, behind two
torso joints and mounted upside down, so the base is reached through forward kinematics at
output time.

Nominal state: IMU orientation ``R`` (world-from-IMU), position ``p`` and velocity ``v`` in the
world, gyro bias ``bg`` and accelerometer bias ``ba`` (IMU frame), and the world pose of each
foot in contact. Error state (27 entries, fixed layout)::

    0:3 dp   3:6 dtheta (local: R = R_hat exp(dtheta))   6:9 dba   9:12 dv   12:15 dbg
    15:21 left foot (dp world, dphi local)   21:27 right foot

(pose first: its covariance is one block; rotation and accel bias side by side: they share the
velocity and position rows of the transition). A foot out of contact has zero rows and columns
in P. Prediction integrates the IMU with exp3 (gravity along -z from the robot model).
Each joint sample gives the pose of every stance sole relative to the IMU frame by Pinocchio
forward kinematics (chain IMU <- torso <- base -> leg -> sole), whose covariance is the encoder
noise mapped through the relative Jacobian plus ``contact.kinematics_noise``. The foot pose in
the state is the ground patch under the sole (``core.contact.SoleCompliance``): the kinematic
sole is turned onto it by the tilt its torque gives a compliant sole, and the patch creeps
under the tangential load (a known input, applied before the soles are next used). A foot in
contact (``ContactDetector``) is added to the state once it is loaded (``loaded``: a sole
rolls flat while its load builds), from the current estimate and the kinematics, with its
cross-covariance, optionally with a flat-ground prior on its tilt and height; a foot leaving
contact is marginalised out, and the slip of the single support that starts
(``core.contact.support_variance``: world x, y and yaw, the directions leg-inertial odometry
cannot observe) is added to the whole state as process noise. Updates are Joseph form with
Cholesky solves and an NIS gate (the kinematic update in its kernel, the rare ground prior
through ``ekf.kalman_update``).

The output base twist uses the gyro fused with the angular rate implied by the stance legs
(a stance sole does not rotate, up to ``contact.angular_rate_noise``), which removes most of the
gyro's white noise from the angular velocity and from the lever-arm term of the linear velocity.

Speed (issue 7): the state is small, so run as numpy calls a tick was ~150 calls of
interpreter overhead. The filter's arithmetic now runs in compiled kernels
(:mod:`humanoid_estimator.core.ins_kernels`, numba) and the library work stays with the
libraries: Pinocchio for the kinematics and for SO(3), LAPACK/BLAS (``dpotrf``, ``dtrsm``,
``dgemm`` through :mod:`humanoid_estimator.core.linalg`) for the linear algebra. A tick:

- IMU: the rotation vector (gyro - bg) dt, ``pin.exp3`` and ``pin.Jexp3`` of it, then
  ``propagate`` (strapdown, the transition, P = F P F^T + Q without the feet's identity rows,
  the stance soles' creep summed).
- joints: ``prepare_joints`` (checks; the configuration of the joints that move the IMU,
  base and sole frames, on Talos the legs and torso), Pinocchio's ``computeJointJacobians``
  and ``updateFramePlacement`` (read through views of ``data.J`` and ``data.oMf`` taken once),
  ``pin.exp3`` of each loaded sole's compliance turn, ``kinematics`` (placements and relative
  sole Jacobians, soles moved onto their ground patches); for the stance feet ``pin.exp3``
  of each sole's summed creep yaw, ``stance_residual`` (the creep applied, residual, H, the
  soles' rotation errors), ``pin.log3`` of each error, ``kinematic_update`` (encoder noise
  through the sole Jacobians, Cholesky, NIS gate, Joseph form on the active block of P),
  then ``pin.exp3`` of each rotation part of the correction and ``apply_correction``.
- wrenches: Python floats into ``SoleCompliance`` (whose arrays live in the buffer) and the
  contact detector.
- output: ``estimate``, then ``pin.SE3ToXYZQUAT`` for the base quaternion.

Pinocchio's result arrays (C-ordered float64) go straight into the kernels, so each kernel
compiles once. State, covariance, kinematics and work arrays are views of two buffers allocated
once, which the kernels take whole (fewer arguments to dispatch) and write in place; Python
validates the inputs, follows the contacts and records the updates. Contact changes (a few
per step) stay in numpy. ``test/core/ins_reference.py`` keeps the straightforward version;
``test_ins_equivalence.py`` holds this one to it within 1e-9 on the walk.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from humanoid_estimator.core import ins_kernels as _k
from humanoid_estimator.core.config import Config
from humanoid_estimator.core.contact import (
    SOLE_STORAGE,
    ContactDetector,
    SoleCompliance,
    kinematics_noise_block,
    kinematics_sd,
    support_variance,
)
from humanoid_estimator.core.ekf import chi2_gate, kalman_update
from humanoid_estimator.core.estimator import Estimator
from humanoid_estimator.core.linalg import contiguous_pair
from humanoid_estimator.core.measurements import (
    BaseState,
    ImuSample,
    JointSample,
    UpdateInfo,
    WrenchSample,
)
from humanoid_estimator.core.robot import FEET, RobotModel

IP, ITH, IBA, IV, IBG = _k.IP, _k.ITH, _k.IBA, _k.IV, _k.IBG
NCORE = _k.NCORE
FOOT_SLOT = {'left': 15, 'right': 21}
NSTATE = _k.NSTATE

_I3 = np.eye(3)
_EZ = np.array([0.0, 0.0, 1.0])
_skew = pin.skew
_exp3 = pin.exp3
_jexp3 = pin.Jexp3
_log3 = pin.log3
_se3_to_xyzquat = pin.SE3ToXYZQUAT
_RATE_GATE = 21.1   # chi-square 99.99 % quantile, 3 dof
_NDARRAY = np.ndarray
_F64 = np.dtype(np.float64)
_SHAPE3 = (3,)


def at_rest_prior(f: np.ndarray, accel_var: float, span: float, yaw_var: float,
                  bias_var: float) -> np.ndarray:
    """Return the covariance of the initial (local) tilt and accelerometer bias errors (6, 6).

    At rest the mean specific force is f = R^T g_up + ba, so with a zero bias guess
    [f]x dtheta = -dba: dtheta = A dba + (tilt noise) + (yaw), A = [f]x / |f|^2.

    Args:
        f: Mean specific force over the rest [m/s^2, IMU frame].
        accel_var: Accelerometer white-noise density squared [m^2/s^3].
        span: Length of the rest [s].
        yaw_var: Variance of the initial yaw [rad^2].
        bias_var: Prior variance of the accelerometer bias per axis [m^2/s^4].

    """
    fn2 = float(f @ f)
    u = f / math.sqrt(fn2)
    A = _skew(f) / fn2
    uu = np.outer(u, u)
    P6 = np.empty((6, 6))
    P6[:3, :3] = (accel_var / span / fn2 + 1e-8) * (_I3 - uu) + yaw_var * uu + bias_var * (A @ A.T)
    P6[:3, 3:] = bias_var * A
    P6[3:, :3] = P6[:3, 3:].T
    P6[3:, 3:] = bias_var * _I3
    return P6


def with_base_yaw(R: np.ndarray, R_ib: np.ndarray, yaw: float) -> np.ndarray:
    """Return the IMU orientation R turned about the vertical so that the base yaw is ``yaw``.

    Args:
        R: World-from-IMU rotation (3, 3).
        R_ib: IMU-from-base rotation (3, 3).
        yaw: The base yaw wanted [rad].

    """
    Rb = R @ R_ib
    return _exp3(np.array([0.0, 0.0, yaw - math.atan2(Rb[1, 0], Rb[0, 0])])) @ R


def level_soles(R: np.ndarray, P6: np.ndarray, soles: list[np.ndarray],
                noises: list[np.ndarray], ground_tilt2: float, gate: float
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """Return the initial IMU tilt and accelerometer bias that put the soles level.

    At rest the accelerometer gives the tilt only up to its bias (0.1 m/s^2 is 10 mrad); the
    soles on a flat floor give it to a tenth of a milliradian. The filter takes the floor as
    a prior on each sole once it is in the state (``_ground_update``), but a correction of
    milliradians there leaves second-order errors of tens of micrometres in the sole and base
    positions, derived from the tilt just before, which the linearised update cannot remove
    (the base height of bags/sway started 40-80 um off). So the state is first linearised
    about this estimate (what one iteration of an iterated EKF does): the nominal tilt and
    bias are set to it, the covariance stays the prior's, and the soles' prior then moves
    them by a tenth of a milliradian at most.

    Args:
        R: World-from-IMU rotation from the accelerometer (3, 3).
        P6: Prior covariance of the local rotation error and the accelerometer bias error
            (6, 6); not modified.
        soles: IMU-from-sole rotation of each sole in contact (3, 3).
        noises: Covariance of each sole's rotation from kinematics, in its own frame (3, 3).
        ground_tilt2: Variance of a sole's tilt on the floor [rad^2].
        gate: Chi-square gate probability (a sole on a slope is not forced level).

    Returns:
        The rotation and the accelerometer bias (the prior's is zero), or None when the
        gate rejects the level soles.

    """
    m = 2 * len(soles)
    H = np.zeros((m, 6))
    r = np.empty(m)
    V = ground_tilt2 * np.eye(m)
    for k, (R_if, N) in enumerate(zip(soles, noises, strict=True)):
        n = R_if[:, 2]                       # sole normal, IMU frame
        o = 2 * k
        # World normal R exp(dtheta) n: d = -R [n]x dtheta; level: horizontal part 0.
        H[o:o + 2, :3] = -(R @ _skew(n))[:2]
        r[o:o + 2] = -(R @ n)[:2]
        # Sole-local rotation noise e: d(normal) = -R R_if [e_z]x e.
        G = -(R @ R_if @ _skew(_EZ))[:2]
        V[o:o + 2, o:o + 2] += G @ N @ G.T
    dx, _ = kalman_update(P6.copy(), H, r, V, 'ground', gate)
    if dx is None or not math.isfinite(float(dx.sum())):
        return None
    return R @ _exp3(dx[:3]), dx[3:].copy()


class Kinematics:
    """Leg and torso kinematics of one joint sample, relative to the IMU frame.

    Plain arrays filled by ``ins_kernels.kinematics`` (layouts in its module docstring); the
    estimator keeps one and overwrites it with every joint sample. The Jacobians are taken on
    the joints that move the IMU, base and sole frames (``RobotModel.frame_support_model``;
    on Talos the legs and the torso), the columns ``cols`` of the joint vector: the others
    do not move these frames.

    Attributes:
        t: Stamp of the joint sample [s].
        cols: Joint-vector indices of the Jacobians' columns (int64, nk, ascending).
        nj: Size of the joint vector.
        se3: IMU-from-base, IMU-from-left-sole, IMU-from-right-sole (3, 4, 3): rotation rows,
            then the translation [m].
        jac: IMU local Jacobian relative to the base (rows 0-5), relative sole Jacobians
            (6-11 left, 12-17 right), joint velocities [rad/s] (row 18); (19, nk), columns
            ``cols``.
        twist: Base-from-IMU twist transform and the IMU twist's joint-velocity noise (2, 6, 6).
        rate: Per sole, the IMU rate it implies [rad/s] (unweighted; the sole's creep about
            its normal included) and its weight (2, 4).

    """

    __slots__ = ('t', 'cols', 'nj', 'se3', 'jac', 'twist', 'rate', 'rrot')

    def __init__(self, cols: np.ndarray, nj: int, buf: np.ndarray | None = None):
        self.t = math.nan
        self.cols = cols
        self.nj = nj
        nk = cols.size
        if buf is None:
            self.se3 = np.zeros((3, 4, 3))
            self.jac = np.zeros((19, nk))
            self.twist = np.zeros((2, 6, 6))
            self.rate = np.zeros((2, 4))
            self.rrot = np.zeros((2, 3, 3))
        else:   # views of an estimator's float buffer (ins_kernels layout)
            self.se3 = buf[_k.B_SE3:_k.B_SE3 + 36].reshape(3, 4, 3)
            self.jac = buf[_k.B_JAC:_k.B_JAC + 19 * nk].reshape(19, nk)
            self.twist = buf[_k.B_TWIST:_k.B_TWIST + 72].reshape(2, 6, 6)
            self.rate = buf[_k.B_RATE:_k.B_RATE + 8].reshape(2, 4)
            self.rrot = buf[_k.B_RROT:_k.B_RROT + 18].reshape(2, 3, 3)

    def _full(self, rows: np.ndarray) -> np.ndarray:
        """Return Jacobian rows on every joint (zero on those outside ``cols``), a new array."""
        out = np.zeros((rows.shape[0], self.nj))
        out[:, self.cols] = rows
        return out

    @property
    def v(self) -> np.ndarray:
        """Joint velocities of the columns ``cols`` [rad/s] (nk,), a view."""
        return self.jac[18]

    @property
    def Ji(self) -> np.ndarray:  # noqa: N802 (Jacobian, the usual capital)
        """6 x nj local Jacobian of the IMU frame relative to the base (a new array)."""
        return self._full(self.jac[0:6])

    @property
    def iMb(self) -> pin.SE3:  # noqa: N802 (Pinocchio naming)
        """IMU-from-base placement (a new SE3)."""
        return pin.SE3(self.se3[0, :3].copy(), self.se3[0, 3].copy())

    @property
    def iMf(self) -> dict[str, pin.SE3]:  # noqa: N802 (Pinocchio naming)
        """IMU-from-sole placement per foot (new SE3s)."""
        return {foot: pin.SE3(self.se3[1 + k, :3].copy(), self.se3[1 + k, 3].copy())
                for k, foot in enumerate(FEET)}

    def sole_rows(self, foot: str) -> np.ndarray:
        """Return the relative sole Jacobian of ``foot`` (6, nk, columns ``cols``), a view."""
        o = 6 + 6 * FEET.index(foot)
        return self.jac[o:o + 6]

    def foot_jacobian(self, foot: str) -> np.ndarray:
        """Return the 6 x nj Jacobian of the sole pose relative to the IMU frame (a new array).

        Rows: sole position in the IMU frame [m/rad], then sole rotation in its own frame
        [rad/rad] (a right perturbation), the convention of the kinematic measurement. It is
        the sole's own Jacobian: the ground patch a loaded sole is mapped onto (``se3``)
        differs from the sole by the compliance's offset and turn, which change it by ~1e-4.
        """
        return self._full(self.sole_rows(foot))

    def copy(self) -> Kinematics:
        """Return an independent copy."""
        out = Kinematics(self.cols, self.nj)
        out.t = self.t
        for name in ('se3', 'jac', 'twist', 'rate', 'rrot'):
            getattr(out, name)[:] = getattr(self, name)
        return out


class InsEstimator(Estimator):
    """Error-state EKF on SO(3) fusing the IMU with leg kinematics of the stance feet.

    Args:
        robot: The robot model (frames: imu.frame, base frame, soles).
        config: The estimator config (imu.*, joints.*, contact.*, init.*, filter.nis_gate,
            time.max_dt).

    Attributes:
        model: The Pinocchio model of the kinematics: the robot's, reduced to the joints
            that move the IMU, base and sole frames (``RobotModel.frame_support_model``).
        data: Its data.
        contacts: The contact detector; its state decides which feet are in the filter.
        initialised: True once the rest phase has been averaged and the state set.
        t: Filter time [s] (stamp of the last IMU sample), None before the first sample.
        P: Error-state covariance (27 x 27, layout in the module docstring).
        R: IMU orientation (world-from-IMU), 3 x 3; assigning to it copies in place.
        x: Vector parts of the state in the error-state layout (27,); ``p``, ``v``, ``ba``,
            ``bg`` and ``foot_p`` are views of it.
        foot_R: World-from-sole orientation per foot (in-place arrays).
        active: Feet whose pose is in the state.

    """

    name = 'ins'

    def __init__(self, robot: RobotModel, config: Config):
        super().__init__(robot, config)
        # Kinematics on the joints that move the IMU, base and sole frames (Talos: the legs and
        # the torso, 14 of 32): the same placements and Jacobians at about half the cost.
        model, ids, self._kin_cols = robot.frame_support_model(
            (robot.imu_frame_id, robot.base_frame_id,
             *(robot.feet[foot].frame_id for foot in FEET)))
        self.model = model
        self.data = model.createData()
        self.contacts = ContactDetector(robot, config)
        self._drifting = False      # creep summed in the buffer, not yet applied to the soles
        self._gate = float(config['filter.nis_gate'])
        self._max_dt = float(config['time.max_dt'])
        self._sg2 = float(config['imu.gyro_noise']) ** 2
        self._sa2 = float(config['imu.accel_noise']) ** 2
        self._bg_prior2 = float(config['imu.gyro_bias_prior']) ** 2
        self._ba_prior2 = float(config['imu.accel_bias_prior']) ** 2
        self._sq2 = float(config['joints.position_noise']) ** 2
        self._sqd2 = float(config['joints.velocity_noise']) ** 2
        self._rate2 = float(config['contact.angular_rate_noise']) ** 2
        self._slip_timeout = float(config['contact.slip_timeout'])
        self._slip_confirm = float(config['contact.slip_confirm']) - 1e-9   # stamps in float
        self._ground_tilt2 = float(config['contact.ground_tilt_std']) ** 2
        self._ground_height2 = float(config['contact.ground_height_std']) ** 2
        self._init_duration = float(config['init.duration'])
        self._init_position = np.array(config['init.position'], dtype=float)
        self._init_yaw = float(config['init.yaw'])
        self._init_pos2 = float(config['init.position_std']) ** 2
        self._init_vel2 = float(config['init.velocity_std']) ** 2
        self._init_yaw2 = float(config['init.yaw_std']) ** 2
        self._imu_id, self._base_id = ids[0], ids[1]
        self._foot_ids = ids[2:]
        self._nj = robot.nj
        self._nj_shape = (robot.nj,)
        self._nk = self._kin_cols.size          # joints of the kinematics
        self._v_kin = np.zeros(self._nk)        # their velocities in the last joint sample
        # State, covariance, parameters, kinematics and work arrays: views of two buffers
        # allocated once (the kernels take the buffers and write into them in place).
        nbuf, nibuf = _k.buffer_sizes(self._nk)
        self._buf = buf = np.zeros(nbuf)
        self._ibuf = ibuf = np.zeros(nibuf, np.int64)
        # The sole model keeps its patches, offsets and creep rates in the buffer (read by the
        # kernels); the creep summed per foot is a twist (dx, dy, 0, 0, 0, yaw).
        self.compliance = SoleCompliance(config, buf[_k.B_SOLE:_k.B_SOLE + SOLE_STORAGE])
        self._patch_mask = ibuf[_k.I_PATCH:_k.I_PATCH + 2]
        self._creep = buf[_k.B_CREEP:_k.B_CREEP + 12].reshape(2, 6)
        self._creep_rot = tuple(self._creep[k, 3:6] for k in range(len(FEET)))
        self._setup_kinematics()
        self._gravity = buf[_k.B_GRAVITY:_k.B_GRAVITY + 3]
        self._gravity[2] = -robot.gravity
        # Continuous-time process noise (diagonal, per second); foot entries set while active.
        self._qdiag = buf[_k.B_QDIAG:_k.B_QDIAG + NSTATE]
        self._qdiag[ITH:ITH + 3] = self._sg2
        self._qdiag[IV:IV + 3] = self._sa2
        self._qdiag[IBG:IBG + 3] = float(config['imu.gyro_bias_walk']) ** 2
        self._qdiag[IBA:IBA + 3] = float(config['imu.accel_bias_walk']) ** 2
        self._foot_q = np.r_[[float(config['contact.foot_position_walk']) ** 2] * 2,
                             float(config['contact.foot_height_walk']) ** 2,
                             [float(config['contact.foot_orientation_walk']) ** 2] * 2,
                             float(config['contact.foot_yaw_walk']) ** 2]
        self._support_var = support_variance(config)
        # Model noise of a sole pose from kinematics, sole-frame variances (6,).
        self._kin_var = kinematics_sd(config) ** 2
        buf[_k.B_RDIAG:_k.B_RDIAG + 12] = np.tile(self._kin_var, 2)
        self._rot = buf[_k.B_ROT:_k.B_ROT + 27].reshape(3, 3, 3)   # R, left and right soles
        self._R = self._rot[0]
        self.foot_R = {foot: self._rot[1 + k] for k, foot in enumerate(FEET)}
        self.x = buf[_k.B_X:_k.B_X + NSTATE]
        self.p = self.x[IP:IP + 3]
        self.ba = self.x[IBA:IBA + 3]
        self.v = self.x[IV:IV + 3]
        self.bg = self.x[IBG:IBG + 3]
        self.foot_p = {foot: self.x[slot:slot + 3] for foot, slot in FOOT_SLOT.items()}
        self.P = buf[_k.B_P:_k.B_P + NSTATE * NSTATE].reshape(NSTATE, NSTATE)
        self._act = ibuf[_k.I_ACT:_k.I_ACT + 2]           # feet in the state, for the kernels
        self._stance_mask = ibuf[_k.I_STANCE:_k.I_STANCE + 2]   # equal to it between updates
        self._active = [False] * len(FEET)           # the same, for Python
        self._F = buf[_k.B_F:_k.B_F + NCORE * NCORE].reshape(NCORE, NCORE)
        self._F[:] = np.eye(NCORE)               # core transition (constant entries set)
        G = buf[_k.B_G:_k.B_G + 12 * NCORE].reshape(12, NCORE)   # output Jacobian
        G[0:3, IP:IP + 3] = _I3
        self._gyro = buf[_k.B_GYRO:_k.B_GYRO + 3]
        self._rotvec = np.zeros(3)          # the strapdown step's rotation vector (exp3's input)
        # Pinocchio's SO(3) functions run between the kernels on these views of the buffer:
        # the stance soles' rotation errors (log3), the correction's rotation parts (exp3),
        # and the base rotation, copied into an SE3 for its quaternion.
        self._err = tuple(buf[_k.B_ERR:_k.B_ERR + 18].reshape(2, 3, 3))
        self._dx = buf[_k.B_DX:_k.B_DX + NSTATE]
        self._dx_th = self._dx[ITH:ITH + 3]
        self._dx_feet = tuple(self._dx[slot + 3:slot + 6] for slot in FOOT_SLOT.values())
        self._Rob = buf[_k.B_ROB:_k.B_ROB + 9].reshape(3, 3)
        self._oMb = pin.SE3.Identity()
        self._params = buf[_k.B_PARAMS:_k.B_PARAMS + 10]
        self._params[_k.P_SG2] = self._sg2
        self._params[_k.P_RATE2] = self._rate2
        self._params[_k.P_RATE_GATE] = _RATE_GATE
        self._params[_k.P_SQ2] = self._sq2
        self._params[_k.P_SQD2] = self._sqd2
        self._params[_k.P_CREEP] = 1.0 if self.compliance.creep_enabled else 0.0
        self._params[_k.P_GATE6] = chi2_gate(self._gate, 6)
        self._params[_k.P_GATE12] = chi2_gate(self._gate, 12)
        self._kin_buffer = Kinematics(self._kin_cols, self._nj, buf)
        self.reset()

    def _setup_kinematics(self) -> None:
        """Resolve the frames, their supporting joints and Pinocchio's result arrays."""
        model, data = self.model, self.data
        # Configuration with the free flyer at the identity: frame placements are then relative
        # to the root joint, and relative placements do not depend on the base pose.
        self._q = pin.neutral(model)
        masks = np.zeros((3, self._nk))
        for row, fid in enumerate((self._imu_id, *self._foot_ids)):
            for jid in model.supports[model.frames[fid].parentJoint]:
                joint = model.joints[jid]
                for col in range(joint.idx_v, joint.idx_v + joint.nv):
                    if col >= 6:
                        masks[row, col - 6] = 1.0
        o = _k.masks_offset(self._nk)
        self._buf[o:o + masks.size] = masks.ravel()
        cols = np.flatnonzero(masks.any(axis=0))
        self._ibuf[_k.I_NCOLS] = cols.size
        self._ibuf[_k.I_COLS:_k.I_COLS + cols.size] = cols
        # Pinocchio writes computeJointJacobians' data.J and updateFramePlacement's data.oMf[i]
        # in place: these are views of its memory (self.data keeps it alive).
        self._Jw = data.J
        self._frames = [data.oMf[fid] for fid in (self._imu_id, *self._foot_ids)]
        views = [(M.rotation, M.translation) for M in self._frames]
        base_frame = model.frames[self._base_id]
        # With the free flyer at the identity, a base frame on the root joint has a constant
        # placement: no per-sample update needed.
        self._base_live = not (base_frame.parentJoint == 1 and model.joints[1].nq == 7)
        if self._base_live:
            M = data.oMf[self._base_id]
            self._frames.append(M)
            base = (M.rotation, M.translation)
        else:
            base = (np.asfortranarray(base_frame.placement.rotation.copy()),
                    base_frame.placement.translation.copy())
        self._frame_arrays = (views[0][0], views[0][1], base[0], base[1],
                              views[1][0], views[1][1], views[2][0], views[2][1])

    # ------------------------------------------------------------------ state handling

    @property
    def kinematic_joints(self) -> np.ndarray:
        """Indices in the joint vector of the joints ``model`` keeps (``Kinematics.cols``)."""
        return self._kin_cols

    @property
    def R(self) -> np.ndarray:  # noqa: N802 (rotation matrix)
        """IMU orientation, world-from-IMU (the state's array)."""
        return self._R

    @R.setter
    def R(self, value: np.ndarray) -> None:  # noqa: N802
        self._R[:] = value

    @property
    def active(self) -> dict[str, bool]:
        """Return whether each foot's pose is in the state ('left'/'right' -> bool), a copy."""
        return dict(zip(FEET, self._active, strict=True))

    @active.setter
    def active(self, value: dict[str, bool]) -> None:
        for k, foot in enumerate(FEET):
            self._set_active(k, bool(value[foot]))

    def _set_active(self, k: int, state: bool) -> None:
        self._active[k] = state
        self._act[k] = self._stance_mask[k] = 1 if state else 0

    def reset(self) -> None:
        """Forget the state; the filter re-initialises from the next samples at rest."""
        self.contacts.reset()
        self.compliance.reset()
        self._creep[:] = 0.0
        self._drifting = False
        self.stats.contacts = self.contacts.state
        self.initialised = False
        self.t: float | None = None
        self._rot[:] = _I3
        self.x[:] = 0.0
        for k in range(len(FEET)):
            self._set_active(k, False)
        self.P[:] = 0.0
        self._buf[_k.B_XN:_k.B_XN + 6 * NSTATE] = 0.0    # the encoder cross-covariance
        self._params[_k.P_XN] = 0.0
        self._qdiag[NCORE:] = 0.0
        self._ground_z = 0.0
        self._gyro[:] = 0.0
        self._params[_k.P_LAST_DT] = 1e-3
        self._kin: Kinematics | None = None
        self._init_sum_gyro = np.zeros(3)
        self._init_sum_accel = np.zeros(3)
        self._init_count = 0
        self._init_t0: float | None = None
        self._rejected_since: float | None = None

    def _reject_input(self, group: str, t: float, why: str) -> None:
        self.stats.rejected[group] += 1
        if self.stats.rejected[group] <= 10:
            self.stats.events.append((t, f'{group} sample rejected: {why}'))

    # ------------------------------------------------------------------ IMU

    def process_imu(self, imu: ImuSample) -> None:
        """Propagate the state to ``imu.t``, holding this sample's rates over (t_prev, t].

        The first sample only sets the time; until initialisation the samples are averaged
        (robot at rest). Intervals longer than time.max_dt are integrated in equal steps no
        longer than it. A malformed or non-finite sample, or a stamp not after the filter
        time, is rejected and counted under 'imu_input'.

        Args:
            imu: Gyro [rad/s] and specific force [m/s^2] in the IMU frame, stamp [s].

        """
        t = imu.t
        if t.__class__ is not float:
            t = float(t)
        gyro, accel = contiguous_pair(imu.gyro, imu.accel)
        if not math.isfinite(t) or gyro.shape != _SHAPE3 or accel.shape != _SHAPE3:
            self._reject_input('imu_input', t, 'non-finite or malformed')
            return
        t_prev = self.t
        if t_prev is None or t <= t_prev or not self.initialised:
            self._imu_before_propagation(t, gyro, accel)
            return
        if not self._step(gyro, accel, t - t_prev, self._max_dt):
            self._reject_input('imu_input', t, 'non-finite or malformed')
            return
        self.t = t

    def _step(self, gyro: np.ndarray, accel: np.ndarray, dt_total: float,
              max_dt: float) -> bool:
        """Propagate over ``dt_total`` [s] in equal steps no longer than ``max_dt`` [s].

        Returns:
            False (nothing changed) when a sample is not finite.

        """
        steps = 1 if dt_total <= max_dt else max(1, math.ceil(dt_total / max_dt - 1e-9))
        # The bias is constant over the steps: one rotation vector, its exp3 and Jexp3. The
        # kernel checks the samples' finiteness before changing anything; it keeps the gyro
        # sample and the step for the output. The stance soles creep (SoleCompliance): the
        # kernel sums it over dt_total, and it is applied (_flush_creep, or with the next
        # kinematic residual) before the soles are next used.
        w = self._rotvec
        np.subtract(gyro, self.bg, out=w)
        w *= dt_total / steps
        if not _k.propagate(self._buf, self._ibuf, gyro, accel, dt_total, steps, _exp3(w),
                            _jexp3(w)):
            return False
        if self.compliance.creep_enabled and (self._active[0] or self._active[1]):
            self._drifting = True
        return True

    def _flush_creep(self) -> None:
        """Move the stance soles by the creep summed since the last call (``SoleCompliance``).

        A known input, in each sole's own frame: the covariance is left as it is (the creep's
        dependence on the sole's orientation error is of the order of a micrometre per radian).
        Summing over the IMU steps between two uses of the soles instead of applying each
        differs by the creep turned by the yaw crept meanwhile: below 1e-12 m per millisecond.
        """
        self._drifting = False
        _k.creep_soles(self._buf, self._ibuf, *self._creep_turns())

    def _creep_turns(self) -> tuple[np.ndarray, np.ndarray]:
        """Return exp3 of each sole's summed creep rotation (0, 0, yaw) (identity when out)."""
        active, rot = self._active, self._creep_rot
        return (_exp3(rot[0]) if active[0] else _I3, _exp3(rot[1]) if active[1] else _I3)

    def _imu_before_propagation(self, t: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Handle a sample that is not propagated: first, out of order, or before init."""
        if not math.isfinite(float(gyro.dot(gyro) + accel.dot(accel))):
            self._reject_input('imu_input', t, 'non-finite or malformed')
            return
        if self.t is not None and t <= self.t:
            self._reject_input('imu_input', t, f'stamp {t:.6f} s not after {self.t:.6f} s')
            return
        self._accumulate_init(t, gyro, accel)

    def _propagate(self, gyro: np.ndarray, accel: np.ndarray, dt: float) -> None:
        """Integrate one step of ``dt`` [s] (no sub-steps); the transition is left in _F."""
        self._step(np.ascontiguousarray(gyro, dtype=float),
                   np.ascontiguousarray(accel, dtype=float), float(dt), math.inf)

    # ------------------------------------------------------------------ initialisation

    def _accumulate_init(self, t: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        if self._init_t0 is None:
            self._init_t0 = t
        self.t = t
        self._gyro[:] = gyro
        self._init_sum_gyro += gyro
        self._init_sum_accel += accel
        self._init_count += 1
        if t - self._init_t0 >= self._init_duration and self._kin is not None:
            self._initialise(t)

    def _initialise(self, t: float) -> None:
        """Set the state from the averaged IMU at rest and the current kinematics."""
        kin = self._kin
        assert kin is not None and self._init_t0 is not None
        n = self._init_count
        f = self._init_sum_accel / n
        fn = float(np.linalg.norm(f))
        if not 0.5 * self.robot.gravity < fn < 1.5 * self.robot.gravity:
            self.stats.events.append(
                (t, f'init postponed: mean specific force {fn:.2f} m/s^2 is not gravity '
                    '(robot not at rest?)'))
            self._restart_init()
            return
        u = f / fn   # world up, in the IMU frame
        # The base yaw is init.yaw.
        R_ib = kin.se3[0, :3]
        R = with_base_yaw(pin.Quaternion.FromTwoVectors(u, _EZ).matrix(), R_ib, self._init_yaw)
        span = max(t - self._init_t0, 1e-3)
        P6 = at_rest_prior(f, self._sa2, span, self._init_yaw2, self._ba_prior2)
        ba = np.zeros(3)
        # Linearise about the tilt (and so the bias) that puts the soles on the flat floor.
        stance = [k for k, foot in enumerate(FEET) if self.contacts.in_contact(foot)]
        level = False
        if self._ground_tilt2 > 0.0 and stance:
            out = level_soles(R, P6, [kin.se3[1 + k, :3] for k in stance],
                              [self._foot_noise((FEET[k],), kin)[3:, 3:] for k in stance],
                              self._ground_tilt2, self._gate)
            if out is not None:
                level = True
                R, ba = out
                R = with_base_yaw(R, R_ib, self._init_yaw)
        # Position: base at init.position, or its height from the stance soles at z = 0.
        t_ib = kin.se3[0, 3].copy()
        base = self._init_position.copy()
        feet = stance or [0, 1]
        heights = [float((R @ (kin.se3[1 + k, 3] - t_ib))[2]) for k in feet]
        if base[2] < 0.0:
            base[2] = -float(np.mean(heights))
        # The ground (for the optional flat-ground prior) is at the initial soles' height.
        self._ground_z = base[2] + float(np.mean(heights))
        self.R = R
        self.x[:] = 0.0
        self.p[:] = base - R @ t_ib
        self.ba[:] = ba
        self.bg[:] = self._init_sum_gyro / n
        self.t = t
        self._params[_k.P_LAST_DT] = span / max(n - 1, 1)

        # Covariance: the initial uncertainties mapped into the error state; the base
        # position error is init.position_std: dp = dp_base + R [t_ib]x dtheta.
        P = self.P
        P[:] = 0.0
        Pth = P6[:3, :3]
        Pth_ba = P6[:3, 3:]
        L = R @ _skew(t_ib)
        P[ITH:ITH + 3, ITH:ITH + 3] = Pth
        P[ITH:ITH + 3, IBA:IBA + 3] = Pth_ba
        P[IBA:IBA + 3, IBA:IBA + 3] = P6[3:, 3:]
        P[IBG:IBG + 3, IBG:IBG + 3] = min(self._bg_prior2, self._sg2 / span + 1e-10) * _I3
        P[IV:IV + 3, IV:IV + 3] = self._init_vel2 * _I3
        P[IP:IP + 3, IP:IP + 3] = self._init_pos2 * _I3 + L @ Pth @ L.T
        P[IP:IP + 3, ITH:ITH + 3] = L @ Pth
        P[IP:IP + 3, IBA:IBA + 3] = L @ Pth_ba
        P[:] = np.triu(P) + np.triu(P, 1).T
        self.initialised = True
        rpy = np.degrees(pin.rpy.matrixToRpy(R @ R_ib))
        self.stats.events.append(
            (t, f'initialised from {n} IMU samples over {span:.3f} s: base at '
                f'{np.round(base, 4).tolist()} m, roll/pitch/yaw '
                f'{np.round(rpy, 3).tolist()} deg, gyro bias '
                f'{np.round(self.bg, 5).tolist()} rad/s'
                + (' (tilt linearised about level soles)' if level else '')))
        for foot in FEET:
            if self.contacts.in_contact(foot):
                self._add_foot(foot, kin)

    def _restart_init(self) -> None:
        self._init_sum_gyro[:] = 0.0
        self._init_sum_accel[:] = 0.0
        self._init_count = 0
        self._init_t0 = None

    # ------------------------------------------------------------------ kinematics

    def kinematics(self, t: float, q: np.ndarray, v: np.ndarray,
                   out: Kinematics | None = None) -> Kinematics:
        """Return the IMU-relative kinematics of one joint sample (one FK + Jacobians pass).

        Args:
            t: Stamp [s].
            q: Joint positions [rad] (nj,), model order.
            v: Joint velocities [rad/s] (nj,), copied.
            out: Kinematics to overwrite; a new one when None. The estimator's own kinematics
                (those of its last joint sample, which the filter uses) are overwritten only
                when ``out`` is that object.

        """
        cols = self._kin_cols
        self._q[7:] = np.asarray(q, dtype=float)[cols]
        v = np.ascontiguousarray(np.asarray(v, dtype=float)[cols])
        if out is self._kin_buffer:
            self._kinematics(v, True)
            out.t = t
            return out
        # Into a copy of the buffer (the kernel writes the kinematics there).
        kin = Kinematics(self._kin_cols, self._nj, self._kinematics(v, False))
        kin.t = t
        if out is None:
            return kin
        out.t = t
        for name in ('se3', 'jac', 'twist', 'rate', 'rrot'):
            getattr(out, name)[:] = getattr(kin, name)
        return out

    def _kinematics(self, v: np.ndarray, own: bool) -> np.ndarray:
        """Write the kinematics of the joint positions in self._q into the float buffer.

        Args:
            v: Velocities [rad/s] of the kinematics' joints (nk, ``Kinematics.cols``),
                contiguous float64.
            own: Into the estimator's buffer (those of its last joint sample); when false,
                into a copy of it.

        Returns:
            The buffer written.

        """
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, self._q)
        # Only the frames used; their placements land in the data.oMf views.
        update = pin.updateFramePlacement
        update(model, data, self._imu_id)
        update(model, data, self._foot_ids[0])
        update(model, data, self._foot_ids[1])
        if self._base_live:
            update(model, data, self._base_id)
        sole = self.compliance
        if sole.enabled:
            # The state holds the ground patches under the soles in contact, which the kernel
            # maps the soles onto: R_patch = R_sole exp3(c tau), p_patch = p_sole + R_sole
            # (0, 0, c_n f_n) (the others are not used).
            in_contact = self.contacts.in_contact
            left, right = in_contact('left'), in_contact('right')
            mask = self._patch_mask
            mask[0] = left
            mask[1] = right
            if left:
                sole.patch_from_sole('left')     # refreshes X from the last torque
            if right:
                sole.patch_from_sole('right')
        buf = self._buf if own else self._buf.copy()
        _k.kinematics(self._Jw, *self._frame_arrays, v, buf, self._ibuf)
        return buf

    def process_joints(self, joints: JointSample) -> None:
        """Apply the leg-kinematics update of every stance foot at the current filter time.

        Feet the detector has put into contact since the last sample are added to the state
        first (this sample is their initialisation, not an update); feet it has released are
        marginalised out. Malformed or non-finite samples are rejected and counted under
        'joints_input'.

        Args:
            joints: Joint positions [rad] and velocities [rad/s] in the model's joint order.

        """
        t = joints.t
        if t.__class__ is not float:
            t = float(t)
        q, v = contiguous_pair(joints.q, joints.v)
        if (q.shape != self._nj_shape or v.shape != self._nj_shape or not math.isfinite(t)
                or not _k.prepare_joints(q, v, self._kin_cols, self._q, self._v_kin)):
            self._reject_input('joints_input', t,
                               f'expected {self._nj} finite positions and velocities')
            return
        self._kinematics(self._v_kin, True)
        kin = self._kin_buffer
        kin.t = t
        self._kin = kin
        if not self.initialised:
            return
        active = self._active
        contacts = self.contacts
        # A foot joins the state once loaded (ContactDetector.loaded), and stays while in contact.
        left = contacts.in_contact('left') and (active[0] or contacts.loaded('left'))
        right = contacts.in_contact('right') and (active[1] or contacts.loaded('right'))
        if left == active[0] and right == active[1]:
            # No change: every foot in the state is in stance (the stance mask). The update
            # applies the pending creep first.
            if active[0] or active[1]:
                self._kinematic_update(6 * (active[0] + active[1]), kin)
            return
        if self._drifting:
            self._flush_creep()
        stance = []
        for k, (foot, anchored) in enumerate(zip(FEET, (left, right), strict=True)):
            if anchored:
                if active[k]:
                    stance.append(k)
                else:
                    self._add_foot(foot, kin)
            elif active[k]:
                self._lift_off(foot)
        if stance:
            # Feet added by this sample are in the state but not in this update.
            mask = self._stance_mask
            mask[:] = 0
            mask[stance] = 1
            self._kinematic_update(6 * len(stance), kin)
            mask[:] = self._act

    def _foot_noise(self, stance: tuple[str, ...], kin: Kinematics) -> np.ndarray:
        """Covariance of the stacked sole poses relative to the IMU (encoders + model error)."""
        J = kin.sole_rows(stance[0]) if len(stance) == 1 else kin.jac[6:18]
        Rn = J.dot(J.T)
        Rn *= self._sq2
        for b, foot in enumerate(stance):     # the model noise, position rows turned from the sole
            o = 6 * b
            Rn[o:o + 6, o:o + 6] += kinematics_noise_block(
                kin.se3[1 + FEET.index(foot), :3], self._kin_var)
        return Rn

    def _add_foot(self, foot: str, kin: Kinematics, settled: bool = True) -> None:
        """Add a foot entering contact: its world pose from the estimate and the kinematics.

        ``settled``: the sole lies on the floor, so the flat-ground prior applies; False for
        a sole re-anchored where it slipped to, which may still be rocking (forced level
        there, a sole rolled by half a milliradian tilted the base by as much on the
        heavier scenario with a tighter kinematic noise).
        """
        k = FEET.index(foot)
        slot = FOOT_SLOT[foot]
        self._creep[k] = 0.0
        t_if, R_if = kin.se3[1 + k, 3], kin.se3[1 + k, :3]
        R = self.R
        self.foot_p[foot][:] = self.p + R @ t_if
        self.foot_R[foot][:] = R @ R_if
        # dpf = dp - R [t_if]x dtheta + R n_p ;  dphi = R_if^T dtheta + n_r
        Jc = np.zeros((6, NSTATE))
        Jc[0:3, IP:IP + 3] = _I3
        Jc[0:3, ITH:ITH + 3] = -R @ _skew(t_if)
        Jc[3:6, ITH:ITH + 3] = R_if.T
        Rn = self._foot_noise((foot,), kin)
        Rn[:3, :] = R @ Rn[:3, :]
        Rn[:, :3] = Rn[:, :3] @ R.T
        P = self.P
        rows = Jc @ P
        P[slot:slot + 6, :] = rows
        P[:, slot:slot + 6] = rows.T
        P[slot:slot + 6, slot:slot + 6] = rows @ Jc.T + Rn
        self._qdiag[slot:slot + 6] = self._foot_q
        self._set_active(k, True)
        self._rejected_since = None
        if settled and (self._ground_tilt2 > 0.0 or self._ground_height2 > 0.0):
            self._ground_update(foot)

    def _ground_update(self, foot: str) -> None:
        """Apply the flat-ground prior to a sole at touchdown: level, at the ground height."""
        slot = FOOT_SLOT[foot]
        Rf = self.foot_R[foot]
        rows, res, var = [], [], []
        if self._ground_tilt2 > 0.0:
            # Sole normal z_f = Rf e_z; d(z_f) = -Rf [e_z]x dphi; measured horizontal part 0.
            h = np.zeros((2, NSTATE))
            h[:, slot + 3:slot + 6] = -(Rf @ _skew(_EZ))[:2]
            rows.append(h)
            res.extend(-Rf[:2, 2])
            var += [self._ground_tilt2] * 2
        if self._ground_height2 > 0.0:
            h = np.zeros((1, NSTATE))
            h[0, slot + 2] = 1.0
            rows.append(h)
            res.append(self._ground_z - self.foot_p[foot][2])
            var.append(self._ground_height2)
        H = np.vstack(rows)
        dx, info = kalman_update(self.P, H, np.array(res), np.diag(var), 'ground', self._gate)
        self.stats.record(info)
        if dx is not None and math.isfinite(float(dx.sum())):
            self._apply(dx)

    def _lift_off(self, foot: str, slip_var: np.ndarray | None = None) -> None:
        """Remove a foot that lifted off, then add the slip of the single support.

        The slip (``core.contact.support_variance``) moves the whole state: IMU position and
        stance soles by a horizontal translation, and everything by a rotation about the
        vertical through the stance soles (position, velocity, orientation, soles).
        """
        if self._drifting:
            self._flush_creep()
        self._remove_foot(foot)
        stance = [(k, f) for k, f in enumerate(FEET) if self._active[k]]
        if not stance:
            return
        pivot = np.mean([self.foot_p[f] for _, f in stance], axis=0)
        G = np.zeros((NSTATE, 3))
        G[IP:IP + 2, 0:2] = _I3[:2, :2]
        G[IP:IP + 3, 2] = np.cross(_EZ, self.p - pivot)
        G[ITH:ITH + 3, 2] = self.R.T @ _EZ
        G[IV:IV + 3, 2] = np.cross(_EZ, self.v)
        for _, f in stance:
            slot = FOOT_SLOT[f]
            G[slot:slot + 2, 0:2] = _I3[:2, :2]
            G[slot:slot + 3, 2] = np.cross(_EZ, self.foot_p[f] - pivot)
            G[slot + 3:slot + 6, 2] = self.foot_R[f].T @ _EZ
        Q = (G * (self._support_var if slip_var is None else slip_var)) @ G.T
        self.P += 0.5 * (Q + Q.T)

    def _remove_foot(self, foot: str) -> None:
        """Marginalise a foot leaving contact out of the state."""
        slot = FOOT_SLOT[foot]
        self.P[slot:slot + 6, :] = 0.0
        self.P[:, slot:slot + 6] = 0.0
        self._qdiag[slot:slot + 6] = 0.0
        self._set_active(FEET.index(foot), False)

    def kinematic_residual(self, stance: tuple[str, ...], kin: Kinematics
                           ) -> tuple[np.ndarray, np.ndarray]:
        """Return the residual and Jacobian of the stance-sole poses relative to the IMU.

        The same kernel as the update's (``ins_kernels.kinematic_residual``).

        Args:
            stance: Feet in the state whose kinematics are used, in FEET order.
            kin: Kinematics of the current joint sample.

        Returns:
            Residual (6 per foot: position [m] in the IMU frame, rotation [rad] local to the
            sole, measured minus predicted) and its Jacobian w.r.t. the error state.

        """
        if self._drifting:
            self._flush_creep()
        mask = np.array([foot in stance for foot in FEET], np.int64)
        r = np.empty(12)
        H = np.empty((12, NSTATE))
        E = np.empty((2, 3, 3))
        m = _k.kinematic_residual(self._rot, self.x, mask, kin.se3, r, H, E)
        for o in range(0, m, 6):
            r[o + 3:o + 6] = _log3(E[o // 6])
        return r[:m], H[:m]

    def _kinematic_step(self, m: int) -> tuple[int, float, np.ndarray, np.ndarray]:
        """Run the kinematic update of the stance mask's feet (m rows) on the last sample.

        The creep summed since the soles were last used is applied first (``_flush_creep``,
        in the residual's kernel).

        Returns:
            The status and NIS of ``ins_kernels.kinematic_update``, the innovation (m,) and
            its covariance (m, m).

        """
        r = np.empty(m)
        S = np.empty((m, m))
        if self._drifting:
            self._drifting = False
            _k.stance_residual(self._buf, self._ibuf, r, *self._creep_turns(), True)
        else:
            _k.stance_residual(self._buf, self._ibuf, r, _I3, _I3, False)
        err_a, err_b = self._err
        phi_a = _log3(err_a)
        status, nis = _k.kinematic_update(self._buf, self._ibuf, r, S, phi_a,
                                          _log3(err_b) if m == 12 else phi_a)
        if status == 0:
            self._correct()
        return status, nis, r, S

    def _record_kinematics(self, status: int, nis: float, r: np.ndarray, S: np.ndarray
                           ) -> bool:
        """Count a kinematic update and keep its diagnostics; return whether it was accepted."""
        stats = self.stats
        accepted = status == 0
        (stats.accepted if accepted else stats.rejected)['kinematics'] += 1
        stats.last['kinematics'] = UpdateInfo('kinematics', r, S, nis, accepted)
        return accepted

    def _kinematic_update(self, m: int, kin: Kinematics) -> None:
        """Run the kinematic update on the stance mask's feet (m rows) and record it."""
        if self._record_kinematics(*self._kinematic_step(m)):
            self._rejected_since = None
        elif (m == 12 and self._rejected_since is not None
              and kin.t - self._rejected_since >= self._slip_confirm and self._isolate_slip(kin)):
            self._rejected_since = None
        else:
            mask = self._stance_mask
            self._handle_rejection(tuple(f for k, f in enumerate(FEET) if mask[k]), kin)

    def _isolate_slip(self, kin: Kinematics) -> bool:
        """After double-stance updates rejected for contact.slip_confirm, find a slipped sole.

        A sole that slides at touchdown (a foot landing with speed left) makes the stacked
        update fail the gate although the other sole still holds the base. Each sole's update
        alone is tried on a copy of the state; when one passes the gate and the other does not,
        the failing sole is re-anchored at its measured pose (it slipped), and the holding
        sole's update is applied. What the gate saw of the slip (the slipped sole's residual in
        world x, y and yaw, at least contact.support_*) is added as the slip of a single
        support on the holding sole (``_lift_off``). Without this the filter would run on the
        IMU alone until contact.slip_timeout re-anchors both soles and gives up their position
        information.

        Returns:
            Whether a slipping sole was found (its update was then applied).

        """
        mask = self._stance_mask
        buf, ibuf = self._buf.copy(), self._ibuf.copy()
        trials = []
        for k in range(len(FEET)):      # k: the sole kept
            mask[:] = 0
            mask[k] = 1
            status, nis, r, _ = self._kinematic_step(6)
            trials.append((status == 0, r.copy()))
            self._buf[:] = buf
            self._ibuf[:] = ibuf
        if trials[0][0] == trials[1][0]:
            return False                # both hold or both fail: nothing to single out
        held = 0 if trials[0][0] else 1
        slipped = FEET[1 - held]
        stats = self.stats
        stats.rejected['slip'] += 1
        if stats.rejected['slip'] <= 10:
            stats.events.append((kin.t, f'{slipped} foot slipped (its kinematics alone fail the '
                                        f'gate): re-anchored on the {FEET[held]} foot'))
        # What the gate saw of the slip (world x, y and yaw) has partly gone into the base
        # before the gate failed: it is added as the slip of this single support.
        r = trials[1 - held][1]
        dx, dy, _ = self.R @ r[:3]
        dyaw = float((self.foot_R[slipped] @ r[3:6])[2])
        self._lift_off(slipped, np.maximum(self._support_var, np.array([dx, dy, dyaw]) ** 2))
        self._add_foot(slipped, kin, settled=False)
        mask[:] = 0
        mask[held] = 1
        step = self._kinematic_step(6)
        mask[:] = self._act
        self._record_kinematics(*step)
        return True

    def _handle_rejection(self, stance: tuple[str, ...], kin: Kinematics) -> None:
        """Re-anchor the stance feet after rejected updates lasting contact.slip_timeout."""
        if self._rejected_since is None:
            self._rejected_since = kin.t
            return
        if kin.t - self._rejected_since < self._slip_timeout:
            return
        self.stats.events.append(
            (kin.t, f'kinematics rejected for {kin.t - self._rejected_since:.3f} s: '
                    f'{" and ".join(stance)} foot re-anchored (slip)'))
        for foot in stance:
            self._remove_foot(foot)
            self._add_foot(foot, kin, settled=False)
        self._rejected_since = None

    def _apply(self, dx: np.ndarray) -> None:
        """Add an error-state correction (27,) to the state."""
        self._dx[:] = dx
        self._correct()

    def _correct(self) -> None:
        """Add the correction in the buffer's dx to the state (Pinocchio's exp3 per rotation)."""
        left, right = self._dx_feet
        active = self._active
        _k.apply_correction(self._buf, self._ibuf, _exp3(self._dx_th),
                            _exp3(left) if active[0] else _I3,
                            _exp3(right) if active[1] else _I3)

    # ------------------------------------------------------------------ wrenches

    def process_wrench(self, wrench: WrenchSample) -> None:
        """Run contact detection; a foot leaving contact is marginalised out at once.

        A malformed or non-finite wrench is rejected and counted under 'wrench_input'.

        Args:
            wrench: Ground-on-foot wrench in the sole frame [N, N m].

        """
        force = wrench.force
        if force.__class__ is not _NDARRAY or force.dtype is not _F64:
            force = np.asarray(force, dtype=float)
        t = wrench.t
        if t.__class__ is not float:
            t = float(t)
        foot = wrench.foot
        if foot not in FOOT_SLOT or force.shape != _SHAPE3 or not math.isfinite(t):
            self._reject_input('wrench_input', t, 'non-finite or malformed')
            return
        # As Python floats from here on (cheaper than numpy scalars).
        fx, fy, fz = force.tolist()
        if not math.isfinite(fx * fx + fy * fy + fz * fz):
            self._reject_input('wrench_input', t, 'non-finite or malformed')
            return
        sole = self.compliance
        if sole.enabled or sole.creep_enabled:
            torque = wrench.torque
            plain = (torque.__class__ is _NDARRAY and torque.dtype is _F64
                     and torque.shape == _SHAPE3)
            try:
                tx, ty, tz = torque.tolist() if plain else map(float, torque)
                finite = math.isfinite(tx + ty + tz)
            except (TypeError, ValueError):
                finite = False
            if not finite:
                self._reject_input('wrench_input', t, 'non-finite or malformed torque')
                return
            sole.set_wrench_values(foot, fx, fy, fz, tx, ty, tz)
        if not self.contacts.update_force(foot, t, fz):
            return
        state = self.contacts.in_contact(foot)
        self.stats.contacts = self.contacts.state
        self.stats.events.append(
            (t, f'{foot} foot contact {"on" if state else "off"} '
                f'(normal force {force[2]:.1f} N)'))
        if not state and self._active[FEET.index(foot)]:
            self._lift_off(foot)

    # ------------------------------------------------------------------ output

    def estimate(self) -> BaseState | None:
        """Return the base estimate (pose in odom, twist in the base frame), or None.

        None before initialisation, and when the state is not finite (the filter then resets
        and records the event). The twist uses the gyro fused with the angular rate implied
        by the static stance soles (isotropic variances: the gyro's white noise per sample,
        the joint-velocity noise through the leg Jacobians plus contact.angular_rate_noise,
        0 turning fusion off); when the two disagree beyond the 99.99 % chi-square bound
        (3 dof) a sole is rolling or slipping and the gyro is used alone. The twist
        covariance maps the joint-velocity noise through the legs' rate and the IMU's motion
        relative to the base together: the torso joints, in both, cancel but for the gyro's
        share (added separately they counted twice, ~5 mrad/s in pitch and yaw on Talos).

        """
        kin = self._kin
        if not self.initialised or kin is None:
            return None
        out = np.empty(_k.NOUT)
        if not _k.estimate(self._buf, self._ibuf, out):
            self.stats.events.append((float(self.t), 'state not finite: filter reset'))
            self.stats.rejected['state'] += 1
            self.reset()
            return None
        oMb = self._oMb
        oMb.rotation = self._Rob
        out[3:7] = _se3_to_xyzquat(oMb)[3:]
        # The fields are views of one fresh array (the estimate owns it).
        return BaseState(self.t, out[0:3], out[3:7], out[7:10], out[10:13],
                         out[13:49].reshape(6, 6), out[49:85].reshape(6, 6),
                         self.contacts.state, out[85:88], out[88:91])

    def foot_poses(self) -> dict[str, pin.SE3]:
        """Return the world poses of the feet currently in the state (diagnostics)."""
        if self._drifting:
            self._flush_creep()
        return {foot: pin.SE3(self.foot_R[foot].copy(), self.foot_p[foot].copy())
                for k, foot in enumerate(FEET) if self._active[k]}
