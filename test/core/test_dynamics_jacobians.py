"""Analytic Jacobians of the dynamics EKF against central finite differences (Talos)."""

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core.dynamics import DynamicsModel

EPS = 1e-6
TOL = 1e-5


def random_state(robot, rng):
    model = robot.model
    q = pin.integrate(model, pin.neutral(model), rng.normal(0.0, 0.4, robot.nv))
    v = rng.normal(0.0, 0.6, robot.nv)
    tau = rng.normal(0.0, 20.0, robot.nj)
    wrenches = {'left': rng.normal(0.0, 1.0, 6) * [40, 40, 400, 10, 10, 5],
                'right': rng.normal(0.0, 1.0, 6) * [40, 40, 400, 10, 10, 5]}
    return q, v, tau, wrenches


def perturb(robot, q, v, i, eps):
    """Return the state moved by eps along error-state direction i (q via pin.integrate)."""
    nv = robot.nv
    dq = np.zeros(nv)
    dv = np.zeros(nv)
    if i < nv:
        dq[i] = eps
    else:
        dv[i - nv] = eps
    return pin.integrate(robot.model, q, dq), v + dv


def fd_jacobian(robot, fun, q, v, minus=None):
    """Central differences of fun(q, v) along the 2nv error-state directions."""
    minus = minus or (lambda a, b: a - b)
    cols = []
    for i in range(2 * robot.nv):
        qp, vp = perturb(robot, q, v, i, EPS)
        qm, vm = perturb(robot, q, v, i, -EPS)
        cols.append(minus(fun(qp, vp), fun(qm, vm)) / (2 * EPS))
    return np.column_stack(cols)


def rel_err(analytic, numeric):
    return np.linalg.norm(analytic - numeric) / max(np.linalg.norm(numeric), 1.0)


@pytest.fixture(scope='module')
def dyn(talos):
    return DynamicsModel(talos)


@pytest.fixture(scope='module', params=[0, 1, 2])
def state(talos, request):
    return random_state(talos, np.random.default_rng(request.param))


def test_aba_derivatives_with_foot_wrenches(talos, dyn, state):
    q, v, tau, w = state
    lin = dyn.linearise(q, v, tau, w)
    num = fd_jacobian(talos, lambda qq, vv: dyn.acceleration(qq, vv, tau, w), q, v)
    assert rel_err(np.hstack([lin.a_dq, lin.a_dv]), num) <= TOL
    np.testing.assert_allclose(lin.a, dyn.acceleration(q, v, tau, w), atol=1e-9)


def test_process_jacobian(talos, dyn, state):
    q, v, tau, w = state
    nv = talos.nv
    dt = 0.01

    def step(qq, vv):
        a = dyn.acceleration(qq, vv, tau, w)
        q1, v1 = dyn.step(qq, vv, a, dt)
        return np.concatenate([pin.difference(talos.model, q_ref, q1), v1 - v_ref])

    q_ref, v_ref = dyn.step(q, v, dyn.acceleration(q, v, tau, w), dt)
    F, L = dyn.transition(dyn.linearise(q, v, tau, w), dt)
    num = fd_jacobian(talos, step, q, v)
    eye = np.eye(2 * nv)
    # Compare F - I (the dynamics part): the identity would hide errors.
    assert rel_err(F - eye, num - eye) <= TOL
    # L: response of the error state to a perturbation of v+.
    cols = []
    for i in range(nv):
        e = np.zeros(nv)
        e[i] = EPS
        qp = pin.integrate(talos.model, q, (v_ref + e) * dt)
        qm = pin.integrate(talos.model, q, (v_ref - e) * dt)
        cols.append(np.concatenate([pin.difference(talos.model, qm, qp) / (2 * EPS),
                                    np.eye(nv)[i]]))
    assert rel_err(L, np.column_stack(cols)) <= TOL


@pytest.mark.parametrize('group', ['gyro', 'accel', 'foot_velocity'])
def test_measurement_jacobians(talos, dyn, state, group):
    q, v, tau, w = state

    def h(qq, vv):
        lin = dyn.linearise(qq, vv, tau, w)
        if group == 'foot_velocity':
            return np.concatenate([dyn.foot_velocity(lin, f)[0] for f in ('left', 'right')])
        return getattr(dyn, group)(lin)[0]

    lin = dyn.linearise(q, v, tau, w)
    if group == 'foot_velocity':
        parts = [dyn.foot_velocity(lin, f) for f in ('left', 'right')]
        H = np.vstack([np.hstack([p[1], p[2]]) for p in parts])
    else:
        _, hq, hv = getattr(dyn, group)(lin)
        H = np.hstack([hq, hv])
    assert rel_err(H, fd_jacobian(talos, h, q, v)) <= TOL


def test_base_wrench_bias_jacobians(talos, dyn, state):
    """The bias columns (a generalised torque on the base): d a, d x+ and d f / d bias."""
    q, v, tau, w = state
    nv = talos.nv
    dt = 0.01
    bias = np.random.default_rng(11).normal(0.0, 1.0, 6) * [20, 20, 20, 3, 3, 3]
    q_ref, v_ref = dyn.step(q, v, dyn.acceleration(q, v, tau, w, bias), dt)

    def outputs(b):
        a = dyn.acceleration(q, v, tau, w, b)
        q1, v1 = dyn.step(q, v, a, dt)
        x1 = np.concatenate([pin.difference(talos.model, q_ref, q1), v1 - v_ref])
        return a, x1, dyn.accel(dyn.linearise(q, v, tau, w, b))[0]

    num = [[], [], []]
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1e-3            # [N, N m]: a is affine in the bias, so any step is exact
        for k, (p, m) in enumerate(zip(outputs(bias + e), outputs(bias - e), strict=True)):
            num[k].append((p - m) / 2e-3)
    lin = dyn.linearise(q, v, tau, w, bias)
    a_db = lin.minv[:, :6]
    _, L = dyn.transition(lin, dt)
    assert rel_err(a_db, np.column_stack(num[0])) <= TOL
    assert rel_err(L @ a_db * dt, np.column_stack(num[1])) <= TOL
    assert rel_err(lin.imu_jac[:3] @ a_db, np.column_stack(num[2])) <= TOL
    np.testing.assert_allclose(lin.a, dyn.acceleration(q, v, tau, w, bias), atol=1e-9)
    assert not np.allclose(lin.a, dyn.acceleration(q, v, tau, w), atol=1e-6)
    assert nv == a_db.shape[0]


def test_accel_is_specific_force(talos, dyn):
    """At rest, the accelerometer model reads gravity's reaction in the IMU frame."""
    model = talos.model
    q = pin.neutral(model)
    tau, w = dyn.static_torques(q)
    lin = dyn.linearise(q, np.zeros(talos.nv), tau, w)
    np.testing.assert_allclose(lin.a, 0.0, atol=1e-8)
    f = dyn.accel(lin)[0]
    np.testing.assert_allclose(lin.oMi.rotation @ f, [0, 0, talos.gravity], atol=1e-8)
    # Talos' IMU is mounted upside down: gravity's reaction reads along -z of the IMU.
    assert f[2] < -0.9 * talos.gravity


@pytest.mark.parametrize('compliant', (False, True))
def test_foot_pose_jacobians(talos, dyn, state, compliant):
    q, v, tau, w = state
    rng = np.random.default_rng(7)
    lin = dyn.linearise(q, v, tau, w)
    for foot in ('left', 'right'):
        anchor = lin.oMf[foot] * pin.exp6(rng.normal(0.0, 0.05, 6))
        # A compliant sole tilted on its patch (SoleCompliance), much more than a real one.
        patch = pin.SE3(pin.exp3(rng.normal(0.0, 0.05, 3)), np.zeros(3)) if compliant else None

        def h(qq, vv, foot=foot, anchor=anchor, patch=patch):
            return dyn.foot_pose(dyn.linearise(qq, vv, tau, w), foot, anchor, patch)[0]

        _, hq, ha = dyn.foot_pose(lin, foot, anchor, patch)
        H = np.hstack([hq, np.zeros((6, talos.nv))])
        assert rel_err(H, fd_jacobian(talos, h, q, v)) <= TOL
        cols = []
        for i in range(6):
            e = np.zeros(6)
            e[i] = EPS
            hp = dyn.foot_pose(lin, foot, anchor * pin.exp6(e), patch)[0]
            hm = dyn.foot_pose(lin, foot, anchor * pin.exp6(-e), patch)[0]
            cols.append((hp - hm) / (2 * EPS))
        assert rel_err(ha, np.column_stack(cols)) <= TOL
