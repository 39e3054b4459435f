"""The optimised dynamics EKF reproduces the straightforward reference within 1e-9.

Both run through the same replay harness on the first seconds of the bundled walk (rest,
initialisation, then steps: contacts made and broken, single and double stance), and every
output field of every tick is compared, as are the update counters, the per-group
diagnostics and the final covariance (anchors included).
"""

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core.dynamics import DynamicsEstimator, standing_configuration
from humanoid_estimator.core.measurements import ImuSample, JointSample, WrenchSample

from ..conftest import BAG_DIR
from .dynamics_reference import ReferenceDynamicsEstimator
from .equivalence import FIELDS, TOL, assert_field_matches, assert_stats_match, replay_both

SECONDS = 3.0


@pytest.fixture(scope='module')
def replays(tmp_path_factory, talos_config, talos):
    if not (BAG_DIR / 'walk').is_dir():
        pytest.skip('bags/walk is not in the checkout')
    return replay_both(tmp_path_factory, talos_config, DynamicsEstimator(talos, talos_config),
                       ReferenceDynamicsEstimator(talos, talos_config), SECONDS)


def test_slice_exercises_contact_changes(replays):
    fast, _, _, _ = replays
    changes = [text for _, text in fast.estimator_stats.events if 'touch-down' in text
               or 'lift-off' in text]
    assert len(changes) >= 2          # a foot lifted and put down: single and double stance
    assert len(fast.estimates) > 0.5 * SECONDS * 1000


@pytest.mark.parametrize('field', FIELDS)
def test_every_output_field_matches(replays, field):
    fast, ref, _, _ = replays
    assert_field_matches(fast, ref, field)


def test_state_counters_and_diagnostics_match(replays):
    fast, ref, fast_est, ref_est = replays
    assert_stats_match(fast, ref, fast_est, ref_est)
    np.testing.assert_allclose(fast_est.q, ref_est.q, rtol=0.0, atol=TOL)
    np.testing.assert_allclose(fast_est.v, ref_est.v, rtol=0.0, atol=TOL)
    for foot in ('left', 'right'):
        a, b = fast_est.anchors[foot], ref_est.anchors[foot]
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_allclose(a.homogeneous, b.homogeneous, rtol=0.0, atol=TOL)


def _feed(est, robot, ticks, seed, outage=range(0)):
    """Run a standing robot with outliers and a lifted foot; return the estimates.

    Outliers: the gyro on two ticks, every encoder on two, one encoder on one. No
    JointState is given on the ticks in ``outage``.
    """
    rng = np.random.default_rng(seed)
    dyn = est.dyn
    q = standing_configuration(robot)
    tau, wrenches = dyn.static_torques(q)
    pin.framesForwardKinematics(robot.model, dyn.data, q)
    R_oi = dyn.data.oMf[robot.imu_frame_id].rotation
    f_i = -R_oi.T @ dyn.gravity
    out = []
    for k in range(ticks):
        t = k * 1e-3
        gyro = rng.normal(0.0, 1e-3, 3) + (3.0 if k in (700, 701) else 0.0)
        jq = q[7:] + rng.normal(0, 1e-5, robot.nj) + (0.3 if k in (750, 900) else 0.0)
        if k == 760:
            jq[4] += 0.3        # one encoder glitches: isolated, the others applied
        est.process_imu(ImuSample(t, gyro, f_i + rng.normal(0, 1e-2, 3)))
        jv = rng.normal(0, 1e-3, robot.nj)
        if k not in outage:
            est.process_joints(JointSample(t, jq, jv, tau))
        for foot in ('left', 'right'):
            lifted = foot == 'right' and 800 <= k < 950
            w = (0.0 if lifted else 1.0) * wrenches[foot] + rng.normal(0.0, 1.0, 6)
            est.process_wrench(WrenchSample(t, foot, w[:3], w[3:]))
        s = est.estimate()
        if s is not None:
            out.append(np.concatenate([s.position, s.quaternion, s.linear_velocity,
                                       s.angular_velocity, s.pose_covariance.ravel(),
                                       s.twist_covariance.ravel()]))
    return np.array(out)


def test_gated_groups_and_single_support_match(talos_config, talos):
    fast = DynamicsEstimator(talos, talos_config)
    ref = ReferenceDynamicsEstimator(talos, talos_config)
    a, b = _feed(fast, talos, 1100, 3), _feed(ref, talos, 1100, 3)
    assert fast.stats.rejected == ref.stats.rejected
    assert {'gyro', 'joint_position'} <= set(fast.stats.rejected)   # gated outliers
    # The glitching encoder is isolated (so are channels once the lifted foot's wrench
    # makes the prediction fail the encoder groups' gates).
    assert fast.stats.isolated == ref.stats.isolated
    assert fast.stats.isolated['joint_position'] >= 1
    assert any('lift-off' in text for _, text in fast.stats.events)
    assert a.shape == b.shape and len(a) > 500
    np.testing.assert_allclose(a, b, rtol=0.0, atol=TOL)
    np.testing.assert_allclose(fast.P, ref.P, rtol=0.0, atol=TOL)


def test_joint_encoder_outage_matches(talos_config, talos):
    fast = DynamicsEstimator(talos, talos_config)
    ref = ReferenceDynamicsEstimator(talos, talos_config)
    # 120 ms without encoders: bridged from 50 ms on, then re-seeded (they agree within
    # 3e-13). Longer outages spread P over eleven decades (micrometres to decimetres), where
    # the two formulations' rounding differs by up to a few 1e-9 (150 ms: 0.8-1.3e-9).
    outage = range(1000, 1120)
    a, b = _feed(fast, talos, 1400, 5, outage), _feed(ref, talos, 1400, 5, outage)
    events = [text for _, text in fast.stats.events]
    assert any('bridged at constant velocity until' in text for text in events)
    assert any('joint encoders back after' in text for text in events)
    assert a.shape == b.shape and len(a) > 1000
    np.testing.assert_allclose(a, b, rtol=0.0, atol=TOL)
    np.testing.assert_allclose(fast.P, ref.P, rtol=0.0, atol=TOL)
