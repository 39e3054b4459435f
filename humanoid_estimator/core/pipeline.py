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

The node pushes samples one at a time (:meth:`Pipeline.push`); the bag replay hands over a
batch at a time (:meth:`Pipeline.push_many`), whose plain samples are admitted and released by
a compiled kernel (``core.pipeline_kernels``) with the same result.
"""

from __future__ import annotations

import heapq
import itertools
import math
import operator
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from humanoid_estimator.core import pipeline_kernels as _k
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
_STREAM_SET = frozenset(STREAMS)
_FEET = STREAMS[2:]
_FOOT_STREAM = {foot: k + 2 for k, foot in enumerate(_FEET)}
# Fewer samples than this are pushed one by one (the kernel's set-up costs about as much as
# that many pushes); after a sample the kernel leaves to the general path, it is not called
# again before this many were pushed when it had admitted fewer.
_MIN_BATCH = 16


def stream_of(sample: Sample) -> str:
    """Return the stream name of a sample: 'imu', 'joints', 'left' or 'right'."""
    if isinstance(sample, ImuSample):
        return 'imu'
    if isinstance(sample, JointSample):
        return 'joints'
    return sample.foot


def _columns(samples: Sequence[Sample]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Return the stamps, stream indices and wrench values of ``push_many`` (None: not plain).

    Plain: every sample an ImuSample, JointSample or WrenchSample of a foot of
    :data:`STREAMS`, the wrenches' force and torque float64 arrays of shape (3,) (the stuck
    check compares their bytes).
    """
    n = len(samples)
    stamps = [s.t for s in samples]
    streams = np.empty(n, dtype=np.int64)
    wrenches = np.zeros((n, 6))
    at, values = [], []
    for i, s in enumerate(samples):
        kind = type(s)
        if kind is ImuSample:
            streams[i] = _k.IMU
        elif kind is JointSample:
            streams[i] = _k.JOINTS
        elif kind is WrenchSample:
            stream = _FOOT_STREAM.get(s.foot)
            force, torque = s.force, s.torque
            if stream is None or not (
                    type(force) is np.ndarray and type(torque) is np.ndarray
                    and force.dtype == np.float64 and torque.dtype == np.float64
                    and force.shape == (3,) and torque.shape == (3,)):
                return None
            streams[i] = stream
            at.append(i)
            values.append(np.concatenate((force, torque)))
        else:
            return None
    if at:
        wrenches[at] = values
    return np.array(stamps, dtype=float), streams, wrenches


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

    def push_many(self, samples: Sequence[Sample], stamps: np.ndarray | None = None,
                  streams: np.ndarray | None = None, wrenches: np.ndarray | None = None
                  ) -> list[BaseState]:
        """Accept samples in order; return the estimates they released, as pushing each would.

        The estimator calls, estimates, counters and events are those of :meth:`push` on each
        sample in turn; the admission and release of plain samples is decided for many at
        once by a compiled kernel (``core.pipeline_kernels``), and the rest are pushed one by
        one. The arrays, when the caller has them, must be the samples' own values; they are
        computed from the samples when None.

        Args:
            samples: Samples in arrival order.
            stamps: Their stamps [s] (n,).
            streams: Their streams as indices into :data:`STREAMS` (n,).
            wrenches: Force and torque of each wrench sample, (n, 6) float64 [N, N m] (rows
                of the other samples unused).

        """
        n = len(samples)
        out: list[BaseState] = []
        columns = self._kernel_columns(samples, stamps, streams, wrenches)
        if columns is None:
            for sample in samples:
                out += self.push(sample)
            return out
        stamps, streams, vbits = columns
        i = 0
        while i < n:
            k = self._admit(samples, stamps, streams, vbits, i, out)
            i += k
            # A sample for the general path; a run of them (a faulty stretch) goes that way
            # too, so that the kernel is not called for a sample or two at a time.
            stop = min(n, i + (1 if k >= _MIN_BATCH else _MIN_BATCH))
            while i < stop:
                out += self.push(samples[i])
                i += 1
        return out

    def _kernel_columns(self, samples: Sequence[Sample], stamps: np.ndarray | None,
                        streams: np.ndarray | None, wrenches: np.ndarray | None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Return a batch's stamps, streams and wrench bits for the kernel, or None.

        None sends the whole batch the general way: a short batch, awaited streams the kernel
        does not know, samples it cannot take as columns, or a non-finite stamp.
        """
        if len(samples) < _MIN_BATCH or not set(self._streams) <= _STREAM_SET:
            return None
        if stamps is None or streams is None or wrenches is None:
            columns = _columns(samples)
            if columns is None:
                return None
            stamps, streams, wrenches = columns
        stamps = np.ascontiguousarray(stamps, dtype=float)
        if not np.isfinite(stamps).all():
            return None
        return (stamps, np.ascontiguousarray(streams, dtype=np.int64),
                np.ascontiguousarray(wrenches, dtype=float).view(np.int64))

    def _admit(self, samples: Sequence[Sample], stamps: np.ndarray, streams: np.ndarray,
               vbits: np.ndarray, i0: int, out: list[BaseState]) -> int:
        """Admit and release samples from ``i0`` on with the kernel; return how many."""
        stats = self.stats
        newest = stats.newest
        stuck = self._stuck
        ebits = np.zeros((2, 6), dtype=np.int64)
        istate = np.zeros(_k.NI, dtype=np.int64)
        fstate = np.empty(_k.NF)
        for f, foot in enumerate(_FEET):
            entry = stuck.get(foot)
            if entry is not None:
                if len(entry[0]) != 48:
                    return 0        # values not of float64 (3,) arrays: the general path
                ebits[f] = np.frombuffer(entry[0], np.int64)
                fstate[_k.F_SINCE + f] = entry[1]
                istate[_k.I_HAS + f] = 1
                istate[_k.I_REPORTED + f] = entry[2]
            else:
                fstate[_k.F_SINCE + f] = 0.0
        for a, name in enumerate(STREAMS):
            fstate[_k.F_NEWEST + a] = newest.get(name, math.nan)
            istate[_k.I_AWAITED + a] = name in self._streams
        fstate[_k.F_LATEST] = self._latest
        fstate[_k.F_RELEASED] = self._released_t
        fstate[_k.F_LAST_IMU] = self._last_imu_t
        fstate[_k.F_TOL] = self.tolerance
        fstate[_k.F_JUMP_BACK] = self.jump_back
        fstate[_k.F_MAX_FUTURE] = self.max_future
        fstate[_k.F_STUCK] = self.stuck_timeout
        # The buffered samples in their release order (which is also their arrival order
        # among equal stamps and kinds), then the batch's.
        buffered = sorted(self._heap)
        m = len(buffered)
        n = len(samples) - i0
        heap_t = np.empty(m + n)
        heap_key = np.empty(m + n, dtype=np.int64)
        heap_t[:m] = [b[0] for b in buffered]
        heap_key[:m] = [(b[1] << _k.SHIFT) | j for j, b in enumerate(buffered)]
        istate[_k.I_NBUF] = m
        ops = np.empty(2 * (m + n), dtype=np.int64)     # each released, at most as many estimates
        k = _k.schedule(stamps[i0:], streams[i0:], vbits[i0:], heap_t, heap_key, fstate,
                        istate, ebits, ops)
        if not k:
            return 0
        # The state the pushes leave.
        admitted = streams[i0:i0 + k]
        kinds, first = np.unique(admitted, return_index=True)
        order = kinds[np.argsort(first)].tolist()
        counts = np.bincount(admitted, minlength=4).tolist()
        received = stats.received
        for a in order:
            name = STREAMS[a]
            received[name] += counts[a]
            newest[name] = float(fstate[_k.F_NEWEST + a])
        if istate[_k.I_IMU]:
            self._future.clear()
        for f, foot in enumerate(_FEET):
            if istate[_k.I_HAS + f]:
                stuck[foot] = [ebits[f].tobytes(), float(fstate[_k.F_SINCE + f]),
                               bool(istate[_k.I_REPORTED + f])]
        self._latest = float(fstate[_k.F_LATEST])
        self._released_t = float(fstate[_k.F_RELEASED])
        items = [b[3] for b in buffered]
        items += samples[i0:i0 + k]
        nbuf = int(istate[_k.I_NBUF])
        heap: list[tuple[float, int, int, Sample]] = []
        seq = self._seq
        for key in np.sort(heap_key[:nbuf] & _k.INDEX).tolist():
            if key < m:
                heap.append(buffered[key])
            else:
                sample = items[key]
                heap.append((sample.t, 0 if type(sample) is ImuSample else 1, next(seq),
                             sample))
        heapq.heapify(heap)
        self._heap = heap
        self._dispatch(items, ops[:istate[_k.I_NOPS]].tolist(), out)
        return k

    def _dispatch(self, items: list[Sample], ops: list[int], out: list[BaseState]) -> None:
        """Hand ``items`` to the estimator as ``ops`` say (``_release`` with the order known)."""
        feed = self._feed
        for j in ops:
            if j < 0:
                self._emit(out)
            else:
                feed(items[j])

    def _feed(self, sample: Sample) -> bool:
        """Hand one released sample to the estimator; return whether it was an IMU sample."""
        kind = type(sample)
        if kind is ImuSample:
            if not self.health.stats.waiting or self._at_rest(sample):
                self.estimator.process_imu(sample)
                self.stats.processed['imu'] += 1
            self._last_imu_t = sample.t
            return True
        if kind is JointSample:
            if not self.health.stats.waiting or self._at_rest(sample):
                self.estimator.process_joints(sample)
                self.stats.processed['joints'] += 1
        else:
            self.estimator.process_wrench(sample)
            self.stats.processed[sample.foot] += 1
        return False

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
        feed = self._feed
        tick = False
        while heap and heap[0][0] <= watermark:
            t, _, _, sample = heapq.heappop(heap)
            self._released_t = t
            if feed(sample):
                tick = True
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
