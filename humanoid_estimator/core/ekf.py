"""Kalman update shared by the estimators: Joseph form, Cholesky solves, chi-square gating."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs
from scipy.stats import chi2

from humanoid_estimator.core.measurements import UpdateInfo


@lru_cache(maxsize=256)
def chi2_gate(probability: float, dof: int) -> float:
    """Return the chi-square quantile for ``probability`` with ``dof`` degrees of freedom."""
    return float(chi2.ppf(probability, dof))


def kalman_update(P: np.ndarray, H: np.ndarray, residual: np.ndarray, R: np.ndarray,
                  group: str, gate_probability: float | None
                  ) -> tuple[np.ndarray | None, UpdateInfo]:
    """Compute one EKF correction in Joseph form and apply it to P in place.

    Args:
        P: Error-state covariance (n, n); overwritten with the posterior when accepted.
        H: Measurement Jacobian with respect to the error state (m, n).
        residual: Innovation, measured minus predicted (m,).
        R: Measurement noise covariance (m, m).
        group: Name of the measurement group (for diagnostics).
        gate_probability: Chi-square gate probability, or None for no gate.

    Returns:
        The error-state correction dx (n,), or None when the update was rejected (gate, or S
        not positive definite), and the update's diagnostics.

    """
    # LAPACK's Cholesky routines are called directly: scipy.linalg's wrappers cost more than
    # the factorisation itself at these sizes (the filters run this at the IMU rate).
    # ndarray.dot: the matmul operator costs several times more per call at these sizes.
    PHt = P.dot(H.T)
    S = H.dot(PHt)
    S += R
    S = 0.5 * (S + S.T)
    factor, status = dpotrf(S, lower=1)
    if status != 0:
        return None, UpdateInfo(group, residual, S, float('inf'), False)
    weighted, _ = dpotrs(factor, residual, lower=1)
    nis = float(residual.dot(weighted))
    if not np.isfinite(nis) or (
            gate_probability is not None and nis > chi2_gate(gate_probability, residual.size)):
        return None, UpdateInfo(group, residual, S, nis, False)
    Kt, _ = dpotrs(factor, PHt.T, lower=1)   # K^T = S^-1 H P
    K = Kt.T
    dx = PHt.dot(weighted)
    # Joseph form: (I - KH) P (I - KH)^T + K R K^T, with A = (I - KH) P = P - K H P.
    # P_new = A + (K R - A H^T) K^T, then symmetrised in place.
    A = P - K.dot(PHt.T)
    P_new = A + (K.dot(R) - A.dot(H.T)).dot(Kt)
    np.add(P_new, P_new.T, out=P)
    P *= 0.5
    return dx, UpdateInfo(group, residual, S, nis, True)
