"""Compiled per-tick kernels of the dynamics EKF (core/dynamics.py): numba + scipy's BLAS/LAPACK.

Called from Python, each of the filter's few dozen small products, factorisations and
triangular solves costs more in interpreter and wrapper overhead than in arithmetic, so the
filter's numerical work runs in four ``numba.njit`` kernels, one call each per tick:

- :func:`propagate_covariance`: P <- F P F^T + L Qv L^T by blocks (free-flyer root,
  one-coordinate joints), with the anchors' random walk;
- :func:`measure`: the dense measurement rows (gyro, accelerometer, stance-foot velocities and
  poses) written into one stacked H, their residuals and noise, and the input-noise covariance;
- :func:`fuse`: per-group gating on the prior marginals and the sequential Joseph-form update
  (dense rows, then each encoder selection), with Cholesky factorisations, the dense rows'
  products taken over each group's runs of nonzero columns (:func:`_rows_times`) and each
  Joseph correction on its lower block triangle (:func:`_joseph_lower`);
- :func:`output_covariances`: the base pose and twist covariances of the published estimate.

(:func:`velocity_step` writes the step's v+ and u; :func:`all_finite` and :func:`finite`
check the samples.) The arithmetic is BLAS's and LAPACK's: core/linalg.py's dgemm on
row-contiguous views, dsyrk, dtrsm and dpotrf, plus transposed twins (``solve_columns``,
``syrk_t_lower``: dtrsm from the right and dsyrk on a matrix stored as its transpose, so that
the n x m factors of the update are m rows of n; ``solve_columns_back``: the back
substitution as dtrsm's faster forward one on reversed rows) and a Cholesky factorisation by
32-blocks of dpotrf, dtrsm and dsyrk above 32 rows, where one dpotrf call is slower; the loops
here only copy, scale, gather and add. Every kernel takes float64 arrays (C order, or Pinocchio's
column-major 3x3 rotations) and int64 index arrays, so each compiles once, and is cached on
disk (``cache=True``): the first run after an edit compiles for about 20 s (core.linalg's
kernels included), later runs load in a fraction of a second.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from humanoid_estimator.core.linalg import (
    cholesky,
    gemm,
    solve_columns,
    solve_columns_back,
    solve_right,
    symmetrise,
    symmetrise_lower,
    syrk_lower,
    syrk_t_lower,
)

STATUS_NONE = 0        # no group accepted: nothing changed
STATUS_UPDATED = 1     # P updated, correction in dx
STATUS_SINGULAR = -1   # a stage's S was not positive definite: nothing changed
STATUS_NON_FINITE = 2  # P updated, correction in dx, but dx or P's diagonal not finite


@njit(cache=True)
def propagate_covariance(P: np.ndarray, a_dq: np.ndarray, a_dv: np.ndarray, a_db: np.ndarray,
                         q_in: np.ndarray, D0: np.ndarray, B0: np.ndarray, dt: float,
                         model_var: np.ndarray, walk: np.ndarray) -> bool:
    """Propagate P through one semi-implicit step by blocks, in place.

    With a free-flyer root and one-coordinate joints, d q+ / d q = diag(D0, I) and
    d q+ / d v+ = diag(B0, dt I), so F = [[D, 0, 0], [0, 0, 0]] + [B; I] Fv with
    Fv = [a_dq dt, I + a_dv dt, a_db dt] the v rows over (dq, dv, bias): only Fv P and
    (F P) Fv^T are full products. The bias and the anchors are constants (rows of I). The v+
    noise is Qv = dt^2 q_in + diag(model_var) dt, mapped by L = [B; I].

    Args:
        P: Error-state covariance (n, n), x = (dq, dv) first (2 nv), then the nb bias
            coordinates, then the anchors.
        a_dq: d a / d q (nv, nv).
        a_dv: d a / d v (nv, nv).
        a_db: d a / d bias (nv, nb): the base columns of M^-1 (nb = 0: no bias).
        q_in: Acceleration covariance of the input noise [(m/s^2)^2] (nv, nv).
        D0: d q+ / d q of the root (6, 6) (pin.dIntegrate, ARG0).
        B0: d q+ / d u of the root (6, 6) (pin.dIntegrate, ARG1; u = v+ dt), scaled by dt
            here (overwritten).
        dt: Step [s].
        model_var: Model noise density of each acceleration coordinate [(m/s^2)^2 s] (nv,).
        walk: Random-walk density of the bias and anchor errors (n - 2 nv,), zero for
            inactive anchors.

    Returns:
        Whether the diagonal of the propagated P is finite.

    """
    nv = a_dq.shape[0]
    nx = 2 * nv
    nb = a_db.shape[1]
    nz = nx + nb
    n = P.shape[0]
    B0 *= dt
    Fv = np.empty((nv, nz))
    for i in range(nv):
        for j in range(nv):
            Fv[i, j] = a_dq[i, j] * dt
            Fv[i, nv + j] = a_dv[i, j] * dt
        Fv[i, nv + i] += 1.0
        for j in range(nb):
            Fv[i, nx + j] = a_db[i, j] * dt
    Qv = np.empty((nv, nv))
    dt2 = dt * dt
    for i in range(nv):
        for j in range(nv):
            Qv[i, j] = dt2 * q_in[i, j]
        Qv[i, i] += model_var[i] * dt
    # F P[:nx]: v rows Fv P, q rows D P_q + B (Fv P).
    FP = np.empty((nx, n))
    G = FP[nv:]
    gemm(1.0, Fv, False, P[:nz], False, 0.0, G)
    gemm(1.0, D0, False, P[:6], False, 0.0, FP[:6])
    gemm(1.0, B0, False, G[:6], False, 1.0, FP[:6])
    for i in range(6, nv):
        for j in range(n):
            FP[i, j] = dt * G[i, j] + P[i, j]
    # F Pxx F^T + L Qv L^T = Y E^T + M L^T with Y = (F P)_x, E = diag(D, 0),
    # M = Y Fv^T + L Qv: v columns M, q columns Y_q D^T + M B^T.
    Y = FP[:, :nz]
    Pxx = np.empty((nx, nx))
    M = Pxx[:, nv:]
    gemm(1.0, Y, False, Fv, True, 0.0, M)
    gemm(1.0, B0, False, Qv[:6], False, 1.0, M[:6])
    for i in range(6, nv):
        for j in range(nv):
            M[i, j] += dt * Qv[i, j]
    for i in range(nv):
        for j in range(nv):
            M[nv + i, j] += Qv[i, j]
    gemm(1.0, Y[:, :6], False, D0, True, 0.0, Pxx[:, :6])
    Mq = np.empty((nx, 6))
    Mq[:] = M[:, :6]
    gemm(1.0, Mq, False, B0, True, 1.0, Pxx[:, :6])
    for i in range(nx):
        for j in range(6, nv):
            Pxx[i, j] = dt * M[i, j] + Y[i, j]
    for i in range(nx):
        for j in range(i + 1):
            s = 0.5 * (Pxx[i, j] + Pxx[j, i])
            P[i, j] = s
            P[j, i] = s
        for j in range(nx, n):
            P[i, j] = FP[i, j]
            P[j, i] = FP[i, j]
    for k in range(n - nx):
        P[nx + k, nx + k] += walk[k] * dt
    return _diagonal_finite(P)


@njit(cache=True)
def velocity_step(v: np.ndarray, a: np.ndarray, dt: float, v1: np.ndarray, u: np.ndarray
                  ) -> None:
    """Write v+ = v + a dt and the step u = v+ dt of the semi-implicit Euler step.

    Args:
        v: Generalised velocity (nv,).
        a: Generalised acceleration (nv,).
        dt: Step [s].
        v1: Output: v+ (nv,).
        u: Output: u (nv,).

    """
    for i in range(v.size):
        v1[i] = v[i] + a[i] * dt
        u[i] = v1[i] * dt


@njit(cache=True)
def _diagonal_finite(P: np.ndarray) -> bool:
    """Return whether every diagonal entry of the square matrix P is finite."""
    for i in range(P.shape[0]):
        if not math.isfinite(P[i, i]):
            return False
    return True


@njit(cache=True)
def input_covariance(q_in: np.ndarray, minv: np.ndarray, foot_jacs: np.ndarray,
                     torque_sigma: float, wrench_sd: np.ndarray) -> None:
    """Write the acceleration covariance of the input noise into ``q_in``: G G^T, G = M^-1 B.

    B = [torque_sigma S^T, J_1^T W, J_2^T W, ...]: joint-torque noise through the actuated
    columns, foot-wrench noise through each sole Jacobian (sole frame, W = diag(wrench_sd)).

    Args:
        q_in: Output (nv, nv) [(m/s^2)^2].
        minv: M(q)^-1 (nv, nv).
        foot_jacs: Sole frame Jacobians stacked (6 k, nv).
        torque_sigma: Joint-torque noise [N m].
        wrench_sd: Foot-wrench noise (force [N] x 3, torque [N m] x 3) (6,).

    """
    nv = minv.shape[0]
    nj = nv - 6
    kf = foot_jacs.shape[0]
    # G = M^-1 B: the torque columns are scaled columns of M^-1 (S^T selects them).
    G = np.empty((nv, nj + kf))
    for i in range(nv):
        for j in range(nj):
            G[i, j] = torque_sigma * minv[i, 6 + j]
    B = np.empty((nv, kf))
    for r in range(kf):
        s = wrench_sd[r % 6]
        for i in range(nv):
            B[i, r] = foot_jacs[r, i] * s
    gemm(1.0, minv, False, B, False, 0.0, G[:, nj:])
    syrk_lower(1.0, G, 0.0, q_in)
    symmetrise_lower(q_in)


@njit(cache=True)
def _skew_mul(w: np.ndarray, A: np.ndarray, scale: float, out: np.ndarray) -> None:
    """Add scale * skew(w) @ A to ``out`` (A, out: (3, k))."""
    for j in range(A.shape[1]):
        a0, a1, a2 = A[0, j], A[1, j], A[2, j]
        out[0, j] += scale * (w[1] * a2 - w[2] * a1)
        out[1, j] += scale * (w[2] * a0 - w[0] * a2)
        out[2, j] += scale * (w[0] * a1 - w[1] * a0)


@njit(cache=True)
def measure(Hd: np.ndarray, r: np.ndarray, var: np.ndarray, Ra: np.ndarray,
            q_in: np.ndarray, has_imu: bool, gyro: np.ndarray, accel: np.ndarray,
            gyro_var: float, accel_var: float, v: np.ndarray, imu_a: np.ndarray,
            R_oi: np.ndarray, gravity: np.ndarray, imu_v_dq: np.ndarray,
            imu_a_dq: np.ndarray, imu_a_dv: np.ndarray, imu_jac: np.ndarray,
            a_dq: np.ndarray, a_dv: np.ndarray, minv: np.ndarray, foot_v_dq: np.ndarray,
            foot_jac: np.ndarray, nw: int, accel_bias: np.ndarray, stance: np.ndarray,
            pose_feet: np.ndarray,
            pose_col: np.ndarray, pose_h: np.ndarray, pose_Jl: np.ndarray,
            pose_Ad: np.ndarray, foot_v_var: np.ndarray, foot_pose_var: np.ndarray,
            torque_sigma: float, wrench_sd: np.ndarray, a_dq_keep: np.ndarray,
            a_dv_keep: np.ndarray, creep_on: bool, creep: np.ndarray) -> None:
    """Write the dense measurement rows, residuals and noise of one update.

    Row order: gyro (3) and accelerometer (3) when ``has_imu``, then the velocity of each
    stance sole (6 each), then the pose of each anchored sole (6 each). Frame quantities are
    Pinocchio's LOCAL ones; the accelerometer's specific force is f = a_lin + w x v_lin - R^T g
    with a = ABA(q, v, tau, fext) chained in through d a / d (q, v) (DynamicsModel.accel), and
    through d a / d bias = the base columns of M^-1 when the base wrench bias is estimated.

    Args:
        Hd: Jacobian rows (>= md, >= n_active), zeroed here on the rows written.
        r: Residuals (measured minus predicted) of the rows (>= md,).
        var: Diagonal of the noise covariance of the rows (>= md,).
        Ra: Accelerometer noise covariance (3, 3) (written when ``has_imu``).
        q_in: Input-noise acceleration covariance (nv, nv) (written when ``has_imu``).
        has_imu: Whether the gyro and accelerometer rows are present.
        gyro: Measured angular velocity [rad/s, IMU frame] (3,).
        accel: Measured specific force [m/s^2, IMU frame] (3,).
        gyro_var: Gyro noise variance [(rad/s)^2].
        accel_var: Accelerometer white-noise variance [(m/s^2)^2] (model noise included).
        v: Generalised velocity (nv,).
        imu_a: IMU frame spatial acceleration (linear, angular) (6,).
        R_oi: World-from-IMU rotation (3, 3).
        gravity: Gravity in the world frame [m/s^2] (3,).
        imu_v_dq: d imu_v / d q (6, nv).
        imu_a_dq: d imu_a / d q (6, nv).
        imu_a_dv: d imu_a / d v (6, nv).
        imu_jac: IMU frame Jacobian (6, nv).
        a_dq: d a / d q (nv, nv).
        a_dv: d a / d v (nv, nv).
        minv: M(q)^-1 (nv, nv).
        foot_v_dq: d foot_v / d q of every foot, stacked (6 nfeet, nv).
        foot_jac: Sole frame Jacobians of every foot, stacked (6 nfeet, nv).
        nw: Coordinates of the base wrench bias (its columns follow x = (dq, dv)), 0 or 6.
        accel_bias: The accelerometer bias estimate [m/s^2, IMU frame] (3,), its columns
            after the wrench bias's; empty when it is not estimated.
        stance: Indices of the stance feet (int64).
        pose_feet: Indices of the feet with a pose row (int64).
        pose_col: Column of each pose foot's anchor error in the active state (int64).
        pose_h: log6(anchor^-1 oMf) of each pose foot (k, 6).
        pose_Jl: Jlog6 of that pose (k, 6, 6).
        pose_Ad: Action matrix of its inverse (k, 6, 6).
        foot_v_var: Noise variance of a foot velocity row (6,).
        foot_pose_var: Noise variance of a foot pose row (6,).
        torque_sigma: Joint-torque noise [N m].
        wrench_sd: Foot-wrench noise (6,).
        a_dq_keep: Output: a copy of ``a_dq`` (for the next propagation).
        a_dv_keep: Output: a copy of ``a_dv``.
        creep_on: Whether a stance sole's measured velocity is its creep (else zero).
        creep: Creep rates (v_x, v_y [m/s], w_z [rad/s]) of each foot (nfeet, 3)
            (``SoleCompliance.rates``): the twist (v_x, v_y, 0, 0, 0, w_z) is added to the
            sole's velocity residual.

    """
    nv = v.shape[0]
    a_dq_keep[:] = a_dq
    a_dv_keep[:] = a_dv
    nx = 2 * nv
    row = 0
    if has_imu:
        input_covariance(q_in, minv, foot_jac, torque_sigma, wrench_sd)
        H = Hd[0:6]
        H[:] = 0.0
        vl = np.empty(3)
        w = np.empty(3)
        for i in range(3):
            s = 0.0
            t = 0.0
            for j in range(nv):
                s += imu_jac[i, j] * v[j]
                t += imu_jac[3 + i, j] * v[j]
            vl[i] = s
            w[i] = t
        g_i = np.empty(3)
        for i in range(3):
            g_i[i] = R_oi[0, i] * gravity[0] + R_oi[1, i] * gravity[1] + R_oi[2, i] * gravity[2]
        for i in range(3):
            r[i] = gyro[i] - w[i]
            var[i] = gyro_var
            for j in range(nv):
                H[i, j] = imu_v_dq[3 + i, j]
                H[i, nv + j] = imu_jac[3 + i, j]
        # f = a_lin + w x v_lin - R^T g.
        r[3] = accel[0] - (imu_a[0] + w[1] * vl[2] - w[2] * vl[1] - g_i[0])
        r[4] = accel[1] - (imu_a[1] + w[2] * vl[0] - w[0] * vl[2] - g_i[1])
        r[5] = accel[2] - (imu_a[2] + w[0] * vl[1] - w[1] * vl[0] - g_i[2])
        Hq = np.empty((3, nv))
        Hv = np.empty((3, nv))
        Hq[:] = imu_a_dq[:3]
        Hv[:] = imu_a_dv[:3]
        # Partial derivatives at fixed a, then the chain through a(q, v).
        _skew_mul(vl, imu_v_dq[3:], -1.0, Hq)
        _skew_mul(w, imu_v_dq[:3], 1.0, Hq)
        _skew_mul(g_i, imu_jac[3:], -1.0, Hq)
        _skew_mul(vl, imu_jac[3:], -1.0, Hv)
        _skew_mul(w, imu_jac[:3], 1.0, Hv)
        Ji = imu_jac[:3]
        gemm(1.0, Ji, False, a_dq, False, 1.0, Hq)
        gemm(1.0, Ji, False, a_dv, False, 1.0, Hv)
        H[3:6, :nv] = Hq
        H[3:6, nv:nx] = Hv
        if nw > 0:
            # The bias is a generalised torque on the base: d a / d bias = M^-1[:, :nw].
            gemm(1.0, Ji, False, minv[:, :nw], False, 0.0, H[3:6, nx:nx + nw])
        if accel_bias.size > 0:
            # f + b_a: the bias adds to the predicted specific force.
            for i in range(3):
                H[3 + i, nx + nw + i] = 1.0
                r[3 + i] -= accel_bias[i]
        # Input noise reaches the predicted specific force through M^-1 (full 3x3).
        JQ = np.empty((3, nv))
        gemm(1.0, Ji, False, q_in, False, 0.0, JQ)
        gemm(1.0, JQ, False, Ji, True, 0.0, Ra)
        for i in range(3):
            Ra[i, i] += accel_var
            var[3 + i] = Ra[i, i]
        row = 6
    for k in range(stance.size):
        f = stance[k]
        H = Hd[row:row + 6]
        H[:] = 0.0
        for i in range(6):
            s = 0.0
            for j in range(nv):
                H[i, j] = foot_v_dq[6 * f + i, j]
                H[i, nv + j] = foot_jac[6 * f + i, j]
                s += foot_jac[6 * f + i, j] * v[j]
            r[row + i] = -s
            var[row + i] = foot_v_var[i]
        if creep_on:
            r[row] += creep[f, 0]
            r[row + 1] += creep[f, 1]
            for i in range(2, 5):
                r[row + i] += 0.0       # the creep twist's zeros, as an added vector has
            r[row + 5] += creep[f, 2]
        row += 6
    for k in range(pose_feet.size):
        f = pose_feet[k]
        H = Hd[row:row + 6]
        H[:] = 0.0
        gemm(1.0, pose_Jl[k], False, foot_jac[6 * f:6 * f + 6], False, 0.0, H[:, :nv])
        c = pose_col[k]
        gemm(-1.0, pose_Jl[k], False, pose_Ad[k], False, 0.0, H[:, c:c + 6])
        for i in range(6):
            r[row + i] = -pose_h[k, i]
            var[row + i] = foot_pose_var[i]
        row += 6


@njit(cache=True)
def _cholesky(S: np.ndarray) -> int:
    """Factorise S = L L^T in place (lower triangle), by 32-blocks above 32 rows.

    The right-looking blocked Cholesky (LAPACK's dpotrf on the diagonal blocks, dtrsm and
    dsyrk for the rest): at these sizes it is several times faster than one dpotrf call,
    which switches to a slower path from 64 rows.

    Returns:
        0 on success, else the order of the first leading minor that is not positive definite.

    """
    m = S.shape[0]
    nb = 32
    if m <= nb:
        return cholesky(S)
    j = 0
    while j < m:
        e = min(j + nb, m)
        info = cholesky(S[j:e, j:e])
        if info != 0:
            return info + j
        if e < m:
            S21T = np.empty((e - j, m - e))
            for a in range(e - j):
                for b in range(m - e):
                    S21T[a, b] = S[e + b, j + a]
            solve_columns(S[j:e, j:e], S21T, True)     # L21 = S21 L11^-T
            syrk_t_lower(-1.0, S21T, S[e:, e:])     # S22 - L21 L21^T
            for a in range(e - j):
                for b in range(m - e):
                    S[e + b, j + a] = S21T[a, b]
        j = e
    return 0


@njit(cache=True)
def innovation_nis(S: np.ndarray, residual: np.ndarray) -> float:
    """Return residual^T S^-1 residual by a Cholesky factorisation (inf if S is not PD)."""
    m = S.shape[0]
    L = S.copy()
    if _cholesky(L) != 0:
        return math.inf
    y = residual.copy().reshape((1, m))
    solve_right(L, y, True)     # y L^T = r^T: y = (L^-1 r)^T
    s = 0.0
    for i in range(m):
        s += y[0, i] * y[0, i]
    return s


@njit(cache=True)
def _scatter(A: np.ndarray, P: np.ndarray, idx: np.ndarray, full: bool) -> None:
    """Write A into P over the indices ``idx`` (all of P when ``full``)."""
    n = A.shape[0]
    if full:
        P[:] = A
        return
    for i in range(n):
        pi = idx[i]
        for j in range(n):
            P[pi, idx[j]] = A[i, j]


@njit(cache=True)
def _group_runs(H: np.ndarray, off: np.ndarray, runs: np.ndarray, nruns: np.ndarray) -> None:
    """Write the runs of consecutive columns of each row group of H that hold a nonzero entry.

    Args:
        H: Rows (m, n).
        off: Offsets of the groups' rows (int64, ngroups + 1).
        runs: Output: run k of group g is columns runs[g, 2 k]:runs[g, 2 k + 1], ascending
            (int64, (ngroups, n + 1)).
        nruns: Output: number of runs per group (int64, ngroups).

    """
    n = H.shape[1]
    for g in range(off.size - 1):
        k = 0
        inside = False
        for j in range(n):
            nonzero = False
            for i in range(off[g], off[g + 1]):
                if H[i, j] != 0.0:
                    nonzero = True
                    break
            if nonzero and not inside:
                runs[g, 2 * k] = j
                inside = True
            elif inside and not nonzero:
                runs[g, 2 * k + 1] = j
                k += 1
                inside = False
        if inside:
            runs[g, 2 * k + 1] = n
            k += 1
        nruns[g] = k


_MAX_RUNS = 4   # a group with more column runs is multiplied on gathered columns instead


@njit(cache=True)
def _run_gather(H: np.ndarray, runs: np.ndarray, nr: int, B: np.ndarray, by_rows: bool
                ) -> tuple[np.ndarray, np.ndarray]:
    """Return H's columns in the runs, and B's rows (``by_rows``) or columns in them."""
    nc = 0
    for k in range(nr):
        nc += runs[2 * k + 1] - runs[2 * k]
    m = H.shape[0]
    p = B.shape[1] if by_rows else B.shape[0]
    Hc = np.empty((m, nc))
    Bc = np.empty((nc, p)) if by_rows else np.empty((p, nc))
    c = 0
    for k in range(nr):
        for j in range(runs[2 * k], runs[2 * k + 1]):
            for i in range(m):
                Hc[i, c] = H[i, j]
            if by_rows:
                Bc[c] = B[j]
            else:
                for i in range(p):
                    Bc[i, c] = B[i, j]
            c += 1
    return Hc, Bc


@njit(cache=True)
def _rows_times(H: np.ndarray, runs: np.ndarray, nr: int, B: np.ndarray, out: np.ndarray,
                transposed: bool = False) -> None:
    """Write out = H B, or out = B H^T (``transposed``), H (m, n) zero outside its column runs.

    The foot and gyro rows touch only the base and one chain of joints, a few runs of
    consecutive columns runs[:2 nr]: the sum of the runs' products H[:, a:b] B[a:b] (or
    B[:, a:b] H[:, a:b]^T; a dgemm each, on views) is the full product without the exact
    zeros. Above ``_MAX_RUNS`` runs, one dgemm on the gathered columns of H and rows (or
    columns) of B.
    """
    if nr == 0:
        out[:] = 0.0
        return
    if nr > _MAX_RUNS:
        Hc, Bc = _run_gather(H, runs, nr, B, not transposed)
        if transposed:
            gemm(1.0, Bc, False, Hc, True, 0.0, out)
        else:
            gemm(1.0, Hc, False, Bc, False, 0.0, out)
        return
    for k in range(nr):
        a = runs[2 * k]
        b = runs[2 * k + 1]
        beta = 0.0 if k == 0 else 1.0
        if transposed:
            gemm(1.0, B[:, a:b], False, H[:, a:b], True, beta, out)
        else:
            gemm(1.0, H[:, a:b], False, B[a:b], False, beta, out)


@njit(cache=True)
def _joseph_lower(LT: np.ndarray, KT: np.ndarray, A: np.ndarray) -> None:
    """Subtract L K^T from A on its lower block triangle, then mirror it: A symmetric.

    The Joseph form's correction (A H^T - K R) K^T is symmetric up to rounding, so only the
    blocks on and below the diagonal are multiplied (dgemm per 24-row block, about 60 % of
    the full product at n = 88) and the upper triangle is copied from the lower one: the
    posterior comes out exactly symmetric, and is written into P without a second pass.

    Args:
        LT: L^T (m, n), row-contiguous.
        KT: K^T (m, n), row-contiguous.
        A: The matrix (n, n), updated in place.

    """
    n = A.shape[0]
    nb = 24
    i0 = 0
    while i0 < n:
        i1 = min(i0 + nb, n)
        gemm(-1.0, LT[:, i0:i1], True, KT[:, :i1], False, 1.0, A[i0:i1, :i1])
        i0 = i1
    symmetrise_lower(A)


@njit(cache=True)
def fuse(P: np.ndarray, idx: np.ndarray, full: bool, r: np.ndarray, var: np.ndarray,
         thr: np.ndarray, thr_row: float, sel_start: np.ndarray, sel_off: np.ndarray,
         Hd: np.ndarray, dense_off: np.ndarray, Ra: np.ndarray, ra_row: int, dx: np.ndarray,
         nis: np.ndarray, ok: np.ndarray, rows: np.ndarray, S_out: np.ndarray) -> int:
    """Gate each group on its marginal NIS, then apply the accepted ones in Joseph form.

    Every group is gated on its innovation covariance under the prior. An encoder group
    that fails its gate is isolated channel by channel: the rows whose own NIS
    (r_i^2 / S_ii) is within ``thr_row`` are applied, the others dropped (a glitching
    encoder, or a prediction too far off for the group's gate, does not cost the filter
    every other joint's measurement). The accepted groups
    are fused as one linear update in exact sequential stages: the dense rows ``Hd``, then
    each encoder group, which measures contiguous error-state coordinates directly (H = rows
    of I) and so needs only rows of P, with the residual of the previous stages' correction.
    Each stage is S = L L^T (dpotrf), W = P H^T L^-T and K = W L^-1 (dtrsm), A = P - W W^T
    (dsyrk) and the Joseph form P+ = A - (A H^T - K R) K^T (dgemm). The n x m factors are
    kept transposed (H P, W^T, K^T: m rows of n), where the triangular solves are from BLAS's
    right side, its faster variant at these sizes, and the encoder rows are row gathers.
    The dense rows' H P, H P H^T and H A are taken per group over the runs of consecutive
    columns where the group's rows are nonzero, a dgemm per run on views of H and P (found
    here, so any exact zero column of H is skipped, none assumed; a group scattered over
    more than a few runs is multiplied on its gathered columns).

    Args:
        P: Error-state covariance (N, N); the posterior is written into it (symmetrised) on
            success, over the active indices only.
        idx: Active error-state indices (int64, n), x then the active anchors.
        full: Whether ``idx`` is every index (then P is used without a gather).
        r: Residuals: the selection groups' rows, then the dense rows (m,).
        var: Diagonal of R in the same order (m,).
        thr: Chi-square gate of each group (selection groups, then dense groups).
        thr_row: Chi-square gate of one encoder row (1 dof); 0 turns the isolation off.
        sel_start: First active-state column of each selection group (int64).
        sel_off: Offsets of the selection groups in ``r`` (int64, nsel + 1).
        Hd: Dense Jacobian rows (>= md, >= n), active columns.
        dense_off: Offsets of the dense groups' rows in ``Hd`` (int64, ndense + 1).
        Ra: Full noise covariance of the dense rows ra_row:ra_row + 3 (off-diagonal part
            added to S; its diagonal is in ``var``).
        ra_row: First dense row of ``Ra``, or -1.
        dx: Output: correction of the active error state (>= n,).
        nis: Output: NIS of each group.
        ok: Output: whether each group is applied (all its rows, or for an encoder group
            that failed its gate, the rows that passed theirs).
        rows: Output: rows applied per group (int64).
        S_out: Output: each group's innovation covariance, row-major blocks one after the
            other (sum of m_g^2).

    Returns:
        STATUS_UPDATED, STATUS_NON_FINITE (updated, but dx or P's diagonal is not finite),
        STATUS_NONE (nothing accepted) or STATUS_SINGULAR.

    """
    n = idx.size
    nsel = sel_start.size
    ndense = dense_off.size - 1
    # A: the prior of the active indices, then each stage's posterior (P is written only at
    # the end, so that a rejected update leaves it as it was).
    A = np.empty((n, n))
    if full:
        Pa = P
    else:
        for i in range(n):
            for j in range(n):
                A[i, j] = P[idx[i], idx[j]]
        Pa = A
    ms = sel_off[nsel]
    so = 0
    any_sel = False
    row_ok = np.empty(ms, np.bool_)
    for g in range(nsel):
        c0 = sel_start[g]
        o = sel_off[g]
        m = sel_off[g + 1] - o
        Sg = S_out[so:so + m * m].reshape((m, m))
        for i in range(m):
            for j in range(m):
                Sg[i, j] = Pa[c0 + i, c0 + j]
            Sg[i, i] += var[o + i]
        nis[g] = innovation_nis(Sg, r[o:o + m])
        ok[g] = math.isfinite(nis[g]) and nis[g] <= thr[g]
        isolate = not ok[g] and math.isfinite(nis[g]) and thr_row > 0.0
        rows[g] = 0
        for i in range(m):
            ri = r[o + i]
            row_ok[o + i] = ok[g] or (isolate and ri * ri <= thr_row * Sg[i, i])
            if row_ok[o + i]:
                rows[g] += 1
        ok[g] = rows[g] > 0
        any_sel = any_sel or ok[g]
        so += m * m
    md = dense_off[ndense]
    mk = 0
    keep = np.empty(md, np.int64)
    Hm = Hd[:md, :n]
    HP = np.empty((md, n))
    Sd = np.empty((md, md))
    runs = np.empty((ndense, n + 1), np.int64)
    nruns = np.empty(ndense, np.int64)
    if md > 0:
        # S = H P H^T group by group over each group's runs of nonzero columns.
        _group_runs(Hm, dense_off, runs, nruns)
        for g in range(ndense):
            o = dense_off[g]
            e = dense_off[g + 1]
            _rows_times(Hm[o:e], runs[g], nruns[g], Pa, HP[o:e])
        for g in range(ndense):
            o = dense_off[g]
            e = dense_off[g + 1]
            _rows_times(Hm[o:e], runs[g], nruns[g], HP, Sd[:, o:e], True)
        for i in range(md):
            Sd[i, i] += var[ms + i]
        if ra_row >= 0:
            for i in range(3):
                for j in range(3):
                    if i != j:
                        Sd[ra_row + i, ra_row + j] += Ra[i, j]
        for g in range(ndense):
            o = dense_off[g]
            m = dense_off[g + 1] - o
            Sg = S_out[so:so + m * m].reshape((m, m))
            Sg[:] = Sd[o:o + m, o:o + m]
            gi = nsel + g
            nis[gi] = innovation_nis(Sg, r[ms + o:ms + o + m])
            ok[gi] = math.isfinite(nis[gi]) and nis[gi] <= thr[gi]
            rows[gi] = m if ok[gi] else 0
            if ok[gi]:
                for i in range(m):
                    keep[mk] = o + i
                    mk += 1
            so += m * m
    if not any_sel and mk == 0:
        return STATUS_NONE
    dx[:n] = 0.0
    if full:
        A[:] = P
    if mk > 0:
        # Stage 1: the accepted dense rows.
        WT = np.empty((mk, n))
        Sk = np.empty((mk, mk))
        rk = np.empty(mk)
        vk = np.empty(mk)
        ra_k = -1
        for a in range(mk):
            ka = keep[a]
            if ka == ra_row:
                ra_k = a
            rk[a] = r[ms + ka]
            vk[a] = var[ms + ka]
            WT[a] = HP[ka]
            for b in range(mk):
                Sk[a, b] = Sd[ka, keep[b]]
        if _cholesky(Sk) != 0:
            return STATUS_SINGULAR
        solve_columns(Sk, WT, True)           # W^T = (P H^T L^-T)^T
        syrk_t_lower(-1.0, WT, A)          # A = (I - K H) P = P - W W^T
        symmetrise_lower(A)
        solve_columns_back(Sk, WT)            # K^T = (W L^-1)^T
        KT = WT
        for a in range(mk):
            for i in range(n):
                dx[i] += KT[a, i] * rk[a]
        leftT = np.empty((mk, n))
        a0 = 0
        for g in range(ndense):     # (A H^T)^T = H A, accepted groups over their columns
            if ok[nsel + g]:
                o = dense_off[g]
                e = dense_off[g + 1]
                _rows_times(Hm[o:e], runs[g], nruns[g], A, leftT[a0:a0 + e - o])
                a0 += e - o
        for a in range(mk):
            for i in range(n):
                leftT[a, i] -= vk[a] * KT[a, i]
        if ra_k >= 0:
            for a in range(3):
                for b in range(3):
                    if b != a:
                        c = Ra[b, a]
                        for i in range(n):
                            leftT[ra_k + a, i] -= c * KT[ra_k + b, i]
        _joseph_lower(leftT, KT, A)     # Joseph: A - (A H^T - K R) K^T
    # Stage 2: each accepted encoder group in turn (a selection of error-state coordinates:
    # its rows that are applied). Sequential updates with independent noise are the batched
    # update, and two solves of 32 rows cost less than one of 64 at these sizes.
    for g in range(nsel):
        if not ok[g]:
            continue
        c0 = sel_start[g]
        o = sel_off[g]
        m2 = rows[g]
        col = np.empty(m2, np.int64)    # error-state column and residual row of each
        row = np.empty(m2, np.int64)
        a = 0
        for i in range(sel_off[g + 1] - o):
            if row_ok[o + i]:
                col[a] = c0 + i
                row[a] = o + i
                a += 1
        r2 = np.empty(m2)
        for a in range(m2):
            r2[a] = r[row[a]] - dx[col[a]]
        W2T = np.empty((m2, n))
        S2 = np.empty((m2, m2))
        for a in range(m2):
            W2T[a] = A[col[a]]
        for a in range(m2):
            for b in range(m2):
                S2[a, b] = W2T[a, col[b]]
            S2[a, a] += var[row[a]]
        if _cholesky(S2) != 0:
            return STATUS_SINGULAR
        solve_columns(S2, W2T, True)
        # Only A's lower triangle is read until _joseph_lower mirrors it (the upper one of
        # its diagonal blocks is overwritten there): no symmetrising pass after dsyrk.
        syrk_t_lower(-1.0, W2T, A)
        solve_columns_back(S2, W2T)
        K2T = W2T
        left2T = np.empty((m2, n))
        for a in range(m2):
            ca = col[a]
            va = var[row[a]]
            for i in range(n):
                dx[i] += K2T[a, i] * r2[a]
            for i in range(ca + 1):
                left2T[a, i] = A[ca, i] - va * K2T[a, i]
            for i in range(ca + 1, n):
                left2T[a, i] = A[i, ca] - va * K2T[a, i]
        _joseph_lower(left2T, K2T, A)
    _scatter(A, P, idx, full)     # A is symmetric (each stage mirrors its lower triangle)
    for i in range(n):
        if not math.isfinite(dx[i]):
            return STATUS_NON_FINITE
    return STATUS_UPDATED if _diagonal_finite(P) else STATUS_NON_FINITE


@njit(cache=True)
def finite(a: np.ndarray) -> bool:
    """Return whether every entry of the vector ``a`` is finite."""
    for x in a:
        if not math.isfinite(x):
            return False
    return True


@njit(cache=True)
def all_finite(a: np.ndarray, b: np.ndarray) -> bool:
    """Return whether every entry of the vectors ``a`` and ``b`` is finite (one sample's check)."""
    return finite(a) and finite(b)


@njit(cache=True)
def output_covariances(P: np.ndarray, nv: int, R: np.ndarray, bXj: np.ndarray,
                       v: np.ndarray, pose_cov: np.ndarray, twist_cov: np.ndarray,
                       twist: np.ndarray) -> None:
    """Write the base pose and twist covariances and the base twist of the estimate.

    The root error is a local twist of the root joint: bXj takes it to the base frame, and
    diag(R, R) to the world axes (position, rotation), as nav_msgs/Odometry's pose.

    Args:
        P: Error-state covariance (n, n).
        nv: Velocity dimension.
        R: World-from-base rotation (3, 3).
        bXj: Action matrix base-from-root-joint (6, 6).
        v: Generalised velocity (nv,); the root twist is v[:6].
        pose_cov: Output (6, 6).
        twist_cov: Output (6, 6).
        twist: Output: base twist (linear, angular) in the base frame (6,).

    """
    T = np.zeros((6, 6))
    for i in range(3):
        for j in range(6):
            for k in range(3):
                T[i, j] += R[i, k] * bXj[k, j]
                T[3 + i, j] += R[i, k] * bXj[3 + k, j]
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += bXj[i, j] * v[j]
        twist[i] = s
    Pq = np.empty((6, 6))
    Pv = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            Pq[i, j] = P[i, j]
            Pv[i, j] = P[nv + i, nv + j]
    TP = np.empty((6, 6))
    gemm(1.0, T, False, Pq, False, 0.0, TP)
    gemm(1.0, TP, False, T, True, 0.0, pose_cov)
    gemm(1.0, bXj, False, Pv, False, 0.0, TP)
    gemm(1.0, TP, False, bXj, True, 0.0, twist_cov)
    symmetrise(pose_cov)
    symmetrise(twist_cov)
