"""The optimised Pipeline and HealthMonitor behave exactly as their straightforward version.

``pipeline_reference`` is a frozen copy of core/pipeline.py and core/health.py before their
speed-up. Both are fed the same seeded sample streams, with every kind of bad timing (reordered
within and beyond the tolerance, duplicated, far-future, clock jumps both ways, a stalled
stream, stuck and NaN wrenches) and a scripted estimator whose estimates turn non-finite,
asymmetric, indefinite or blown-up, disappear, or whose updates get gated; the estimator calls,
the estimates, the counters and the events must be identical.
"""

from __future__ import annotations

import numpy as np
import pytest

from humanoid_estimator.core import health
from humanoid_estimator.core.config import Config
from humanoid_estimator.core.estimator import Estimator, EstimatorStats
from humanoid_estimator.core.measurements import BaseState, ImuSample, JointSample, WrenchSample
from humanoid_estimator.core.pipeline import Pipeline

from . import pipeline_reference as ref

# Both versions evaluate the same numpy sum on huge states (and warn the same way).
pytestmark = pytest.mark.filterwarnings('ignore:overflow encountered')
STREAMS = ('imu', 'joints', 'left', 'right')
# Faults of the scripted estimates: (name, probability per estimate).
FAULTS = ('nan_position', 'inf_covariance_offdiag', 'huge_position', 'asymmetric', 'indefinite',
          'singular', 'position_blowup', 'tilt_blowup', 'velocity_blowup', 'vanish')


class Scripted(Estimator):
    """Record the calls; return seeded estimates, some of them faulty; gate some updates."""

    name = 'scripted'

    def __init__(self, seed: int, fault_rate: float):  # noqa: D107 - no robot needed
        self.stats = EstimatorStats()
        self.calls: list[tuple[str, float]] = []
        self.rng = np.random.default_rng(seed)
        self.fault_rate = fault_rate
        self.t: float | None = None
        self.imu_seen = 0
        self.gating = False

    def process_imu(self, imu: ImuSample) -> None:
        self.calls.append(('imu', imu.t))
        self.imu_seen += 1
        if self.t is None and self.imu_seen < 5:
            return              # initialises after a few samples, as a real filter
        self.t = imu.t

    def process_joints(self, joints: JointSample) -> None:
        self.calls.append(('joints', joints.t))
        if self.rng.random() < 0.002:
            self.gating = not self.gating       # stretches where every update is gated
        (self.stats.rejected if self.gating else self.stats.accepted)['kinematics'] += 1
        if self.rng.random() < 0.1:
            self.stats.rejected['joints_input'] += 1      # input rejections do not count

    def process_wrench(self, wrench: WrenchSample) -> None:
        self.calls.append((wrench.foot, wrench.t))

    def estimate(self) -> BaseState | None:
        if self.t is None:
            return None
        rng = self.rng
        A = rng.normal(size=(6, 6))
        P = A @ A.T * 1e-4
        B = rng.normal(size=(6, 6))
        T = B @ B.T * 1e-4
        p, q = rng.normal(size=3), rng.normal(size=4)
        v, w = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.1
        if rng.random() < self.fault_rate:
            fault = FAULTS[rng.integers(len(FAULTS))]
            if fault == 'nan_position':
                p[rng.integers(3)] = np.nan
            elif fault == 'inf_covariance_offdiag':
                P[0, 4] = P[4, 0] = np.inf       # only the 10-tick check sees it
            elif fault == 'huge_position':
                p[0] = rng.choice([1e149, 1e152, 1.3e154, 1.4e154, 1e200])
            elif fault == 'asymmetric':
                T[1, 2] += rng.choice([1e-7, 1e-3])
            elif fault == 'indefinite':
                lam, V = np.linalg.eigh(P)
                lam[0] = -rng.choice([1e-16, 1e-12, 1e-10, 5e-9, 1e-6])
                P = (V * lam) @ V.T
                P = 0.5 * (P + P.T)
            elif fault == 'singular':
                P[:, 2] = P[2, :] = 0.0
            elif fault == 'position_blowup':
                P[1, 1] = 1e5
            elif fault == 'tilt_blowup':
                P[3, 3] = 4.0
            elif fault == 'velocity_blowup':
                T[2, 2] = 200.0
            else:
                self.t = None
                return None
        return BaseState(self.t, p, q, v, w, P, T, {'left': True, 'right': False})

    def reset(self) -> None:
        self.calls.append(('reset', -1.0))
        self.t = None
        self.imu_seen = 0


def _stream(seed: int, seconds: float = 3.0) -> list:
    """Return samples of the four streams at 1 kHz, in a scrambled arrival order with faults."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 1000)
    t = 100.0 + 1e-3 * np.arange(n)
    moving = np.zeros(n, dtype=bool)
    for start in rng.integers(0, n, 3):
        moving[start:start + int(rng.integers(200, 800))] = True
    out = []     # (arrival key, sample)
    stuck_len = int(rng.integers(700, 1200))
    stuck_from = int(rng.integers(0, n - stuck_len))
    stuck_foot = ('left', 'right')[int(rng.integers(2))]
    stall_from, stall_len = int(rng.integers(0, n)), int(rng.integers(5, 60))
    stall_stream = STREAMS[int(rng.integers(4))]
    for k in range(n):
        gyro = rng.normal(0.0, 0.02, 3) + (0.5 if moving[k] else 0.0)
        accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.05, 3)
        qv = rng.normal(0.0, 0.01, 4)
        vv = rng.normal(0.0, 0.005, 4) + (0.3 if moving[k] else 0.0)
        samples = [('imu', ImuSample(t[k], gyro, accel)),
                   ('joints', JointSample(t[k], qv, vv, None))]
        for foot in ('left', 'right'):
            force = rng.normal(0.0, 5.0, 3) + np.array([0.0, 0.0, 400.0])
            torque = rng.normal(0.0, 1.0, 3)
            if foot == stuck_foot and stuck_from <= k < stuck_from + stuck_len:
                force, torque = np.array([1.0, 2.0, 300.0]), np.array([np.nan, 0.0, -0.0])
            samples.append((foot, WrenchSample(t[k], foot, force, torque)))
        for stream, s in samples:
            delay = abs(rng.normal(0.0, 0.001))            # transport jitter: reordering
            if stream == stall_stream and stall_from <= k < stall_from + stall_len:
                delay += 0.001 * (stall_from + stall_len - k)    # a stalled stream catches up
            if rng.random() < 0.003:
                delay += rng.uniform(0.006, 0.05)          # beyond the tolerance: late
            out.append((t[k] + delay, s))
            if rng.random() < 0.003:                       # duplicated message
                out.append((t[k] + delay + 1e-5, s))
            if rng.random() < 0.001:                       # a corrupt stamp far ahead
                out.append((t[k] + delay, s._replace(t=t[k] + rng.uniform(2.5, 50.0))))
    out.sort(key=lambda item: item[0])
    samples = [s for _, s in out]
    # A clock jump back (a bag replayed in a loop) and a confirmed jump forward.
    cut = int(rng.integers(len(samples) // 3, 2 * len(samples) // 3))
    jump = rng.choice([0.3, 1.0, 5.0])
    tail = [s._replace(t=s.t - jump) for s in samples[cut:cut + 2000]]
    ahead = [s._replace(t=s.t + 10.0) for s in samples[-1500:]]
    return samples[:cut] + tail + samples[cut:] + ahead


def _snapshot(est: Scripted, pipe, states: list[BaseState], events: list) -> dict:
    return {
        'calls': est.calls,
        'states': [(s.t, *(np.asarray(a).tobytes() for a in (
            s.position, s.quaternion, s.linear_velocity, s.angular_velocity,
            s.pose_covariance, s.twist_covariance)), s.contacts) for s in states],
        'stats': pipe.stats.as_dict(),
        'health_events': list(pipe.stats.health.events),
        'events': events,
        'newest': dict(pipe.stats.newest),
    }


def _feed(cls, seed: int, samples: list, fault_rate: float, config: Config,
          streams: tuple[str, ...] = STREAMS) -> dict:
    est = Scripted(seed, fault_rate)
    events: list[tuple[str, str]] = []
    pipe = cls(est, config, streams=streams,
               on_event=lambda level, msg: events.append((level, msg)))
    states = []
    for k, s in enumerate(samples):
        states += pipe.push(s)
        if k == len(samples) // 2:
            pipe.set_streams(streams[:2])       # as the node does when a foot topic stops
        elif k == 3 * len(samples) // 4:
            pipe.streams = streams
    states += pipe.flush()
    return _snapshot(est, pipe, states, events)


@pytest.mark.parametrize('seed', range(6))
@pytest.mark.parametrize('fault_rate', [0.0, 0.02])
def test_optimised_pipeline_matches_the_reference(seed, fault_rate):
    samples = _stream(seed)
    config = Config({'time.tolerance': 0.005})
    new = _feed(Pipeline, seed, samples, fault_rate, config)
    old = _feed(ref.Pipeline, seed, samples, fault_rate, config)
    assert new == old
    stats = new['stats']
    # The streams do exercise the rules compared.
    assert stats['late'] and stats['duplicate'] and stats['future'] and stats['resets'] >= 2
    assert any('stuck' in msg for _, msg in new['events'])
    if fault_rate:
        assert stats['health']['divergences'] >= 3


def test_one_or_two_streams_and_no_stuck_check_match_the_reference():
    samples = _stream(11, seconds=1.5)

    def stream_of(s):
        return 'imu' if type(s) is ImuSample else 'joints' if type(s) is JointSample else s.foot

    config = Config({'time.tolerance': 0.002, 'time.stuck_timeout': 0.0})
    for streams in (('imu',), ('imu', 'joints'), ('imu', 'joints', 'left')):
        # Only the awaited streams, and all of them (the others do not hold back the release).
        for fed in ([s for s in samples if stream_of(s) in streams], samples):
            new = _feed(Pipeline, 3, fed, 0.01, config, streams)
            assert new == _feed(ref.Pipeline, 3, fed, 0.01, config, streams)


def _matrices(rng: np.random.Generator) -> list[np.ndarray]:
    """Return covariances around every verdict's boundary (and a few odd arrays)."""
    out = []
    for _ in range(300):
        n = int(rng.choice([1, 3, 6]))
        V, _ = np.linalg.qr(rng.normal(size=(n, n)))
        lam = rng.uniform(1e-8, 1.0, n) * 10.0 ** rng.integers(-6, 7)
        lam[0] = rng.choice([1.0, -1.0]) * 10.0 ** rng.uniform(-17, -3) * lam.max()
        if rng.random() < 0.2:
            lam[0] = 0.0
        C = (V * lam) @ V.T
        C = 0.5 * (C + C.T)
        r = rng.random()
        if r < 0.1:
            C[0, -1] += 10.0 ** rng.uniform(-9, -3) * max(1.0, np.abs(np.diag(C)).max())
        elif r < 0.15:
            C[rng.integers(n), rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf])
        elif r < 0.2:
            C = C * 1e300
        out.append(C)
    out += [np.zeros((6, 6)), np.eye(6), np.eye(6).T[:, ::-1], np.eye(6, dtype=np.float32),
            np.eye(6)[::2, ::2], np.zeros((0, 0))]
    return out


def test_covariance_problem_matches_the_reference_around_every_boundary():
    rng = np.random.default_rng(7)
    verdicts = set()
    for C in _matrices(rng):
        try:
            expected = ref.covariance_problem('pose', C)
        except (ValueError, np.linalg.LinAlgError) as err:
            with pytest.raises(type(err)):
                health.covariance_problem('pose', C)
            continue
        got = health.covariance_problem('pose', C)
        assert got == expected, C
        verdicts.add(expected.split(' (')[0] if expected else None)
    assert verdicts == {None, 'pose covariance holds NaN or Inf',
                        'pose covariance is not symmetric',
                        'pose covariance lost positive definiteness'}


def test_finiteness_check_matches_the_reference_at_overflow_and_odd_arrays():
    rng = np.random.default_rng(8)
    values = [0.0, 1.0, 1e149, 1e150, 1.3e154, 1.35e154, 1e155, 1e300, np.inf, -np.inf, np.nan]
    for _ in range(400):
        fields = [rng.normal(size=3), rng.normal(size=4), rng.normal(size=3), rng.normal(size=3),
                  np.eye(6) * 1e-4, np.eye(6) * 1e-4]
        k = int(rng.integers(6))
        value = values[int(rng.integers(len(values)))] * rng.choice([1.0, -1.0])
        if k < 4:
            fields[k][int(rng.integers(fields[k].size))] = value
        else:
            i = int(rng.integers(6))
            fields[k][i, i] = value
            if rng.random() < 0.5:
                fields[k][i, i - 1] = value     # off the diagonal too
        if rng.random() < 0.1:
            fields[2] = fields[2].astype(np.float32)        # not float64: numpy decides
        if rng.random() < 0.1:
            fields[4] = np.asfortranarray(fields[4] + np.triu(np.ones((6, 6)), 1) * 1e-5)
        state = BaseState(0.0, fields[0], fields[1], fields[2], fields[3], fields[4], fields[5])
        new = health.HealthMonitor(Config(), 9.81)
        old = ref.HealthMonitor(Config(), 9.81)
        for tick in range(10):
            assert new.check(state, None, tick * 1e-3) == old.check(state, None, tick * 1e-3)
