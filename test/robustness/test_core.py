"""Bad-input catalogue, core rows: the Pipeline and both estimators on corrupted sample streams.

Each test feeds a clean stream (Talos standing, 1 kHz) with one kind of fault injected and
checks the documented behaviour (doc/robustness.md): the counter that records it, that the
estimates stay finite, and that they stay close to the ground truth.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import yaml

from humanoid_estimator.core.config import Config, load_config
from humanoid_estimator.core.errors import ConfigError
from humanoid_estimator.core.measurements import ImuSample, JointSample, WrenchSample

from ..conftest import CONFIG_DIR
from ..replay.synth import write_standing_bag
from .conftest import (
    ESTIMATORS,
    Stream,
    assert_finite,
    position_error,
    run,
    tilt_error_deg,
)

# (stream, field) -> the estimator counter that a non-finite value in it increments
FIELDS = {('imu', 'gyro'): 'imu_input', ('imu', 'accel'): 'imu_input',
          ('joints', 'q'): 'joints_input', ('joints', 'v'): 'joints_input',
          ('left', 'force'): 'wrench_input', ('right', 'force'): 'wrench_input'}
# Tilt error bounds at rest [deg] (the dynamics EKF has no accelerometer bias state: the
# fixture's bias tilts it by ~0.7 deg).
TILT = {'ins': 0.3, 'dynamics': 1.0}
# Fields an estimator may ignore: they must not leak into the state either.
UNUSED = {('joints', 'tau'), ('left', 'torque')}


def stream(sample):
    kind = type(sample)
    return 'imu' if kind is ImuSample else 'joints' if kind is JointSample else sample.foot


def spoil(sample, field, value, index=0):
    arr = np.array(getattr(sample, field), dtype=float)
    arr[index % arr.size] = value
    return sample._replace(**{field: arr})


@pytest.mark.parametrize('name', ESTIMATORS)
@pytest.mark.parametrize('where', [*FIELDS, *sorted(UNUSED)])
def test_non_finite_sample_is_rejected_and_counted(name, where, standing, clean_standing, talos,
                                                   talos_config):
    target, field = where
    clean = clean_standing[name]
    samples, spoiled, k = [], 0, 0
    for s in standing.samples:
        if stream(s) == target:
            k += 1
            if k % 97 == 50 and (field != 'tau' or s.tau is not None):
                s = spoil(s, field, math.nan if spoiled % 2 else math.inf, k)
                spoiled += 1
        samples.append(s)
    assert spoiled >= 8
    r = run(name, talos, talos_config, samples)
    assert_finite(r.states)
    if where in FIELDS:
        assert r.estimator.stats.rejected[FIELDS[where]] == spoiled
    assert r.pipe.stats.health.divergences == 0
    assert len(r.states) >= len(clean.states) - (spoiled if target == 'imu' else 0) - 1
    end = clean.states[-1].position - r.states[-1].position
    assert np.linalg.norm(end) < 2e-3
    assert position_error(standing, r.states) < 5e-3


@pytest.mark.parametrize('name', ESTIMATORS)
def test_duplicated_and_out_of_order_stamps_are_dropped_and_counted(name, standing, talos,
                                                                    talos_config):
    samples, dup, late, k = [], 0, 0, 0
    held = None
    for s in standing.samples:
        samples.append(s)
        if type(s) is JointSample:
            k += 1
            if k % 50 == 10:           # sent twice
                samples.append(s)
                dup += 1
            if k % 100 == 30:          # delivered 20 ms late, behind the release point
                held = samples.pop()
            elif held is not None and s.t - held.t > 0.02:
                samples.append(held)
                held = None
                late += 1
    r = run(name, talos, talos_config, samples)
    assert r.pipe.stats.duplicate['joints'] == dup and r.pipe.stats.late['joints'] == late
    assert dup >= 10 and late >= 5
    assert_finite(r.states)
    stamps = [s.t for s in r.states]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert position_error(standing, r.states) < 5e-3


@pytest.mark.parametrize('name', ESTIMATORS)
@pytest.mark.parametrize('target', ['imu', 'joints', 'left'])
def test_far_future_stamp_is_rejected_and_does_not_freeze_the_filter(name, target, standing,
                                                                     clean_standing, talos,
                                                                     talos_config):
    clean = clean_standing[name]
    samples = list(standing.samples)
    mid = len(samples) // 2
    bad = next(s for s in samples[mid:] if stream(s) == target)
    samples.insert(mid, bad._replace(t=bad.t + 3600.0))      # one stamp an hour ahead
    r = run(name, talos, talos_config, samples)
    assert r.pipe.stats.future[target] == 1 and r.pipe.stats.resets == 0
    assert len(r.states) == len(clean.states)          # nothing held back, no tick lost
    assert r.states[-1].t == clean.states[-1].t
    assert_finite(r.states)
    assert position_error(standing, r.states) < 5e-3


@pytest.mark.parametrize('name', ESTIMATORS)
def test_clock_jump_forward_resets_with_a_warning(name, standing_long, talos, talos_config):
    samples = [s if s.t < standing_long.samples[0].t + 1.0 else s._replace(t=s.t + 100.0)
               for s in standing_long.samples]
    r = run(name, talos, talos_config, samples)
    assert r.pipe.stats.resets == 1
    assert any('clock jumped forward by 100.0' in w for w in r.warnings())
    assert sum(r.pipe.stats.future.values()) >= 2     # the first stamps of the jump wait
    after = [s for s in r.states if s.t > samples[0].t + 100.0]
    assert len(after) > 1000                           # re-initialised at rest, running again
    assert_finite(r.states)
    final = dataclasses.replace(after[-1], t=after[-1].t - 100.0)
    assert tilt_error_deg(standing_long, final) < TILT[name]


@pytest.mark.parametrize('name', ESTIMATORS)
def test_clock_jump_back_resets_and_reinitialises(name, standing_long, talos, talos_config):
    t0 = standing_long.samples[0].t
    samples = [s if s.t < t0 + 1.0 else s._replace(t=s.t - 10.0)
               for s in standing_long.samples]
    r = run(name, talos, talos_config, samples)
    assert r.pipe.stats.resets == 1 and any('clock jumped back' in w for w in r.warnings())
    after = [s for s in r.states if s.t < t0]
    assert len(after) > 1000
    assert_finite(r.states)
    assert abs(after[-1].position[2] - r.states[0].position[2]) < 5e-3


@pytest.mark.parametrize('name', ESTIMATORS)
def test_zero_and_negative_dt_leave_the_state_finite(name, standing, talos, talos_config):
    """The Pipeline never hands them over; an estimator called directly must cope too."""
    r = run(name, talos, talos_config, standing.samples)
    est = r.estimator
    before = est.estimate().position.copy()
    last = next(s for s in reversed(standing.samples) if type(s) is ImuSample)
    est.process_imu(last)                               # dt = 0
    est.process_imu(last._replace(t=last.t - 0.01))     # dt < 0
    state = est.estimate()
    assert_finite([state])
    assert state.t == last.t
    assert np.linalg.norm(state.position - before) < 1e-4
    if name == 'ins':
        assert est.stats.rejected['imu_input'] == 2
    # Through the Pipeline they are a duplicate and a late sample.
    r.pipe.push(last)
    r.pipe.push(last._replace(t=last.t - 0.01))
    assert r.pipe.stats.duplicate['imu'] == 1 and r.pipe.stats.late['imu'] == 1


@pytest.mark.parametrize('name,target', [('ins', 'imu'), ('ins', 'joints'), ('ins', 'left'),
                                         ('dynamics', 'imu'), ('dynamics', 'joints')])
def test_gap_of_seconds_in_one_stream(name, target, standing_long, talos, talos_config):
    t0 = standing_long.samples[0].t
    gap = (t0 + 0.8, t0 + 2.3)
    samples = [s for s in standing_long.samples
               if not (stream(s) == target and gap[0] < s.t < gap[1])]
    r = run(name, talos, talos_config, samples)
    assert_finite(r.states)
    during = [s for s in r.states if gap[0] < s.t < gap[1]]
    after = [s for s in r.states if s.t > gap[1] + 0.1]
    if target == 'imu':
        assert not during        # no IMU, no tick: the output pauses ...
    else:                         # ... any other stream may stop: ticks go on without it
        assert len(during) >= 0.99 * 1500
    assert len(after) >= 500     # and the filter runs on once it is back
    assert r.pipe.stats.health.divergences == 0
    # Measured: 0.1-7 mm but for dynamics without encoders (a 1.5 s JointState outage, the
    # legs bridged at constant velocity): 42 mm, 123 mm before the base wrench and
    # accelerometer biases (and 18 mm on the bag's earlier zero joint efforts, which the
    # dynamics model had to take for noise).
    bound = 0.06 if (name, target) == ('dynamics', 'joints') else 0.02
    assert position_error(standing_long, r.states) < bound
    assert tilt_error_deg(standing_long, after[-1]) < TILT[name]
    if (name, target) == ('dynamics', 'joints'):   # the joints drift without encoders
        assert [m for _, m in r.estimator.stats.events if 'joint encoders back after' in m]
        # Bridged meanwhile, and the position covariance says so.
        assert [m for _, m in r.estimator.stats.events if 'bridged at constant velocity until'
                in m]
        before = [s for s in r.states if s.t < gap[0]][-1]
        assert during[-1].pose_covariance[0, 0] > 100 * before.pose_covariance[0, 0]
    if (name, target) == ('ins', 'joints'):   # no kinematics: the position covariance grows
        before = [s for s in r.states if s.t < gap[0]][-1]
        late_gap = during[-1]
        assert late_gap.pose_covariance[2, 2] > 2 * before.pose_covariance[2, 2]


@pytest.fixture(scope='module')
def standing_5s(tmp_path_factory, talos, talos_config):
    bag = write_standing_bag(tmp_path_factory.mktemp('rb') / 'stand5', talos, duration=5.0,
                             rate=1000.0, seed=11)
    return Stream(bag, talos_config, talos)


def test_dynamics_rides_out_a_long_joint_encoder_outage(standing_5s, talos, talos_config):
    # Without JointState the dynamics filter has neither joint states nor torques: it bridges
    # at constant velocity (its forward dynamics with held torques diverged within ~2 s).
    t0 = standing_5s.samples[0].t
    gap = (t0 + 0.8, t0 + 3.6)
    samples = [s for s in standing_5s.samples
               if not (stream(s) == 'joints' and gap[0] < s.t < gap[1])]
    r = run('dynamics', talos, talos_config, samples)
    assert_finite(r.states)
    assert r.pipe.stats.health.divergences == 0
    assert not [m for _, m in r.estimator.stats.events if 'reset' in m]
    # Measured 53 mm (124 mm before the base wrench and accelerometer biases; 29 mm on the
    # bag's earlier zero joint efforts): the legs drift while bridged, and the covariance
    # covers it (below).
    assert position_error(standing_5s, r.states) < 0.08
    assert tilt_error_deg(standing_5s, r.states[-1]) < TILT['dynamics']
    # The covariance covers the error during the outage (no silent over-confidence).
    offset = r.states[0].position - standing_5s.truth_at(r.states[0].t).translation
    for s in r.states:
        if gap[0] + 0.1 < s.t < gap[1]:
            e = s.position - offset - standing_5s.truth_at(s.t).translation
            assert np.all(np.abs(e) < 3.0 * np.sqrt(np.diag(s.pose_covariance)[:3])), s.t


@pytest.mark.parametrize('name', ESTIMATORS)
def test_stuck_wrench_is_reported_rejected_and_accepted_again(name, standing_long, talos,
                                                              talos_config):
    t0 = standing_long.samples[0].t
    stuck = next(s for s in standing_long.samples if type(s) is WrenchSample
                 and s.foot == 'right' and s.t > t0 + 0.5)
    samples = [s._replace(force=stuck.force, torque=stuck.torque)
               if type(s) is WrenchSample and s.foot == 'right' and t0 + 0.5 <= s.t < t0 + 2.0
               else s for s in standing_long.samples]
    r = run(name, talos, talos_config, samples)
    timeout = talos_config['time.stuck_timeout']
    n = r.pipe.stats.rejected[('right', 'stuck constant')]
    assert n == pytest.approx((1.5 - timeout) * 1000, abs=3)
    assert [w for w in r.warnings() if 'right foot wrench stuck' in w] and len(r.warnings()) == 1
    assert any('right foot wrench changes again' in m for _, m in r.events)
    assert r.states[-1].contacts['right']      # the contact held meanwhile
    assert len(r.states) >= 2790               # the ticks went on without the right foot
    assert_finite(r.states)
    assert position_error(standing_long, r.states) < 5e-3


@pytest.mark.parametrize('name', ESTIMATORS)
def test_absurd_wrench_sample_does_not_leak_into_the_state(name, standing, talos,
                                                           talos_config):
    """1e6 N: the converter rejects it (feet.max_force); an estimator fed it directly copes."""
    samples, k = [], 0
    for s in standing.samples:
        if type(s) is WrenchSample and s.foot == 'left':
            k += 1
            if k % 100 == 60:
                s = s._replace(force=np.array([0.0, 0.0, 1e6]))
        samples.append(s)
    r = run(name, talos, talos_config, samples)
    assert_finite(r.states)
    assert position_error(standing, r.states) < 5e-3
    if name == 'dynamics':
        assert r.estimator.stats.rejected['wrench_input'] == 10


@pytest.mark.parametrize('key,value,words', [
    ('time.max_future', -1.0, 'time.max_future'), ('time.max_future', 'soon', 'time.max_future'),
    ('time.stuck_timeout', 100.0, 'time.stuck_timeout'),
    ('health.max_gated_fraction', 2.0, 'health.max_gated_fraction'),
    ('health.nis_window', [1.0], 'health.nis_window')])
def test_robustness_keys_of_wrong_type_or_range_name_the_key(tmp_path, key, value, words):
    with pytest.raises(ConfigError, match=words.replace('.', r'\.')):
        Config({key: value})
    section, leaf = key.split('.')
    doc = yaml.safe_load((CONFIG_DIR / 'talos.yaml').read_text())
    doc['humanoid_estimator']['ros__parameters'][section][leaf] = value
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert key in str(err.value) and '\n' not in str(err.value)
