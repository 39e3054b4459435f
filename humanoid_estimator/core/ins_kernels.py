"""Compiled kernels of the ``ins`` EKF: strapdown propagation, kinematics, update and output.

Called by :class:`humanoid_estimator.core.ins.InsEstimator` between its Pinocchio calls: the
filter's state is small (15 + 6 per stance foot), so run as numpy and Pinocchio calls from Python
a tick was ~150 calls, most of its time interpreter and wrapper overhead. The kernels do the
filter's arithmetic in compiled code; the library work stays with the libraries:

- Linear algebra through :mod:`humanoid_estimator.core.linalg` (scipy's LAPACK/BLAS bound for
  numba): ``dpotrf`` for the Cholesky factor of S, ``dtrsm`` (``solve_right``) for every solve
  with it (NIS and gain), ``dgemm`` for the products; never an inverse of S. Only 3 x 3
  products, skews, copies and scalings are written out.
- SO(3) by Pinocchio, called by the estimator between the kernels and passed in as arrays:
  ``pin.exp3``/``pin.Jexp3`` of the strapdown step (``propagate`` takes them), ``pin.log3`` of
  the stance soles' rotation errors (``stance_residual`` writes the errors, the estimator puts
  their log3 into the residual for ``kinematic_update``), ``pin.exp3`` of the correction's
  rotation parts (``apply_correction``) and ``pin.SE3ToXYZQUAT`` for the base quaternion
  (``estimate`` writes the base rotation). Measured (thread CPU): ``exp3`` and ``Jexp3``
  0.15 us each, ``log3`` 0.3 us, the quaternion 0.5 us; with the rotation vector, the two
  extra kernel calls (``stance_residual``, ``apply_correction``, 0.6-0.8 us each) and the
  glue, a tick costs ~7 us more CPU (~33 -> ~41 us on the walk) than with these functions
  compiled into the kernels.

Layouts (the module docstring of ``ins`` has the error state). The per-tick kernels
(``propagate``, ``kinematics``, ``stance_residual``, ``kinematic_update``,
``apply_correction``, ``estimate``) take an estimator's two buffers rather than a dozen
arrays, as each array argument costs ~0.07-0.14 us of dispatch (and each call ~0.4 us): a
float64 buffer holding, at the ``B_*`` offsets, the state, P, the process noise, the
transition and output Jacobians' constant entries, the parameters (``P_*``), the last gyro
sample, the kinematics of the last joint sample, the rotation errors, correction and base
rotation exchanged with Pinocchio (``B_ERR``, ``B_DX``, ``B_ROB``), the sole model
(``B_SOLE``: ``SoleCompliance``'s patches, offsets and creep rates), the summed creep
(``B_CREEP``), the scratch space and the supporting joints' masks, and an int64 buffer
(``I_*``) with the feet in the state, the feet whose kinematics an update uses, the feet
whose soles are moved onto their patches and the supporting joint columns. ``InsEstimator``
keeps named views of both. ``kinematics`` takes Pinocchio's arrays explicitly (the buffer
to write into may be a copy of the estimator's). Consecutive steps without a Pinocchio call
between them share a kernel call (the patches in ``kinematics``, the creep in
``propagate`` and ``stance_residual``): each call costs its dispatch.

- rotations (3, 3, 3): IMU orientation R (world-from-IMU), then the left and right sole
  orientations (world-from-sole).
- ``kse3`` (3, 4, 3): from one joint sample, IMU-from-base, IMU-from-left-sole and
  IMU-from-right-sole; rows 0-2 the rotation, row 3 the translation [m].
- ``kjac`` (19, nj): rows 0-5 the IMU frame's local Jacobian relative to the base, 6-11 and
  12-17 the left and right sole Jacobians relative to the IMU (sole position in the IMU frame,
  sole rotation in its own frame), row 18 the joint velocities [rad/s].
- ``ktwist`` (2, 6, 6): base-from-IMU twist transform, joint-velocity noise of the IMU twist.
- ``krate`` (2, 4): per sole, the IMU rate it implies (unweighted, 3) and its weight.

Every function is ``cache=True`` with float64 C arrays and int64 flags, so each compiles once.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from humanoid_estimator.core.contact import SOLE_STORAGE
from humanoid_estimator.core.linalg import cholesky, gemm, solve_columns, symmetrise

IP, ITH, IBA, IV, IBG = 0, 3, 6, 9, 12
NCORE = 15
NSTATE = 27
NOUT = 91   # estimate(): position 3, quaternion 4, twist 6, two 6x6 covariances, biases 6

_FAST = {'cache': True, 'error_model': 'numpy', 'nogil': True}



def _layout(parts: tuple[tuple[str, int], ...]) -> tuple[dict[str, int], int]:
    """Return the offset of each named part laid end to end, and the total size."""
    offsets, o = {}, 0
    for name, size in parts:
        offsets[name] = o
        o += size
    return offsets, o


# Scratch of kinematic_update (the largest user): H, two n x n, four m x n, two m x m, ...,
# and m x 6 for the encoder cross-covariance.
WORK = 12 * NSTATE + 2 * NSTATE * NSTATE + 4 * NSTATE * 12 + 12 + 2 * 12 * 12 + NSTATE + 12 * 6
# One float64 buffer per estimator holds its state, covariance, parameters, the last joint
# sample's kinematics, the sole model and the scratch space, and one int64 buffer its feet
# and joint columns: the per-tick kernels take these two instead of a dozen arrays (each
# array argument costs ~0.07-0.14 us of dispatch). The joint Jacobians and the supporting
# joints' masks come last (their size depends on the robot).
_B, B_JAC = _layout((('rot', 27), ('x', NSTATE), ('P', NSTATE * NSTATE), ('qdiag', NSTATE),
                     ('F', NCORE * NCORE), ('G', 12 * NCORE), ('C', 12 * 39), ('params', 10),
                     ('rdiag', 12), ('gravity', 3), ('gyro', 3), ('se3', 36), ('twist', 72),
                     ('rate', 8), ('rrot', 18), ('err', 18), ('dx', NSTATE), ('rob', 9),
                     ('sole', SOLE_STORAGE),
                     ('creep', 12), ('xn', NSTATE * 6), ('jj', 36), ('xo', 3 * 36),
                     ('work', WORK)))
B_ROT, B_X, B_P, B_QDIAG, B_F = _B['rot'], _B['x'], _B['P'], _B['qdiag'], _B['F']
B_G, B_C, B_PARAMS, B_RDIAG = _B['G'], _B['C'], _B['params'], _B['rdiag']
B_GRAVITY, B_GYRO, B_SE3, B_TWIST = _B['gravity'], _B['gyro'], _B['se3'], _B['twist']
B_RATE, B_ERR, B_DX, B_ROB, B_WORK = _B['rate'], _B['err'], _B['dx'], _B['rob'], _B['work']
# IMU-from-sole rotations of the joint sample's soles before their patches (2, 3, 3): the
# frames of the sole rates at ``B_RATE``.
B_RROT = _B['rrot']
B_SOLE, B_CREEP, B_XN, B_JJ, B_XO = _B['sole'], _B['creep'], _B['xn'], _B['jj'], _B['xo']
# The sole model (``core.contact.SoleCompliance`` keeps its arrays in the buffer): per foot
# the patch rotation (2, 3, 3), offset (2, 3) and creep rates (2, 3). The summed creep per
# foot (2, 6) is a twist: (dx, dy, 0) [m], (0, 0, yaw) [rad].
B_PATCH, B_OFFSET, B_CREEP_RATE = B_SOLE, B_SOLE + 18, B_SOLE + 24
# params: gyro noise density^2 [rad^2/s], last step [s], sole rate variance [rad^2/s^2],
# rate gate, joint position noise^2 [rad^2], kinematic gates for 6 and 12 rows, joint
# velocity noise^2 [rad^2/s^2], 1.0 when the soles creep (0.0 otherwise), 1.0 when the encoder
# cross-covariance at ``B_XN`` is set (0.0: zero, nothing to carry).
P_SG2, P_LAST_DT, P_RATE2, P_RATE_GATE, P_SQ2, P_GATE6, P_GATE12, P_SQD2, P_CREEP, P_XN = range(10)
# Int buffer: feet in the state (2), feet whose kinematics are used (2), feet whose soles are
# moved onto their ground patches (2), the number of supporting joint columns, the columns.
I_ACT, I_STANCE, I_PATCH, I_NCOLS, I_COLS = 0, 2, 4, 6, 7


_NJ_ROWS = 22        # per joint: the kinematics' Jacobian column, the supporting-joint masks


def buffer_sizes(nj: int) -> tuple[int, int]:
    """Return the sizes of the float and int buffers for a robot with ``nj`` joints."""
    return B_JAC + _NJ_ROWS * nj, I_COLS + nj


@njit(**_FAST)
def masks_offset(nj: int) -> int:
    """Return the offset of the supporting-joint masks (3, nj) in the float buffer."""
    return B_JAC + 19 * nj


# ---------------------------------------------------------------------- helpers

@njit(**_FAST)
def _joint_span(ibuf: np.ndarray) -> tuple[int, int]:
    """Return the joint columns [lo, hi) spanning every supporting joint (``I_COLS``, sorted).

    The kinematics' Jacobians are zero outside the supporting joints, so products with them
    run on this span only.
    """
    ncols = ibuf[I_NCOLS]
    if ncols == 0:
        return 0, 0
    return ibuf[I_COLS], ibuf[I_COLS + ncols - 1] + 1


# ---------------------------------------------------------------------- 3 x 3 arithmetic

@njit(**_FAST)
def _matmul3(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """Write A B (3 x 3 each) into ``out`` (not aliasing A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


# ---------------------------------------------------------------------- propagation

@njit(**_FAST)
def _carry_cross_covariance(F: np.ndarray, W: np.ndarray, tmp: np.ndarray, dt: float) -> None:
    """W[:NCORE] <- F W[:NCORE] on F's nonzero blocks (``propagate``'s transition).

    F is the identity but for the position rows (rotation, accelerometer bias, velocity), the
    velocity rows (rotation, accelerometer bias) and the rotation rows (rotation, gyro bias).
    ``tmp`` (3, 6) holds the new rotation rows while the old ones are still read.
    """
    for c in range(6):
        for i in range(3):
            sp = dt * W[IV + i, c]
            sv = 0.0
            sr = 0.0
            for j in range(3):
                wr = W[ITH + j, c]
                wa = W[IBA + j, c]
                sp += F[IP + i, ITH + j] * wr + F[IP + i, IBA + j] * wa
                sv += F[IV + i, ITH + j] * wr + F[IV + i, IBA + j] * wa
                sr += F[ITH + i, ITH + j] * wr + F[ITH + i, IBG + j] * W[IBG + j, c]
            W[IP + i, c] += sp
            W[IV + i, c] += sv
            tmp[i, c] = sr
        for i in range(3):
            W[ITH + i, c] = tmp[i, c]


@njit(**_FAST)
def propagate(buf: np.ndarray, ibuf: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
              dt_total: float, steps: int, dR: np.ndarray, J: np.ndarray) -> bool:
    """Integrate one IMU sample over ``steps`` equal steps of ``dt_total / steps``; propagate P.

    For each step: strapdown on SO(3) (R <- R dR, dR = exp3((gyro - bg) dt)), position and
    velocity with the world acceleration R (accel - ba) + gravity, the error-state transition
    F (right perturbation of R, at the prior R) and P <- F P F^T + diag(qdiag) dt, with the
    feet's identity rows left out of the products; the state's cross-covariance with the last
    joint sample's encoder noise (``B_XN``, see ``kinematic_update``) goes along, W <- F W.
    The rotation vector is the same in every step (the bias does not change during
    propagation), so the caller evaluates its exponential and right Jacobian once, with
    Pinocchio. When the soles creep
    (``P_CREEP``), the creep of each foot in the state over ``dt_total`` (its rates times
    ``dt_total``) is added to the summed creep at ``B_CREEP`` (applied later by
    ``creep_soles`` or ``stance_residual``).

    Args:
        buf: The estimator's float buffer: R, p and v, P updated (with the process noise
            densities, gravity and the transition's constant entries read), the gyro sample
            and the step length stored for the output, the summed creep updated.
        ibuf: The estimator's int buffer (feet in the state).
        gyro: Angular rate [rad/s, IMU frame] (3,).
        accel: Specific force [m/s^2, IMU frame] (3,).
        dt_total: Length of the interval [s].
        steps: Number of steps (>= 1).
        dR: ``pin.exp3((gyro - bg) dt)`` (3, 3).
        J: ``pin.Jexp3((gyro - bg) dt)`` (3, 3).

    Returns:
        False (nothing changed) when an input is not finite.

    """
    for i in range(3):
        if not (math.isfinite(gyro[i]) and math.isfinite(accel[i])):
            return False
    dt = dt_total / steps
    rot = buf[B_ROT:B_ROT + 27].reshape((3, 3, 3))
    x = buf[B_X:B_X + NSTATE]
    P = buf[B_P:B_P + NSTATE * NSTATE].reshape((NSTATE, NSTATE))
    qdiag = buf[B_QDIAG:B_QDIAG + NSTATE]
    F = buf[B_F:B_F + NCORE * NCORE].reshape((NCORE, NCORE))
    gravity = buf[B_GRAVITY:B_GRAVITY + 3]
    work = buf[B_WORK:B_WORK + WORK]
    hdt2 = 0.5 * dt * dt
    T = work[:NCORE * NSTATE].reshape((NCORE, NSTATE))
    R1 = work[NCORE * NSTATE:NCORE * NSTATE + 9].reshape((3, 3))
    vec = work[NCORE * NSTATE + 9:NCORE * NSTATE + 15].reshape((2, 3))
    FW = work[NCORE * NSTATE + 15:NCORE * NSTATE + 15 + 3 * 6].reshape((3, 6))
    W = buf[B_XN:B_XN + NSTATE * 6].reshape((NSTATE, 6))
    a, acc = vec[0], vec[1]
    R = rot[0]
    for _ in range(steps):
        for i in range(3):
            a[i] = accel[i] - x[IBA + i]
        for i in range(3):
            acc[i] = R[i, 0] * a[0] + R[i, 1] * a[1] + R[i, 2] * a[2] + gravity[i]
        for i in range(3):
            x[IP + i] += (x[IV + i] + acc[i] * (0.5 * dt)) * dt
            x[IV + i] += acc[i] * dt
        # [R [a]x | R]: sensitivity of the acceleration to (dtheta, dba), negated.
        for i in range(3):
            s0 = R[i, 1] * a[2] - R[i, 2] * a[1]
            s1 = R[i, 2] * a[0] - R[i, 0] * a[2]
            s2 = R[i, 0] * a[1] - R[i, 1] * a[0]
            F[IP + i, ITH] = s0 * -hdt2
            F[IP + i, ITH + 1] = s1 * -hdt2
            F[IP + i, ITH + 2] = s2 * -hdt2
            F[IV + i, ITH] = s0 * -dt
            F[IV + i, ITH + 1] = s1 * -dt
            F[IV + i, ITH + 2] = s2 * -dt
            for j in range(3):
                F[IP + i, IBA + j] = R[i, j] * -hdt2
                F[IV + i, IBA + j] = R[i, j] * -dt
                F[ITH + i, ITH + j] = dR[j, i]
            F[IP + i, IV + i] = dt
            for j in range(3):
                F[ITH + i, IBG + j] = J[i, j] * -dt
        _matmul3(R, dR, R1)
        R[:] = R1
        # P <- F P F^T with F = diag(F_core, I): core rows, then the core block's columns.
        gemm(1.0, F, False, P[:NCORE], False, 0.0, T)
        gemm(1.0, T[:, :NCORE], False, F, True, 0.0, P[:NCORE, :NCORE])
        for i in range(NCORE):
            for j in range(NCORE, NSTATE):
                P[i, j] = T[i, j]
                P[j, i] = T[i, j]
        for i in range(NSTATE):
            P[i, i] += qdiag[i] * dt
        if buf[B_PARAMS + P_XN] != 0.0:
            _carry_cross_covariance(F, W, FW, dt)
    for i in range(3):
        buf[B_GYRO + i] = gyro[i]
    buf[B_PARAMS + P_LAST_DT] = dt
    if buf[B_PARAMS + P_CREEP] != 0.0:
        # Summed creep twist per foot: (dx, dy, 0) [m], (0, 0, yaw) [rad].
        for f in range(2):
            if ibuf[I_ACT + f] != 0:
                o = B_CREEP + 6 * f
                c = B_CREEP_RATE + 3 * f
                buf[o] += buf[c] * dt_total
                buf[o + 1] += buf[c + 1] * dt_total
                buf[o + 5] += buf[c + 2] * dt_total
    return True


# ---------------------------------------------------------------------- sole model

@njit(**_FAST)
def _turn_soles(rot: np.ndarray, first: int, turns: np.ndarray, mask: np.ndarray) -> None:
    """Right-multiply the sole rotations ``rot[first + f]`` of the feet in ``mask`` by turns[f]."""
    R = np.empty((3, 3))
    for f in range(2):
        if mask[f]:
            _matmul3(rot[first + f, :3], turns[f], R)
            rot[first + f, :3] = R


@njit(**_FAST)
def patch_soles(kse3: np.ndarray, patches: np.ndarray, offsets: np.ndarray, mask: np.ndarray
                ) -> None:
    """Move the kinematic soles onto the ground patches under them: iMf <- iMf X.

    The sole compliance (``core.contact.SoleCompliance``): X has the rotation
    ``patches[f]`` (2, 3, 3), exp3(c tau) (by ``pin.exp3``), and the translation
    ``offsets[f]`` (2, 3), the sink (0, 0, c_n f_n): p_if <- p_if + R_if offset, then
    R_if <- R_if X. Only the feet with ``mask`` (int64, 2) set move. ``kse3`` is a joint
    sample's kinematics (3, 4, 3). Called by ``kinematics``.
    """
    for f in range(2):
        if mask[f]:
            R = kse3[1 + f, :3]
            o = offsets[f]
            for i in range(3):
                kse3[1 + f, 3, i] += R[i, 0] * o[0] + R[i, 1] * o[1] + R[i, 2] * o[2]
    _turn_soles(kse3, 1, patches, mask)


@njit(**_FAST)
def creep_soles(buf: np.ndarray, ibuf: np.ndarray, turn_left: np.ndarray,
                turn_right: np.ndarray) -> None:
    """Move the soles in the state by their summed creep, then zero it.

    In each sole's frame: p_f += R_f (dx, dy, 0) and R_f <- R_f Z, with the summed creep
    twist per foot at ``B_CREEP`` (2, 6): (dx [m], dy [m], 0, 0, 0, yaw [rad]), and Z =
    exp3(0, 0, yaw) (by ``pin.exp3`` of the twist's rotation part).

    Args:
        buf: The estimator's float buffer: soles moved, the summed creep zeroed.
        ibuf: The estimator's int buffer: feet whose pose is in the state (the others do not
            move).
        turn_left: Z of the left sole (3, 3); read only when the foot is in the state.
        turn_right: The same for the right sole.

    """
    rot = buf[B_ROT:B_ROT + 27].reshape((3, 3, 3))
    x = buf[B_X:B_X + NSTATE]
    creep = buf[B_CREEP:B_CREEP + 12].reshape((2, 6))
    R = np.empty((3, 3))
    for f in range(2):
        if ibuf[I_ACT + f] != 0:
            slot = NCORE + 6 * f
            Rf = rot[1 + f]
            for i in range(3):
                x[slot + i] += Rf[i, 0] * creep[f, 0] + Rf[i, 1] * creep[f, 1]
            _matmul3(Rf, turn_left if f == 0 else turn_right, R)
            Rf[:] = R
    creep[:] = 0.0


# ---------------------------------------------------------------------- kinematics

@njit(**_FAST)
def prepare_joints(q: np.ndarray, v: np.ndarray, cols: np.ndarray, q_full: np.ndarray,
                   v_kin: np.ndarray) -> bool:
    """Check a joint sample and copy the kinematics' joints into the Pinocchio configuration.

    Args:
        q: Joint positions [rad] (nj,).
        v: Joint velocities [rad/s] (nj,).
        cols: Joints of the kinematic model, indices into q (int64, nk).
        q_full: Configuration of the kinematic model (7 + nk,): free flyer at the identity,
            joints written.
        v_kin: Output: velocities of those joints (nk,).

    Returns:
        False (nothing written) when any position or velocity is not finite.

    """
    nj = q.shape[0]
    for c in range(nj):
        if not (math.isfinite(q[c]) and math.isfinite(v[c])):
            return False
    for i in range(cols.shape[0]):
        c = cols[i]
        q_full[7 + i] = q[c]
        v_kin[i] = v[c]
    return True


@njit(**_FAST)
def _relative(R_a: np.ndarray, t_a: np.ndarray, R_b: np.ndarray, t_b: np.ndarray,
              out: np.ndarray) -> None:
    """Write a^-1 b (world-from-a and world-from-b placements) as rows R, t into ``out``."""
    for i in range(3):
        for j in range(3):
            out[i, j] = R_a[0, i] * R_b[0, j] + R_a[1, i] * R_b[1, j] + R_a[2, i] * R_b[2, j]
    for i in range(3):
        # Pinocchio's product of a^-1 = (R_a^T, -R_a^T t_a) with b.
        out[3, i] = ((R_a[0, i] * t_b[0] + R_a[1, i] * t_b[1] + R_a[2, i] * t_b[2])
                     - (R_a[0, i] * t_a[0] + R_a[1, i] * t_a[1] + R_a[2, i] * t_a[2]))


@njit(**_FAST)
def kinematics(Jw: np.ndarray, R_oi: np.ndarray, t_oi: np.ndarray, R_ob: np.ndarray,
               t_ob: np.ndarray, R_ol: np.ndarray, t_ol: np.ndarray, R_or: np.ndarray,
               t_or: np.ndarray, v: np.ndarray, buf: np.ndarray, ibuf: np.ndarray) -> None:
    """Form the IMU-relative kinematics of one joint sample from Pinocchio's results.

    Inputs are what ``computeJointJacobians`` and ``updateFramePlacement`` left in the data,
    with the free flyer at the identity (world = base-root frame): the joint Jacobians in the
    world frame and the world placements of the IMU, base and sole frames. The local frame
    Jacobian of a frame is its world Jacobian on the columns of its supporting joints, moved
    into the frame (as ``getFrameJacobian(LOCAL)``); the relative sole Jacobian is the sole
    frame's motion relative to the IMU: Ad(sole <- world) (J_sole - J_imu), position rows
    rotated into the IMU frame. Last, the soles of the feet flagged at ``I_PATCH`` are moved
    onto their ground patches (``patch_soles``, with the sole model's arrays at ``B_SOLE``);
    the sole rates and Jacobians are those of the soles themselves. The IMU rate a stance sole
    implies adds the sole's own turn about its normal when the soles creep (its creep rate,
    ``B_CREEP_RATE``: the last wrench's -k_z tau_z).

    Args:
        Jw: ``data.J`` (6, 6 + nj).
        R_oi: World-from-IMU rotation.
        t_oi: IMU origin in the world [m].
        R_ob: World-from-base rotation.
        t_ob: Base origin in the world [m].
        R_ol: World-from-left-sole rotation.
        t_ol: Left sole origin in the world [m].
        R_or: World-from-right-sole rotation.
        t_or: Right sole origin in the world [m].
        v: Joint velocities [rad/s] (nj,).
        buf: An estimator's float buffer: the supporting joints (1.0) of the IMU, left and
            right sole frames (3, nj, at ``masks_offset``), the joint velocity noise variance
            [rad^2/s^2] (``P_SQD2``), the variance of a stance sole's rotation rate
            [rad^2/s^2] (``P_RATE2``, 0 skips the rates) and the sole model read; the
            kinematics written: placements (``B_SE3``), Jacobians and joint velocities
            (``B_JAC``), twist transform and noise (``B_TWIST``), sole rates and weights
            (``B_RATE``) and their frames (``B_RROT``), Ji Ji^T (``B_JJ``); the encoder
            cross-covariance (``B_XN``) zeroed.
        ibuf: An estimator's int buffer: the joints supporting any of the three frames (the
            Jacobians' other columns are zero and left as they are) and the feet whose soles
            are moved onto their patches.

    """
    nj = v.shape[0]
    kse3 = buf[B_SE3:B_SE3 + 36].reshape((3, 4, 3))
    kjac = buf[B_JAC:B_JAC + 19 * nj].reshape((19, nj))
    ktwist = buf[B_TWIST:B_TWIST + 72].reshape((2, 6, 6))
    krate = buf[B_RATE:B_RATE + 8].reshape((2, 4))
    o = masks_offset(nj)
    masks = buf[o:o + 3 * nj].reshape((3, nj))
    cols = ibuf[I_COLS:I_COLS + ibuf[I_NCOLS]]
    sqd2 = buf[B_PARAMS + P_SQD2]
    rate2 = buf[B_PARAMS + P_RATE2]
    # A new joint sample: its encoder noise is not in the state yet.
    if buf[B_PARAMS + P_XN] != 0.0:
        buf[B_XN:B_XN + NSTATE * 6] = 0.0
        buf[B_PARAMS + P_XN] = 0.0
    _relative(R_oi, t_oi, R_ob, t_ob, kse3[0])
    _relative(R_oi, t_oi, R_ol, t_ol, kse3[1])
    _relative(R_oi, t_oi, R_or, t_or, kse3[2])
    for c in range(nj):
        kjac[18, c] = v[c]
    for c in cols:
        col = 6 + c
        mi = masks[0, c]
        lv0, lv1, lv2 = Jw[0, col], Jw[1, col], Jw[2, col]
        w0, w1, w2 = Jw[3, col], Jw[4, col], Jw[5, col]
        # IMU local Jacobian: R_oi^T (v - t_oi x w), R_oi^T w.
        u0 = mi * (lv0 - (t_oi[1] * w2 - t_oi[2] * w1))
        u1 = mi * (lv1 - (t_oi[2] * w0 - t_oi[0] * w2))
        u2 = mi * (lv2 - (t_oi[0] * w1 - t_oi[1] * w0))
        for i in range(3):
            kjac[i, c] = R_oi[0, i] * u0 + R_oi[1, i] * u1 + R_oi[2, i] * u2
            kjac[3 + i, c] = mi * (R_oi[0, i] * w0 + R_oi[1, i] * w1 + R_oi[2, i] * w2)
        for k in range(2):
            R_of = R_ol if k == 0 else R_or
            t_of = t_ol if k == 0 else t_or
            d = masks[1 + k, c] - mi
            dv0, dv1, dv2 = d * lv0, d * lv1, d * lv2
            dw0, dw1, dw2 = d * w0, d * w1, d * w2
            u0 = dv0 - (t_of[1] * dw2 - t_of[2] * dw1)
            u1 = dv1 - (t_of[2] * dw0 - t_of[0] * dw2)
            u2 = dv2 - (t_of[0] * dw1 - t_of[1] * dw0)
            o = 6 + 6 * k
            for i in range(3):
                kjac[o + i, c] = R_oi[0, i] * u0 + R_oi[1, i] * u1 + R_oi[2, i] * u2
                kjac[o + 3 + i, c] = R_of[0, i] * dw0 + R_of[1, i] * dw1 + R_of[2, i] * dw2
    # Base-from-IMU twist transform Ad(iMb^-1) and the IMU twist noise from joint velocities.
    X = ktwist[0]
    Rb = kse3[0, :3]
    tb = kse3[0, 3]
    X[:] = 0.0
    for i in range(3):
        for j in range(3):
            X[i, j] = Rb[j, i]
            X[3 + i, 3 + j] = Rb[j, i]
    t_bi = np.empty(3)
    for i in range(3):
        t_bi[i] = -(Rb[0, i] * tb[0] + Rb[1, i] * tb[1] + Rb[2, i] * tb[2])
    for j in range(3):
        # [t_bi]x R_bi, column j.
        r0, r1, r2 = X[0, j], X[1, j], X[2, j]
        X[0, 3 + j] = t_bi[1] * r2 - t_bi[2] * r1
        X[1, 3 + j] = t_bi[2] * r0 - t_bi[0] * r2
        X[2, 3 + j] = t_bi[0] * r1 - t_bi[1] * r0
    # Ji Ji^T (Ji: the IMU relative to the base), kept for the base pose covariance
    # (``estimate``); times the joint velocity noise, the IMU twist's noise.
    JJ = buf[B_JJ:B_JJ + 36].reshape((6, 6))
    Cq = ktwist[1]
    lo, hi = _joint_span(ibuf)
    gemm(1.0, kjac[0:6, lo:hi], False, kjac[0:6, lo:hi], True, 0.0, JJ)
    for i in range(6):
        for j in range(6):
            Cq[i, j] = JJ[i, j] * sqd2
    # IMU rate implied by each static sole: minus the sole's rate relative to the IMU.
    if rate2 > 0.0:
        for k in range(2):
            o = 9 + 6 * k
            ss = 0.0
            for i in range(3):
                for c in cols:
                    ss += kjac[o + i, c] * kjac[o + i, c]
            g = np.zeros(3)
            for i in range(3):
                for c in cols:
                    g[i] += kjac[o + i, c] * -v[c]
            Rf = kse3[1 + k, :3]
            # The sole itself turns about its normal at its creep rate (``SoleCompliance``:
            # -k_z tau_z, a known input): the IMU turns at that plus its rate relative to it.
            yaw = buf[B_CREEP_RATE + 3 * k + 2] if buf[B_PARAMS + P_CREEP] != 0.0 else 0.0
            for i in range(3):
                krate[k, i] = (Rf[i, 0] * g[0] + Rf[i, 1] * g[1] + Rf[i, 2] * g[2]
                               + Rf[i, 2] * yaw)
            rrot = buf[B_RROT + 9 * k:B_RROT + 9 * k + 9].reshape((3, 3))
            rrot[:] = Rf
            krate[k, 3] = 1.0 / (sqd2 * ss / 3.0 + rate2)
    patches = buf[B_PATCH:B_PATCH + 18].reshape((2, 3, 3))
    offsets = buf[B_OFFSET:B_OFFSET + 6].reshape((2, 3))
    patch_soles(kse3, patches, offsets, ibuf[I_PATCH:I_PATCH + 2])


# ---------------------------------------------------------------------- kinematic update

@njit(**_FAST)
def kinematic_residual(rot: np.ndarray, x: np.ndarray, stance: np.ndarray, kse3: np.ndarray,
                       r: np.ndarray, H: np.ndarray, E: np.ndarray) -> int:
    """Write the residual and Jacobian of the stance-sole poses relative to the IMU.

    The rotation rows of the residual are log3 of the rotation errors written to ``E``; the
    caller fills them with ``pin.log3``.

    Args:
        rot: Orientations (3, 3, 3).
        x: Vector parts of the state (27,).
        stance: Per foot (left, right), 1 when its kinematics are used (int64, 2).
        kse3: Placements of the joint sample.
        r: Residual out (>= 12): per stance foot, position [m, IMU frame] then rotation
            [rad, local to the sole], measured minus predicted; the rotation rows are left
            for the caller (log3 of E).
        H: Jacobian out (>= 12, 27) w.r.t. the error state; rows past the stance zeroed.
        E: Rotation errors out (2, 3, 3): per stance foot in order, predicted-sole-from-
            measured-sole rotation (the residual's rotation rows are its log3).

    Returns:
        The number of residual rows (6 per stance foot).

    """
    R = rot[0]
    MhT = np.empty((3, 3))
    y = np.empty(3)
    H[:] = 0.0
    o = 0
    for k in range(2):
        if stance[k] == 0:
            continue
        slot = NCORE + 6 * k
        Rf = rot[1 + k]
        meas = kse3[1 + k]
        for i in range(3):
            y[i] = (R[0, i] * (x[slot] - x[IP]) + R[1, i] * (x[slot + 1] - x[IP + 1])
                    + R[2, i] * (x[slot + 2] - x[IP + 2]))
        for i in range(3):
            for j in range(3):
                MhT[i, j] = Rf[0, i] * R[0, j] + Rf[1, i] * R[1, j] + Rf[2, i] * R[2, j]
        _matmul3(MhT, meas[:3], E[o // 6])
        for i in range(3):
            r[o + i] = meas[3, i] - y[i]
        for i in range(3):
            for j in range(3):
                H[o + i, IP + j] = -R[j, i]
                H[o + i, slot + j] = R[j, i]
                H[o + 3 + i, ITH + j] = -MhT[i, j]
            H[o + 3 + i, slot + 3 + i] = 1.0
        H[o, ITH + 1] = -y[2]
        H[o, ITH + 2] = y[1]
        H[o + 1, ITH] = y[2]
        H[o + 1, ITH + 2] = -y[0]
        H[o + 2, ITH] = -y[1]
        H[o + 2, ITH + 1] = y[0]
        o += 6
    return o


@njit(**_FAST)
def stance_residual(buf: np.ndarray, ibuf: np.ndarray, r: np.ndarray, turn_left: np.ndarray,
                    turn_right: np.ndarray, creep: bool) -> int:
    """Run ``kinematic_residual`` on the estimator's buffers (first half of the update).

    With ``creep``, the soles are first moved by their summed creep (``creep_soles``, one
    kernel call fewer per joint sample).

    Args:
        buf: The estimator's float buffer: state and joint-sample kinematics read (the soles
            crept first with ``creep``); H written to the scratch space for
            ``kinematic_update``, the rotation errors at ``B_ERR``.
        ibuf: The estimator's int buffer (feet in the state, feet whose kinematics are used).
        r: Residual out (m,); the rotation rows are left for ``pin.log3`` of the errors.
        turn_left: With ``creep``, exp3 of the left sole's summed creep rotation (3, 3), as
            for ``creep_soles``.
        turn_right: The same for the right sole.
        creep: Apply the summed creep first.

    Returns:
        The number of residual rows.

    """
    if creep:
        creep_soles(buf, ibuf, turn_left, turn_right)
    rot = buf[B_ROT:B_ROT + 27].reshape((3, 3, 3))
    x = buf[B_X:B_X + NSTATE]
    kse3 = buf[B_SE3:B_SE3 + 36].reshape((3, 4, 3))
    H = buf[B_WORK:B_WORK + 12 * NSTATE].reshape((12, NSTATE))
    E = buf[B_ERR:B_ERR + 18].reshape((2, 3, 3))
    return kinematic_residual(rot, x, ibuf[I_STANCE:I_STANCE + 2], kse3, r, H, E)


@njit(**_FAST)
def apply_correction(buf: np.ndarray, ibuf: np.ndarray, dR: np.ndarray, dR_left: np.ndarray,
                     dR_right: np.ndarray) -> None:
    """Add the error-state correction at ``B_DX`` to the state (rotations on the right).

    Args:
        buf: The estimator's float buffer: the correction (27,) read, the vector parts (dx
            added, rotation entries included; they are unused) and orientations updated.
        ibuf: The estimator's int buffer: feet whose pose is in the state.
        dR: ``pin.exp3`` of the IMU rotation correction (3, 3).
        dR_left: ``pin.exp3`` of the left sole's rotation correction (3, 3); read only when
            the foot is in the state.
        dR_right: The same for the right sole.

    """
    rot = buf[B_ROT:B_ROT + 27].reshape((3, 3, 3))
    x = buf[B_X:B_X + NSTATE]
    dx = buf[B_DX:B_DX + NSTATE]
    tmp = np.empty((3, 3))
    for i in range(NSTATE):
        x[i] += dx[i]
    _matmul3(rot[0], dR, tmp)
    rot[0] = tmp
    for k in range(2):
        if ibuf[I_ACT + k] != 0:
            _matmul3(rot[1 + k], dR_left if k == 0 else dR_right, tmp)
            rot[1 + k] = tmp


@njit(**_FAST)
def kinematic_update(buf: np.ndarray, ibuf: np.ndarray, r: np.ndarray, S: np.ndarray,
                     phi_a: np.ndarray, phi_b: np.ndarray) -> tuple[int, float]:
    """Apply the leg-kinematics update of the stance soles (Joseph form, Cholesky, NIS gate).

    Takes the residual ``r`` and H that ``stance_residual`` left, and ``pin.log3`` of its
    rotation errors for the rotation rows. The products run on the active block of P only
    (the core state and the feet in the state). S = H P H^T + R_n with R_n = sq2 J J^T +
    the model noise (J: the stance soles' relative Jacobians; ``rdiag`` per sole in its own
    frame, the position rows turned into the IMU frame); L L^T = S by LAPACK ``dpotrf``;
    K^T = S^-1 H P and NIS = |L^-1 r|^2 by two BLAS ``dtrsm`` with L
    (``linalg.solve_columns``, on H P with r appended as a column);
    P <- (I - K H) P (I - K H)^T + K R_n K^T evaluated as
    A + (K R_n - A H^T) K^T with A = P - K H P (``dgemm``), then symmetrised. The products
    with H skip its zero columns (accelerometer bias, velocity, gyro bias) and those with J
    the joints supporting neither sole nor IMU (``_joint_span``). The correction
    dx = P H^T S^-1 r is written to ``B_DX`` for ``apply_correction`` (which takes
    ``pin.exp3`` of its rotation parts). An accepted update also carries the state's
    cross-covariance with this joint sample's encoder noise seen through the IMU-from-base
    kinematics, W = cov(e, Ji n) at ``B_XN`` (``estimate`` needs it: the base pose is the IMU
    pose composed with IMU-from-base of the same noisy joint sample).

    Args:
        buf: The estimator's float buffer: H (scratch), P and W (updated when the gate passes),
            the joint sample's kinematics, the kinematic model noise per stance row, the joint
            position noise variance and the chi-square gates for 6 and 12 rows read; the
            correction written (status 0), scratch.
        ibuf: The estimator's int buffer: feet in the state, feet whose kinematics are used
            (a subset), supporting joints.
        r: Innovation (m,), m = 6 per stance foot; rotation rows written from phi_a, phi_b.
        S: Innovation covariance out (m, m).
        phi_a: log3 of the first stance sole's rotation error [rad] (3,).
        phi_b: The same for the second (read when m = 12).

    Returns:
        (status, NIS): status 0 accepted (correction at ``B_DX``), 1 gated (NIS above the
        gate or not finite), 2 S not positive definite (NIS inf), 3 accepted by the gate but
        a non-finite correction (P already updated).

    """
    P = buf[B_P:B_P + NSTATE * NSTATE].reshape((NSTATE, NSTATE))
    nj = (buf.shape[0] - B_JAC) // _NJ_ROWS
    kjac = buf[B_JAC:B_JAC + 19 * nj].reshape((19, nj))
    rdiag = buf[B_RDIAG:B_RDIAG + 12]
    sq2 = buf[B_PARAMS + P_SQ2]
    work = buf[B_WORK:B_WORK + WORK]
    dx = buf[B_DX:B_DX + NSTATE]
    active = ibuf[I_ACT:I_ACT + 2]
    stance = ibuf[I_STANCE:I_STANCE + 2]
    m = r.shape[0]
    o = 0
    H = work[o:o + 12 * NSTATE].reshape((12, NSTATE))     # from stance_residual
    o += 12 * NSTATE
    idx = np.empty(NSTATE, np.int64)
    n = 0
    for i in range(NCORE):
        idx[n] = i
        n += 1
    for k in range(2):
        if active[k] != 0:
            for i in range(6):
                idx[n] = NCORE + 6 * k + i
                n += 1
    # The left foot's slot follows the core: unless the right foot is in the state alone, the
    # active block is the leading n x n block of P, used in place; otherwise it is gathered.
    leading = active[0] != 0 or active[1] == 0
    if leading:
        Pa = P[:n, :n]
        Ha = H[:m, :n]
    else:
        Pa = work[o:o + n * n].reshape((n, n))
        Ha = work[o + n * n:o + n * n + m * n].reshape((m, n))
    o += n * n + m * n
    A = work[o:o + n * n].reshape((n, n))
    o += n * n
    HP = work[o:o + m * n].reshape((m, n))
    o += m * n
    # Right-hand sides of the solves as columns: H P, then r. Kt = K^T ends in the first n.
    BT = work[o:o + m * (n + 1)].reshape((m, n + 1))
    Kt = BT[:, :n]
    o += m * (n + 1)
    Et = work[o:o + m * n].reshape((m, n))
    o += m * n
    Rn = work[o:o + m * m].reshape((m, m))
    o += m * m
    L = work[o:o + m * m].reshape((m, m))
    o += m * m
    dxa = work[o:o + n]
    for i in range(3):
        r[3 + i] = phi_a[i]
        if m == 12:
            r[9 + i] = phi_b[i]
    if not leading:
        for i in range(n):
            for j in range(n):
                Pa[i, j] = P[idx[i], idx[j]]
            for j in range(m):
                Ha[j, i] = H[j, idx[i]]
    # Encoder noise through the stance soles' Jacobians (rows in FEET order, contiguous; zero
    # outside the supporting joints' span).
    first = 0 if stance[0] != 0 else 1
    lo, hi = _joint_span(ibuf)
    Js = kjac[6 + 6 * first:6 + 6 * first + m, lo:hi]
    gemm(1.0, Js, False, Js, True, 0.0, Rn)
    for i in range(m):
        for j in range(m):
            Rn[i, j] *= sq2
    # The model noise: rotation rows diagonal (the sole frame), position rows given in the sole
    # frame (in its plane, along its normal) and turned into the IMU frame, R_if D R_if^T.
    kse3 = buf[B_SE3:B_SE3 + 36].reshape((3, 4, 3))
    for b in range(m // 6):
        r0 = 6 * b
        R_if = kse3[1 + first + b, :3]
        for i in range(3):
            for j in range(3):
                Rn[r0 + i, r0 + j] += (R_if[i, 0] * R_if[j, 0] * rdiag[r0]
                                       + R_if[i, 1] * R_if[j, 1] * rdiag[r0 + 1]
                                       + R_if[i, 2] * R_if[j, 2] * rdiag[r0 + 2])
            Rn[r0 + 3 + i, r0 + 3 + i] += rdiag[r0 + 3 + i]
    # H is zero on the bias and velocity columns (6:15, between the IMU pose and the feet):
    # the products with it run on the other two column blocks.
    gemm(1.0, Ha[:, :6], False, Pa[:6], False, 0.0, HP)          # H P = (P H^T)^T
    gemm(1.0, Ha[:, NCORE:], False, Pa[NCORE:], False, 1.0, HP)
    S[:] = Rn
    gemm(1.0, HP[:, :6], False, Ha[:, :6], True, 1.0, S)
    gemm(1.0, HP[:, NCORE:], False, Ha[:, NCORE:], True, 1.0, S)
    symmetrise(S)
    L[:] = S
    if cholesky(L) != 0:
        return 2, math.inf
    for i in range(m):
        for j in range(n):
            BT[i, j] = HP[i, j]
        BT[i, n] = r[i]
    solve_columns(L, BT, True)          # L^-1 H P, L^-1 r
    nis = 0.0
    for i in range(m):
        nis += BT[i, n] * BT[i, n]
    gate = buf[B_PARAMS + P_GATE6] if m == 6 else buf[B_PARAMS + P_GATE12]
    if not math.isfinite(nis) or nis > gate:
        return 1, nis
    solve_columns(L, BT, False)         # K^T = S^-1 H P, S^-1 r
    dxa[:] = 0.0
    for j in range(m):      # dx = P H^T S^-1 r, accumulated over rows j (vectorises over i)
        w = BT[j, n]
        for i in range(n):
            dxa[i] += HP[j, i] * w
    # Joseph form: A = P - K H P; P <- A + (K R_n - A H^T) K^T.
    A[:] = Pa
    gemm(-1.0, Kt, True, HP, False, 1.0, A)
    gemm(1.0, Rn, False, Kt, False, 0.0, Et)          # (K R_n)^T (R_n symmetric)
    gemm(-1.0, Ha[:, :6], False, A[:, :6], True, 1.0, Et)         # - (A H^T)^T
    gemm(-1.0, Ha[:, NCORE:], False, A[:, NCORE:], True, 1.0, Et)
    gemm(1.0, Et, True, Kt, False, 1.0, A)
    if leading:
        for i in range(n):
            for j in range(n):
                P[i, j] = 0.5 * (A[i, j] + A[j, i])
    else:
        for i in range(n):
            for j in range(n):
                P[idx[i], idx[j]] = 0.5 * (A[i, j] + A[j, i])
    # Cross-covariance of the state error with the encoder noise n of this joint sample,
    # taken by the IMU-from-base kinematics (Ji n: the torso joints) in the base pose output:
    # e+ = (I - K H) e - K Js n, so W = cov(e, Ji n) <- W - K (H W + sq2 Js Ji^T).
    W = buf[B_XN:B_XN + NSTATE * 6].reshape((NSTATE, 6))
    o += n      # past dxa
    HW = work[o:o + m * 6].reshape((m, 6))
    # sq2 Js Ji^T: Ji (the IMU relative to the base) is zero but on the torso's joints.
    imu_mask = buf[masks_offset(nj):masks_offset(nj) + nj]
    cols = ibuf[I_COLS:I_COLS + ibuf[I_NCOLS]]
    HW[:] = 0.0
    for c in cols:
        if imu_mask[c] != 0.0:
            for j in range(m):
                js = sq2 * kjac[6 + 6 * first + j, c]
                for a in range(6):
                    HW[j, a] += js * kjac[a, c]
    if buf[B_PARAMS + P_XN] != 0.0:         # a second update on this joint sample
        for j in range(m):
            for c in range(6):
                s = HW[j, c]
                for i in range(n):
                    s += Ha[j, i] * W[idx[i], c]
                HW[j, c] = s
    buf[B_PARAMS + P_XN] = 1.0
    for i in range(n):
        for c in range(6):
            s = 0.0
            for j in range(m):
                s += Kt[j, i] * HW[j, c]
            W[idx[i], c] -= s
    finite = True
    dx[:] = 0.0
    for i in range(n):
        dx[idx[i]] = dxa[i]
        finite = finite and math.isfinite(dxa[i])
    return (0 if finite else 3), nis


# ---------------------------------------------------------------------- output

@njit(**_FAST)
def estimate(buf: np.ndarray, ibuf: np.ndarray, out: np.ndarray) -> bool:
    """Write the base estimate and its covariances into ``out`` (NOUT floats).

    The IMU angular rate is the gyro fused with the rate implied by the stance soles (when
    they agree within the 99.99 % chi-square bound), the base pose is the IMU pose composed
    with IMU-from-base, the base twist the IMU twist minus the IMU's motion relative to the
    base, moved to the base frame. Covariances through one 12 x 15 output Jacobian G; the
    pose covariance adds the encoder noise of IMU-from-base and its cross-covariance with the
    state (``B_XN``). The twist covariance takes the joint-velocity noise through everything
    that reads the joint velocities: the stance legs' rate in omega and the IMU's motion
    relative to the base, whose torso joints cancel (the legs' rate is relative to the IMU);
    the white noise of omega is the gyro's and the soles' own rates, each with its weight.

    Args:
        buf: The estimator's float buffer: state, P, the last joint sample's kinematics, the
            last gyro sample and step, the noise parameters; the output Jacobian (constant
            entries set at construction) and scratch written.
        ibuf: The estimator's int buffer (feet in the state, supporting joints).
        out: position [m, odom] 0:3, base linear velocity [m/s] 7:10 and angular velocity
            [rad/s] 10:13 (base frame), pose covariance 13:49, twist covariance 49:85, gyro
            bias 85:88, accel bias 88:91; the quaternion slots 3:7 are left for the caller
            (``pin.SE3ToXYZQUAT`` of the base rotation, written to ``B_ROB``).

    Returns:
        False when any output (or the base rotation) is not finite.

    """
    R = buf[B_ROT:B_ROT + 9].reshape((3, 3))
    x = buf[B_X:B_X + NSTATE]
    P = buf[B_P:B_P + NSTATE * NSTATE].reshape((NSTATE, NSTATE))
    kse3 = buf[B_SE3:B_SE3 + 36].reshape((3, 4, 3))
    nj = (buf.shape[0] - B_JAC) // _NJ_ROWS
    kjac = buf[B_JAC:B_JAC + 19 * nj].reshape((19, nj))
    ktwist = buf[B_TWIST:B_TWIST + 72].reshape((2, 6, 6))
    krate = buf[B_RATE:B_RATE + 8].reshape((2, 4))
    gyro = buf[B_GYRO:B_GYRO + 3]
    G = buf[B_G:B_G + 12 * NCORE].reshape((12, NCORE))
    C = buf[B_C:B_C + 12 * 39].reshape((12, 39))
    active = ibuf[I_ACT:I_ACT + 2]
    Rb = kse3[0, :3]
    tb = kse3[0, 3]
    sg2 = buf[B_PARAMS + P_SG2]
    last_dt = buf[B_PARAMS + P_LAST_DT]
    rate2 = buf[B_PARAMS + P_RATE2]
    rate_gate = buf[B_PARAMS + P_RATE_GATE]
    omega = np.empty(3)
    for i in range(3):
        omega[i] = gyro[i] - x[IBG + i]
    var_g = sg2 / last_dt
    w_gyro = 1.0
    var_w = var_g
    fused = False
    info = 0.0
    if not (rate2 <= 0.0 or var_g <= 0.0) and (active[0] != 0 or active[1] != 0):
        total = np.zeros(3)
        for k in range(2):
            if active[k] != 0:
                w = krate[k, 3]
                for i in range(3):
                    total[i] += krate[k, i] * w
                info += w
        rate = np.empty(3)
        for i in range(3):
            rate[i] = total[i] / info
        var_k = 1.0 / info
        d = np.empty(3)
        dd = 0.0
        for i in range(3):
            d[i] = omega[i] - rate[i]
            dd += d[i] * d[i]
        if not dd > rate_gate * (var_g + var_k):
            fused = True
            w_gyro = var_k / (var_g + var_k)
            for i in range(3):
                omega[i] = rate[i] + d[i] * w_gyro
            # The white noise the joint velocities do not carry: the gyro's, and each sole's
            # own rate (rocking), weighted as they enter omega.
            s2 = 0.0
            for k in range(2):
                if active[k] != 0:
                    a = krate[k, 3] / info
                    s2 += a * a
            var_w = w_gyro * w_gyro * var_g + (1.0 - w_gyro) * (1.0 - w_gyro) * s2 * rate2
    # Base pose: (R, p) * iMb.
    Rob = buf[B_ROB:B_ROB + 9].reshape((3, 3))
    _matmul3(R, Rb, Rob)
    for i in range(3):
        out[i] = R[i, 0] * tb[0] + R[i, 1] * tb[1] + R[i, 2] * tb[2] + x[IP + i]
    # IMU twist (local) minus the IMU's motion relative to the base, moved to the base.
    nu = np.empty(6)
    Rt_v = np.empty(3)
    for i in range(3):
        Rt_v[i] = R[0, i] * x[IV] + R[1, i] * x[IV + 1] + R[2, i] * x[IV + 2]
        nu[i] = Rt_v[i]
        nu[3 + i] = omega[i]
    lo, hi = _joint_span(ibuf)     # the Jacobians are zero outside
    for i in range(6):
        s = 0.0
        for c in range(lo, hi):
            s += kjac[i, c] * kjac[18, c]
        nu[i] -= s
    X = ktwist[0]
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += X[i, j] * nu[j]
        out[7 + i] = s
    # Output Jacobian: base pose (dp - R [t_ib]x dtheta, R dtheta), IMU local twist
    # ([R^T v]x dtheta + R^T dv, -w_gyro dbg).
    for i in range(3):
        for j in range(3):
            G[i, ITH + j] = -(R[i, (j + 1) % 3] * tb[(j + 2) % 3]
                              - R[i, (j + 2) % 3] * tb[(j + 1) % 3])
            G[3 + i, ITH + j] = R[i, j]
            G[6 + i, IV + j] = R[j, i]
    G[6, ITH], G[6, ITH + 1], G[6, ITH + 2] = 0.0, -Rt_v[2], Rt_v[1]
    G[7, ITH], G[7, ITH + 1], G[7, ITH + 2] = Rt_v[2], 0.0, -Rt_v[0]
    G[8, ITH], G[8, ITH + 1], G[8, ITH + 2] = -Rt_v[1], Rt_v[0], 0.0
    G[9, IBG] = -w_gyro
    G[10, IBG + 1] = -w_gyro
    G[11, IBG + 2] = -w_gyro
    Cov = C[:, :12]
    GP = C[:, 12:27]
    gemm(1.0, G, False, P[:NCORE, :NCORE], False, 0.0, GP)
    gemm(1.0, GP, False, G, True, 0.0, Cov)
    # The base pose takes IMU-from-base from the same joint sample: its encoder noise n moves
    # the base as an IMU-local twist Ji n would, i.e. by T Ji n with T = G_pose diag(R, I);
    # that sample's noise is also in the state (W = cov(e, Ji n)). Pose covariance:
    # G P G^T + G W T^T + T W^T G^T + sq2 T Ji Ji^T T^T.
    W = buf[B_XN:B_XN + NSTATE * 6].reshape((NSTATE, 6))
    xo = buf[B_XO:B_XO + 3 * 36].reshape((3, 6, 6))
    T, GW, TJ = xo[0], xo[1], xo[2]
    JJ = buf[B_JJ:B_JJ + 36].reshape((6, 6))       # Ji Ji^T of the joint sample
    for i in range(3):
        for j in range(3):
            T[i, j] = R[i, j]
            T[3 + i, j] = 0.0
    for i in range(6):
        for j in range(3):
            T[i, 3 + j] = G[i, ITH + j]
    sq2 = buf[B_PARAMS + P_SQ2]
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += T[i, k] * JJ[k, j]
            TJ[i, j] = sq2 * s
    if buf[B_PARAMS + P_XN] != 0.0:
        # G W: G's pose rows are (I, G_theta) on the position and rotation columns.
        for i in range(6):
            for c in range(6):
                s = W[IP + i, c] if i < 3 else 0.0
                for j in range(3):
                    s += G[i, ITH + j] * W[ITH + j, c]
                GW[i, c] = s
    else:
        GW[:] = 0.0
    for i in range(6):
        for j in range(i, 6):
            s = 0.0
            for k in range(6):
                s += TJ[i, k] * T[j, k] + GW[i, k] * T[j, k] + T[i, k] * GW[j, k]
            Cov[i, j] += s
            if j != i:
                Cov[j, i] += s
    # Joint-velocity noise n of the IMU twist relative to the base, A n: the kinematic rate
    # enters omega as (1 - w_gyro) sum_k a_k M_k n (M_k = -R_if_k Jrot_k, a_k its weight),
    # and nu subtracts Ji n. The torso joints are in both (the soles are reached from the
    # IMU through them): they cancel but for the gyro's share. A = B - Ji with B's rotation
    # rows beta = (1 - w_gyro) sum_k a_k M_k, so A A^T = Ji Ji^T - Ji B^T - B Ji^T + B B^T
    # (Ji Ji^T times the joint velocity noise is Cq).
    Cq = ktwist[1]
    for i in range(6):
        for j in range(6):
            Cov[6 + i, 6 + j] += Cq[i, j]
    if fused:
        sqd2 = buf[B_PARAMS + P_SQD2]
        nb = hi - lo
        beta = np.zeros((3, nb))
        for k in range(2):
            if active[k] != 0:
                a = -(1.0 - w_gyro) * krate[k, 3] / info
                R_if = buf[B_RROT + 9 * k:B_RROT + 9 * k + 9].reshape((3, 3))
                o = 9 + 6 * k
                for c in range(nb):
                    j0, j1, j2 = kjac[o, lo + c], kjac[o + 1, lo + c], kjac[o + 2, lo + c]
                    for i in range(3):
                        beta[i, c] += a * (R_if[i, 0] * j0 + R_if[i, 1] * j1 + R_if[i, 2] * j2)
        JB = np.zeros((6, 3))      # Ji beta^T
        BB = np.zeros((3, 3))      # beta beta^T
        for c in range(nb):
            for i in range(6):
                ji = kjac[i, lo + c]
                for a in range(3):
                    JB[i, a] += ji * beta[a, c]
            for i in range(3):
                for a in range(3):
                    BB[i, a] += beta[i, c] * beta[a, c]
        for i in range(6):
            for a in range(3):
                Cov[6 + i, 9 + a] -= sqd2 * JB[i, a]
                Cov[9 + a, 6 + i] -= sqd2 * JB[i, a]
        for i in range(3):
            for a in range(3):
                Cov[9 + i, 9 + a] += sqd2 * BB[i, a]
    for i in range(3):
        Cov[9 + i, 9 + i] += var_w
    XC = C[:6, 27:33]
    twist = C[:6, 33:39]
    gemm(1.0, X, False, Cov[6:, 6:], False, 0.0, XC)
    gemm(1.0, XC, False, X, True, 0.0, twist)
    total_sum = 0.0
    for i in range(12):
        for j in range(12):
            total_sum += Cov[i, j]
    for i in range(6):
        for j in range(6):
            out[13 + 6 * i + j] = Cov[i, j]
            out[49 + 6 * i + j] = twist[i, j]
    for i in range(3):
        out[85 + i] = x[IBG + i]
        out[88 + i] = x[IBA + i]
    for i in range(3):
        total_sum += out[i]
    for i in range(7, 13):
        total_sum += out[i]
    for i in range(3):
        for j in range(3):
            total_sum += Rob[i, j]
    return math.isfinite(total_sum)
