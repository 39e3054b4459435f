"""The estimate log copies a batch of estimates as copying them one by one would."""

from __future__ import annotations

import math

import numpy as np
import pytest

from humanoid_estimator.core.measurements import BaseState
from humanoid_estimator.replay import run

# Row sums of huge estimates overflow (on purpose: such rows are dropped).
pytestmark = [pytest.mark.filterwarnings('ignore:overflow encountered'),
              pytest.mark.filterwarnings('ignore:invalid value encountered')]


def _one_by_one(states, feet):
    """Return (rows, contacts, has_bias, contact_keys, dropped) of row-by-row copying."""
    rows, contacts, has_bias, keys_log, dropped = [], [], [], [], 0
    last = None
    for s in states:
        row = np.full(run._NCOLS, np.nan)
        row[0] = s.t
        row[1:4], row[4:8] = s.position, s.quaternion
        row[8:11], row[11:14] = s.linear_velocity, s.angular_velocity
        row[14:50] = s.pose_covariance.reshape(36)
        row[50:86] = s.twist_covariance.reshape(36)
        if not math.isfinite(row[:run._NCHECK].sum()):
            dropped += 1
            continue
        if s.gyro_bias is not None:
            row[86:89] = s.gyro_bias
        if s.accel_bias is not None:
            row[89:92] = s.accel_bias
        keys = tuple(s.contacts)
        if keys != last:
            last = keys
            keys_log.append((len(rows), keys))
        rows.append(row)
        has_bias.append(s.gyro_bias is not None and s.accel_bias is not None)
        contacts.append([bool(s.contacts.get(f, False)) for f in feet])
    return (np.array(rows).reshape(-1, run._NCOLS), np.array(contacts, bool).reshape(-1, 2),
            np.array(has_bias, bool), keys_log, dropped)


def _states(rng, n):
    huge = [1e150, 1e300, 1.7e308, np.inf, -np.inf, np.nan]
    out = []
    for k in range(n):
        f = [rng.normal(size=3), rng.normal(size=4), rng.normal(size=3), rng.normal(size=3),
             rng.normal(size=(6, 6)), rng.normal(size=(6, 6))]
        if rng.random() < 0.15:
            a = f[int(rng.integers(6))]
            a.flat[int(rng.integers(a.size))] = huge[int(rng.integers(len(huge)))]
        if rng.random() < 0.05:      # each finite, the sum not: dropped too
            f[4][:] = 1.7e308
        if rng.random() < 0.1:
            f[5] = np.asfortranarray(f[5])
        contacts = [{'left': True, 'right': False}, {'right': np.bool_(True), 'left': False},
                    {'left': True}, {}][int(rng.integers(4)) if rng.random() < 0.2 else 0]
        gyro = None if rng.random() < 0.1 else rng.normal(size=3)
        accel = None if rng.random() < 0.1 else rng.normal(size=3)
        out.append(BaseState(float(k) * 1e-3, *f, dict(contacts), gyro, accel))
    return out


@pytest.mark.parametrize('seed', range(4))
def test_batches_of_estimates_are_logged_as_one_by_one(seed):
    rng = np.random.default_rng(seed)
    states = _states(rng, 700)
    log = run._EstimateLog(16, ('left', 'right'))      # grows several times
    dropped, at = 0, 0
    while at < len(states):
        size = int(rng.choice([0, 1, 2, 5, 60, 300]))
        dropped += log.extend(states[at:at + size])
        at += size
    rows, contacts, has_bias, keys, expected_dropped = _one_by_one(states, ('left', 'right'))
    assert dropped == expected_dropped > 0
    assert log.n == len(rows)
    np.testing.assert_array_equal(log.rows[:log.n], rows)
    np.testing.assert_array_equal(log.contacts[:log.n], contacts)
    np.testing.assert_array_equal(log.has_bias[:log.n], has_bias)
    assert log.contact_keys == keys and len(keys) > 3
    assert np.isnan(log.rows[log.n:]).all()
