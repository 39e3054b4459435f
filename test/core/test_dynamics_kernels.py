"""The dynamics EKF's compiled kernels against the plain numpy/Pinocchio formulas they replace."""


import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core import dynamics_kernels as dk
from humanoid_estimator.core.dynamics import DynamicsModel, Evaluation
from humanoid_estimator.core.linalg import solve_columns, syrk_t_lower
from humanoid_estimator.core.robot import FEET

TOL = 1e-10


def spd(rng, n, scale=1.0):
    X = rng.normal(size=(n, n))
    return scale * (X @ X.T / n + 0.1 * np.eye(n))


@pytest.fixture(scope='module')
def dyn(talos):
    return DynamicsModel(talos)


@pytest.fixture(scope='module')
def state(talos, dyn):
    rng = np.random.default_rng(11)
    model = talos.model
    q = pin.integrate(model, pin.neutral(model), rng.normal(0.0, 0.3, talos.nv))
    v = rng.normal(0.0, 0.5, talos.nv)
    tau = rng.normal(0.0, 20.0, talos.nj)
    wrenches = {f: rng.normal(0.0, 1.0, 6) * [40, 40, 400, 10, 10, 5] for f in FEET}
    return q, v, tau, wrenches


def test_transposed_blas_variants():
    rng = np.random.default_rng(0)
    L = np.linalg.cholesky(spd(rng, 9))
    B = rng.normal(size=(13, 9))
    for transpose in (True, False):
        BT = np.ascontiguousarray(B.T)
        solve_columns(L, BT, transpose)
        expect = np.linalg.solve(L, B.T) if transpose else np.linalg.solve(L.T, B.T)
        np.testing.assert_allclose(BT, expect, atol=1e-12)
    AT = rng.normal(size=(5, 13))
    C = spd(rng, 13)
    lower = np.tril(C - 0.5 * AT.T @ AT)
    syrk_t_lower(-0.5, AT, C)
    np.testing.assert_allclose(np.tril(C), lower, atol=1e-12)


def test_evaluate_matches_linearise(talos, dyn, state):
    q, v, tau_j, w = state
    lin = dyn.linearise(q, v, tau_j, w)
    fast = DynamicsModel(talos)
    ev = Evaluation(fast.data, talos.nv, fast.sole_frames)
    tau, fext = fast._inputs(tau_j, w)
    fast.evaluate(q, v, tau, fext, ev)
    np.testing.assert_array_equal(fast.data.ddq, lin.a)
    for name in ('a_dq', 'a_dv', 'minv', 'imu_v_dq', 'imu_a_dq', 'imu_a_dv', 'imu_jac'):
        np.testing.assert_array_equal(getattr(ev, name), getattr(lin, name), err_msg=name)
    np.testing.assert_array_equal(ev.R_oi, lin.oMi.rotation)
    np.testing.assert_array_equal(ev.imu_a, lin.imu_a)
    for i, foot in enumerate(FEET):
        np.testing.assert_array_equal(ev.foot_v_dq[6 * i:6 * i + 6], lin.foot_v_dq[foot])
        np.testing.assert_array_equal(ev.foot_jac[6 * i:6 * i + 6], lin.foot_jac[foot])
        np.testing.assert_array_equal(ev.oMf[foot].homogeneous, lin.oMf[foot].homogeneous)


def test_measure_matches_the_measurement_models(talos, dyn, state):
    """Rows, residuals and noise of every dense group, as DynamicsModel computes them."""
    q, v, tau_j, w = state
    nv, nx = talos.nv, 2 * talos.nv
    nw, na = 6, nx + 9                  # the base wrench and accelerometer biases, the anchors
    lin = dyn.linearise(q, v, tau_j, w)
    rng = np.random.default_rng(3)
    b_a = rng.normal(0.0, 0.1, 3)
    anchors = {f: lin.oMf[f] * pin.exp6(rng.normal(0.0, 0.02, 6)) for f in FEET}
    n = na + 12
    Hd = np.full((30, n), np.nan)
    r = np.empty(30)
    var = np.empty(30)
    Ra = np.empty((3, 3))
    q_in = np.empty((nv, nv))
    gyro, accel = rng.normal(size=3), rng.normal(size=3)
    foot_v_dq = np.vstack([lin.foot_v_dq[f] for f in FEET])
    foot_jac = np.vstack([lin.foot_jac[f] for f in FEET])
    pose = [dyn.foot_pose(lin, f, anchors[f]) for f in FEET]
    Es = [anchors[f].actInv(lin.oMf[f]) for f in FEET]
    pose_h = np.array([p[0] for p in pose])
    pose_Jl = np.array([pin.Jlog6(E) for E in Es])
    pose_Ad = np.array([E.toActionMatrixInverse() for E in Es])
    sig = (0.5, 2.0, 0.3)
    wrench_sd = np.array([sig[1]] * 3 + [sig[2]] * 3)
    fv_var, fp_var = rng.uniform(1e-4, 1e-3, 6), rng.uniform(1e-6, 1e-5, 6)
    keep_q, keep_v = np.empty((nv, nv)), np.empty((nv, nv))
    dk.measure(Hd, r, var, Ra, q_in, True, gyro, accel, 1e-4, 2e-3, v, lin.imu_a,
               lin.oMi.rotation, dyn.gravity, lin.imu_v_dq, lin.imu_a_dq, lin.imu_a_dv,
               lin.imu_jac, lin.a_dq, lin.a_dv, lin.minv, foot_v_dq, foot_jac, nw, b_a,
               np.array([0, 1]), np.array([0, 1]), np.array([na, na + 6]), pose_h, pose_Jl,
               pose_Ad, fv_var, fp_var, sig[0], wrench_sd, keep_q, keep_v, False,
               np.zeros((2, 3)))
    np.testing.assert_array_equal(keep_q, lin.a_dq)
    np.testing.assert_array_equal(keep_v, lin.a_dv)
    cov = dyn.input_covariance(lin, *sig)
    np.testing.assert_allclose(q_in, cov, rtol=1e-12, atol=1e-12 * np.abs(cov).max())
    h, hq, hv = dyn.gyro(lin)
    np.testing.assert_allclose(r[:3], gyro - h, atol=TOL)
    np.testing.assert_allclose(Hd[:3, :nv], hq, atol=TOL)
    np.testing.assert_allclose(Hd[:3, nv:nx], hv, atol=TOL)
    f, hq, hv = dyn.accel(lin)
    np.testing.assert_allclose(r[3:6], accel - f - b_a, atol=1e-9)
    np.testing.assert_allclose(Hd[3:6, :nv], hq, atol=1e-9)
    np.testing.assert_allclose(Hd[3:6, nv:nx], hv, atol=1e-9)
    Ji = lin.imu_jac[:3]
    # The bias is a generalised torque on the base: it reaches f through a = ... M^-1 tau.
    np.testing.assert_allclose(Hd[3:6, nx:nx + nw], Ji @ lin.minv[:, :6], rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_array_equal(Hd[3:6, nx + nw:na], np.eye(3))     # f + b_a
    np.testing.assert_array_equal(Hd[:3, nx:], 0.0)
    np.testing.assert_array_equal(Hd[3:6, na:], 0.0)
    np.testing.assert_allclose(Ra, Ji @ cov @ Ji.T + 2e-3 * np.eye(3), atol=1e-9)
    np.testing.assert_array_equal(var[:6], [1e-4] * 3 + list(np.diag(Ra)))
    for k, foot in enumerate(FEET):
        rows = slice(6 + 6 * k, 12 + 6 * k)
        h, hq, hv = dyn.foot_velocity(lin, foot)
        np.testing.assert_allclose(r[rows], -h, atol=TOL)
        np.testing.assert_allclose(Hd[rows, :nv], hq, atol=TOL)
        np.testing.assert_allclose(Hd[rows, nv:nx], hv, atol=TOL)
        np.testing.assert_array_equal(Hd[rows, nx:], 0.0)
        np.testing.assert_array_equal(var[rows], fv_var)
        rows = slice(18 + 6 * k, 24 + 6 * k)
        h, hq, ha = pose[k]
        np.testing.assert_allclose(r[rows], -h, atol=TOL)
        np.testing.assert_allclose(Hd[rows, :nv], hq, atol=TOL)
        np.testing.assert_array_equal(Hd[rows, nv:nx], 0.0)
        np.testing.assert_array_equal(Hd[rows, nx:na], 0.0)
        np.testing.assert_allclose(Hd[rows, na + 6 * k:na + 6 * k + 6], ha, atol=TOL)
        np.testing.assert_array_equal(Hd[rows, na + 6 * (1 - k):na + 6 * (2 - k)], 0.0)
        np.testing.assert_array_equal(var[rows], fp_var)
    # With the sole model's creep, a stance sole's velocity residual is the creep twist
    # (v_x, v_y, 0, 0, 0, w_z) minus the predicted velocity; nothing else changes.
    creep = rng.normal(0.0, 1e-3, (2, 3))
    r2, Hd2 = np.empty(30), Hd.copy()
    dk.measure(Hd2, r2, var, Ra, q_in, True, gyro, accel, 1e-4, 2e-3, v, lin.imu_a,
               lin.oMi.rotation, dyn.gravity, lin.imu_v_dq, lin.imu_a_dq, lin.imu_a_dv,
               lin.imu_jac, lin.a_dq, lin.a_dv, lin.minv, foot_v_dq, foot_jac, nw, b_a,
               np.array([0, 1]), np.array([0, 1]), np.array([na, na + 6]), pose_h, pose_Jl,
               pose_Ad, fv_var, fp_var, sig[0], wrench_sd, keep_q, keep_v, True, creep)
    np.testing.assert_array_equal(Hd2, Hd)
    np.testing.assert_array_equal(r2[:6], r[:6])
    np.testing.assert_array_equal(r2[18:], r[18:])
    for k in range(2):
        twist = np.zeros(6)
        twist[[0, 1, 5]] = creep[k]
        np.testing.assert_array_equal(r2[6 + 6 * k:12 + 6 * k], r[6 + 6 * k:12 + 6 * k] + twist)


def test_propagate_covariance_matches_the_dense_transition(talos, dyn, state):
    q, v, tau_j, w = state
    nv, nx = talos.nv, 2 * talos.nv
    lin = dyn.linearise(q, v, tau_j, w)
    rng = np.random.default_rng(5)
    na = nx + 9                  # the base wrench and accelerometer biases, then the anchors
    n = na + 12
    P = spd(rng, n, 1e-3)
    P[na + 6:, :] = P[:, na + 6:] = 0.0        # right anchor inactive
    dt = 2e-3
    model_var = np.r_[np.full(6, 0.04), np.full(nv - 6, 0.09)]   # base, joints
    q_in = dyn.input_covariance(lin, 0.5, 2.0, 0.3)
    walk = np.array([4.0] * 3 + [0.25] * 3 + [1e-8] * 3 + [1e-6] * 3 + [1e-5] * 3 + [0.0] * 6)
    F, L = dyn.transition(lin, dt)
    Qv = dt * dt * q_in + np.diag(model_var * dt)
    G = np.eye(n)
    G[:nx, :nx] = F
    a_db = np.zeros((nv, 9))
    a_db[:, :6] = lin.minv[:, :6]                # the wrench: a generalised torque on the base
    G[:nx, nx:na] = L @ a_db * dt
    expect = G @ P @ G.T
    expect[:nx, :nx] += L @ Qv @ L.T
    expect[nx:, nx:] += np.diag(walk * dt)
    u = (v + lin.a * dt) * dt
    root = pin.Model()
    root.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), 'root')
    D0 = pin.dIntegrate(root, q[:7], u[:6], pin.ArgumentPosition.ARG0)
    B0 = pin.dIntegrate(root, q[:7], u[:6], pin.ArgumentPosition.ARG1)
    dk.propagate_covariance(P, lin.a_dq, lin.a_dv, a_db, q_in, D0, B0, dt, model_var, walk)
    np.testing.assert_allclose(P, expect, rtol=0.0, atol=1e-12 * np.abs(expect).max())
    np.testing.assert_array_equal(P, P.T)
    np.testing.assert_array_equal(P[na + 6:], 0.0)


def _reference_fuse(P, r, var, sel, H, Ra_rows, Ra):
    """One batched Joseph-form update of every group (H: selections stacked on dense rows)."""
    n = P.shape[0]
    Hs = np.eye(n)[sel]
    Hf = np.vstack([Hs, H])
    R = np.diag(var)
    if Ra_rows is not None:
        R[Ra_rows] = Ra
    S = Hf @ P @ Hf.T + R
    K = np.linalg.solve(S, Hf @ P).T
    IKH = np.eye(n) - K @ Hf
    return IKH @ P @ IKH.T + K @ R @ K.T, K @ r, S


@pytest.mark.parametrize('sparse', [False, True])
@pytest.mark.parametrize('full', [True, False])
def test_fuse_is_the_batched_joseph_update(full, sparse):
    rng = np.random.default_rng(7 + full + 2 * sparse)
    N = 30
    idx = np.arange(N) if full else np.r_[0:24].astype(np.int64)
    n = idx.size
    P = spd(rng, N, 0.1)
    if not full:
        P[24:, :] = P[:, 24:] = 0.0
    sel_start = np.array([2, 12], dtype=np.int64)
    sel_off = np.array([0, 5, 10], dtype=np.int64)
    dense_off = np.array([0, 3, 6, 12], dtype=np.int64)
    md = 12
    Hd = np.zeros((md, N))
    Hd[:, :n] = rng.normal(size=(md, n))
    if sparse:
        # Foot-like rows: the first group touches 5 columns, the last every other one; the
        # middle (accelerometer-like) group stays dense.
        Hd[0:3, 5:] = 0.0
        Hd[6:12, ::2] = 0.0
    A = rng.normal(size=(3, 3))
    Ra = A @ A.T + 0.1 * np.eye(3)
    var = np.concatenate([rng.uniform(0.01, 0.1, 10 + 3), np.diag(Ra), rng.uniform(0.01, 0.1, 6)])
    r = rng.normal(0.0, 0.1, 10 + md)
    thr = np.full(5, 1e6)
    dx = np.full(N, np.nan)
    nis, ok = np.empty(5), np.empty(5, dtype=np.bool_)
    S_out = np.empty(25 + 25 + 9 + 9 + 36)
    sel = np.r_[2:7, 12:17]
    Ra_rows = np.ix_(np.arange(13, 16), np.arange(13, 16))
    P_new, dx_ref, S = _reference_fuse(P[np.ix_(idx, idx)], r, var, sel, Hd[:, :n], Ra_rows, Ra)
    before = P.copy()
    rows = np.empty(5, dtype=np.int64)
    status = dk.fuse(P, idx, full, r, var, thr, 10.0, sel_start, sel_off, Hd, dense_off, Ra,
                     3, dx, nis, ok, rows, S_out)
    assert status == dk.STATUS_UPDATED and ok.all()
    assert rows.tolist() == [5, 5, 3, 3, 6]
    np.testing.assert_allclose(P[np.ix_(idx, idx)], P_new, atol=1e-12)
    np.testing.assert_array_equal(P, P.T)
    if not full:
        np.testing.assert_array_equal(P[24:], before[24:])
    np.testing.assert_allclose(dx[:n], dx_ref, atol=1e-12)
    o = 0
    for g, (a, b) in enumerate([(0, 5), (5, 10), (10, 13), (13, 16), (16, 22)]):
        m = b - a
        Sg = S_out[o:o + m * m].reshape(m, m)
        np.testing.assert_allclose(Sg, S[a:b, a:b], atol=1e-12)
        assert nis[g] == pytest.approx(r[a:b] @ np.linalg.solve(S[a:b, a:b], r[a:b]), rel=1e-10)
        o += m * m


def test_group_runs_row_products_and_lower_joseph():
    rng = np.random.default_rng(21)
    H = rng.normal(size=(12, 40))
    H[0:3, 5:] = 0.0
    H[3:9, ::3] = 0.0             # 13 runs: more than _MAX_RUNS, the gathered product
    H[9:12, :4] = 0.0
    H[9:12, 10:30] = 0.0
    H[9:12, 33:35] = 0.0          # 3 runs, the last one to the end
    off = np.array([0, 3, 9, 12], dtype=np.int64)
    runs, nruns = np.empty((3, 41), dtype=np.int64), np.empty(3, dtype=np.int64)
    dk._group_runs(H, off, runs, nruns)
    assert nruns.tolist() == [1, 13, 3]
    assert runs[0, :2].tolist() == [0, 5]
    assert runs[1, :26].tolist() == [v for k in range(13) for v in (3 * k + 1, 3 * k + 3)]
    assert runs[2, :6].tolist() == [4, 10, 30, 33, 35, 40]
    B = rng.normal(size=(40, 17))
    C = rng.normal(size=(5, 40))
    for g in range(3):
        rows = H[off[g]:off[g + 1]]
        out = np.empty((rows.shape[0], 17))
        dk._rows_times(rows, runs[g], nruns[g], B, out)
        np.testing.assert_allclose(out, rows @ B, atol=1e-12)
        out_t = np.empty((5, rows.shape[0]))
        dk._rows_times(rows, runs[g], nruns[g], C, out_t, True)
        np.testing.assert_allclose(out_t, C @ rows.T, atol=1e-12)
    zeros = np.zeros((2, 40))
    dk._group_runs(zeros, np.array([0, 2], dtype=np.int64), runs, nruns)
    assert nruns[0] == 0
    dk._rows_times(zeros, runs[0], 0, B, out := np.full((2, 17), np.nan))
    np.testing.assert_array_equal(out, 0.0)
    dk._rows_times(zeros, runs[0], 0, C, out := np.full((5, 2), np.nan), True)
    np.testing.assert_array_equal(out, 0.0)
    n, m = 61, 7     # several 24-row blocks and a partial one
    A = spd(rng, n)
    LT, KT = rng.normal(size=(m, n)), rng.normal(size=(m, n))
    E = A - LT.T @ KT
    dk._joseph_lower(LT, KT, A)
    np.testing.assert_allclose(A, np.tril(E) + np.tril(E, -1).T, atol=1e-12)
    np.testing.assert_array_equal(A, A.T)


def test_fuse_gates_groups_and_leaves_p_alone_when_nothing_passes():
    rng = np.random.default_rng(9)
    N = 12
    P = spd(rng, N, 0.1)
    Hd = rng.normal(size=(3, N))
    var = np.full(8, 0.01)
    r = np.concatenate([np.zeros(5), [50.0, 0.0, 0.0]])     # the dense group is an outlier
    args = (np.arange(N), True, r, var, np.full(2, 10.0), 6.0, np.array([1], dtype=np.int64),
            np.array([0, 5], dtype=np.int64), Hd, np.array([0, 3], dtype=np.int64),
            np.eye(3), -1)
    dx, nis, ok, S_out = np.zeros(N), np.empty(2), np.empty(2, dtype=np.bool_), np.empty(34)
    rows = np.empty(2, dtype=np.int64)
    P1 = P.copy()
    assert dk.fuse(P1, *args, dx, nis, ok, rows, S_out) == dk.STATUS_UPDATED
    assert ok.tolist() == [True, False] and rows.tolist() == [5, 0]
    P_new, _, _ = _reference_fuse(P, r[:5], var[:5], np.r_[1:6], np.zeros((0, N)), None, None)
    np.testing.assert_allclose(P1, P_new, atol=1e-12)
    r[:5] = 40.0
    P2 = P.copy()
    assert dk.fuse(P2, *args, dx, nis, ok, rows, S_out) == dk.STATUS_NONE
    assert not ok.any() and rows.tolist() == [0, 0]
    np.testing.assert_array_equal(P2, P)


def test_fuse_isolates_the_failing_channels_of_an_encoder_group():
    rng = np.random.default_rng(12)
    N = 14
    P = spd(rng, N, 0.1)
    var = np.full(6, 0.01)
    # Six encoder rows measuring coordinates 3..8; the fifth (coordinate 7) glitches.
    r = rng.normal(0.0, 0.05, 6)
    r[4] = 30.0
    sel_start, sel_off = np.array([3], dtype=np.int64), np.array([0, 6], dtype=np.int64)
    Hd, dense_off = np.zeros((0, N)), np.array([0], dtype=np.int64)
    dx, nis, ok = np.zeros(N), np.empty(1), np.empty(1, dtype=np.bool_)
    rows, S_out = np.empty(1, dtype=np.int64), np.empty(36)
    thr = np.full(1, 20.0)
    gate_row = 9.0
    S_diag = P.diagonal()[3:9] + var
    kept = r ** 2 <= gate_row * S_diag
    assert kept.tolist() == [True] * 4 + [False, True]      # only the glitch fails alone
    P1 = P.copy()
    status = dk.fuse(P1, np.arange(N), True, r, var, thr, gate_row, sel_start, sel_off, Hd,
                     dense_off, np.eye(3), -1, dx, nis, ok, rows, S_out)
    assert status == dk.STATUS_UPDATED and ok[0] and rows[0] == 5
    assert nis[0] > thr[0]                     # the group as a whole failed its gate
    P_new, dx_ref, _ = _reference_fuse(P, r[kept], var[kept], np.r_[3:9][kept],
                                       np.zeros((0, N)), None, None)
    np.testing.assert_allclose(P1, P_new, atol=1e-12)
    np.testing.assert_allclose(dx, dx_ref, atol=1e-12)
    # With the isolation off (gate 0) the whole group is rejected and P is left alone.
    P2 = P.copy()
    status = dk.fuse(P2, np.arange(N), True, r, var, thr, 0.0, sel_start, sel_off, Hd,
                     dense_off, np.eye(3), -1, dx, nis, ok, rows, S_out)
    assert status == dk.STATUS_NONE and not ok[0] and rows[0] == 0
    np.testing.assert_array_equal(P2, P)


def test_output_covariances_and_finite_checks():
    rng = np.random.default_rng(4)
    nv = 8
    P = spd(rng, 2 * nv + 12)
    R = pin.exp3(rng.normal(size=3))
    bXj = pin.SE3.Random().toActionMatrix()
    v = rng.normal(size=nv)
    pose, twist_cov, twist = np.empty((6, 6)), np.empty((6, 6)), np.empty(6)
    dk.output_covariances(P, nv, R, bXj, v, pose, twist_cov, twist)
    W = np.zeros((6, 6))
    W[:3, :3] = W[3:, 3:] = R
    T = W @ bXj
    np.testing.assert_allclose(pose, T @ P[:6, :6] @ T.T, atol=1e-12)
    np.testing.assert_allclose(twist_cov, bXj @ P[nv:nv + 6, nv:nv + 6] @ bXj.T, atol=1e-12)
    np.testing.assert_allclose(twist, bXj @ v[:6], atol=1e-12)
    ok = np.array([3.0, -4.0, 1e308])
    assert dk.finite(ok) and dk.all_finite(ok, ok)
    for bad in (np.inf, -np.inf, np.nan):
        x = ok.copy()
        x[1] = bad
        assert not dk.finite(x)
        assert not dk.all_finite(x, ok) and not dk.all_finite(ok, x)
