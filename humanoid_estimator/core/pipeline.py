"""Time alignment in front of an estimator: order samples by stamp, drop late ones, detect jumps.

The node and the replay harness push every converted sample here; the pipeline hands them to the
estimator in stamp order and returns one estimate per IMU tick.

Rules (documented in the README's input catalogue):
- Samples are buffered and released in stamp order once every stream has reached their stamp,
  or once they are older than the newest stamp seen minus ``time.tolerance``.
- At one stamp the IMU sample is processed first (propagation to that time), then the joint and
  wrench samples of that stamp; the estimate is emitted after all of them.
- Each stream is expected in stamp order (as a sensor publishes); a stream may lag the others
  by up to ``time.tolerance`` and is merged in order. A sample older than what has already been
  released (a stream lagging beyond the tolerance, or a sample out of order within its stream)
  is dropped and counted as late; a sample with the same stamp as the previous one of its
  stream is dropped as a duplicate.
- An IMU stamp more than ``time.jump_back_reset`` behind the filter time is a clock jump (a bag
  looping): the estimator and the buffer are reset and a warning event is recorded.
- A stamp more than ``time.max_future`` ahead of the newest stamp of every stream is rejected
  and counted as future (a corrupt stamp must not hold back or freeze the filter); three
  consecutive IMU stamps that far ahead, increasing and within ``time.max_future`` of each
  other, are a clock jump forward: reset with a warning, as for a jump back.
- A foot wrench whose values have not changed at all for ``time.stuck_timeout`` is reported
  stuck (a warning) and its samples are rejected and counted ('stuck constant') until they
  change; the contact state of that foot holds its last value meanwhile.
- Every estimate is checked by :class:`humanoid_estimator.core.health.HealthMonitor`; a
  divergent one is not emitted, the estimator is reset and re-initialises at the next rest.
"""

from __future__ import annotations

import heapq
import itertools
import operator
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.estimator import Estimator
from humanoid_estimator.core.health import HealthMonitor, HealthStats
from humanoid_estimator.core.measurements import (
    BaseState,
    ImuSample,
    JointSample,
    Sample,
    WrenchSample,
)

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
        self.streams = streams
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

    @property
    def streams(self) -> tuple[str, ...]:
        """Return the streams that hold back the release of samples."""
        return self._streams

    @streams.setter
    def streams(self, streams: tuple[str, ...]) -> None:
        self._streams = tuple(streams)
        # The newest stamps of two or more streams in one C call (KeyError: one has none yet).
        self._newest_of = operator.itemgetter(*self._streams) if len(self._streams) > 1 else None

    def set_streams(self, streams: tuple[str, ...]) -> None:
        """Change the streams that hold back release (drop a stopped one, re-add it later)."""
        self.streams = streams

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
        heap = self._heap
        heapq.heappush(heap, (t, 0 if is_imu else 1, next(self._seq), sample))
        # Release up to the newest stamp seen minus the tolerance when the oldest buffered
        # sample is that old, else up to the oldest of the awaited streams' newest stamps (when
        # later); most pushes release nothing.
        top = heap[0][0]
        floor = self._latest - self.tolerance
        if top <= floor:
            return self._release(floor)
        getter = self._newest_of
        try:
            lowest = min(getter(stats.newest)) if getter is not None else self._lowest()
        except KeyError:                # a stream without a sample yet
            lowest = self._lowest()
        if lowest > floor and top <= lowest:
            return self._release(lowest)
        return []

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

    def _lowest(self) -> float:
        """Return the oldest of the newest stamps of the awaited streams (-inf: one has none)."""
        newest = self.stats.newest
        if self._newest_of is not None:
            try:
                return min(self._newest_of(newest))
            except KeyError:
                pass
        return min([newest.get(s, _NEVER) for s in self._streams])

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
