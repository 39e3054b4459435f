"""``Pipeline.push_many`` gives what pushing each sample in turn gives.

The same seeded streams as ``test_pipeline_equivalence`` (reordered within and beyond the
tolerance, duplicated, far-future, clock jumps both ways, a stalled stream, stuck and NaN
wrenches, a scripted estimator that diverges) and clean ones are fed in batches of random sizes,
with and without the caller's arrays; the estimator calls, estimates, counters, events and the
state left for the next push must be those of ``push``.
"""

from __future__ import annotations

import numpy as np
import pytest

from humanoid_estimator.core import pipeline as pipeline_module
from humanoid_estimator.core.config import Config
from humanoid_estimator.core.measurements import ImuSample, JointSample, WrenchSample
from humanoid_estimator.core.pipeline import STREAMS, Pipeline

from .test_pipeline_equivalence import Scripted, _snapshot, _stream

pytestmark = pytest.mark.filterwarnings('ignore:overflow encountered')


def _state(pipe: Pipeline) -> dict:
    """Return what the next push depends on (the heap in its release order)."""
    return {'heap': [(t, prio, s.t, type(s).__name__) for t, prio, _, s in sorted(pipe._heap)],
            'released': pipe._released_t, 'last_imu': pipe._last_imu_t,
            'latest': pipe._latest, 'future': list(pipe._future),
            'stuck': {k: list(v) for k, v in pipe._stuck.items()},
            'newest_order': list(pipe.stats.newest), 'received_order': list(pipe.stats.received)}


def _arrays(samples):
    t = np.array([s.t for s in samples])
    stream = np.array([0 if type(s) is ImuSample else 1 if type(s) is JointSample
                       else STREAMS.index(s.foot) for s in samples])
    wrench = np.zeros((len(samples), 6))
    for i, s in enumerate(samples):
        if type(s) is WrenchSample:
            wrench[i] = np.concatenate((s.force, s.torque))
    return t, stream, wrench


def _feed(samples, seed, fault_rate, config, batch_rng=None, arrays=False,
          streams=STREAMS):
    est = Scripted(seed, fault_rate)
    events = []
    pipe = Pipeline(est, config, streams=streams,
                    on_event=lambda level, msg: events.append((level, msg)))
    states = []
    switch = {len(samples) // 2: streams[:2], 3 * len(samples) // 4: streams}
    at = 0
    while at < len(samples):
        if batch_rng is None:
            size = 1
        else:
            size = int(batch_rng.choice([1, 3, 17, 64, 500, 3000]))
        # Stream changes at the same places as the reference feeding does.
        cut = [k + 1 for k in switch if at <= k < at + size]
        size = min(size, cut[0] - at) if cut else size
        part = samples[at:at + size]
        if batch_rng is None:
            states += pipe.push(part[0])
        elif arrays:
            states += pipe.push_many(part, *_arrays(part))
        else:
            states += pipe.push_many(part)
        at += size
        if at - 1 in switch:
            pipe.set_streams(switch[at - 1])
    states += pipe.flush()
    return _snapshot(est, pipe, states, events), _state(pipe)


@pytest.fixture
def admitted(monkeypatch):
    """Count the samples the kernel admitted (so that the fast path was taken)."""
    count = [0]
    schedule = pipeline_module._k.schedule

    def counting(*args):
        k = schedule(*args)
        count[0] += k
        return k

    monkeypatch.setattr(pipeline_module._k, 'schedule', counting)
    return count


@pytest.mark.parametrize('seed', range(4))
@pytest.mark.parametrize('arrays', [False, True])
def test_push_many_is_push_one_by_one_on_faulty_streams(seed, arrays, admitted):
    samples = _stream(seed)
    config = Config({'time.tolerance': 0.005})
    fault_rate = 0.02 if seed % 2 else 0.0
    one = _feed(samples, seed, fault_rate, config)
    many = _feed(samples, seed, fault_rate, config, np.random.default_rng(seed), arrays)
    assert many == one
    stats = one[0]['stats']
    assert stats['late'] and stats['duplicate'] and stats['future'] and stats['resets'] >= 2
    assert any('stuck' in msg for _, msg in one[0]['events'])
    assert admitted[0] > len(samples) // 2          # most of them through the kernel


def test_push_many_is_push_one_by_one_on_clean_streams_and_fewer_streams(admitted):
    rng = np.random.default_rng(5)
    samples = []
    for k in range(1500):       # the four streams at 1 kHz, joints first as in the walk bag
        t = 100.0 + 1e-3 * k
        samples += [JointSample(t, rng.normal(size=4), rng.normal(size=4), None),
                    ImuSample(t, rng.normal(0.0, 0.01, 3), np.array([0.0, 0.0, 9.81])),
                    WrenchSample(t, 'left', rng.normal(size=3), rng.normal(size=3)),
                    WrenchSample(t, 'right', rng.normal(size=3), rng.normal(size=3))]
    config = Config({'time.tolerance': 0.002})
    for streams in (STREAMS, ('imu',), ('imu', 'joints'), ('imu', 'joints', 'left')):
        one = _feed(samples, 5, 0.01, config, streams=streams)
        for seed in range(2):
            many = _feed(samples, 5, 0.01, config, np.random.default_rng(seed), True,
                         streams=streams)
            assert many == one
    assert admitted[0] > 5 * len(samples)


def test_push_many_at_exact_release_boundaries(admitted):
    # Stamps on a binary grid, so that the release floor (newest - tolerance) is exactly the
    # stamp of a lagging stream's sample: the boundary cases of every comparison are reached.
    rng = np.random.default_rng(3)
    tick = 1.0 / 1024
    arrivals = []
    for k in range(3000):
        t = 100.0 + k * tick
        lag = int(rng.choice([0, 0, 3, 4, 4, 5], p=[0.3, 0.2, 0.1, 0.2, 0.19, 0.01]))
        arrivals += [(k, 0, ImuSample(t, rng.normal(0.0, 0.01, 3), np.array([0.0, 0.0, 9.81]))),
                     (k, 1, JointSample(t, rng.normal(size=4), rng.normal(size=4), None)),
                     (k, 2, WrenchSample(t, 'left', rng.normal(size=3), rng.normal(size=3))),
                     (k + lag, 3, WrenchSample(t, 'right', rng.normal(size=3),
                                               rng.normal(size=3)))]
    samples = [s for _, _, s in sorted(arrivals, key=lambda a: (a[0], a[1]))]
    config = Config({'time.tolerance': 4 * tick})
    one = _feed(samples, 3, 0.0, config)
    many = _feed(samples, 3, 0.0, config, np.random.default_rng(0), True)
    assert many == one
    assert one[0]['stats']['late']
    assert admitted[0] > len(samples) // 5       # the reordered right foot: many stops


def test_push_many_without_the_stuck_check_and_with_odd_samples():
    samples = _stream(7, seconds=1.5)
    # Float32 wrenches and a foot the kernel does not know: those batches go one by one.
    odd = list(samples)
    for i in range(100, len(odd), 397):
        s = odd[i]
        if type(s) is WrenchSample:
            odd[i] = s._replace(force=s.force.astype(np.float32))
    odd.insert(1500, WrenchSample(odd[1500].t, 'tail', np.zeros(3), np.zeros(3)))
    for config, fed in ((Config({'time.stuck_timeout': 0.0}), samples),
                        (Config({'time.tolerance': 0.003}), odd)):
        one = _feed(fed, 7, 0.01, config)
        many = _feed(fed, 7, 0.01, config, np.random.default_rng(7))
        assert many == one
