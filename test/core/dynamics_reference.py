"""The straightforward dynamics EKF, frozen as the reference of the optimised one.

This is core/dynamics.py's propagation and update as first written (dense transition F,
dense Jacobian rows, one batched Joseph-form update through the generic DynamicsModel
functions), before the structure-exploiting rewrite. test_dynamics_equivalence.py checks that
the optimised estimator reproduces it within 1e-9. Only the methods that the optimisation
touched are overridden; the rest (initialisation, gap bridging, output) is shared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import dtrsm
from scipy.linalg.lapack import dpotrf, dpotrs

from humanoid_estimator.core.dynamics import DynamicsEstimator, Linearisation
from humanoid_estimator.core.ekf import chi2_gate
from humanoid_estimator.core.measurements import UpdateInfo
from humanoid_estimator.core.robot import FEET


@dataclass
class _Group:
    """One measurement group of a batched update.

    Attributes:
        name: Group name (GROUPS).
        residual: Measured minus predicted (m,).
        var: Diagonal of the noise covariance R (m,).
        H: Jacobian rows (m, n_active), or None for a selection.
        sel: Error-state indices measured directly (H = rows of I), or None.
        R_full: Full noise covariance (m, m) when R is not diagonal, else None.

    """

    name: str
    residual: np.ndarray
    var: np.ndarray
    H: np.ndarray | None = None
    sel: np.ndarray | None = None
    R_full: np.ndarray | None = None


def _input_covariance(dyn, lin: Linearisation, torque_sigma: float, force_sigma: float,
                      torque_sigma_foot: float) -> np.ndarray:
    """Return the acceleration covariance of the input noise (DynamicsModel's, as written)."""
    minv_s = lin.minv[:, 6:]
    cov = (torque_sigma ** 2) * (minv_s @ minv_s.T)
    w_sd = np.array([force_sigma] * 3 + [torque_sigma_foot] * 3)
    for foot in dyn.robot.feet:
        G = lin.minv @ (lin.foot_jac[foot].T * w_sd)
        cov += G @ G.T
    return 0.5 * (cov + cov.T)


class ReferenceDynamicsEstimator(DynamicsEstimator):
    """The dynamics EKF with the straightforward propagation and update."""

    def _propagate(self, dt: float, phases: dict[str, float]) -> None:
        t0 = self.clock()
        q, v = self.q, self.v
        lin = self._lin
        dyn = self.dyn
        if self.relinearise or lin is None or self._q_in is None:
            lin = dyn.linearise(q, v, self.tau, self.wrenches, self._wrench_bias())
            q_in = _input_covariance(dyn, lin, self.torque_sigma, self.force_sigma,
                                        self.foot_torque_sigma)
        else:
            # ABA derivatives of the predicted state (from this tick's update), the mean and
            # dIntegrate at the corrected one: the difference is of the order of one correction.
            a = dyn.acceleration(q, v, self.tau, self.wrenches, self._wrench_bias())
            lin = Linearisation(**{**lin.__dict__, 'q': q, 'v': v, 'a': a})
            q_in = self._q_in
        t1 = self.clock()
        F, L = dyn.transition(lin, dt)
        nv, nx, na, P = self.nv, self.nx, self.na, self.P
        # The base wrench bias is a generalised torque on the base: d v+ / d bias = M^-1 dt;
        # the accelerometer's bias does not move the robot.
        F = np.hstack((F, L @ lin.minv[:, :self.nw] * dt, np.zeros((nx, self.nb - self.nw))))
        # Noise of v+ (inputs through M^-1 and J^T, plus model noise), mapped by L = [B; I].
        Qv = (dt * dt) * q_in
        Qv[np.diag_indices(nv)] += self._model_var * dt
        B = L[:nv]
        BQ = B @ Qv
        self.q, self.v = dyn.step(q, v, lin.a, dt)
        FP = F @ P[:na]
        Pxx = FP[:, :na] @ F.T
        Pxx[:nv, :nv] += BQ @ B.T
        Pxx[:nv, nv:] += BQ
        Pxx[nv:, :nv] += BQ.T
        Pxx[nv:, nv:] += Qv
        P[:nx, :nx] = 0.5 * (Pxx + Pxx.T)
        P[:nx, nx:] = FP[:, nx:]
        P[nx:, :nx] = FP[:, nx:].T
        P[nx:na, nx:na][np.diag_indices(self.nb)] += self._bias_walk_var * dt
        for i, foot in enumerate(FEET):
            if self.anchors[foot] is not None:
                k = na + 6 * i
                P[k:k + 6, k:k + 6][np.diag_indices(6)] += self.anchor_walk_var * dt
        if self.compliance.creep_enabled:
            self._creep_anchors(dt)
        self._lin = None
        phases['dynamics_derivatives'] += t1 - t0
        phases['linear_algebra'] += self.clock() - t1

    def _wrench_bias(self) -> np.ndarray | None:
        return self.bias[:self.nw] if self.nw else None

    def _update(self, phases: dict[str, float]) -> None:
        imu, joints = self._pending_imu, self._pending_joints
        if imu is None and joints is None:
            return
        self._pending_imu = self._pending_joints = None
        t0 = self.clock()
        lin = self.dyn.linearise(self.q, self.v, self.tau, self.wrenches, self._wrench_bias())
        self._q_in = None
        t1 = self.clock()
        self._update_anchors(lin)
        active = [f for f in FEET if self.anchors[f] is not None]
        idx = self._active_index(active)
        n_act = idx.size
        nv, nx, na = self.nv, self.nx, self.na
        dyn = self.dyn
        groups: list[_Group] = []
        if joints is not None:
            groups.append(_Group('joint_position', joints.q - self.q[7:], self._jq_var,
                                 sel=self._jq_sel))
            groups.append(_Group('joint_velocity', joints.v - self.v[6:], self._jv_var,
                                 sel=self._jv_sel))
        if imu is not None:
            rate = 1.0 / self._dt_imu
            H = np.zeros((6, n_act))
            h, H[:3, :nv], H[:3, nv:nx] = dyn.gyro(lin)
            groups.append(_Group('gyro', imu.gyro - h, np.full(
                3, self.gyro_density ** 2 * rate + self.gyro_floor ** 2), H=H[:3]))
            f, H[3:, :nv], H[3:, nv:nx] = dyn.accel(lin)
            Ji = lin.imu_jac[:3]
            nw = self.nw
            H[3:, nx:nx + nw] = Ji @ lin.minv[:, :nw]     # the wrench bias, through a
            H[3:, nx + nw:na] = np.eye(3)[:, :na - nx - nw]   # f + b_a
            f = f + self.bias[nw:] if na - nx > nw else f
            var = np.full(3, self.accel_density ** 2 * rate + self.accel_model ** 2
                          + (self.gap_noise ** 2 * rate if self._outage else 0.0))
            # Input noise reaches the predicted specific force through M^-1 (full 3x3).
            self._q_in = _input_covariance(dyn, lin, self.torque_sigma, self.force_sigma,
                                              self.foot_torque_sigma)
            Ra = Ji @ self._q_in @ Ji.T
            Ra[np.diag_indices(3)] += var
            groups.append(_Group('accel', imu.accel - f, np.diag(Ra).copy(), H=H[3:],
                                 R_full=Ra))
        stance = [f for f in FEET if self.anchors[f] is not None]
        if stance:
            H = np.zeros((6 * len(stance), n_act))
            res = np.empty(6 * len(stance))
            for k, foot in enumerate(stance):
                h, H[6 * k:6 * k + 6, :nv], H[6 * k:6 * k + 6, nv:nx] = dyn.foot_velocity(
                    lin, foot)
                res[6 * k:6 * k + 6] = self.compliance.creep(foot) - h   # the sole creeps
            groups.append(_Group('foot_velocity', res, np.tile(self.foot_v_sd ** 2,
                                                               len(stance)), H=H))
            if self.use_foot_pose and active:
                H = np.zeros((6 * len(active), n_act))
                res = np.empty(6 * len(active))
                for k, foot in enumerate(active):
                    rows = slice(6 * k, 6 * k + 6)
                    h, H[rows, :nv], H[rows, na + 6 * k:na + 6 * k + 6] = dyn.foot_pose(
                        lin, foot, self.anchors[foot],
                        self.compliance.patch_se3(foot) if self.compliance.enabled else None)
                    res[rows] = -h
                var = self._outage_pose_var if self._outage else self.foot_pose_var
                groups.append(_Group('foot_pose', res, np.tile(var, len(active)), H=H))
        t2 = self.clock()
        dx = self._fuse(groups, idx)
        t3 = self.clock()
        if dx is not None:
            self._apply(dx, active)
        if joints is not None and self.q is not None and self._partial:
            self._reseed_locked_out(self._dropped_joints, joints)
        elif self._any_isolated:
            self._isolated_since[:] = np.nan
            self._any_isolated = False
        if self.anchor_at_rest and self.q is not None:
            self._check_rest(np.vstack([lin.foot_v_dq[f] for f in FEET]),
                             np.vstack([lin.foot_jac[f] for f in FEET]))
        phases['dynamics_derivatives'] += t1 - t0
        phases['measurement_jacobians'] += t2 - t1
        phases['linear_algebra'] += t3 - t2
        self._lin = lin

    def _update_anchors(self, lin: Linearisation) -> None:
        """Start anchors at touch-down (from the current estimate) and drop them at lift-off."""
        na, P = self.na, self.P
        lifted = False
        for i, foot in enumerate(FEET):
            k = na + 6 * i
            stance = self.contacts.in_contact(foot) and (self.anchors[foot] is not None
                                                         or self.contacts.loaded(foot))
            if stance and self.anchors[foot] is None and self.anchor_at_rest:
                stance = self._at_rest[foot]     # the loaded sole has settled
            elif (stance and self.anchors[foot] is not None
                  and self.contacts.normal_force(foot) < self.release_force):
                stance = False                   # the unloading sole rolls onto its toe
            if stance and self.anchors[foot] is None:
                # A compliant sole's anchor is the ground patch under it.
                self.anchors[foot] = lin.oMf[foot] * self.compliance.patch_se3(foot)
                # The anchor error is the sole-pose error now: delta = J dq.
                T = lin.foot_jac[foot]
                TP = T @ P[:self.nv, :]
                P[k:k + 6, :] = TP
                P[:, k:k + 6] = TP.T
                P[k:k + 6, k:k + 6] = TP[:, :self.nv] @ T.T + np.diag(self.foot_pose_var)
            elif not stance and self.anchors[foot] is not None:
                self.anchors[foot] = None
                P[k:k + 6, :] = 0.0
                P[:, k:k + 6] = 0.0
                lifted = True
        if lifted:
            self._support_slip()
        self._outage_compliance()

    def _fuse(self, groups: list[_Group], idx: np.ndarray) -> np.ndarray | None:
        """Gate each group on its marginal NIS, then apply one Joseph-form update.

        Rows that measure one error-state coordinate directly (the encoders) are handled as
        selections, so P H^T and K H cost nothing for them.

        Returns:
            The correction of the active error state, or None when nothing was accepted.

        """
        # Joints whose encoder rows the isolation dropped, and whether any group was not applied
        # whole (for the re-seeding of locked-out joints, DynamicsEstimator._reseed_locked_out).
        self._dropped_joints = np.zeros(self.robot.nj, dtype=bool)
        self._partial = False
        if not groups:
            return None
        full = idx.size == self.n
        P = self.P if full else self.P[np.ix_(idx, idx)]
        n = idx.size
        sel_groups = [g for g in groups if g.sel is not None]
        dense_groups = [g for g in groups if g.sel is None]
        ordered = sel_groups + dense_groups
        sel = (np.concatenate([g.sel for g in sel_groups]) if sel_groups
               else np.zeros(0, dtype=int))
        ms = sel.size
        Hd = np.vstack([g.H for g in dense_groups]) if dense_groups else np.zeros((0, n))
        m = ms + Hd.shape[0]
        PHt = np.empty((n, m), order='F')  # BLAS layout: trsm takes it without a copy
        PHt[:, :ms] = P[:, sel]
        PHt[:, ms:] = P @ Hd.T
        S = np.empty((m, m))
        S[:ms] = PHt[sel]
        S[ms:] = Hd @ PHt
        var = np.concatenate([g.var for g in ordered])
        S[np.diag_indices(m)] += var
        offsets = np.cumsum([0] + [g.residual.size for g in ordered])
        for g, o in zip(ordered, offsets[:-1], strict=True):
            if g.R_full is not None:
                k = g.residual.size
                S[o:o + k, o:o + k] += g.R_full - np.diag(g.var)
        # S is symmetric up to rounding; LAPACK's Cholesky reads its lower triangle only.
        keep = np.ones(m, dtype=bool)
        for g, o, e in zip(ordered, offsets[:-1], offsets[1:], strict=True):
            Sg = S[o:e, o:e]
            Lg, status = dpotrf(Sg, lower=1)
            nis = (float(g.residual @ dpotrs(Lg, g.residual, lower=1)[0]) if status == 0
                   else math.inf)
            ok = math.isfinite(nis) and nis <= chi2_gate(self.gate, g.residual.size)
            rows = np.full(e - o, ok)
            if g.sel is not None and not ok and math.isfinite(nis):
                # An encoder group failing its gate keeps the channels that pass theirs.
                rows = g.residual ** 2 <= chi2_gate(self.gate, 1) * np.diag(Sg)
                self._dropped_joints |= ~rows
                ok = bool(rows.any())
                if ok:
                    self.stats.isolated[g.name] += int((~rows).sum())
            self.stats.record(UpdateInfo(g.name, g.residual, Sg, nis, ok))
            keep[o:e] = rows
            self._partial |= not rows.all()
        if not keep.any():
            return None
        r = np.concatenate([g.residual for g in ordered])
        Rx = [(o, g) for g, o in zip(ordered, offsets[:-1], strict=True)
              if g.R_full is not None]
        if not keep.all():
            kept_sel = keep[:ms]
            kept_dense = keep[ms:]
            sel, Hd = sel[kept_sel], Hd[kept_dense]
            ms = sel.size
            Rx = [(o, g) for o, g in Rx if keep[o]]
            new_pos = np.cumsum(keep) - 1
            Rx = [(int(new_pos[o]), g) for o, g in Rx]
            PHt, S, r, var = PHt[:, keep], S[np.ix_(keep, keep)], r[keep], var[keep]
        # S = L L^T by LAPACK; W = P H^T L^-T and K = W L^-1 by triangular solves (BLAS trsm
        # from the right: far cheaper than potrs with n right-hand sides at this size).
        L, status = dpotrf(S, lower=1, clean=1)
        if status != 0:
            self.stats.rejected['batch'] += 1
            return None
        W = dtrsm(1.0, L, PHt, side=1, lower=1, trans_a=1, overwrite_b=1)
        # Joseph form (I - K H) P (I - K H)^T + K R K^T, evaluated as A = (I - K H) P
        # = P - W W^T, then A - (A H^T - K R) K^T: H's selection rows cost nothing.
        A = P - W @ W.T
        K = dtrsm(1.0, L, W, side=1, lower=1, trans_a=0, overwrite_b=1)
        dx = K @ r
        left = np.empty_like(K)
        left[:, :ms] = A[:, sel]
        left[:, ms:] = A @ Hd.T
        left -= K * var
        for o, g in Rx:
            k = g.residual.size
            left[:, o:o + k] -= K[:, o:o + k] @ (g.R_full - np.diag(g.var))
        P_new = A - left @ K.T
        P_new = 0.5 * (P_new + P_new.T)
        if full:
            self.P[:] = P_new
        else:
            self.P[np.ix_(idx, idx)] = P_new
        return dx
