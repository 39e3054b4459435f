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
"""

from __future__ import annotations

import heapq
import itertools
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.estimator import Estimator
from humanoid_estimator.core.measurements import (
    BaseState,
    ImuSample,
    JointSample,
    Sample,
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
        resets: Filter resets after a backwards clock jump.
        outputs: Estimates emitted.
        newest: Newest stamp seen per stream [s].

    """

    received: Counter[str] = field(default_factory=Counter)
    processed: Counter[str] = field(default_factory=Counter)
    late: Counter[str] = field(default_factory=Counter)
    duplicate: Counter[str] = field(default_factory=Counter)
    rejected: Counter[tuple[str, str]] = field(default_factory=Counter)
    resets: int = 0
    outputs: int = 0
    newest: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        """Return the counters as plain JSON-serialisable data."""
        return {
            'received': dict(self.received), 'processed': dict(self.processed),
            'late': dict(self.late), 'duplicate': dict(self.duplicate),
            'rejected': {f'{s}: {r}': n for (s, r), n in self.rejected.items()},
            'resets': self.resets, 'outputs': self.outputs,
        }


EventSink = Callable[[str, str], None]


class Pipeline:
    """Stamp-ordered feeding of one estimator.

    Args:
        estimator: The estimator to feed.
        config: Config (time.tolerance, time.jump_back_reset).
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
        self.stats = PipelineStats()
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
        tick = False
        while heap and heap[0][0] <= watermark:
            t, _, _, sample = heapq.heappop(heap)
            self._released_t = t
            kind = type(sample)
            if kind is ImuSample:
                estimator.process_imu(sample)
                self._last_imu_t = t
                tick = True
                processed['imu'] += 1
            elif kind is JointSample:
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

    def _emit(self, out: list[BaseState]) -> None:
        state = self.estimator.estimate()
        if state is not None:
            out.append(state)
            self.stats.outputs += 1

    def _reset(self, message: str) -> None:
        self.on_event('warn', message)
        self.stats.resets += 1
        self.estimator.reset()
        self._heap.clear()
        self._released_t = float('-inf')
        self._last_imu_t = float('-inf')
        self._latest = float('-inf')
        self.stats.newest.clear()
