import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core.contact import (
    ContactDetector,
    kinematics_noise_block,
    kinematics_sd,
)
from humanoid_estimator.core.measurements import WrenchSample


def wrench(t, fz, foot='left'):
    return WrenchSample(t, foot, np.array([0.0, 0.0, fz]), np.zeros(3))


@pytest.fixture
def detector(talos, talos_config):
    cfg = talos_config.replace(**{'contact.on_threshold': 0.3, 'contact.off_threshold': 0.1,
                                  'contact.min_dwell': 0.01})
    return ContactDetector(talos, cfg)


def test_thresholds_are_fractions_of_the_weight(detector, talos):
    weight = talos.mass * talos.gravity
    assert detector.on_force == pytest.approx(0.3 * weight)
    assert detector.off_force == pytest.approx(0.1 * weight)
    assert detector.state == {'left': False, 'right': False}


def feed(det, times, forces, foot='left'):
    """Feed a force profile; return the contact state after each sample."""
    out = []
    for t, f in zip(times, forces, strict=True):
        det.update(wrench(t, f, foot))
        out.append(det.in_contact(foot))
    return np.array(out)


def test_hysteresis_holds_between_thresholds(detector):
    on, off = detector.on_force, detector.off_force
    mid = 0.5 * (on + off)
    t = np.arange(0.0, 0.2, 0.001)
    # Rise to mid (below on): stays off; above on: on after the dwell; back to mid: stays on.
    forces = np.where(t < 0.05, mid, np.where(t < 0.1, on + 1.0, mid))
    state = feed(detector, t, forces)
    assert not state[t < 0.05].any()
    assert state[(t >= 0.061) & (t < 0.1)].all()
    assert state[t >= 0.1].all()
    # Below off for longer than the dwell: off.
    state = feed(detector, 0.2 + t, np.full(t.size, off - 1.0))
    assert not state[t >= 0.011].any()


def test_min_dwell_filters_short_crossings(detector):
    on = detector.on_force
    t = np.arange(0.0, 0.1, 0.001)
    # A 5 ms spike above the on threshold (shorter than the 10 ms dwell) changes nothing.
    spike = np.where((t >= 0.02) & (t < 0.025), on + 100.0, 0.0)
    assert not feed(detector, t, spike).any()
    # A crossing lasting the dwell switches exactly once, at the dwell.
    det = detector
    det.reset()
    changes = [det.update(wrench(ti, on + 100.0)) for ti in t]
    assert sum(changes) == 1
    assert t[changes.index(True)] == pytest.approx(0.01)


def test_feet_are_independent(detector):
    on = detector.on_force
    for k in range(20):
        detector.update(wrench(k * 0.001, on + 10.0, 'left'))
        detector.update(wrench(k * 0.001, 0.0, 'right'))
    assert detector.state == {'left': True, 'right': False}


def test_zero_dwell_switches_at_once(talos, talos_config):
    det = ContactDetector(talos, talos_config.replace(**{'contact.min_dwell': 0.0}))
    assert det.update(wrench(0.0, det.on_force + 1.0))
    assert det.in_contact('left')
    assert det.update(wrench(0.001, det.off_force - 1.0))
    assert not det.in_contact('left')


def test_bad_samples_are_rejected_and_counted(detector):
    on = detector.on_force
    for k in range(20):
        detector.update(wrench(k * 0.001, on + 10.0))
    assert detector.in_contact('left')
    assert not detector.update(wrench(0.03, float('nan')))
    assert not detector.update(wrench(float('inf'), 0.0))
    assert not detector.update(wrench(0.001, 0.0))   # older than the last stamp
    assert detector.rejected == 3
    assert detector.in_contact('left') and detector.normal_force('left') == on + 10.0


def test_reset_and_set_state(detector):
    detector.set_state('right', True)
    assert detector.state == {'left': False, 'right': True}
    detector.reset()
    assert detector.state == {'left': False, 'right': False}


def test_a_foot_is_loaded_from_the_anchor_threshold_until_the_contact_ends(talos, talos_config):
    det = ContactDetector(talos, talos_config.replace(**{
        'contact.on_threshold': 0.02, 'contact.off_threshold': 0.01,
        'contact.anchor_threshold': 0.1, 'contact.min_dwell': 0.0}))
    weight = talos.mass * talos.gravity
    assert det.anchor_force == pytest.approx(0.1 * weight)
    det.update(wrench(0.0, 0.05 * weight))          # touching, not loaded yet
    assert det.in_contact('left') and not det.loaded('left')
    det.update(wrench(0.001, 0.5 * weight))
    assert det.loaded('left')
    det.update(wrench(0.002, 0.05 * weight))        # unloading: still in contact
    assert det.in_contact('left') and not det.loaded('left')
    det.update(wrench(0.003, 0.5 * weight))
    det.update(wrench(0.004, 0.0))                  # lift-off
    assert not det.in_contact('left') and not det.loaded('left')
    assert not det.loaded('right')


def test_kinematic_model_noise_is_given_in_the_sole_frame(talos_config):
    """In the sole plane, along its normal, then rotation; the position block turned by R."""
    config = talos_config.replace(**{'contact.kinematics_noise': 5e-5,
                                     'contact.kinematics_vertical_noise': 2e-5,
                                     'contact.kinematics_rotation_noise': 3e-5})
    var = kinematics_sd(config) ** 2
    np.testing.assert_allclose(var, np.array([5e-5, 5e-5, 2e-5, 3e-5, 3e-5, 3e-5]) ** 2)
    R = pin.rpy.rpyToMatrix(0.3, -1.2, 2.0)
    block = kinematics_noise_block(R, var)
    # Along the sole normal (R's third column, in the rows' frame) the variance is the
    # vertical one, in the sole plane the horizontal one; no cross terms with the rotation.
    n, x = R[:, 2], R[:, 0]
    assert n @ block[:3, :3] @ n == pytest.approx(4e-10, rel=1e-12)
    assert x @ block[:3, :3] @ x == pytest.approx(2.5e-9, rel=1e-12)
    np.testing.assert_array_equal(block[:3, 3:], 0.0)
    np.testing.assert_allclose(block[3:, 3:], np.diag(var[3:]), rtol=0, atol=0)
    np.testing.assert_allclose(block, block.T, rtol=0, atol=1e-24)
