"""Shared fixtures: paths of the repository's config and sample bags, the Talos model."""

from pathlib import Path

import pytest

from humanoid_estimator import bags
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


def head_of_bag(src, dst, seconds):
    """Copy the first ``seconds`` of a bag (all topics) into ``dst``."""
    topics = bags.bag_topics(src)
    with bags.BagWriter(dst) as out:
        start = None
        for topic, msgtype, log_time, data in bags.read_messages(src, raw=topics):
            start = log_time if start is None else start
            if log_time - start > seconds * 1e9:
                break
            out.write_cdr(topic, msgtype, bytes(data), log_time)
