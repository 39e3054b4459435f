"""DeferredStats: ``last`` built on read holds what writing each update at once would hold."""

import dataclasses

import numpy as np

from humanoid_estimator.core.estimator import DeferredStats, EstimatorStats
from humanoid_estimator.core.measurements import UpdateInfo


def _infos(groups, value):
    return [UpdateInfo(g, np.full(2, value), np.eye(2) * value, value, value > 0) for g in groups]


def _eager_and_deferred(batches):
    """Write the batches into an EstimatorStats at once and into a DeferredStats lazily."""
    eager, lazy = EstimatorStats(), DeferredStats()
    for batch in batches:
        if isinstance(batch, UpdateInfo):
            eager.record(batch)
            lazy.record(batch)
            continue
        groups, value = batch
        for info in _infos(groups, value):
            eager.last[info.group] = info
        lazy.defer_last(tuple(groups), _infos, (groups, value))
    return eager, lazy


def _same(a, b):
    assert list(a.last) == list(b.last)       # same groups in the same order
    for g, info in a.last.items():
        other = b.last[g]
        assert (info.group, info.nis, info.accepted) == (other.group, other.nis, other.accepted)
        np.testing.assert_array_equal(info.innovation, other.innovation)
        np.testing.assert_array_equal(info.covariance, other.covariance)


def test_replaced_batches_keep_values_and_order():
    batches = [(['gyro', 'accel'], 1.0), (['gyro', 'accel'], 2.0),
               (['joint', 'gyro', 'accel'], 3.0),      # a new group after the first ones
               (['joint', 'gyro'], -4.0),              # accel keeps the older entry
               UpdateInfo('ground', np.zeros(2), np.eye(2), 0.5, True),
               (['gyro', 'accel'], 5.0)]
    for k in range(1, len(batches) + 1):
        eager, lazy = _eager_and_deferred(batches[:k])
        _same(eager, lazy)
    eager, lazy = _eager_and_deferred(batches)
    assert lazy.last['accel'].nis == 5.0 and lazy.last['joint'].nis == -4.0
    assert list(lazy.last) == ['gyro', 'accel', 'joint', 'ground']
    assert lazy.accepted == eager.accepted == {'ground': 1}


def test_set_last_drops_pending_and_reads_build_it():
    lazy = DeferredStats()
    lazy.defer_last(('gyro',), _infos, (['gyro'], 1.0))
    lazy.last = {}
    assert lazy.last == {}
    lazy.defer_last(('gyro',), _infos, (['gyro'], 2.0))
    assert 'nis=2.0' in repr(lazy)                         # the dataclass repr reads last
    assert dataclasses.asdict(lazy)['last']['gyro']['nis'] == 2.0
