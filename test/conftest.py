"""Shared fixtures: paths of the repository's config and sample bags, the Talos model."""

from pathlib import Path

import pytest

from humanoid_estimator.core.config import load_config
from humanoid_estimator.core.robot import RobotModel

ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = ROOT / 'config'
BAG_DIR = ROOT / 'bags'


@pytest.fixture(scope='session')
def talos_config():
    return load_config(CONFIG_DIR / 'talos.yaml')


@pytest.fixture(scope='session')
def talos(talos_config):
    return RobotModel(talos_config)
