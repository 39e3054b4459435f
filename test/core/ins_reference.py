"""Reference (straightforward) version of the ``ins`` EKF, for the equivalence test only.

A frozen copy of ``humanoid_estimator.core.ins`` as it was before the speed work of issue 7
(commit ba88fd4), with the class renamed ``ReferenceInsEstimator``. The optimised estimator
must reproduce its estimates within 1e-9 (``test_ins_equivalence.py``); the maths and tuning
are the same, only the evaluation order and the data structures differ. Not used at run time.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from scipy.linalg import cho_factor, cho_solve

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.contact import (
    ContactDetector,
    SoleCompliance,
    kinematics_noise_block,
)
from humanoid_estimator.core.ekf import kalman_update
from humanoid_estimator.core.estimator import Estimator
from humanoid_estimator.core.ins import at_rest_prior, level_soles, with_base_yaw
from humanoid_estimator.core.measurements import (
    BaseState,
    ImuSample,
    JointSample,
    WrenchSample,
)
from humanoid_estimator.core.robot import FEET, RobotModel

IP, ITH, IBA, IV, IBG = 0, 3, 6, 9, 12
NCORE = 15
FOOT_SLOT = {'left': 15, 'right': 21}
NSTATE = 27

_I3 = np.eye(3)
_EZ = np.array([0.0, 0.0, 1.0])
_skew = pin.skew
_RATE_GATE = 21.1   # chi-square 99.99 % quantile, 3 dof


class Kinematics:
    """Leg and torso kinematics of one joint sample, relative to the IMU frame.

    Jacobians are with respect to the joint positions; the relative sole Jacobians are formed
    on demand (``foot_jacobian``) for the feet that need them.

    Attributes:
        t: Stamp of the joint sample [s].
        v: Joint velocities [rad/s] (nj,).
        iMb: IMU-from-base placement.
        iMf: IMU-from-sole placement per foot (the ground patch under a compliant sole).
        iMs: IMU-from-sole placement per foot as the joints give it (the Jacobians' frames).
        Ji: 6 x nj local Jacobian of the IMU frame relative to the base.
        Jf: 6 x nj local Jacobian of each sole relative to the base.
        sole_yaw_rate: Per foot, the sole's own turn about its normal at the joint sample
            (its creep, ``SoleCompliance``) [rad/s].

    """

    __slots__ = ('t', 'v', 'iMb', 'iMf', 'iMs', 'Ji', 'Jf', 'sole_yaw_rate', '_J', '_Jm',
                 '_imu_rate', '_twist')

    def __init__(self, t: float, v: np.ndarray, iMb: pin.SE3, iMf: dict[str, pin.SE3],
                 Ji: np.ndarray, Jf: dict[str, np.ndarray],
                 iMs: dict[str, pin.SE3] | None = None,
                 sole_yaw_rate: dict[str, float] | None = None):
        self.t = t
        self.sole_yaw_rate = sole_yaw_rate or dict.fromkeys(FEET, 0.0)
        self.v = v
        self.iMb = iMb
        self.iMf = iMf
        self.iMs = iMf if iMs is None else iMs
        self.Ji = Ji
        self.Jf = Jf
        # Relative sole Jacobians, stacked in FEET order (rows 0:6 left, 6:12 right).
        self._J = np.empty((6 * len(FEET), Ji.shape[1]))
        self._Jm: dict[str, np.ndarray] = {}
        self._imu_rate: dict[tuple[str, ...], tuple[np.ndarray, float]] = {}
        self._twist: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def foot_jacobian(self, foot: str) -> np.ndarray:
        """Return the 6 x nj Jacobian of the sole pose relative to the IMU frame.

        Rows: sole position in the IMU frame [m/rad], then sole rotation in its own frame
        [rad/rad] (a right perturbation), the convention of the kinematic measurement.
        """
        J = self._Jm.get(foot)
        if J is None:
            M = self.iMs[foot]
            o = 6 * FEET.index(foot)
            J = self._J[o:o + 6]
            # Sole twist relative to the IMU, in the sole frame, per joint velocity.
            np.subtract(self.Jf[foot], M.inverse().toActionMatrix() @ self.Ji, out=J)
            np.matmul(M.rotation, J[:3], out=J[:3])
            self._Jm[foot] = J
        return J

    def stacked_foot_jacobian(self) -> np.ndarray:
        """Return the relative Jacobians of both soles stacked (12 x nj, FEET order)."""
        for foot in FEET:
            self.foot_jacobian(foot)
        return self._J

    def twist_terms(self, joint_velocity_var: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return base-from-IMU twist transform and the joint-velocity noise of the IMU twist.

        Args:
            joint_velocity_var: Joint velocity noise variance [rad^2/s^2].

        Returns:
            The 6 x 6 action matrix taking IMU-frame twists to the base frame, the 6 x 6
            covariance of the IMU twist relative to the base from joint-velocity noise, and
            -[t_ib]x (t_ib: base origin in the IMU frame).

        """
        if self._twist is None:
            self._twist = (self.iMb.inverse().toActionMatrix(),
                           joint_velocity_var * (self.Ji @ self.Ji.T),
                           -_skew(self.iMb.translation))
        return self._twist

    def stance_rate(self, stance: tuple[str, ...], joint_velocity_var: float,
                    rate_var: float) -> tuple[np.ndarray, float]:
        """Return the IMU angular velocity implied by static stance soles, and its variance.

        Args:
            stance: Feet in contact (not empty).
            joint_velocity_var: Joint velocity noise variance [rad^2/s^2].
            rate_var: Variance of a stance sole's own rotation rate [rad^2/s^2].

        Returns:
            The rate [rad/s, IMU frame], averaged over the feet with inverse-variance
            weights, and its isotropic variance per axis [rad^2/s^2].

        """
        out = self._imu_rate.get(stance)
        if out is None:
            total = np.zeros(3)
            info = 0.0
            for foot in stance:
                # The IMU turns at the sole's own rate (its creep about its normal) minus
                # the sole's rate relative to it. The Gram trace is rotation invariant: taken
                # on the sole-frame rows.
                Jr = self.foot_jacobian(foot)[3:]
                flat = Jr.reshape(-1)
                w = 1.0 / (joint_velocity_var * float(flat @ flat) / 3.0 + rate_var)
                R = self.iMs[foot].rotation
                total += (R @ (Jr @ -self.v) + R[:, 2] * self.sole_yaw_rate[foot]) * w
                info += w
            out = (total / info, 1.0 / info)
            self._imu_rate[stance] = out
        return out

    def stance_rate_map(self, stance: tuple[str, ...], joint_velocity_var: float,
                        rate_var: float) -> tuple[np.ndarray, float]:
        """Return how the joint velocities enter ``stance_rate``, and its rocking variance.

        Returns:
            M (3 x nj) with rate = M v (IMU frame), and the variance per axis of the weighted
            sum of the soles' own rates (contact.angular_rate_noise) [rad^2/s^2].

        """
        ws = []
        for foot in stance:
            flat = self.foot_jacobian(foot)[3:].reshape(-1)
            ws.append(1.0 / (joint_velocity_var * float(flat @ flat) / 3.0 + rate_var))
        info = sum(ws)
        M = np.zeros((3, self.Ji.shape[1]))
        s2 = 0.0
        for foot, w in zip(stance, ws, strict=True):
            M -= (w / info) * (self.iMs[foot].rotation @ self.foot_jacobian(foot)[3:])
            s2 += (w / info) ** 2
        return M, s2 * rate_var


class ReferenceInsEstimator(Estimator):
    """Error-state EKF on SO(3) fusing the IMU with leg kinematics of the stance feet.

    Args:
        robot: The robot model (frames: imu.frame, base frame, soles).
        config: The estimator config (imu.*, joints.*, contact.*, init.*, filter.nis_gate,
            time.max_dt).

    Attributes:
        contacts: The contact detector; its state decides which feet are in the filter.
        initialised: True once the rest phase has been averaged and the state set.
        t: Filter time [s] (stamp of the last IMU sample), None before the first sample.
        P: Error-state covariance (27 x 27, layout in the module docstring).
        active: Feet whose pose is in the state.

    """

    name = 'ins_reference'

    def __init__(self, robot: RobotModel, config: Config):
        super().__init__(robot, config)
        self.model = robot.model
        self.data = robot.create_data()
        self.contacts = ContactDetector(robot, config)
        self.compliance = SoleCompliance(config)
        self._gravity = np.array([0.0, 0.0, -robot.gravity])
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
        self._ground_tilt2 = float(config['contact.ground_tilt_std']) ** 2
        self._ground_height2 = float(config['contact.ground_height_std']) ** 2
        self._init_duration = float(config['init.duration'])
        self._init_position = np.array(config['init.position'], dtype=float)
        self._init_yaw = float(config['init.yaw'])
        self._init_pos2 = float(config['init.position_std']) ** 2
        self._init_vel2 = float(config['init.velocity_std']) ** 2
        self._init_yaw2 = float(config['init.yaw_std']) ** 2
        self._imu_id = robot.imu_frame_id
        self._base_id = robot.base_frame_id
        self._foot_ids = {foot: robot.feet[foot].frame_id for foot in FEET}
        self._nj = robot.nj
        # Configuration with the free flyer at the identity: frame placements are then relative
        # to the root joint, and relative placements do not depend on the base pose.
        self._q = pin.neutral(self.model)
        # Continuous-time process noise (diagonal, per second); foot entries set while active.
        self._qdiag = np.zeros(NSTATE)
        self._qdiag[ITH:ITH + 3] = self._sg2
        self._qdiag[IV:IV + 3] = self._sa2
        self._qdiag[IBG:IBG + 3] = float(config['imu.gyro_bias_walk']) ** 2
        self._qdiag[IBA:IBA + 3] = float(config['imu.accel_bias_walk']) ** 2
        self._foot_q = np.r_[[float(config['contact.foot_position_walk']) ** 2] * 2,
                             float(config['contact.foot_height_walk']) ** 2,
                             [float(config['contact.foot_orientation_walk']) ** 2] * 2,
                             float(config['contact.foot_yaw_walk']) ** 2]
        self._support_var = np.array([float(config['contact.support_slip_std']) ** 2] * 2
                                     + [float(config['contact.support_twist_std']) ** 2])
        # Model noise of a sole pose (sole frame: in its plane, along its normal; rotation).
        self._kin_var = np.r_[[float(config['contact.kinematics_noise']) ** 2] * 2,
                              float(config['contact.kinematics_vertical_noise']) ** 2,
                              [float(config['contact.kinematics_rotation_noise']) ** 2] * 3]
        # Preallocated work arrays (constant blocks set once).
        self.P = np.zeros((NSTATE, NSTATE))
        self._Pdiag = self.P.reshape(-1)[::NSTATE + 1]
        self._F = np.eye(NCORE)
        self._Sa = np.zeros((3, 6))      # [skew(a) | I]: R @ it gives the rotation/bias rows
        self._Sa[:, 3:] = _I3
        self._H: dict[tuple[str, ...], np.ndarray] = {}
        for stance in (('left',), ('right',), FEET):
            H = np.zeros((6 * len(stance), NSTATE))
            for k, foot in enumerate(stance):
                slot = FOOT_SLOT[foot]
                H[6 * k + 3:6 * k + 6, slot + 3:slot + 6] = _I3
            self._H[stance] = H
        # Output Jacobian: (base pose, IMU local twist) from (dp, dtheta, dba, dv, dbg).
        self._G = np.zeros((12, NCORE))
        self._G[0:3, IP:IP + 3] = _I3
        self._nu = np.zeros(6)
        self.reset()

    # ------------------------------------------------------------------ state handling

    def reset(self) -> None:
        """Forget the state; the filter re-initialises from the next samples at rest."""
        self.contacts.reset()
        self.compliance.reset()
        self.stats.contacts = self.contacts.state
        self.initialised = False
        self.t: float | None = None
        self.R = np.eye(3)
        # The vector parts of the state in the error-state layout (the rotation entries are
        # unused), so that a correction is one addition; p, v, biases, foot positions are views.
        self.x = np.zeros(NSTATE)
        self.p = self.x[IP:IP + 3]
        self.ba = self.x[IBA:IBA + 3]
        self.v = self.x[IV:IV + 3]
        self.bg = self.x[IBG:IBG + 3]
        self.foot_p = {foot: self.x[slot:slot + 3] for foot, slot in FOOT_SLOT.items()}
        self.foot_R = {foot: np.eye(3) for foot in FEET}
        self.active: dict[str, bool] = {foot: False for foot in FEET}
        self._stance: tuple[str, ...] = ()
        self.P[:] = 0.0
        self._qdiag[NCORE:] = 0.0
        self._ground_z = 0.0
        self._gyro = np.zeros(3)
        self._last_dt = 1e-3
        self._kin: Kinematics | None = None
        # Cross-covariance of the state error with the last joint sample's encoder noise as
        # IMU-from-base sees it, cov(e, Ji n): the base pose output composes the two.
        self._W = np.zeros((NSTATE, 6))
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
        t = float(imu.t)
        gyro, accel = imu.gyro, imu.accel
        if type(gyro) is not np.ndarray or type(accel) is not np.ndarray:
            gyro = np.asarray(gyro, dtype=float)
            accel = np.asarray(accel, dtype=float)
        if (not math.isfinite(t) or gyro.shape != (3,) or accel.shape != (3,)
                or not math.isfinite(float(gyro @ gyro + accel @ accel))):
            self._reject_input('imu_input', t, 'non-finite or malformed')
            return
        if self.t is not None and t <= self.t:
            self._reject_input('imu_input', t, f'stamp {t:.6f} s not after {self.t:.6f} s')
            return
        if not self.initialised:
            self._accumulate_init(t, gyro, accel)
            return
        dt_total = t - self.t
        steps = max(1, math.ceil(dt_total / self._max_dt - 1e-9))
        dt = dt_total / steps
        for _ in range(steps):
            self._propagate(gyro, accel, dt)
        if self.compliance.creep_enabled:
            # Stance soles creep under their tangential load (a known input, P unchanged).
            for foot in FEET:
                if self.active[foot]:
                    twist = self.compliance.creep(foot)
                    Rf = self.foot_R[foot]
                    self.foot_p[foot] += Rf @ (twist[:3] * dt_total)
                    self.foot_R[foot] = Rf @ pin.exp3(twist[3:] * dt_total)
        self.t = t
        self._gyro = gyro
        self._last_dt = dt

    def _propagate(self, gyro: np.ndarray, accel: np.ndarray, dt: float) -> None:
        R = self.R
        a = accel - self.ba
        wdt = (gyro - self.bg) * dt
        acc = R @ a
        acc += self._gravity
        hdt2 = 0.5 * dt * dt
        self.p += (self.v + acc * (0.5 * dt)) * dt
        self.v += acc * dt
        dR = pin.exp3(wdt)
        Sa = self._Sa
        Sa[:, :3] = _skew(a)
        RS = R @ Sa   # [R [a]x | R]: sensitivity of the acceleration to (dtheta, dba), negated
        # Error-state transition (right perturbation of R, evaluated at the prior R).
        F = self._F
        F[0, IV] = F[1, IV + 1] = F[2, IV + 2] = dt
        np.multiply(RS, -hdt2, out=F[IP:IP + 3, ITH:ITH + 6])
        np.multiply(RS, -dt, out=F[IV:IV + 3, ITH:ITH + 6])
        F[ITH:ITH + 3, ITH:ITH + 3] = dR.T
        np.multiply(pin.Jexp3(wdt), -dt, out=F[ITH:ITH + 3, IBG:IBG + 3])
        self.R = R @ dR
        P = self.P
        P[:NCORE] = F @ P[:NCORE]
        P[:, :NCORE] = P[:, :NCORE] @ F.T
        self._W[:NCORE] = F @ self._W[:NCORE]
        # White gyro and accel noise, bias and foot random walks (diagonal densities).
        self._Pdiag += self._qdiag * dt

    # ------------------------------------------------------------------ initialisation

    def _accumulate_init(self, t: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        if self._init_t0 is None:
            self._init_t0 = t
        self.t = t
        self._gyro = gyro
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
        R_ib = kin.iMb.rotation
        R = with_base_yaw(pin.Quaternion.FromTwoVectors(u, _EZ).matrix(), R_ib, self._init_yaw)
        span = max(t - self._init_t0, 1e-3)
        # Tilt and accelerometer bias at rest, then the soles on the flat floor (level_soles).
        P6 = at_rest_prior(f, self._sa2, span, self._init_yaw2, self._ba_prior2)
        ba = np.zeros(3)
        stance = [foot for foot in FEET if self.contacts.in_contact(foot)]
        level = False
        if self._ground_tilt2 > 0.0 and stance:
            out = level_soles(R, P6, [kin.iMf[foot].rotation for foot in stance],
                              [self._foot_noise((foot,), kin)[3:, 3:] for foot in stance],
                              self._ground_tilt2, self._gate)
            if out is not None:
                level = True
                R, ba = out
                R = with_base_yaw(R, R_ib, self._init_yaw)
        # Position: base at init.position, or its height from the stance soles at z = 0.
        t_ib = kin.iMb.translation.copy()
        base = self._init_position.copy()
        feet = stance or list(FEET)
        heights = [float((R @ (kin.iMf[foot].translation - t_ib))[2]) for foot in feet]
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
        self._last_dt = span / max(n - 1, 1)

        # Covariance: the base position error is init.position_std: dp = dp_base +
        # R [t_ib]x dtheta.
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
        rpy = np.degrees(pin.rpy.matrixToRpy(R @ kin.iMb.rotation))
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

    def kinematics(self, t: float, q: np.ndarray, v: np.ndarray) -> Kinematics:
        """Return the IMU-relative kinematics of one joint sample (one FK + Jacobians pass).

        Args:
            t: Stamp [s].
            q: Joint positions [rad] (nj,), model order.
            v: Joint velocities [rad/s] (nj,), kept by reference.

        """
        model, data = self.model, self.data
        self._q[7:] = q
        pin.computeJointJacobians(model, data, self._q)
        pin.updateFramePlacements(model, data)
        iMo = data.oMf[self._imu_id].inverse()
        Ji = pin.getFrameJacobian(model, data, self._imu_id, pin.LOCAL)[:, 6:]
        iMs = {}
        Jf = {}
        for foot, fid in self._foot_ids.items():
            iMs[foot] = iMo * data.oMf[fid]
            Jf[foot] = pin.getFrameJacobian(model, data, fid, pin.LOCAL)[:, 6:]
        iMf = iMs
        if self.compliance.enabled:   # the ground patches under compliant soles
            iMf = {foot: M * self.compliance.patch_se3(foot)
                   for foot, M in iMs.items()}
        yaw = {foot: (float(self.compliance.creep(foot)[5]) if self.compliance.creep_enabled
                      else 0.0) for foot in FEET}
        return Kinematics(t, v, iMo * data.oMf[self._base_id], iMf, Ji, Jf, iMs, yaw)

    def process_joints(self, joints: JointSample) -> None:
        """Apply the leg-kinematics update of every stance foot at the current filter time.

        Feet the detector has put into contact since the last sample are added to the state
        first (this sample is their initialisation, not an update); feet it has released are
        marginalised out. Malformed or non-finite samples are rejected and counted under
        'joints_input'.

        Args:
            joints: Joint positions [rad] and velocities [rad/s] in the model's joint order.

        """
        t = float(joints.t)
        q = np.asarray(joints.q, dtype=float)
        v = np.asarray(joints.v, dtype=float)
        if (q.shape != (self._nj,) or v.shape != (self._nj,) or not math.isfinite(t)
                or not math.isfinite(float(q @ q + v @ v))):
            self._reject_input('joints_input', t,
                               f'expected {self._nj} finite positions and velocities')
            return
        kin = self.kinematics(t, q, v.copy())
        self._kin = kin
        self._W[:] = 0.0      # this sample's encoder noise is not in the state yet
        if not self.initialised:
            return
        stance = []
        for foot in FEET:
            # A foot joins the state once loaded, and stays while in contact.
            if self.contacts.in_contact(foot) and (self.active[foot]
                                                   or self.contacts.loaded(foot)):
                if self.active[foot]:
                    stance.append(foot)
                else:
                    self._add_foot(foot, kin)
            elif self.active[foot]:
                self._lift_off(foot)
        if stance:
            self._kinematic_update(tuple(stance), kin)

    def _foot_noise(self, stance: tuple[str, ...], kin: Kinematics) -> np.ndarray:
        """Covariance of the stacked sole poses relative to the IMU (encoders + model error)."""
        J = kin.foot_jacobian(stance[0]) if len(stance) == 1 else kin.stacked_foot_jacobian()
        Rn = J @ J.T
        Rn *= self._sq2
        for b, foot in enumerate(stance):   # model noise in the sole frame, position rows turned
            Rn[6 * b:6 * b + 6, 6 * b:6 * b + 6] += kinematics_noise_block(
                kin.iMf[foot].rotation, self._kin_var)
        return Rn

    def _add_foot(self, foot: str, kin: Kinematics, settled: bool = True) -> None:
        """Add a foot entering contact: its world pose from the estimate and the kinematics."""
        slot = FOOT_SLOT[foot]
        M = kin.iMf[foot]
        t_if, R_if = M.translation, M.rotation
        R = self.R
        self.foot_p[foot][:] = self.p + R @ t_if
        self.foot_R[foot] = R @ R_if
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
        self.active[foot] = True
        self._stance = tuple(f for f in FEET if self.active[f])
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

    def _lift_off(self, foot: str) -> None:
        """Remove a foot that lifted off, then add the slip of the single support."""
        self._remove_foot(foot)
        stance = [f for f in FEET if self.active[f]]
        if not stance:
            return
        pivot = np.mean([self.foot_p[f] for f in stance], axis=0)
        # Columns: world x and y translation, rotation about world z through the pivot.
        G = np.zeros((NSTATE, 3))
        G[IP:IP + 3, 0] = [1.0, 0.0, 0.0]
        G[IP:IP + 3, 1] = [0.0, 1.0, 0.0]
        G[IP:IP + 3, 2] = np.cross(_EZ, self.p - pivot)
        G[ITH:ITH + 3, 2] = self.R.T @ _EZ
        G[IV:IV + 3, 2] = np.cross(_EZ, self.v)
        for f in stance:
            slot = FOOT_SLOT[f]
            G[slot:slot + 3, 0] = [1.0, 0.0, 0.0]
            G[slot:slot + 3, 1] = [0.0, 1.0, 0.0]
            G[slot:slot + 3, 2] = np.cross(_EZ, self.foot_p[f] - pivot)
            G[slot + 3:slot + 6, 2] = self.foot_R[f].T @ _EZ
        Q = G @ np.diag(self._support_var) @ G.T
        self.P += 0.5 * (Q + Q.T)

    def _remove_foot(self, foot: str) -> None:
        """Marginalise a foot leaving contact out of the state."""
        slot = FOOT_SLOT[foot]
        self.P[slot:slot + 6, :] = 0.0
        self.P[:, slot:slot + 6] = 0.0
        self._qdiag[slot:slot + 6] = 0.0
        self.active[foot] = False
        self._stance = tuple(f for f in FEET if self.active[f])

    def kinematic_residual(self, stance: tuple[str, ...], kin: Kinematics
                           ) -> tuple[np.ndarray, np.ndarray]:
        """Return the residual and Jacobian of the stance-sole poses relative to the IMU.

        Args:
            stance: Feet in the state whose kinematics are used, in FEET order.
            kin: Kinematics of the current joint sample.

        Returns:
            Residual (6 per foot: position [m] in the IMU frame, rotation [rad] local to the
            sole, measured minus predicted) and its Jacobian w.r.t. the error state (the
            returned H is a work array, overwritten by the next call).

        """
        H = self._H[stance]
        r = np.empty(H.shape[0])
        R = self.R
        Rt = R.T
        mRt = -Rt
        for k, foot in enumerate(stance):
            slot = FOOT_SLOT[foot]
            meas = kin.iMf[foot]
            y = Rt @ (self.foot_p[foot] - self.p)   # predicted sole position, IMU frame
            MhT = self.foot_R[foot].T @ R           # predicted (IMU-from-sole rotation)^T
            o = 6 * k
            np.subtract(meas.translation, y, out=r[o:o + 3])
            r[o + 3:o + 6] = pin.log3(MhT @ meas.rotation)
            H[o:o + 3, IP:IP + 3] = mRt
            H[o:o + 3, ITH:ITH + 3] = _skew(y)
            H[o:o + 3, slot:slot + 3] = Rt
            np.negative(MhT, out=H[o + 3:o + 6, ITH:ITH + 3])
        return r, H

    def _kinematic_update(self, stance: tuple[str, ...], kin: Kinematics) -> None:
        r, H = self.kinematic_residual(stance, kin)
        Rn = self._foot_noise(stance, kin)
        PHt = self.P @ H.T
        K = cho_solve(cho_factor(H @ PHt + Rn), PHt.T).T    # the gain, for W below
        dx, info = kalman_update(self.P, H, r, Rn, 'kinematics', self._gate)
        if dx is not None:
            # e+ = (I - K H) e - K J n: W <- W - K (H W + sq2 J Ji^T).
            J = (kin.foot_jacobian(stance[0]) if len(stance) == 1
                 else kin.stacked_foot_jacobian())
            self._W -= K @ (H @ self._W + self._sq2 * J @ kin.Ji.T)
        if dx is not None and not math.isfinite(float(dx.sum())):
            # Cannot happen with a positive-definite covariance; guard the state anyway.
            info.accepted = False
            dx = None
        self.stats.record(info)
        if dx is None:
            self._handle_rejection(stance, kin)
            return
        self._rejected_since = None
        self._apply(dx)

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
        self.x += dx   # vector parts; inactive feet have dx = 0 (zero covariance rows)
        self.R = self.R @ pin.exp3(dx[ITH:ITH + 3])
        for foot, slot in FOOT_SLOT.items():
            if self.active[foot]:
                self.foot_R[foot] = self.foot_R[foot] @ pin.exp3(dx[slot + 3:slot + 6])

    # ------------------------------------------------------------------ wrenches

    def process_wrench(self, wrench: WrenchSample) -> None:
        """Run contact detection; a foot leaving contact is marginalised out at once.

        A malformed or non-finite wrench is rejected and counted under 'wrench_input'.

        Args:
            wrench: Ground-on-foot wrench in the sole frame [N, N m].

        """
        force = np.asarray(wrench.force, dtype=float)
        t = float(wrench.t)
        if (wrench.foot not in FOOT_SLOT or force.shape != (3,) or not math.isfinite(t)
                or not math.isfinite(float(force @ force))):
            self._reject_input('wrench_input', t, 'non-finite or malformed')
            return
        if self.compliance.enabled or self.compliance.creep_enabled:
            torque = np.asarray(wrench.torque, dtype=float)
            if torque.shape != (3,) or not math.isfinite(float(torque @ torque)):
                self._reject_input('wrench_input', t, 'non-finite or malformed torque')
                return
            self.compliance.set_wrench(wrench.foot, force, torque)
        if not self.contacts.update(wrench):
            return
        state = self.contacts.in_contact(wrench.foot)
        self.stats.contacts = self.contacts.state
        self.stats.events.append(
            (t, f'{wrench.foot} foot contact {"on" if state else "off"} '
                f'(normal force {force[2]:.1f} N)'))
        if not state and self.active[wrench.foot]:
            self._lift_off(wrench.foot)

    # ------------------------------------------------------------------ output

    def _imu_rate(self, kin: Kinematics
                  ) -> tuple[np.ndarray, float, float, np.ndarray | None]:
        """Fuse the gyro with the angular rate implied by the static stance soles.

        Isotropic variances for the weights: the gyro's white noise per sample, and for the
        soles the joint-velocity noise through the leg Jacobians plus
        contact.angular_rate_noise (0 turns fusion off). When the soles' rate disagrees with
        the gyro beyond the 99.99 % chi-square bound (3 dof), a sole is rolling or slipping
        and the gyro is used alone.

        Returns:
            IMU angular velocity [rad/s, IMU frame], the weight of the gyro in it, the
            variance of the white noise in it that the joint velocities do not carry (the
            gyro's and the soles' own rates) [rad^2/s^2 per axis], and the 3 x nj map of the
            joint velocities into it (None: the gyro alone).

        """
        omega = self._gyro - self.bg
        var_g = self._sg2 / self._last_dt
        if self._rate2 <= 0.0 or var_g <= 0.0 or not self._stance:
            return omega, 1.0, var_g, None
        rate, var_k = kin.stance_rate(self._stance, self._sqd2, self._rate2)
        d = omega - rate
        if float(d @ d) > _RATE_GATE * (var_g + var_k):
            return omega, 1.0, var_g, None
        w = var_k / (var_g + var_k)   # weight of the gyro
        M, var_rock = kin.stance_rate_map(self._stance, self._sqd2, self._rate2)
        return rate + d * w, w, w * w * var_g + (1.0 - w) ** 2 * var_rock, (1.0 - w) * M

    def estimate(self) -> BaseState | None:
        """Return the base estimate (pose in odom, twist in the base frame), or None.

        None before initialisation, and when the state is not finite (the filter then resets
        and records the event).

        """
        kin = self._kin
        if not self.initialised or kin is None:
            return None
        R = self.R
        bXi, Cq, mSt = kin.twist_terms(self._sqd2)
        pq = pin.SE3ToXYZQUAT(pin.SE3(R, self.p) * kin.iMb)   # base position, (x, y, z, w)
        # IMU twist (local) minus the IMU's motion relative to the base, moved to the base.
        Rt_v = R.T @ self.v
        omega, w_gyro, var_w, beta = self._imu_rate(kin)
        nu = self._nu
        nu[:3] = Rt_v
        nu[3:] = omega
        nu -= kin.Ji @ kin.v
        nu_b = bXi @ nu
        # Covariances: base pose (dp_b = dp - R [t_ib]x dtheta, rotation about odom axes
        # R dtheta) and IMU local twist (d(R^T v) = [R^T v]x dtheta + R^T dv,
        # d(omega) = -w_gyro dbg + white noise), in one product.
        G = self._G
        np.matmul(R, mSt, out=G[0:3, ITH:ITH + 3])
        G[3:6, ITH:ITH + 3] = R
        G[6:9, ITH:ITH + 3] = _skew(Rt_v)
        G[6:9, IV:IV + 3] = R.T
        G[9, IBG] = G[10, IBG + 1] = G[11, IBG + 2] = -w_gyro
        C = G @ self.P[:NCORE, :NCORE] @ G.T
        # IMU-from-base of the same joint sample: its encoder noise moves the base as the
        # IMU-local twist Ji n would (T Ji n), and that noise is in the state too (W).
        T = np.zeros((6, 6))
        T[:3, :3] = R
        T[:, 3:] = G[:6, ITH:ITH + 3]
        X = G[:6] @ self._W[:NCORE] @ T.T
        C[:6, :6] += X + X.T + self._sq2 * T @ kin.Ji @ kin.Ji.T @ T.T
        Ci = C[6:, 6:]
        Ci += Cq
        if beta is not None:
            # Joint-velocity noise n: nu takes beta n - Ji n. The torso joints are in both
            # (the soles' rates are relative to the IMU) and cancel but for the gyro's share.
            B = np.zeros_like(kin.Ji)
            B[3:] = beta
            BJ = B @ kin.Ji.T
            Ci += self._sqd2 * (B @ B.T - BJ - BJ.T)
        Ci[3, 3] += var_w
        Ci[4, 4] += var_w
        Ci[5, 5] += var_w
        if not math.isfinite(float(C.sum() + pq.sum() + nu_b.sum())):
            self.stats.events.append((float(self.t), 'state not finite: filter reset'))
            self.stats.rejected['state'] += 1
            self.reset()
            return None
        return BaseState(
            t=float(self.t), position=pq[:3], quaternion=pq[3:],
            linear_velocity=nu_b[:3], angular_velocity=nu_b[3:],
            pose_covariance=C[:6, :6].copy(), twist_covariance=bXi @ Ci @ bXi.T,
            contacts=self.contacts.state, gyro_bias=self.bg.copy(), accel_bias=self.ba.copy())

    def foot_poses(self) -> dict[str, pin.SE3]:
        """Return the world poses of the feet currently in the state (diagnostics)."""
        return {foot: pin.SE3(self.foot_R[foot], self.foot_p[foot].copy())
                for foot in FEET if self.active[foot]}
