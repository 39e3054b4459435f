"""Filter health: forced divergences are detected, logged, and recovered from at the next rest.

The divergences are injected into a running estimator (a corrupted state or covariance) while
the robot walks; the health monitor in the Pipeline must detect them, withhold the estimator
until the robot is at rest, and the re-initialised filter must track the truth again.
"""

from __future__ import annotations

import numpy as np
import pytest

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.health import HealthMonitor, RestDetector, covariance_problem
from humanoid_estimator.core.measurements import BaseState, ImuSample, JointSample, UpdateInfo

from ..conftest import BAG_DIR
from ..core import pipeline_reference
from .conftest import Run, Stream, assert_finite, position_error, tilt_error_deg


@pytest.fixture(scope='module')
def walk(talos_config, talos):
    return Stream(BAG_DIR / 'walk', talos_config, talos)


def feed_with_fault(run, samples, t_fault, fault):
    """Feed ``samples``, calling fault(estimator) once at the first sample after t_fault."""
    done = False
    for s in samples:
        if not done and s.t > t_fault:
            fault(run.estimator)
            done = True
        run.states += run.pipe.push(s)
    run.states += run.pipe.flush()
    return run


def test_ins_corrupted_velocity_mid_walk_is_detected_and_recovered_at_the_final_rest(
        walk, talos, talos_config):
    t0 = walk.samples[0].t
    t_fault = t0 + 8.0                       # mid-walk; the walk stops at ~12.9 s

    def corrupt(est):
        est.v += np.array([1.0, 0.5, 0.0])   # a velocity 1.1 m/s off

    r = feed_with_fault(Run('ins', talos, talos_config), walk.samples, t_fault, corrupt)
    health = r.pipe.stats.health
    assert health.divergences == 1 and health.reinitialisations == 1
    (t_div, why), (t_back, back) = health.events
    assert 'NIS above its gate' in why and 're-initialised at rest' in back
    assert t_fault < t_div < t_fault + 1.0                        # detected within a second
    assert any('filter diverged (NIS above its gate' in w for w in r.warnings())
    assert t_back > t0 + 12.9                                    # not while walking
    assert not [s for s in r.states if t_div <= s.t < t_back]    # nothing emitted meanwhile
    assert_finite(r.states)
    after = [s for s in r.states if s.t >= t_back]
    # The bag ends 0.9 s after the robot stops: the rest is confirmed (0.3 s held, once the
    # joints have settled) and averaged (init.duration) in time for ~50 ticks at the end.
    assert len(after) >= 40
    # Recovered: level, standing still, at the right height (odom restarts at init.position).
    for s in after:
        assert tilt_error_deg(walk, s) < 0.3
        assert np.linalg.norm(s.linear_velocity) < 0.03
    truth_z = [walk.truth_at(s.t).translation[2] for s in after]
    first = [s for s in r.states if s.t < t_fault][0]
    z0 = first.position[2] - walk.truth_at(first.t).translation[2]
    assert abs(after[-1].position[2] - z0 - truth_z[-1]) < 0.01
    # The replay report and the pipeline counters carry it.
    assert r.pipe.stats.as_dict()['health']['divergences'] == 1


def _nan_covariance(est):
    """The fault: a NaN on P's diagonal."""
    est.P[0, 0] = np.nan


@pytest.mark.parametrize('name', ['ins', 'dynamics'])
def test_non_finite_covariance_while_walking_waits_for_rest(name, walk_head, talos,
                                                            talos_config):
    t0 = walk_head.samples[0].t
    r = feed_with_fault(Run(name, talos, talos_config), walk_head.samples, t0 + 1.5,
                        _nan_covariance)
    health = r.pipe.stats.health
    assert health.divergences == 1 and health.reinitialisations == 0 and health.waiting
    t_div, why = health.events[0]
    assert t0 + 1.5 < t_div < t0 + 1.52
    assert 'non-finite' in why or 'reset itself' in why
    assert not [s for s in r.states if s.t >= t_div]    # walking: no re-initialisation
    assert health.withheld > 1000
    assert_finite(r.states)


@pytest.mark.parametrize('name', ['ins', 'dynamics'])
def test_divergence_at_rest_reinitialises_and_tracks_the_walk(name, walk_head, talos,
                                                              talos_config):
    t0 = walk_head.samples[0].t

    clean = Run(name, talos, talos_config).feed(walk_head.samples)
    r = feed_with_fault(Run(name, talos, talos_config), walk_head.samples, t0 + 0.25,
                        _nan_covariance)
    health = r.pipe.stats.health
    assert health.divergences == 1 and health.reinitialisations == 1
    t_back = health.events[1][0]
    assert t_back < t0 + 1.0
    assert_finite(r.states)
    end, ref = r.states[-1], clean.states[-1]
    assert end.t == ref.t
    # The re-initialised filter tracks the walk as well as the one started normally.
    moved = end.position - r.states[0].position
    truth_moved = (walk_head.truth_at(end.t).translation
                   - walk_head.truth_at(r.states[0].t).translation)
    ref_moved = ref.position - clean.states[0].position
    assert np.linalg.norm(moved - truth_moved) < 0.03
    assert np.linalg.norm(moved - ref_moved) < 0.02
    assert tilt_error_deg(walk_head, end) < tilt_error_deg(walk_head, ref) + 0.3


@pytest.mark.parametrize('name', ['ins', 'dynamics'])
def test_divergence_and_recovery_are_those_of_the_reference_pipeline(name, walk_head, talos,
                                                                     talos_config):
    """The optimised Pipeline and HealthMonitor against their frozen straightforward copy."""
    t0 = walk_head.samples[0].t

    runs = []
    for cls in (None, pipeline_reference.Pipeline):
        r = Run(name, talos, talos_config)
        if cls is not None:
            r.pipe = cls(r.estimator, talos_config,
                         on_event=lambda level, msg, r=r: r.events.append((level, msg)))
        runs.append(feed_with_fault(r, walk_head.samples, t0 + 0.25, _nan_covariance))
    new, old = runs
    assert new.events == old.events and new.pipe.stats.as_dict() == old.pipe.stats.as_dict()
    assert new.pipe.stats.health.reinitialisations == 1
    assert len(new.states) == len(old.states)
    for a, b in zip(new.states, old.states, strict=True):
        assert a.t == b.t and a.contacts == b.contacts
        for x, y in ((a.position, b.position), (a.quaternion, b.quaternion),
                     (a.linear_velocity, b.linear_velocity), (a.pose_covariance,
                                                              b.pose_covariance),
                     (a.twist_covariance, b.twist_covariance)):
            assert np.array_equal(x, y)


def _first_divergence(run):
    health = run.pipe.stats.health
    assert health.divergences >= 1, run.events
    return health.events[0]


def test_dynamics_with_torque_noise_far_too_low_is_stopped_before_it_emits_garbage(
        walk_head, talos, talos_config):
    """A fifth of the simulated torque noise: joint states leave their encoders for good.

    The encoder groups fail their gate and are isolated channel by channel; the dropped
    channels (arms, grippers, head first, within 0.1 s; legs 1.5 s later) never pass their
    gate again, and without the isolated-channel criterion the base velocity went to metres
    per second ~1 s into the walk (the covariance blow-up fired only at 402 m/s RMSE on the
    whole bag). The divergence is reported during the initial rest, naming the likely cause,
    and every estimate emitted before it is as good as with the right noise.
    """
    t0 = walk_head.samples[0].t
    # Without the re-seeding of locked-out joints (_reseed_locked_out), which keeps this
    # filter walking with a third of its channels dropped: the criterion at 0.2.
    config = talos_config.replace(**{'joints.torque_noise': 0.1,
                                     'health.max_isolated_fraction': 0.2})
    r = Run('dynamics', talos, config)
    r.estimator._reseed_locked_out = lambda *args: None
    r.feed(walk_head.samples)
    t_div, why = _first_divergence(r)
    assert 'of the encoder channels' in why and 'joints.torque_noise' in why, why
    assert t_div < t0 + 1.0                          # at the first full window, still at rest
    assert any('filter diverged' in w and 'encoder channels' in w for w in r.warnings())
    assert r.pipe.stats.health.withheld > 1000       # walking from 1 s: no re-initialisation
    assert_finite(r.states)
    assert len(r.states) > 400 and all(s.t < t_div for s in r.states)
    assert max(float(np.linalg.norm(s.linear_velocity)) for s in r.states) < 0.02
    assert position_error(walk_head, r.states) < 1e-3
    assert max(tilt_error_deg(walk_head, s) for s in r.states) < 0.05


@pytest.mark.parametrize('torque_noise', [0.1, 0.05])
def test_locked_out_joints_are_reseeded_and_the_filter_walks_on(walk_head, talos, talos_config,
                                                               torque_noise):
    """A fifth and a tenth of the simulated torque noise: no divergence, no garbage.

    Joints whose encoder rows stay isolated for dynamics.encoder_gap are re-seeded from their
    encoders. On the whole walk at 0.1: ATE 0.067 mm, velocity 1.22 mm/s, pose NEES 6.89 in
    its band (32 % of the rows dropped); at 0.05: 0.125 mm, 2.0 mm/s, NEES 10.0 (45 %);
    without the re-seeding the base velocity reached metres per second ~1 s into the walk.
    """
    config = talos_config.replace(**{'joints.torque_noise': torque_noise})
    r = Run('dynamics', talos, config).feed(walk_head.samples)
    assert r.pipe.stats.health.divergences == 0, r.events
    assert r.estimator.reseeded > 0
    assert any('locked out of their encoders' in m for _, m in r.estimator.stats.events)
    assert_finite(r.states)
    assert len(r.states) > 2700
    assert position_error(walk_head, r.states) < 1e-3
    assert max(tilt_error_deg(walk_head, s) for s in r.states) < 0.05


@pytest.mark.parametrize('torque_noise', [0.5, 0.2])
def test_isolated_channels_criterion_leaves_a_healthy_walk_alone(walk_head, talos, talos_config,
                                                                 torque_noise):
    """The right torque noise, and 0.4 of it: the isolated-channel criterion stays quiet.

    No row is isolated with the right noise. At 0.4 of it, 5-7 % of the rows over the first
    3 s, 15 % at most over the whole walk, which is estimated as with the right noise
    (velocity RMSE 1.23 against 1.12 mm/s); the threshold is 20 %.
    """
    config = talos_config.replace(**{'joints.torque_noise': torque_noise})
    r = Run('dynamics', talos, config).feed(walk_head.samples)
    assert r.pipe.stats.health.divergences == 0, r.events
    assert len(r.states) > 2700            # 3 s at 1 kHz, less the initial averaging
    if torque_noise < 0.5:
        assert sum(r.estimator.stats.isolated.values()) > 0      # isolation at work


def test_isolated_window_judges_the_fraction_of_encoder_channels():
    from humanoid_estimator.core.estimator import EstimatorStats

    def feed(fraction_from_1s, seconds=2.0):
        mon = HealthMonitor(Config().replace(**{'health.max_isolated_fraction': 0.2}), 9.81)
        stats = EstimatorStats()
        out = []
        dropped = 0.0
        for k in range(1, int(seconds * 1000) + 1):
            t = k * 1e-3
            for g in ('joint_position', 'joint_velocity', 'gyro'):
                stats.accepted[g] += 1
                stats.last[g] = UpdateInfo(g, np.zeros(32 if g != 'gyro' else 3),
                                           np.eye(32 if g != 'gyro' else 3), 1.0, True)
            if t >= 1.0:
                dropped += 32 * fraction_from_1s
                stats.isolated['joint_position'] += int(dropped)
                dropped -= int(dropped)
            out.append(mon.check(_state(), stats, t))
        return out

    # The fraction is of the rows of the groups that isolated channels (joint_position).
    out = feed(0.25)
    first = next(k for k, why in enumerate(out) if why)
    assert '25 % of the encoder channels' in out[first] and 'joint_position' in out[first]
    # The window starts at the first isolation (1 s): judged once it is 0.5 s long.
    assert 1000 + 490 <= first < 1000 + 520
    assert not any(feed(0.15))          # below the threshold


def _state(P=None, T=None, v=(0.0, 0.0, 0.0)):
    z = np.zeros(3)
    return BaseState(0.0, z, np.array([0.0, 0.0, 0.0, 1.0]), np.array(v, float), z,
                     np.eye(6) * 1e-4 if P is None else P, np.eye(6) * 1e-4 if T is None else T)


@pytest.mark.parametrize('P,words', [
    (np.diag([1, 1, 1, 1, 1, -1.0]) * 1e-4, 'lost positive definiteness'),
    (np.eye(6) * 1e-4 + np.triu(np.ones((6, 6)), 1) * 1e-3, 'not symmetric'),
    (np.diag([1e6, 1, 1, 1e-4, 1e-4, 1e-4]), 'position covariance blow-up'),
    (np.diag([1e-4, 1e-4, 1e-4, 4.0, 1e-4, 1e-4]), 'tilt covariance blow-up'),
])
def test_covariance_checks_name_the_problem(P, words):
    mon = HealthMonitor(Config(), 9.81)
    reasons = [mon.check(_state(P), None, 0.001 * k) for k in range(10)]
    assert reasons[:-1] == [None] * 9 and words in reasons[-1]
    assert covariance_problem('pose', np.eye(6)) is None


def test_nis_window_judges_the_gated_fraction():
    from humanoid_estimator.core.estimator import EstimatorStats

    mon = HealthMonitor(Config(), 9.81)
    stats = EstimatorStats()
    out = []
    for k in range(1, 2001):
        t = k * 1e-3
        if t < 1.0:
            stats.accepted['kinematics'] += 1       # healthy
        else:
            stats.rejected['kinematics'] += 1       # every update gated from 1 s on
        stats.rejected['joints_input'] += 1         # input rejections do not count
        out.append(mon.check(_state(), stats, t))
    first = next(k for k, why in enumerate(out) if why)
    assert 'NIS above its gate' in out[first]
    # ~0.45 s of gated updates in the 0.5 s window reach the 0.9 fraction.
    assert 1000 + 400 < first < 1000 + 500


def test_rest_detector_needs_low_passed_rest_held():
    det = RestDetector(Config(), 9.81)
    rng = np.random.default_rng(3)
    at_rest = []
    for k in range(900):
        t = k * 1e-3
        moving = k < 200
        gyro = rng.normal(0.0, 0.06, 3) + (0.5 if moving else 0.0)
        det.see(ImuSample(t, gyro, np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.6, 3)))
        at_rest.append(det.see(JointSample(t, np.zeros(4), rng.normal(0.0, 5e-3, 4), None)))
    first = at_rest.index(True)
    # The gyro mean decays below 0.05 rad/s ~0.12 s after the motion, then 0.3 s held.
    assert 200 + 380 <= first < 200 + 460 and all(at_rest[first:])
