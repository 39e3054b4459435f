"""Fixtures of the robustness tests: converted sample streams, estimators fed through a Pipeline.

The samples come from fixture bags converted with the core's own converters
(``humanoid_estimator.soak.load_samples``): Talos standing still (test/replay/synth.py, 1 kHz,
seeded noise) and the first seconds of the bundled walk (1 s at rest, then walking).
"""

from __future__ import annotations

import copy

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core.estimator import make_estimator
from humanoid_estimator.core.pipeline import Pipeline
from humanoid_estimator.soak import load_samples

from ..conftest import BAG_DIR, head_of_bag
from ..replay.synth import write_standing_bag
from ..ros.conftest import procs  # noqa: F401 (the node tests' fixture: children stopped)

ESTIMATORS = ('ins', 'dynamics')


class Stream:
    """Samples in stamp order with the ground truth of their bag."""

    def __init__(self, bag, config, robot):
        self.samples, self.t_truth, self.truth, self.period = load_samples(bag, config, robot)

    def truth_at(self, t: float) -> pin.SE3:
        """Return the true base pose at stamp ``t`` (nearest sample)."""
        k = int(np.searchsorted(self.t_truth, t).clip(0, len(self.truth) - 1))
        return self.truth[k]


@pytest.fixture(scope='session')
def standing(tmp_path_factory, talos, talos_config):
    bag = write_standing_bag(tmp_path_factory.mktemp('rb') / 'stand', talos, duration=1.0,
                             rate=1000.0)
    return Stream(bag, talos_config, talos)


@pytest.fixture(scope='session')
def standing_long(tmp_path_factory, talos, talos_config):
    bag = write_standing_bag(tmp_path_factory.mktemp('rb') / 'stand3', talos, duration=3.0,
                             rate=1000.0, seed=11)
    return Stream(bag, talos_config, talos)


@pytest.fixture(scope='session')
def walk_head(tmp_path_factory, talos_config, talos):
    bag = tmp_path_factory.mktemp('rb') / 'walk_head'
    head_of_bag(BAG_DIR / 'walk', bag, 3.0)
    return Stream(bag, talos_config, talos)


@pytest.fixture(scope='session')
def clean_standing(standing, talos, talos_config):
    """Runs of each estimator on the clean standing stream (the reference of the fault runs)."""
    return {name: run(name, talos, talos_config, standing.samples) for name in ESTIMATORS}


class Run:
    """An estimator behind a Pipeline, with the estimates and events of one feeding."""

    def __init__(self, name, robot, config, estimator=None):
        self.estimator = estimator or make_estimator(name, robot, config)
        self.events = []
        self.pipe = Pipeline(self.estimator, config,
                             on_event=lambda level, msg: self.events.append((level, msg)))
        self.states = []

    def feed(self, samples):
        """Push every sample, flush; return self."""
        for s in samples:
            self.states += self.pipe.push(s)
        self.states += self.pipe.flush()
        return self

    def warnings(self):
        return [msg for level, msg in self.events if level == 'warn']


def run(name, robot, config, samples):
    """Return a Run of estimator ``name`` fed with ``samples``."""
    return Run(name, robot, config).feed(samples)


def assert_finite(states):
    """Every estimate is finite (state and covariances)."""
    assert states, 'no estimate at all'
    for s in states:
        for arr in (s.position, s.quaternion, s.linear_velocity, s.angular_velocity,
                    s.pose_covariance, s.twist_covariance):
            assert np.isfinite(arr).all(), s


def position_error(stream, states):
    """Return the largest error of the positions against the truth [m], start aligned."""
    offset = states[0].position - stream.truth_at(states[0].t).translation
    return max(float(np.linalg.norm(s.position - offset - stream.truth_at(s.t).translation))
               for s in states)


def tilt_error_deg(stream, state):
    """Return the roll/pitch error of one estimate [deg]."""
    q = state.quaternion
    R = pin.Quaternion(q[3], q[0], q[1], q[2]).matrix()
    rpy = pin.rpy.matrixToRpy(stream.truth_at(state.t).rotation.T @ R)
    return float(np.degrees(np.hypot(rpy[0], rpy[1])))


def clone(estimator, robot):
    """Return a deep copy of an estimator sharing the robot model."""
    return copy.deepcopy(estimator, {id(robot): robot, id(robot.model): robot.model})
