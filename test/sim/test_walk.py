"""Closed-loop walking in MuJoCo: distance, no fall, stance-foot slip, tracking, contacts."""

import numpy as np
import pytest

from humanoid_estimator.core.robot import FEET
from humanoid_estimator.sim.metrics import evaluate
from humanoid_estimator.sim.run import run_scenario
from humanoid_estimator.sim.scenarios import ScenarioOptions
from humanoid_estimator.sim.sensors import SensorNoise


@pytest.fixture(scope='module')
def walk(talos):
    return run_scenario(talos, 'walk', ScenarioOptions(steps=8, step_length=0.15),
                        noise=SensorNoise.off())


def test_walk_advances_without_falling_or_slipping(talos, walk):
    m = evaluate(talos, walk.plan, walk.log)
    assert not m.fell
    assert m.distance >= 1.0
    assert m.slip <= 2.0e-3
    assert m.base_error <= 6.0e-3
    assert abs(m.yaw) < 0.01
    assert m.effort_ratio < 1.0           # within Talos' actuator limits
    assert m.position_excess < 1e-3       # within the joint limits (up to tracking error)


def test_sway_stays_in_place(talos, sway_run):
    m = evaluate(talos, sway_run.plan, sway_run.log)
    assert not m.fell
    assert m.base_error < 2e-3 and m.slip < 1e-3 and m.distance < 2e-3
    assert m.effort_ratio < 1.0 and m.position_excess < 1e-3
    # It moves: the CoM sways and squats.
    assert np.ptp(sway_run.log.q[:, 2]) > 0.01


def test_walk_starts_at_rest(talos, walk):
    log = walk.log
    rest = slice(100, int(1.0 / log.dt))   # the first second, after the contacts settle
    assert np.max(np.abs(log.v[rest])) < 5e-3
    np.testing.assert_allclose(walk.plan.q[rest] - walk.plan.q[0], 0.0, atol=1e-12)


def test_true_contacts_follow_the_gait(walk):
    ref, log = walk.plan.reference, walk.log
    for foot in FEET:
        swing = ref.swing[foot]
        # A planned swing foot is in the air except near lift-off and touchdown (the swing
        # height rises as s^3), and always in the middle half of the swing.
        assert np.mean(log.contact[foot][swing]) < 0.15
        edges = np.flatnonzero(np.diff(np.concatenate([[0], swing.astype(int), [0]])))
        assert len(edges) // 2 >= 4
        for start, end in zip(edges[::2], edges[1::2], strict=True):
            quarter = (end - start) // 4
            assert not np.any(log.contact[foot][start + quarter:end - quarter])
        loaded = ref.support[foot] > 0.2
        loaded[:100] = False   # the first ticks: the soles touch the floor without load yet
        assert np.all(log.contact[foot][loaded])
    assert np.all((log.contact['left'] | log.contact['right'])[100:])


def test_turn_reaches_its_heading(talos):
    run = run_scenario(talos, 'turn', ScenarioOptions(steps=6, turn_angle=np.radians(36.0)),
                       noise=SensorNoise.off())
    m = evaluate(talos, run.plan, run.log)
    assert not m.fell
    assert m.yaw == pytest.approx(np.radians(36.0), abs=np.radians(1.0))
    assert m.slip <= 2.0e-3


def test_foot_wrenches_are_ground_on_foot_in_the_sole_frame(walk):
    """MuJoCo's F/T readings (negated leg-on-sole) match the planned Pinocchio contact wrenches.

    The plan's wrenches solve M a + h = S' tau + sum J_sole' w with LOCAL sole Jacobians: they
    are the ground-on-foot wrenches in the sole frames, so every component must agree.
    """
    for foot in FEET:
        measured = walk.log.wrench[foot][200:]
        planned = walk.plan.wrench[foot][200:]
        for axis in range(6):
            corr = np.corrcoef(measured[:, axis], planned[:, axis])[0, 1]
            assert corr > 0.85, (foot, axis, corr)
        assert np.std(measured[:, 2] - planned[:, 2]) < 0.05 * np.std(planned[:, 2])
