"""Scoring an estimated base trajectory against ground truth.

Conventions (they match :class:`~humanoid_estimator.core.measurements.BaseState`):

- Alignment: the estimate lives in its own ``odom`` frame, the truth in ``world``. The estimate is
  moved by the rigid transform, a rotation about the vertical only, that puts its first scored
  pose onto the true one in position and yaw: ``R_a = Rz(yaw_true0 - yaw_est0)``,
  ``p_a = p_true0 - R_a p_est0``; every estimated pose becomes ``(R_a p + p_a, R_a R)``, and the
  pose covariance is rotated with it (``A P A^T``, ``A = diag(R_a, R_a)``). Tilt and base-frame
  velocities are unaffected by the alignment.
- Pose error, 6 dof, in the (aligned) odom frame as BaseState.pose_covariance is:
  ``e = (p_true - p_est, log3(R_true R_est^T))``, i.e. the rotation error about the odom axes
  (``R_true = exp3(e_rot) R_est``).
- Velocity error, 3 dof, in the base frame: ``v_true - v_est`` against the linear block of
  BaseState.twist_covariance.
- NEES band: the mean of N independent chi-square(d) values, times N, is chi-square(N d), so the
  95 % band of the mean is ``chi2.ppf([0.025, 0.975], N d) / N``. Successive filter errors are
  strongly correlated (a drifting position error changes slowly), so that band is far too narrow:
  the report also gives the band for the effective number of independent samples, estimated from
  the autocorrelation of the NEES series (``N_eff = N / (1 + 2 sum rho_k)``, summed up to the
  first negative ``rho_k``), and judges consistency with that one. ``N_eff`` is itself an
  estimate; when it is a handful (an error that drifts slowly over the whole run) the band is
  wide and one run says little: compare several seeds.
- The alignment makes the start error zero, as the estimators' odom frame does (REP 105: the
  initial pose defines it, so their initial position and yaw priors, ``init.position_std``,
  ``init.yaw_std``, are zero up to a micrometre and a microradian); a filter given a larger
  prior there would look pessimistic early in the run, while nothing has happened yet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.stats import chi2

from humanoid_estimator.replay.groundtruth import (
    Truth,
    TruthAt,
    interpolate,
    quat_to_matrix,
    rpy,
    sample_bias,
    step_values,
)


@dataclass
class Estimates:
    """The estimator's output over a replay, as arrays (one row per IMU tick).

    Attributes:
        t: Stamps [s] (N,).
        position: Base position in the odom frame [m] (N, 3).
        quaternion: Base orientation in the odom frame (x, y, z, w) (N, 4).
        linear_velocity: Base linear velocity [m/s], base frame (N, 3).
        angular_velocity: Base angular velocity [rad/s], base frame (N, 3).
        pose_covariance: Covariance of (position [m], rotation about the odom axes [rad])
            (N, 6, 6).
        twist_covariance: Covariance of (linear [m/s], angular [rad/s]), base frame (N, 6, 6).
        contacts: Estimated contact state per foot (N,) bool.
        gyro_bias: Estimated gyro bias [rad/s], IMU frame (N, 3); NaN when not estimated.
        accel_bias: Estimated accelerometer bias [m/s^2], IMU frame (N, 3); NaN when not
            estimated.

    """

    t: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    pose_covariance: np.ndarray
    twist_covariance: np.ndarray
    contacts: dict[str, np.ndarray] = field(default_factory=dict)
    gyro_bias: np.ndarray | None = None
    accel_bias: np.ndarray | None = None

    def __len__(self) -> int:
        return self.t.size

    @property
    def rotation(self) -> np.ndarray:
        """Return the odom-from-base rotation matrices (N, 3, 3)."""
        return quat_to_matrix(self.quaternion)


def rot_z(yaw: float) -> np.ndarray:
    """Return the rotation matrix about z by ``yaw`` [rad]."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles [rad] into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def start_alignment(p_est: np.ndarray, R_est: np.ndarray, p_true: np.ndarray,
                    R_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (R_a, p_a) moving the estimated pose onto the true one in position and yaw.

    Args:
        p_est: Estimated position [m] (3,), odom frame.
        R_est: Estimated orientation (3, 3).
        p_true: True position [m] (3,), world frame.
        R_true: True orientation (3, 3).

    Returns:
        R_a (3, 3), a rotation about z, and p_a [m] (3,), so that R_a p_est + p_a = p_true and
        yaw(R_a R_est) = yaw(R_true).

    """
    yaw_est = math.atan2(R_est[1, 0], R_est[0, 0])
    yaw_true = math.atan2(R_true[1, 0], R_true[0, 0])
    R_a = rot_z(yaw_true - yaw_est)
    return R_a, p_true - R_a @ p_est


def horizontal_path_length(t: np.ndarray, position: np.ndarray, period: float = 0.05) -> float:
    """Return the length [m] of the horizontal (x, y) path of positions (N, 3).

    Args:
        t: Stamps [s] (N,), increasing.
        position: Positions [m] (N, 3).
        period: The path is sampled every ``period`` [s] (plus its last point), so that the
            jitter of a motion-capture truth does not add length; 0 uses every sample.

    """
    if position.shape[0] < 2:
        return 0.0
    if period > 0:
        grid = np.arange(t[0], t[-1], period)
        keep = np.unique(np.append(np.searchsorted(t, grid), t.size - 1))
        position = position[keep]
    return float(np.sum(np.linalg.norm(np.diff(position[:, :2], axis=0), axis=1)))


def rmse(errors: np.ndarray) -> float:
    """Return the root mean square of error vectors (N, d) or scalars (N,)."""
    e = np.asarray(errors, dtype=float)
    if e.size == 0:
        return float('nan')
    if e.ndim == 1:
        return float(np.sqrt(np.mean(e * e)))
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def nees_values(errors: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """Return e^T P^-1 e per sample (Cholesky solves); NaN where P is not positive definite.

    Args:
        errors: (N, d) error vectors.
        covariances: (N, d, d) covariances.

    """
    n = errors.shape[0]
    out = np.full(n, np.nan)
    ok = np.all(np.isfinite(errors), axis=1) & np.all(np.isfinite(covariances), axis=(1, 2))
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    P = 0.5 * (covariances[idx] + np.swapaxes(covariances[idx], 1, 2))
    try:
        L = np.linalg.cholesky(P)
        good = np.ones(idx.size, dtype=bool)
    except np.linalg.LinAlgError:
        L = np.empty_like(P)
        good = np.zeros(idx.size, dtype=bool)
        for j in range(idx.size):
            try:
                L[j] = np.linalg.cholesky(P[j])
                good[j] = True
            except np.linalg.LinAlgError:
                pass
    z = np.linalg.solve(L[good], errors[idx[good]][:, :, None])[:, :, 0]
    out[idx[good]] = np.sum(z * z, axis=1)
    return out


def effective_sample_size(x: np.ndarray) -> float:
    """Return the number of independent samples equivalent to a correlated series.

    Uses ``N / (1 + 2 sum_k rho_k)`` with the sample autocorrelation ``rho_k`` summed until it
    first turns negative (Geyer's initial positive sequence, simplified).
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    if n < 3:
        return float(n)
    d = x - x.mean()
    var = float(d @ d)
    if var <= 0.0:
        return float(n)
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(d, size)
    acf = np.fft.irfft(f * np.conj(f), size)[:n] / var
    neg = np.flatnonzero(acf[1:] < 0.0)
    stop = int(neg[0]) + 1 if neg.size else n
    tau = 1.0 + 2.0 * float(np.sum(acf[1:stop]))
    return float(min(max(n / tau, 1.0), n))


def chi2_band(samples: float, dof: int, probability: float = 0.95) -> tuple[float, float]:
    """Return the two-sided band of the mean of ``samples`` chi-square(``dof``) values."""
    if samples <= 0:
        return (float('nan'), float('nan'))
    tail = 0.5 * (1.0 - probability)
    lo, hi = chi2.ppf([tail, 1.0 - tail], samples * dof) / samples
    return float(lo), float(hi)


def nees_summary(values: np.ndarray, dof: int) -> dict[str, object]:
    """Summarise a NEES series: mean, bands (independent and effective samples), verdict."""
    finite = values[np.isfinite(values)]
    n = int(finite.size)
    out: dict[str, object] = {'dof': dof, 'samples': n, 'skipped': int(values.size - n)}
    if n == 0:
        out.update(mean=None, median=None, band_independent=None, effective_samples=None,
                   band=None, verdict='no samples with a positive-definite covariance')
        return out
    mean = float(np.mean(finite))
    n_eff = effective_sample_size(finite)
    lo, hi = chi2_band(n_eff, dof)
    if mean > hi:
        verdict = 'over-confident (covariance too small)'
    elif mean < lo:
        verdict = 'under-confident (covariance too large)'
    else:
        verdict = 'consistent'
    out.update(mean=mean, median=float(np.median(finite)),
               band_independent=list(chi2_band(n, dof)), effective_samples=n_eff,
               band=[lo, hi], verdict=verdict)
    return out


@dataclass
class Scored:
    """Aligned estimate and truth on the scored samples (what the metrics and plots use).

    Attributes:
        t: Stamps [s] (M,).
        index: Rows of the Estimates that were scored (M,).
        p_est, p_true: Positions [m], estimate aligned into the world frame (M, 3).
        R_est, R_true: Orientations (M, 3, 3), estimate aligned.
        rpy_est, rpy_true: Roll, pitch, yaw [rad] (M, 3).
        v_est, v_true: Base-frame linear velocity [m/s] (M, 3).
        w_est, w_true: Base-frame angular velocity [rad/s] (M, 3).
        pose_error: (p_true - p_est, log3(R_true R_est^T)) [m, rad] (M, 6), odom axes.
        pose_covariance: Aligned pose covariance (M, 6, 6).
        velocity_error: v_true - v_est [m/s] (M, 3), base frame.
        velocity_covariance: (M, 3, 3).
        R_align, p_align: The start alignment.

    """

    t: np.ndarray
    index: np.ndarray
    p_est: np.ndarray
    p_true: np.ndarray
    R_est: np.ndarray
    R_true: np.ndarray
    rpy_est: np.ndarray
    rpy_true: np.ndarray
    v_est: np.ndarray
    v_true: np.ndarray
    w_est: np.ndarray
    w_true: np.ndarray
    pose_error: np.ndarray
    pose_covariance: np.ndarray
    velocity_error: np.ndarray
    velocity_covariance: np.ndarray
    R_align: np.ndarray
    p_align: np.ndarray


def score(est: Estimates, truth: Truth, max_gap: float = 0.1) -> Scored | None:
    """Align the estimate on the truth at its first covered stamp and compute the errors.

    Args:
        est: The estimates.
        truth: The ground truth.
        max_gap: Longest truth interval interpolated across [s].

    Returns:
        The aligned trajectories and errors, or None when no estimate stamp is covered by
        the truth.

    """
    at: TruthAt = interpolate(truth, est.t, max_gap)
    index = np.flatnonzero(at.valid)
    if index.size == 0:
        return None
    R_all = est.rotation
    i0 = index[0]
    R_a, p_a = start_alignment(est.position[i0], R_all[i0], at.position[i0], at.rotation[i0])
    p_est = est.position[index] @ R_a.T + p_a
    R_est = R_a @ R_all[index]
    p_true = at.position[index]
    R_true = at.rotation[index]
    # log3(R_true R_est^T) per row (Pinocchio), the products batched.
    rot_err = np.array(list(map(pin.log3, R_true @ np.swapaxes(R_est, 1, 2))))
    A = np.zeros((6, 6))
    A[:3, :3] = R_a
    A[3:, 3:] = R_a
    pose_cov = A @ est.pose_covariance[index] @ A.T
    v_est = est.linear_velocity[index]
    v_true = at.linear_velocity[index]
    return Scored(
        t=est.t[index], index=index, p_est=p_est, p_true=p_true, R_est=R_est, R_true=R_true,
        rpy_est=rpy(R_est), rpy_true=rpy(R_true), v_est=v_est, v_true=v_true,
        w_est=est.angular_velocity[index], w_true=at.angular_velocity[index],
        pose_error=np.hstack((p_true - p_est, rot_err)), pose_covariance=pose_cov,
        velocity_error=v_true - v_est, velocity_covariance=est.twist_covariance[index, :3, :3],
        R_align=R_a, p_align=p_a)


def tilt_error(R_est: np.ndarray, R_true: np.ndarray) -> np.ndarray:
    """Return the angle [rad] between the estimated and true gravity directions (base frame)."""
    z_est = R_est[:, 2, :]      # world z axis in the base frame: last row of R
    z_true = R_true[:, 2, :]
    cos = np.clip(np.sum(z_est * z_true, axis=1), -1.0, 1.0)
    return np.arccos(cos)


def debounced_edges(t: np.ndarray, state: np.ndarray, min_duration: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Return the (rising, falling) edge times of a boolean signal, ignoring short blips.

    A stretch shorter than ``min_duration`` [s] (e.g. a foot chattering for a few ms as it
    lifts off) takes the state of the next longer stretch, so a chattering transition is dated
    at its first edge and a blip inside a phase is no edge at all.

    Args:
        t: Stamps [s] (N,), increasing.
        state: Signal (N,) bool.
        min_duration: Shortest stretch kept [s].

    """
    if t.size == 0:
        return np.empty(0), np.empty(0)
    starts = np.concatenate(([0], np.flatnonzero(state[1:] != state[:-1]) + 1))
    ends_t = np.append(t[starts[1:]], t[-1])
    value = state[starts].astype(bool)
    short = ends_t - t[starts] < min_duration
    eff = value.copy()
    for k in range(starts.size - 2, -1, -1):
        if short[k]:
            eff[k] = eff[k + 1]
    edge = np.flatnonzero(eff[1:] != eff[:-1]) + 1
    times = t[starts[edge]]
    return times[eff[edge]], times[~eff[edge]]


def _delays(true_edges: np.ndarray, est_edges: np.ndarray, window: float) -> list[float]:
    """Return est - true [s] for each true edge with an estimated edge within +-window."""
    out = []
    for te in true_edges:
        k = np.searchsorted(est_edges, te - window)
        if k < est_edges.size and est_edges[k] <= te + window:
            out.append(float(est_edges[k] - te))
    return out


def contact_agreement(est: Estimates, truth: Truth, debounce: float = 0.02,
                      window: float = 0.3) -> dict[str, object]:
    """Compare estimated and true contact states on the estimate stamps.

    Args:
        est: The estimates.
        truth: The ground truth (true contact messages).
        debounce: True or estimated stretches shorter than this [s] are ignored when counting
            touchdowns and measuring detection delays (agreement uses the raw signals).
        window: An estimated edge is matched to a true one within +-window [s].

    Returns:
        Per foot: ``agreement`` (fraction of stamps where the states match), ``samples``,
        ``true_touchdowns`` and ``estimated_touchdowns`` (debounced), and the median delay of
        the estimated touchdowns and lift-offs behind the true ones
        (``touchdown_delay_ms``, ``liftoff_delay_ms``, None without a matched edge);
        ``overall`` agreement (all feet). Empty when the bag has no true contacts.

    """
    out: dict[str, object] = {}
    agree = 0
    total = 0
    for foot, (stamps, states) in sorted(truth.contacts.items()):
        if foot not in est.contacts or stamps.size == 0:
            continue
        valid, true_state = step_values(stamps, states, est.t)
        e = est.contacts[foot][valid]
        tr = true_state[valid]
        t = est.t[valid]
        if e.size == 0:
            continue
        same = int(np.sum(e == tr))
        agree += same
        total += int(e.size)
        true_on, true_off = debounced_edges(t, tr, debounce)
        est_on, est_off = debounced_edges(t, e, debounce)
        on = _delays(true_on, est_on, window)
        off = _delays(true_off, est_off, window)
        out[foot] = {
            'agreement': same / e.size,
            'samples': int(e.size),
            'true_touchdowns': int(true_on.size),
            'estimated_touchdowns': int(est_on.size),
            'touchdown_delay_ms': 1e3 * float(np.median(on)) if on else None,
            'liftoff_delay_ms': 1e3 * float(np.median(off)) if off else None,
        }
    if total:
        out['overall'] = agree / total
    return out


def evaluate(est: Estimates, truth: Truth, max_gap: float = 0.1) -> dict[str, object]:
    """Compute the accuracy and consistency metrics of a replay.

    Args:
        est: The estimates (one per IMU tick).
        truth: The ground truth.
        max_gap: Longest truth interval interpolated across [s].

    Returns:
        JSON-ready metrics: ``samples``, ``duration_s``, ``distance_m`` (horizontal true path
        length, sampled at 20 Hz), ``displacement_m``, ``final_horizontal_drift_m``,
        ``final_horizontal_drift_percent`` (of distance; None below 1 cm of distance),
        ``ate_rmse_m``, ``height_rmse_m`` (its vertical part), ``final_vertical_error_m``
        (estimate minus truth), ``roll_rmse_deg``,
        ``pitch_rmse_deg``, ``tilt_rmse_deg`` (angle between gravity directions),
        ``yaw_rmse_deg``, ``final_yaw_error_deg``, ``linear_velocity_rmse_mps`` (3D, base
        frame), ``angular_velocity_rmse_radps``, ``nees`` (``pose`` 6 dof, ``velocity`` 3 dof,
        and the pose's ``position`` and ``orientation`` blocks, 3 dof each: see
        :func:`nees_summary`), ``contacts`` (see :func:`contact_agreement`) and ``bias``
        (final bias errors, when the bag has true biases).

    Raises:
        ValueError: No estimate stamp is covered by the truth.

    """
    s = score(est, truth, max_gap)
    if s is None:
        raise ValueError('no estimate stamp lies within the ground truth')
    span = (truth.t >= s.t[0]) & (truth.t <= s.t[-1])
    distance = horizontal_path_length(truth.t[span], truth.position[span])
    e_pos = s.p_est - s.p_true
    drift = float(np.linalg.norm(e_pos[-1, :2]))
    d_rpy = wrap_angle(s.rpy_est - s.rpy_true)
    out: dict[str, object] = {
        'samples': int(s.t.size),
        'duration_s': float(s.t[-1] - s.t[0]),
        'distance_m': distance,
        'displacement_m': float(np.linalg.norm(s.p_true[-1, :2] - s.p_true[0, :2])),
        'final_horizontal_drift_m': drift,
        'final_horizontal_drift_percent': 100.0 * drift / distance if distance >= 0.01 else None,
        'ate_rmse_m': rmse(e_pos),
        'height_rmse_m': rmse(e_pos[:, 2]),
        'final_vertical_error_m': float(e_pos[-1, 2]),
        'roll_rmse_deg': math.degrees(rmse(d_rpy[:, 0])),
        'pitch_rmse_deg': math.degrees(rmse(d_rpy[:, 1])),
        'tilt_rmse_deg': math.degrees(rmse(tilt_error(s.R_est, s.R_true))),
        'yaw_rmse_deg': math.degrees(rmse(d_rpy[:, 2])),
        'final_yaw_error_deg': math.degrees(float(d_rpy[-1, 2])),
        'linear_velocity_rmse_mps': rmse(s.velocity_error),
        'angular_velocity_rmse_radps': rmse(s.w_est - s.w_true),
        'nees': {
            'pose': nees_summary(nees_values(s.pose_error, s.pose_covariance), 6),
            'velocity': nees_summary(nees_values(s.velocity_error, s.velocity_covariance), 3),
            # Blocks of the pose, to tell which part is (in)consistent.
            'position': nees_summary(nees_values(s.pose_error[:, :3],
                                                 s.pose_covariance[:, :3, :3]), 3),
            'orientation': nees_summary(nees_values(s.pose_error[:, 3:],
                                                    s.pose_covariance[:, 3:, 3:]), 3),
        },
        'contacts': contact_agreement(est, truth),
    }
    bias = sample_bias(truth, est.t)
    if bias is not None and est.gyro_bias is not None and est.accel_bias is not None:
        valid, g_true, a_true = bias
        ok = valid & np.all(np.isfinite(est.gyro_bias), axis=1)
        if np.any(ok):
            k = np.flatnonzero(ok)[-1]
            out['bias'] = {
                'final_gyro_error_radps': float(np.linalg.norm(est.gyro_bias[k] - g_true[k])),
                'final_accel_error_mps2': float(np.linalg.norm(est.accel_bias[k] - a_true[k])),
                'true_gyro_norm_radps': float(np.linalg.norm(g_true[k])),
                'true_accel_norm_mps2': float(np.linalg.norm(a_true[k])),
            }
    return out
