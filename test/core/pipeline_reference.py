"""Frozen copy of core/pipeline.py and core/health.py before their speed-up (never edit).

test_pipeline_equivalence.py feeds the same samples through this straightforward version and
through the optimised core and requires identical calls, estimates, counters and events. The
two modules are merged: the health monitor first, then the pipeline.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.estimator import Estimator, EstimatorStats
from humanoid_estimator.core.measurements import (
    BaseState,
    ImuSample,
    JointSample,
    Sample,
    WrenchSample,
)

# Full checks (covariance definiteness, NIS window) every this many ticks; non-finite every tick.
CHECK_EVERY = 10
_SYM_TOL = 1e-6     # relative asymmetry of a covariance that counts as not symmetric
_PSD_TOL = 1e-9     # relative negative eigenvalue that counts as loss of definiteness
_MIN_UPDATES = 10   # updates in the NIS window needed to judge the gated fraction


@dataclass
class HealthStats:
    """What the health monitor saw.

    Attributes:
        divergences: Divergences detected.
        reinitialisations: Re-initialisations completed after a divergence.
        withheld: IMU and joint samples withheld from the estimator while waiting for rest.
        waiting: True while the estimator waits for rest after a divergence.
        events: Divergences and re-initialisations as (t [s], text).

    """

    divergences: int = 0
    reinitialisations: int = 0
    withheld: int = 0
    waiting: bool = False
    events: list[tuple[float, str]] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        """Return the counters and events as plain JSON-serialisable data."""
        return {'divergences': self.divergences, 'reinitialisations': self.reinitialisations,
                'withheld': self.withheld, 'waiting': self.waiting,
                'events': [[t, text] for t, text in self.events[:50]]}


def covariance_problem(name: str, C: np.ndarray) -> str | None:
    """Return why ``C`` is not a valid covariance (non-finite, asymmetric, indefinite), or None.

    Args:
        name: Label used in the message ('pose', 'twist').
        C: Square covariance matrix.

    """
    if not np.isfinite(C).all():
        return f'{name} covariance holds NaN or Inf'
    scale = max(1.0, float(np.abs(np.diag(C)).max()))
    if float(np.abs(C - C.T).max()) > _SYM_TOL * scale:
        return f'{name} covariance is not symmetric'
    low = float(np.linalg.eigvalsh(C)[0])
    if low < -_PSD_TOL * scale:
        return f'{name} covariance lost positive definiteness (eigenvalue {low:.3g})'
    return None


class RestDetector:
    """Tell whether the robot is at rest from low-passed IMU and joint samples.

    Sensor noise of a single sample is far above the rest limits (a gyro sample of a robot at
    rest may read 0.2 rad/s): the detector compares exponential moving averages (time constant
    ``TAU``) of the gyro, the specific force and the joint velocities with the limits, once
    they have settled (``SETTLE`` after the first sample of each stream); the robot is at rest
    once both have been within the limits for ``HOLD`` (a robot coming to a stop still sways).

    Args:
        config: Config (health.rest_gyro, health.rest_accel, health.rest_joint_velocity).
        gravity: Magnitude of gravity [m/s^2].

    """

    TAU = 0.05      # [s]
    SETTLE = 0.15   # [s]
    HOLD = 0.3      # [s]

    def __init__(self, config: Config, gravity: float):
        self.gyro = float(config['health.rest_gyro'])
        self.accel = float(config['health.rest_accel'])
        self.joint_velocity = float(config['health.rest_joint_velocity'])
        self.gravity = gravity
        self.reset()

    def reset(self) -> None:
        """Forget the averages (not at rest until both streams have settled at rest)."""
        self.imu_rest = False
        self.joints_rest = False
        self._imu: list[np.ndarray] | None = None     # [mean gyro, mean accel]
        self._joints: np.ndarray | None = None
        self._t = {'imu': (0.0, 0.0), 'joints': (0.0, 0.0)}     # (first, last) stamps
        self._since: float | None = None                          # both within limits since

    def _alpha(self, stream: str, t: float, first: bool) -> tuple[float, bool]:
        if first:
            self._t[stream] = (t, t)
            return 1.0, False
        t0, last = self._t[stream]
        self._t[stream] = (t0, t)
        return min(1.0, max(t - last, 0.0) / self.TAU), t - t0 >= self.SETTLE

    def see(self, sample: ImuSample | JointSample) -> bool:
        """Take one IMU or joint sample; return True when the robot is at rest."""
        if type(sample) is ImuSample:
            a, settled = self._alpha('imu', sample.t, self._imu is None)
            if self._imu is None:
                self._imu = [np.array(sample.gyro, dtype=float),
                             np.array(sample.accel, dtype=float)]
            else:
                g, f = self._imu
                g += a * (sample.gyro - g)
                f += a * (sample.accel - f)
            g, f = self._imu
            self.imu_rest = (settled and float(np.abs(g).max()) < self.gyro
                             and abs(math.sqrt(float(f @ f)) - self.gravity) < self.accel)
        else:
            v = np.asarray(sample.v, dtype=float)
            a, settled = self._alpha('joints', sample.t, self._joints is None)
            if self._joints is None or self._joints.shape != v.shape:
                self._joints = v.copy()
            else:
                self._joints += a * (v - self._joints)
            self.joints_rest = settled and bool(
                v.size == 0 or float(np.abs(self._joints).max()) < self.joint_velocity)
        if not (self.imu_rest and self.joints_rest):
            self._since = None
            return False
        if self._since is None:
            self._since = sample.t
        return sample.t - self._since >= self.HOLD


class HealthMonitor:
    """Judge each estimate; decide when a divergent filter may re-initialise.

    Args:
        config: Config (health.* keys).
        gravity: Magnitude of gravity [m/s^2] (rest detection).

    """

    def __init__(self, config: Config, gravity: float):
        self.window = float(config['health.nis_window'])
        self.max_gated = float(config['health.max_gated_fraction'])
        self.max_pos2 = float(config['health.max_position_std']) ** 2
        self.max_tilt2 = float(config['health.max_tilt_std']) ** 2
        self.max_vel2 = float(config['health.max_velocity_std']) ** 2
        self.rest = RestDetector(config, gravity)
        self.stats = HealthStats()
        self._tick = 0
        self._history: deque[tuple[float, int, int]] = deque()
        self.restart()

    def restart(self) -> None:
        """Forget the update history (after any reset of the estimator)."""
        self._history.clear()
        self._tick = 0
        self.running = False     # an estimate was emitted since the last reset

    def check(self, state: BaseState | None, stats: EstimatorStats | None,
              t: float) -> str | None:
        """Return why the filter is divergent at this tick, or None when it is healthy.

        Args:
            state: The estimate of this tick (None before initialisation).
            stats: The estimator's counters (gated and accepted updates), or None.
            t: Filter time [s].

        """
        if state is None:
            return 'the estimator reset itself' if self.running else None
        self.running = True
        p, v = state.position, state.linear_velocity
        Cp, Ct = state.pose_covariance, state.twist_covariance
        if not math.isfinite(float(p @ p + v @ v + state.quaternion @ state.quaternion
                                   + state.angular_velocity @ state.angular_velocity
                                   + Cp.trace() + Ct.trace())):
            return 'non-finite state or covariance'
        self._tick += 1
        if self._tick % CHECK_EVERY:
            return None
        for name, C in (('pose', Cp), ('twist', Ct)):
            problem = covariance_problem(name, C)
            if problem:
                return problem
        if max(Cp[0, 0], Cp[1, 1], Cp[2, 2]) > self.max_pos2:
            return (f'position covariance blow-up (std '
                    f'{math.sqrt(max(Cp[0, 0], Cp[1, 1], Cp[2, 2])):.3g} m)')
        if max(Cp[3, 3], Cp[4, 4]) > self.max_tilt2:
            return f'tilt covariance blow-up (std {math.sqrt(max(Cp[3, 3], Cp[4, 4])):.3g} rad)'
        if max(Ct[0, 0], Ct[1, 1], Ct[2, 2]) > self.max_vel2:
            return (f'velocity covariance blow-up (std '
                    f'{math.sqrt(max(Ct[0, 0], Ct[1, 1], Ct[2, 2])):.3g} m/s)')
        return self._nis(stats, t) if stats is not None else None

    def _nis(self, stats: EstimatorStats, t: float) -> str | None:
        accepted = sum(n for g, n in stats.accepted.items() if not g.endswith('_input'))
        gated = sum(n for g, n in stats.rejected.items() if not g.endswith('_input'))
        history = self._history
        history.append((t, accepted, gated))
        while len(history) > 1 and history[1][0] <= t - self.window:
            history.popleft()
        t0, a0, g0 = history[0]
        if t - t0 < self.window:
            return None
        da, dg = accepted - a0, gated - g0
        if da + dg >= _MIN_UPDATES and dg >= self.max_gated * (da + dg):
            return (f'NIS above its gate in {dg} of {da + dg} updates over the last '
                    f'{t - t0:.2f} s')
        return None

    def diverged(self, t: float, reason: str) -> str:
        """Record a divergence; return the warning to log."""
        st = self.stats
        st.divergences += 1
        st.waiting = True
        text = f'filter diverged ({reason}): reset, re-initialising at the next rest'
        st.events.append((t, text))
        self.rest.reset()
        self.restart()
        return text

    def recovered(self, t: float) -> str:
        """Record the re-initialisation after a divergence; return the note to log."""
        st = self.stats
        st.reinitialisations += 1
        st.waiting = False
        text = f're-initialised at rest at t={t:.3f} s after a divergence'
        st.events.append((t, text))
        self.restart()
        self.running = True
        return text


# ---- core/pipeline.py ----

STREAMS = ('imu', 'joints', 'left', 'right')
_NEVER = float('-inf')


def stream_of(sample: Sample) -> str:
    """Return the stream name of a sample: 'imu', 'joints', 'left' or 'right'."""
    if isinstance(sample, ImuSample):
        return 'imu'
    if isinstance(sample, JointSample):
        return 'joints'
    return sample.foot


@dataclass
class PipelineStats:
    """Counters of what happened to the input.

    Attributes:
        received: Samples pushed, per stream.
        processed: Samples handed to the estimator, per stream.
        late: Samples dropped for arriving after their stamp was released, per stream.
        duplicate: Samples dropped for repeating their stream's previous stamp, per stream.
        rejected: Messages that could not be converted, per stream and reason.
        future: Samples dropped for a stamp beyond time.max_future ahead, per stream.
        resets: Filter resets after a clock jump (backwards, or confirmed forwards).
        outputs: Estimates emitted.
        newest: Newest stamp seen per stream [s].
        health: Divergences and re-initialisations (core.health).

    """

    received: Counter[str] = field(default_factory=Counter)
    processed: Counter[str] = field(default_factory=Counter)
    late: Counter[str] = field(default_factory=Counter)
    duplicate: Counter[str] = field(default_factory=Counter)
    rejected: Counter[tuple[str, str]] = field(default_factory=Counter)
    future: Counter[str] = field(default_factory=Counter)
    resets: int = 0
    outputs: int = 0
    newest: dict[str, float] = field(default_factory=dict)
    health: HealthStats = field(default_factory=HealthStats)

    def as_dict(self) -> dict[str, object]:
        """Return the counters as plain JSON-serialisable data."""
        return {
            'received': dict(self.received), 'processed': dict(self.processed),
            'late': dict(self.late), 'duplicate': dict(self.duplicate),
            'rejected': {f'{s}: {r}': n for (s, r), n in self.rejected.items()},
            'future': dict(self.future), 'resets': self.resets, 'outputs': self.outputs,
            'health': self.health.as_dict(),
        }


EventSink = Callable[[str, str], None]


class Pipeline:
    """Stamp-ordered feeding of one estimator.

    Args:
        estimator: The estimator to feed.
        config: Config (time.tolerance, time.jump_back_reset, time.max_future,
            time.stuck_timeout, health.*).
        streams: Streams expected (a missing foot topic leaves one out); only these hold back
            the release of samples.
        on_event: Called with (level, message) for warnings ('warn') and notes ('info').

    """

    def __init__(self, estimator: Estimator, config: Config,
                 streams: tuple[str, ...] = STREAMS, on_event: EventSink | None = None):
        self.estimator = estimator
        self.tolerance = float(config['time.tolerance'])
        self.jump_back = float(config['time.jump_back_reset'])
        self.streams = tuple(streams)
        self.on_event = on_event or (lambda level, msg: None)
        self.max_future = float(config['time.max_future'])
        self.stuck_timeout = float(config['time.stuck_timeout'])
        self.health = HealthMonitor(config, float(config['gravity']))
        self.stats = PipelineStats(health=self.health.stats)
        self._future: list[float] = []
        self._stuck: dict[str, list] = {}     # foot -> [values, since [s], reported]
        self._fed = False                     # samples fed since a divergence reset
        self._heap: list[tuple[float, int, int, Sample]] = []
        self._seq = itertools.count()
        self._released_t = float('-inf')
        self._last_imu_t = float('-inf')
        self._latest = float('-inf')

    def set_streams(self, streams: tuple[str, ...]) -> None:
        """Change the streams that hold back release (drop a stopped one, re-add it later)."""
        self.streams = tuple(streams)

    def count_rejection(self, stream: str, reason: str) -> None:
        """Count a message of ``stream`` that could not be converted (NaN, bad names...)."""
        self.stats.received[stream] += 1
        self.stats.rejected[(stream, reason)] += 1

    def push(self, sample: Sample) -> list[BaseState]:
        """Accept one sample; return the estimates of the IMU ticks this released."""
        kind = type(sample)
        stream = 'imu' if kind is ImuSample else 'joints' if kind is JointSample else sample.foot
        stats = self.stats
        stats.received[stream] += 1
        t = sample.t
        newest = stats.newest.get(stream)
        is_imu = kind is ImuSample
        if is_imu and self._last_imu_t - t > self.jump_back:
            self._reset(f'clock jumped back by {self._last_imu_t - t:.3f} s '
                        f'(IMU stamp {t:.3f} s): filter reset')
            newest = None
        if t - self._latest > self.max_future and self._latest != _NEVER:
            if not (is_imu and self._jumped_forward(t)):
                stats.future[stream] += 1
                return []
            self._reset(f'clock jumped forward by {t - self._latest:.3f} s '
                        f'(IMU stamp {t:.3f} s): filter reset')
            newest = None
        elif is_imu and self._future:
            self._future.clear()
        if kind is WrenchSample and self.stuck_timeout > 0.0 and self._is_stuck(sample):
            stats.rejected[(stream, 'stuck constant')] += 1
            return []
        if newest is not None and t == newest:
            stats.duplicate[stream] += 1
            return []
        if t < self._released_t or (is_imu and t <= self._last_imu_t):
            stats.late[stream] += 1
            return []
        if newest is None or t > newest:
            stats.newest[stream] = t
            if t > self._latest:
                self._latest = t
        heapq.heappush(self._heap, (t, 0 if is_imu else 1, next(self._seq), sample))
        return self._release(self._watermark())

    def _jumped_forward(self, t: float) -> bool:
        """Count a future IMU stamp; return True once three consistent ones confirm a jump."""
        run = self._future
        if run and not (run[-1] < t < run[0] + self.max_future):
            run.clear()
        run.append(t)
        if len(run) < 3:
            return False
        run.clear()
        return True

    def _is_stuck(self, w: WrenchSample) -> bool:
        values = w.force.tobytes() + w.torque.tobytes()
        entry = self._stuck.get(w.foot)
        if entry is None or entry[0] != values:
            if entry is not None and entry[2]:
                self.on_event('info', f'{w.foot} foot wrench changes again at t={w.t:.3f} s: '
                                      'accepted')
            self._stuck[w.foot] = [values, w.t, False]
            return False
        if w.t - entry[1] <= self.stuck_timeout:
            return False
        if not entry[2]:
            entry[2] = True
            self.on_event('warn', f'{w.foot} foot wrench stuck: values constant for more than '
                                  f'{self.stuck_timeout:g} s (t={w.t:.3f} s); its samples are '
                                  'rejected until they change')
        return True

    def flush(self) -> list[BaseState]:
        """Release everything still buffered (end of a bag)."""
        return self._release(float('inf'))

    def _watermark(self) -> float:
        floor = self._latest - self.tolerance
        if self._heap and self._heap[0][0] <= floor:
            return floor
        newest = self.stats.newest
        lowest = min([newest.get(s, _NEVER) for s in self.streams])
        return lowest if lowest > floor else floor

    def _release(self, watermark: float) -> list[BaseState]:
        out: list[BaseState] = []
        heap = self._heap
        if not heap or heap[0][0] > watermark:
            return out
        estimator = self.estimator
        processed = self.stats.processed
        health = self.health.stats
        tick = False
        while heap and heap[0][0] <= watermark:
            t, _, _, sample = heapq.heappop(heap)
            self._released_t = t
            kind = type(sample)
            if kind is ImuSample:
                if not health.waiting or self._at_rest(sample):
                    estimator.process_imu(sample)
                    processed['imu'] += 1
                self._last_imu_t = t
                tick = True
            elif kind is JointSample:
                if not health.waiting or self._at_rest(sample):
                    estimator.process_joints(sample)
                    processed['joints'] += 1
            else:
                estimator.process_wrench(sample)
                processed[sample.foot] += 1
            # Every sample of this stamp that can still arrive in time is in the heap: the
            # tick is complete once the next buffered sample is later.
            if tick and (not heap or heap[0][0] > t):
                self._emit(out)
                tick = False
        return out

    def _at_rest(self, sample: ImuSample | JointSample) -> bool:
        """After a divergence: return True to feed a sample (at rest); reset when rest ends."""
        if self.health.rest.see(sample):
            self._fed = True
            return True
        if self._fed:
            self.estimator.reset()
            self._fed = False
        self.health.stats.withheld += 1
        return False

    def _emit(self, out: list[BaseState]) -> None:
        estimator = self.estimator
        state = estimator.estimate()
        health = self.health
        if health.stats.waiting:
            if state is None:
                return
            self.on_event('info', health.recovered(self._last_imu_t))
        else:
            reason = health.check(state, getattr(estimator, 'stats', None), self._last_imu_t)
            if reason is not None:
                self.on_event('warn', health.diverged(self._last_imu_t, reason))
                estimator.reset()
                self._fed = False
                return
            if state is None:
                return
        out.append(state)
        self.stats.outputs += 1

    def _reset(self, message: str) -> None:
        self.on_event('warn', message)
        self.stats.resets += 1
        self.estimator.reset()
        self.health.restart()
        self.health.stats.waiting = False
        self._future.clear()
        self._stuck.clear()
        self._heap.clear()
        self._released_t = float('-inf')
        self._last_imu_t = float('-inf')
        self._latest = float('-inf')
        self.stats.newest.clear()
