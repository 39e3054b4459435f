"""Property-based tests of one filter step of each estimator (hypothesis).

From an initialised estimator (Talos standing), one step: an IMU sample after ``dt``, both foot
wrenches and a joint sample, then the estimate. For any finite input within physically
plausible ranges the state stays finite and P stays symmetric positive definite (on its active
block: the ins state keeps the slots of feet out of contact at zero); for any non-finite input
the step is rejected and counted, and the state is left as it was. The conversion from
messages is fuzzed in test/core/test_convert.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from humanoid_estimator.core.measurements import ImuSample, JointSample, WrenchSample

from .conftest import ESTIMATORS, clone

FUZZ = settings(max_examples=100, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


def vec(n, bound):
    return st.lists(st.floats(-bound, bound, allow_nan=False), min_size=n, max_size=n).map(
        lambda x: np.array(x, dtype=float))


step_inputs = st.fixed_dictionaries({
    'dt': st.floats(1e-4, 0.05),
    'gyro': vec(3, 10.0),                  # [rad/s]
    'accel': vec(3, 50.0),                 # [m/s^2]
    'dq': vec(32, 0.2),                    # joint offsets from the standing pose [rad]
    'v': vec(32, 5.0),                     # [rad/s]
    'tau': vec(32, 200.0),                 # [N m]
    'force_l': vec(3, 1500.0), 'force_r': vec(3, 1500.0),   # [N]
    'torque': vec(3, 100.0),               # [N m]
})


def last_samples(standing):
    imu = next(s for s in reversed(standing.samples) if type(s) is ImuSample)
    joints = next(s for s in reversed(standing.samples) if type(s) is JointSample)
    return imu, joints


def step(est, imu, joints, x):
    t = imu.t + x['dt']
    est.process_imu(ImuSample(t, x['gyro'], x['accel']))
    est.process_wrench(WrenchSample(t, 'left', x['force_l'], x['torque']))
    est.process_wrench(WrenchSample(t, 'right', x['force_r'], -x['torque']))
    est.process_joints(JointSample(t, joints.q + x['dq'], x['v'], x['tau']))
    return est.estimate()


def assert_spd(P):
    active = np.flatnonzero(np.diag(P) != 0.0)
    A = P[np.ix_(active, active)]
    assert np.isfinite(A).all()
    assert np.abs(A - A.T).max() <= 1e-9 * max(1.0, np.abs(A).max())
    np.linalg.cholesky(0.5 * (A + A.T))          # raises when not positive definite


@pytest.mark.parametrize('name', ESTIMATORS)
@FUZZ
@given(x=step_inputs)
def test_finite_input_keeps_the_state_finite_and_p_spd(name, x, clean_standing, standing,
                                                       talos):
    base = clean_standing[name].estimator
    est = clone(base, talos)
    imu, joints = last_samples(standing)
    state = step(est, imu, joints, x)
    if state is None:       # the estimator reset itself (and says so): nothing to publish
        assert any('reset' in text for _, text in est.stats.events)
        return
    for arr in (state.position, state.quaternion, state.linear_velocity,
                state.angular_velocity, state.pose_covariance, state.twist_covariance):
        assert np.isfinite(arr).all()
    assert abs(np.linalg.norm(state.quaternion) - 1.0) < 1e-6
    assert_spd(est.P)
    assert_spd(state.pose_covariance)


BAD = st.sampled_from([math.nan, math.inf, -math.inf])
FIELDS = st.sampled_from(['gyro', 'accel', 'q', 'v', 'force'])
GROUP = {'gyro': 'imu_input', 'accel': 'imu_input', 'q': 'joints_input', 'v': 'joints_input',
         'force': 'wrench_input'}


@pytest.mark.parametrize('name', ESTIMATORS)
@FUZZ
@given(x=step_inputs, field=FIELDS, bad=BAD, index=st.integers(0, 31))
def test_non_finite_input_is_rejected_and_counted(name, x, field, bad, index, clean_standing,
                                                  standing, talos):
    est = clone(clean_standing[name].estimator, talos)
    imu, joints = last_samples(standing)
    before = est.estimate()
    rejected = est.stats.rejected[GROUP[field]]
    t = imu.t + x['dt']
    if field in ('gyro', 'accel'):
        arr = x[field].copy()
        arr[index % 3] = bad
        sample = ImuSample(t, *((arr, x['accel']) if field == 'gyro' else (x['gyro'], arr)))
        est.process_imu(sample)
    elif field in ('q', 'v'):
        q, v = joints.q + x['dq'], x['v'].copy()
        (q if field == 'q' else v)[index] = bad
        est.process_joints(JointSample(imu.t, q, v, x['tau']))
    else:
        f = x['force_l'].copy()
        f[index % 3] = bad
        est.process_wrench(WrenchSample(imu.t, 'left', f, x['torque']))
    assert est.stats.rejected[GROUP[field]] == rejected + 1
    after = est.estimate()
    assert after is not None and after.t == before.t
    assert np.array_equal(after.position, before.position) or field in ('q', 'v', 'force') \
        and np.allclose(after.position, before.position, atol=1e-6)
    assert np.isfinite(after.position).all() and np.isfinite(after.pose_covariance).all()
