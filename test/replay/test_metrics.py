"""Metrics on synthetic trajectories with known answers."""

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.stats import chi2

from humanoid_estimator.replay.groundtruth import Truth, interpolate, quat_to_matrix, rpy
from humanoid_estimator.replay.metrics import (
    Estimates,
    chi2_band,
    debounced_edges,
    effective_sample_size,
    evaluate,
    horizontal_path_length,
    nees_summary,
    nees_values,
    rot_z,
    score,
)


def _quat(R):
    return np.array([pin.Quaternion(r).coeffs() for r in R])


def _truth_line(n=1001, duration=10.0, speed=0.5, yaw_rate=0.0):
    """Truth walking along its heading at ``speed`` with a constant yaw rate."""
    t = np.linspace(0.0, duration, n) + 50.0
    yaw = yaw_rate * (t - t[0])
    R = np.array([rot_z(y) for y in yaw])
    if yaw_rate == 0.0:
        pos = np.stack((speed * (t - t[0]), np.zeros(n), np.full(n, 0.9)), 1)
    else:
        r = speed / yaw_rate
        pos = np.stack((r * np.sin(yaw), r * (1 - np.cos(yaw)), np.full(n, 0.9)), 1)
    vel = np.tile([speed, 0.0, 0.0], (n, 1))       # base frame
    ang = np.tile([0.0, 0.0, yaw_rate], (n, 1))
    return Truth(t, pos, R, vel, ang)


def _estimates(t, pos, R, vel, pose_cov=None, twist_cov=None, contacts=None):
    n = t.size
    pose_cov = np.tile(1e-4 * np.eye(6), (n, 1, 1)) if pose_cov is None else pose_cov
    twist_cov = np.tile(1e-4 * np.eye(6), (n, 1, 1)) if twist_cov is None else twist_cov
    return Estimates(t.copy(), pos.copy(), _quat(R), vel.copy(), np.zeros((n, 3)), pose_cov,
                     twist_cov, contacts or {})


def test_perfect_estimate_scores_zero():
    truth = _truth_line()
    est = _estimates(truth.t, truth.position, truth.rotation, truth.linear_velocity)
    m = evaluate(est, truth)
    assert m['distance_m'] == pytest.approx(5.0, rel=1e-9)
    assert m['ate_rmse_m'] == pytest.approx(0.0, abs=1e-12)
    assert m['final_horizontal_drift_percent'] == pytest.approx(0.0, abs=1e-9)
    assert m['tilt_rmse_deg'] == pytest.approx(0.0, abs=1e-6)
    assert m['linear_velocity_rmse_mps'] == pytest.approx(0.0, abs=1e-12)


def test_constant_rate_drift_gives_expected_percent():
    truth = _truth_line()          # 5 m in 10 s
    drift = np.zeros_like(truth.position)
    drift[:, 1] = 0.01 * (truth.t - truth.t[0])          # 1 cm/s sideways: 0.1 m at the end
    drift[:, 2] = -0.002 * (truth.t - truth.t[0])        # sinks 2 cm
    est = _estimates(truth.t, truth.position + drift, truth.rotation, truth.linear_velocity)
    m = evaluate(est, truth)
    assert m['final_horizontal_drift_m'] == pytest.approx(0.1, rel=1e-9)
    assert m['final_horizontal_drift_percent'] == pytest.approx(2.0, rel=1e-9)
    assert m['final_vertical_error_m'] == pytest.approx(-0.02, rel=1e-9)
    # RMSE of a linear ramp 0..a is a / sqrt(3) (per axis, combined in quadrature).
    expected = math.hypot(0.1, 0.02) / math.sqrt(3)
    assert m['ate_rmse_m'] == pytest.approx(expected, rel=1e-2)
    assert m['height_rmse_m'] == pytest.approx(0.02 / math.sqrt(3), rel=1e-2)


def test_start_offset_in_position_and_yaw_is_removed_by_alignment():
    truth = _truth_line(yaw_rate=0.2)               # a curved walk, 2 rad of yaw
    # The estimator's odom frame: rotated by 40 deg about z and shifted (started at the origin).
    Ro = rot_z(math.radians(40.0))
    po = np.array([-3.0, 1.5, -0.9])
    pos = truth.position @ Ro.T + po
    R = np.einsum('ij,njk->nik', Ro, truth.rotation)
    est = _estimates(truth.t, pos, R, truth.linear_velocity)
    m = evaluate(est, truth)
    assert m['ate_rmse_m'] == pytest.approx(0.0, abs=1e-9)
    assert m['final_yaw_error_deg'] == pytest.approx(0.0, abs=1e-6)
    assert m['final_horizontal_drift_m'] == pytest.approx(0.0, abs=1e-9)
    # Without the yaw part of the alignment, the end would be metres off.
    s = score(est, truth)
    assert np.allclose(s.R_align, Ro.T, atol=1e-12)


def test_tilt_not_touched_by_alignment_and_measured_in_degrees():
    truth = _truth_line()
    tilt = pin.exp3(np.array([math.radians(0.5), 0.0, 0.0]))       # 0.5 deg roll offset
    R = np.einsum('njk,kl->njl', truth.rotation, tilt)
    est = _estimates(truth.t, truth.position, R, truth.linear_velocity)
    m = evaluate(est, truth)
    assert m['roll_rmse_deg'] == pytest.approx(0.5, rel=1e-6)
    assert m['pitch_rmse_deg'] == pytest.approx(0.0, abs=1e-6)
    assert m['tilt_rmse_deg'] == pytest.approx(0.5, rel=1e-4)


def test_rotation_error_convention_is_about_the_odom_axes():
    truth = _truth_line(yaw_rate=0.3)
    rng = np.random.default_rng(3)
    n = truth.t.size
    delta = rng.normal(0.0, 0.01, (n, 3))
    delta[0] = 0.0                     # the start is aligned exactly
    # R_true = exp3(delta) R_est, delta about the world (odom) axes.
    R_est = np.array([pin.exp3(-d) @ r for d, r in zip(delta, truth.rotation, strict=True)])
    est = _estimates(truth.t, truth.position, R_est, truth.linear_velocity)
    s = score(est, truth)
    assert np.allclose(s.pose_error[:, 3:], delta, atol=1e-9)


def _consistent_case(rng, n, scale=1.0):
    truth = _truth_line(n=n)
    A = rng.normal(size=(6, 6))
    P = 1e-4 * (A @ A.T + 6 * np.eye(6))
    L = np.linalg.cholesky(P)
    e = rng.normal(size=(n, 6)) @ L.T
    e[0] = 0.0
    pos = truth.position - e[:, :3]
    R = np.array([pin.exp3(-d) @ r for d, r in zip(e[:, 3:], truth.rotation, strict=True)])
    Pv = 1e-4 * np.eye(6)
    v = truth.linear_velocity - rng.normal(size=(n, 3)) * 1e-2
    est = _estimates(truth.t, pos, R, v, np.tile(scale * P, (n, 1, 1)),
                     np.tile(scale * Pv, (n, 1, 1)))
    return truth, est


def test_consistent_gaussian_errors_give_nees_near_dof():
    rng = np.random.default_rng(11)
    truth, est = _consistent_case(rng, 4001)
    m = evaluate(est, truth)
    pose, vel = m['nees']['pose'], m['nees']['velocity']
    # The first sample (the alignment instant) has zero error; the rest are chi2(6).
    assert pose['mean'] == pytest.approx(6.0, rel=0.05)
    assert vel['mean'] == pytest.approx(3.0, rel=0.05)
    assert pose['verdict'] == 'consistent' and vel['verdict'] == 'consistent'
    assert pose['band'][0] < 6.0 < pose['band'][1]
    assert m['nees']['position']['mean'] == pytest.approx(3.0, rel=0.06)
    assert m['nees']['orientation']['mean'] == pytest.approx(3.0, rel=0.06)


def test_too_large_covariance_is_flagged_under_confident():
    rng = np.random.default_rng(12)
    truth, est = _consistent_case(rng, 2001, scale=4.0)
    m = evaluate(est, truth)
    assert m['nees']['pose']['mean'] == pytest.approx(1.5, rel=0.08)
    assert m['nees']['pose']['verdict'].startswith('under-confident')
    truth, est = _consistent_case(rng, 2001, scale=0.25)
    assert evaluate(est, truth)['nees']['pose']['verdict'].startswith('over-confident')


def test_nees_skips_singular_covariances():
    e = np.ones((3, 2))
    P = np.array([np.eye(2), np.zeros((2, 2)), 4 * np.eye(2)])
    values = nees_values(e, P)
    assert values[0] == pytest.approx(2.0) and math.isnan(values[1])
    assert values[2] == pytest.approx(0.5)
    summary = nees_summary(values, 2)
    assert summary['samples'] == 2 and summary['skipped'] == 1


def test_chi2_band_of_a_mean():
    lo, hi = chi2_band(100, 6)
    assert lo == pytest.approx(chi2.ppf(0.025, 600) / 100)
    assert hi == pytest.approx(chi2.ppf(0.975, 600) / 100)
    assert lo < 6 < hi
    # A single sample: the band of one chi2(6) value.
    assert chi2_band(1, 6) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], 6)))


def test_effective_sample_size_white_vs_correlated():
    rng = np.random.default_rng(5)
    white = rng.normal(size=5000)
    assert effective_sample_size(white) > 0.7 * white.size
    # AR(1) with rho = 0.99: N_eff ~ N (1 - rho) / (1 + rho) = N / 199.
    x = np.empty(20000)
    x[0] = 0.0
    for k in range(1, x.size):
        x[k] = 0.99 * x[k - 1] + rng.normal()
    n_eff = effective_sample_size(x)
    assert 20000 / 400 < n_eff < 20000 / 100


def test_interpolation_linear_and_geodesic():
    truth = _truth_line(n=101, yaw_rate=0.5)       # 10 Hz truth
    t = truth.t[:-1] + 0.037
    at = interpolate(truth, t, max_gap=0.15)
    assert at.valid.all()
    ref = _truth_line(n=100001, yaw_rate=0.5)
    k = np.searchsorted(ref.t, t)
    # Yaw interpolates exactly (constant rate about a fixed axis); position linearly (chord).
    assert np.allclose(rpy(at.rotation)[:, 2], rpy(ref.rotation[k])[:, 2], atol=1e-3)
    assert np.allclose(at.position, ref.position[k], atol=3e-3)
    outside = interpolate(truth, np.array([truth.t[0] - 1.0, truth.t[-1] + 1.0]))
    assert not outside.valid.any() and np.isnan(outside.position).all()


def test_truth_gap_is_not_interpolated_across():
    truth = _truth_line(n=101)
    keep = np.ones(101, dtype=bool)
    keep[40:60] = False
    gappy = Truth(truth.t[keep], truth.position[keep], truth.rotation[keep],
                  truth.linear_velocity[keep], truth.angular_velocity[keep])
    at = interpolate(gappy, np.array([truth.t[50], truth.t[10] + 0.05]), max_gap=0.5)
    assert list(at.valid) == [False, True]


def test_contact_agreement_counts_mismatches():
    truth = _truth_line(n=1001)
    true_on = np.array([50.0, 52.0, 54.0, 56.0])             # on at 50, off at 52, ...
    truth.contacts = {'left': (true_on, np.array([True, False, True, False]))}
    est_state = np.zeros(truth.t.size, dtype=bool)
    rel = truth.t
    est_state[(rel >= 50.1) & (rel < 52.0)] = True          # 0.1 s late touchdown
    est_state[(rel >= 54.1) & (rel < 56.0)] = True
    est = _estimates(truth.t, truth.position, truth.rotation, truth.linear_velocity,
                     contacts={'left': est_state})
    c = evaluate(est, truth)['contacts']
    # 2 x 0.1 s of 10 s disagree (+-1 sample at the edges).
    assert c['left']['agreement'] == pytest.approx(0.98, abs=0.0015)
    assert c['left']['true_touchdowns'] == 1 and c['left']['estimated_touchdowns'] == 2
    assert c['left']['touchdown_delay_ms'] == pytest.approx(100.0, abs=10.0)
    assert c['left']['liftoff_delay_ms'] == pytest.approx(0.0, abs=10.0)


def test_debounced_edges_ignore_chatter():
    t = np.arange(0.0, 3.0, 0.001)
    s = (t >= 0.5) & (t < 2.0)
    s[(t >= 2.003) & (t < 2.006)] = True        # 3 ms of chatter after lift-off
    s[(t >= 1.2) & (t < 1.202)] = False         # 2 ms blip in stance
    on, off = debounced_edges(t, s, 0.02)
    assert on == pytest.approx([0.5]) and off == pytest.approx([2.0])


def test_path_length_ignores_motion_capture_jitter():
    t = np.arange(0.0, 10.0, 0.001)
    pos = np.stack((0.1 * t, np.zeros_like(t), np.zeros_like(t)), 1)     # 1 m straight
    noisy = pos + np.random.default_rng(8).normal(0.0, 2e-4, pos.shape)   # 0.2 mm jitter
    assert horizontal_path_length(t, pos) == pytest.approx(0.1 * t[-1], rel=1e-9)
    assert horizontal_path_length(t, noisy) == pytest.approx(1.0, abs=0.01)
    assert horizontal_path_length(t, noisy, period=0.0) > 1.2     # every sample: inflated


def test_quaternion_round_trip():
    rng = np.random.default_rng(2)
    R = np.array([pin.exp3(rng.normal(size=3)) for _ in range(20)])
    assert np.allclose(quat_to_matrix(_quat(R)), R, atol=1e-12)


def test_batched_rotation_products_are_those_of_the_row_by_row_formulas():
    """interpolate and score give the per-row Pinocchio formulas' values bit for bit."""
    rng = np.random.default_rng(21)
    n = 400
    t = 10.0 + np.cumsum(rng.uniform(0.001, 0.02, n))
    R = np.array([pin.exp3(rng.normal(size=3) * s) for s in rng.choice([1e-9, 0.1, 3.0], n)])
    truth = Truth(t, rng.normal(size=(n, 3)), R, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    query = np.sort(rng.uniform(t[0] - 0.1, t[-1] + 0.1, 3 * n))
    query[:50] = t[:50]                     # exact stamps too
    at = interpolate(truth, query, max_gap=0.015)
    # The straightforward version: one matrix product, log3 and exp3 per row.
    k = np.searchsorted(t, query, side='right') - 1
    checked = 0
    for i in np.flatnonzero(at.valid):
        alpha = (query[i] - t[k[i]]) / (t[k[i] + 1] - t[k[i]]) if query[i] != t[k[i]] else 0.0
        R0 = R[k[i]]
        want = R0 @ pin.exp3(alpha * pin.log3(R0.T @ R[k[i] + 1])) if alpha > 0 else R0
        assert np.array_equal(at.rotation[i], want)
        checked += alpha > 0
    assert checked > 100 and not at.valid.all()
    R_est = np.array([pin.exp3(rng.normal(size=3) * 0.05) for _ in range(at.valid.sum())])
    est = _estimates(query[at.valid], at.position[at.valid], R_est, at.linear_velocity[at.valid])
    s = score(est, truth, max_gap=0.015)
    want = np.array([pin.log3(Rt @ Re.T) for Rt, Re in zip(s.R_true, s.R_est, strict=True)])
    assert np.array_equal(s.pose_error[:, 3:], want)
