"""Fixtures of the simulator tests: short noise-free runs shared per session."""

import pytest

from humanoid_estimator.sim.run import run_scenario
from humanoid_estimator.sim.scenarios import ScenarioOptions
from humanoid_estimator.sim.sensors import SensorNoise


@pytest.fixture(scope='session')
def stand_run(talos):
    """A 2 s stand without sensor noise."""
    return run_scenario(talos, 'stand', ScenarioOptions(duration=0.5, rest_end=0.5),
                        noise=SensorNoise.off())


@pytest.fixture(scope='session')
def sway_run(talos):
    """A 3.5 s sway (squat, CoM sway, arm waving) without sensor noise."""
    return run_scenario(talos, 'sway', ScenarioOptions(duration=2.0, rest_end=0.5),
                        noise=SensorNoise.off())


@pytest.fixture(scope='session')
def sway_bag(tmp_path_factory, talos, talos_config, sway_run):
    """The noise-free sway written to a bag with unrounded ground truth."""
    path = tmp_path_factory.mktemp('sway') / 'bag'
    from humanoid_estimator.sim.run import record
    record(sway_run, path, talos, talos_config, SensorNoise.off(), quantise_truth=False)
    return path
