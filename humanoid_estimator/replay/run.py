"""Replay a bag through an estimator: bag -> samples -> Pipeline -> estimates (and an output bag).

This is the reusable API behind ``humanoid-estimator replay``, the tests and the benchmarks::

    result = run_bag('bags/walk', load_config('config/talos.yaml'), 'ins', out_bag='out/walk')
    print(result.metrics['ate_rmse_m'], result.timing.summary()['realtime_factor'])

Input (topic names from the config): ``imu.topic`` (sensor_msgs/Imu) and
``joint_states.topic`` (sensor_msgs/JointState) are required; a missing
``feet.{left,right}.wrench_topic`` is a warning and the replay runs without that foot. Messages are
read once, in bag log-time order (the order a live node would have received them), decoded by
``replay.cdr`` (rosbags for anything unusual), converted with ``core.convert`` and pushed into
``core.pipeline.Pipeline``, which releases them to the estimator in header-stamp order within
``time.tolerance`` and counts late and duplicate stamps, exactly as in the node. A message that
cannot be converted (NaN/Inf, mismatched arrays, saturation, absurd force) is counted as a
rejection; a JointState lacking a configured joint stops the replay with a BagError naming the
joint(s).

Output bag (MCAP, rosbag2 directory; log time = header stamp):

- ``output.topic`` (default ``/estimator/odom``), nav_msgs/Odometry, one per IMU tick:
  header.frame_id = ``output.frame_id`` (``odom``), child_frame_id = ``base_frame``, pose and
  its covariance (position, rotation about the odom axes), twist and its covariance in the base
  (child) frame (``core.convert.odometry_values``).
- ``/estimator/contacts/left`` and ``/estimator/contacts/right`` (:data:`CONTACT_TOPIC`),
  std_msgs/Bool: the estimated contact state, written at the first tick and on every change
  (Bool has no header: the log time is the tick's stamp; the state holds until the next one).
- ``/estimator/imu_bias`` (:data:`BIAS_TOPIC`), sensor_msgs/Imu, at most every
  :data:`BIAS_PERIOD` s: estimated gyro bias in angular_velocity, accelerometer bias in
  linear_acceleration [rad/s, m/s^2, IMU frame], mirroring ``bags.TRUE_IMU_BIAS_TOPIC``;
  orientation_covariance[0] = -1 (REP-145: no orientation).

Ground truth (scoring only) is collected in the same pass: ``ground_truth.topic``,
``bags.TRUE_CONTACT_TOPIC`` and ``bags.TRUE_IMU_BIAS_TOPIC`` (see ``replay.groundtruth``).

Speed: the bag is read in batches (``bags.read_batches``: an MCAP chunk at a time), and within a
batch the plain messages of each topic (same byte layout, frame and joint names as the topic's
first message, values in range) are decoded and converted together with numpy (:class:`_Bulk`,
``cdr.Layout``); only the others take the per-message path, at their place in the bag order, so
the samples, counters, warnings and output are those of decoding message by message (a test
compares both). A batch decoded in bulk throughout is handed to the pipeline at once
(``Pipeline.push_many``), its stream intervals tracked with numpy, unless one of its samples ends
a gap (then message by message, for the warnings' order). The estimates are copied into the
estimate log once per batch, and written to the output bag in blocks. On a large bag with an
idle core (:func:`_spare_core`), a forked reader process reads and bulk-decodes a few batches
ahead and a forked writer process writes the output bag, while this process converts, feeds the
pipeline and scores; ``Timing`` counts their CPU time too.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import math
import mmap
import multiprocessing
import os
import pickle
import queue
import shutil
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from rosbags.rosbag2 import Reader

from humanoid_estimator import bags
from humanoid_estimator.core.config import Config
from humanoid_estimator.core.convert import (
    JointStateConverter,
    WrenchConverter,
    imu_sample,
    stamp_to_sec,
)
from humanoid_estimator.core.errors import (
    BagError,
    JointNameError,
    MeasurementError,
    NonFiniteError,
)
from humanoid_estimator.core.estimator import Estimator, EstimatorStats, make_estimator
from humanoid_estimator.core.measurements import (
    BaseState,
    ImuSample,
    JointSample,
    WrenchSample,
)
from humanoid_estimator.core.pipeline import STREAMS, Pipeline, PipelineStats
from humanoid_estimator.core.robot import FEET, RobotModel
from humanoid_estimator.replay import cdr
from humanoid_estimator.replay.groundtruth import Truth, TruthRecorder
from humanoid_estimator.replay.metrics import Estimates, evaluate

CONTACT_TOPIC = '/estimator/contacts/{foot}'
BIAS_TOPIC = '/estimator/imu_bias'
BIAS_PERIOD = 0.01   # [s] between estimated-bias messages

EventSink = Callable[[str, str], None]

# Topic roles in the read loop (inputs first, then the ground truth: role >= _TRUTH).
_IMU, _JOINTS, _WRENCH, _TRUTH, _CONTACT, _BIAS = range(6)

# Decode plain messages a batch at a time (``_Bulk``); False sends every message the
# per-message way (the tests compare both).
_BULK = True
# Hand the pipeline a batch's samples at once (``Pipeline.push_many``) when all of them were
# decoded in bulk; False pushes them one by one (the tests compare both).
_BATCH = True
# Bags with at least this many messages are read, and their output written, by helper
# processes when a core is spare (for small ones, forking costs more than it saves).
_HELPER_MESSAGES = 20_000
_PIPE_BYTES = 1 << 20   # capacity asked for the reader's pipe [bytes] (Linux's default limit)


@dataclass
class BagSummary:
    """What a bag holds, from its metadata.

    Attributes:
        topics: Topic -> (message type, message count).
        duration_s: Log-time span [s].
        messages: Total message count.

    """

    topics: dict[str, tuple[str, int]]
    duration_s: float
    messages: int


def bag_summary(path: str | Path) -> BagSummary:
    """Return the topics, counts and duration of a rosbag2 bag.

    Raises:
        BagError: The bag cannot be opened (missing, not a rosbag2 directory, corrupt).

    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'bag not found: {path}')
    try:
        with Reader(path) as reader:
            topics: dict[str, tuple[str, int]] = {}
            for c in reader.connections:
                _, count = topics.get(c.topic, (c.msgtype, 0))
                topics[c.topic] = (c.msgtype, count + c.msgcount)
            messages = reader.message_count
            duration = reader.duration * 1e-9 if messages else 0.0
    except Exception as err:  # rosbags raises several types for a broken bag
        raise BagError(f'cannot open bag {path}: {err}') from err
    return BagSummary(topics, duration, messages)


@dataclass
class Gap:
    """A stretch without samples on one stream.

    Attributes:
        stream: 'imu', 'joints', 'left' or 'right'.
        start: Stamp of the last sample before the gap [s].
        duration: Length of the gap [s] (to the bag's end when the stream never resumed).
        resumed: False when the stream stopped for good.
        sigma_position: sqrt(trace) of the position covariance [m] at the start and end.
        sigma_yaw: Yaw standard deviation [rad] at the start and end.
        sigma_velocity: sqrt(trace) of the linear-velocity covariance [m/s] at the start and
            end.

    """

    stream: str
    start: float
    duration: float
    resumed: bool = True
    sigma_position: tuple[float, float] | None = None
    sigma_yaw: tuple[float, float] | None = None
    sigma_velocity: tuple[float, float] | None = None

    def as_dict(self) -> dict[str, object]:
        """Return the gap as JSON-ready data."""
        return {'stream': self.stream, 'start_s': self.start, 'duration_s': self.duration,
                'resumed': self.resumed,
                'sigma_position_m': list(self.sigma_position) if self.sigma_position else None,
                'sigma_yaw_rad': list(self.sigma_yaw) if self.sigma_yaw else None,
                'sigma_velocity_mps': (list(self.sigma_velocity) if self.sigma_velocity
                                       else None)}


@dataclass
class Timing:
    """Compute time of a replay.

    Attributes:
        tick_ns: Estimator work per IMU tick that produced an estimate [ns]: propagation, the
            joint and wrench updates applied at that tick, and building the estimate (ticks
            spent initialising, which only accumulate samples, are left out).
        wall_s: Wall time of the whole replay, bag I/O and output included [s].
        cpu_s: CPU time over the replay [s], of this process and of the helper processes
            when there are (less sensitive than wall time to other processes sharing the
            machine).
        bag_duration_s: Log-time span of the bag [s].
        stages: Wall time per stage of this (main) thread [s], summing to ``wall_s``: setup
            (model, estimator), read (bag I/O; with a reader process, waiting for it and
            receiving its batches), decode (CDR, including the bulk decoding of plain messages
            when done here), convert (messages to samples), estimate (pipeline and
            estimator), write (estimate log and output bag), score.
        reader: With a reader process: its CPU time, and its wall time reading and decoding
            [s] ('cpu_s', 'read_s', 'decode_s'), overlapped with the stages; else None.
        cpu_main_s: CPU time of the replaying thread alone [s] (with helper processes, what
            the replay costs the core it runs on; NaN when not measured).
        writer_cpu_s: With a writer process: its CPU time [s], overlapped; else None.

    """

    tick_ns: np.ndarray
    wall_s: float
    cpu_s: float
    bag_duration_s: float
    stages: dict[str, float]
    reader: dict[str, float] | None = None
    cpu_main_s: float = math.nan
    writer_cpu_s: float | None = None

    def summary(self) -> dict[str, object]:
        """Return median / p99 / max tick time [us] and the speed relative to real time."""
        ticks = self.tick_ns * 1e-3
        stats = ({'tick_median_us': float(np.median(ticks)),
                  'tick_p99_us': float(np.percentile(ticks, 99)),
                  'tick_mean_us': float(np.mean(ticks)),
                  'tick_max_us': float(np.max(ticks))} if ticks.size else
                 {'tick_median_us': None, 'tick_p99_us': None, 'tick_mean_us': None,
                  'tick_max_us': None})
        return {**stats, 'ticks': int(ticks.size), 'wall_s': self.wall_s, 'cpu_s': self.cpu_s,
                'bag_duration_s': self.bag_duration_s,
                'realtime_factor': (self.bag_duration_s / self.wall_s
                                    if self.wall_s > 0 else None),
                'realtime_factor_cpu': (self.bag_duration_s / self.cpu_s
                                        if self.cpu_s > 0 else None),
                'cpu_main_s': self.cpu_main_s,
                'stages_s': dict(self.stages),
                'reader_process_s': dict(self.reader) if self.reader else None,
                'writer_process_cpu_s': self.writer_cpu_s}


@dataclass
class ReplayResult:
    """Everything a replay produced.

    Attributes:
        bag: The input bag.
        estimator: Estimator name.
        estimates: One row per IMU tick.
        truth: Ground truth, or None when the bag has none.
        metrics: ``replay.metrics.evaluate`` output, or None without ground truth.
        pipeline: Pipeline counters (received, processed, late, duplicate, rejected...).
        estimator_stats: Accepted and gated updates per group, events.
        timing: Compute time.
        longest_gap: Longest interval between samples per stream [s].
        gaps: Every gap longer than ``time.stream_timeout``, with the covariance growth.
        warnings: Warnings and notes raised during the replay, as (level, message).
        streams: Streams the replay ran on (a missing foot topic leaves one out).
        out_bag: The output bag, or None.
        non_finite_estimates: Estimates with NaN/Inf that were not written or scored.

    """

    bag: Path
    estimator: str
    estimates: Estimates
    truth: Truth | None
    metrics: dict[str, object] | None
    pipeline: PipelineStats
    estimator_stats: EstimatorStats
    timing: Timing
    longest_gap: dict[str, float]
    gaps: list[Gap]
    warnings: list[tuple[str, str]]
    streams: tuple[str, ...]
    out_bag: Path | None
    non_finite_estimates: int = 0

    def report(self) -> dict[str, object]:
        """Return the JSON-ready report: metrics, counters, gaps and timing."""
        st = self.estimator_stats
        return {
            'bag': str(self.bag),
            'estimator': self.estimator,
            'streams': list(self.streams),
            'estimates': len(self.estimates),
            'metrics': self.metrics,
            'pipeline': self.pipeline.as_dict(),
            'estimator_stats': {
                'accepted': dict(st.accepted), 'rejected': dict(st.rejected),
                'isolated_rows': dict(st.isolated),
                'events': len(st.events),
                'first_events': [[t, text] for t, text in st.events[:20]],
            },
            'non_finite_estimates': self.non_finite_estimates,
            'longest_gap_s': dict(self.longest_gap),
            'gaps': [g.as_dict() for g in self.gaps],
            'timing': self.timing.summary(),
            'warnings': [f'{level}: {msg}' for level, msg in self.warnings],
            'out_bag': str(self.out_bag) if self.out_bag else None,
        }


class _TimedEstimator(Estimator):
    """Delegate to an estimator and time its work per IMU tick (perf_counter_ns)."""

    def __init__(self, inner: Estimator):
        # Estimator.__init__ is not called: this proxy holds no state of its own.
        self.inner = inner
        self.robot = inner.robot
        self.config = inner.config
        self.name = inner.name
        self.ticks: list[int] = []
        self.emitted: list[bool] = []     # per tick: an estimate came out of it
        self._clock = time.perf_counter_ns

    @property
    def stats(self) -> EstimatorStats:  # type: ignore[override]
        """Return the wrapped estimator's counters."""
        return self.inner.stats

    def process_imu(self, imu: ImuSample) -> None:
        """Propagate (timed as the start of a tick)."""
        t0 = self._clock()
        self.inner.process_imu(imu)
        self.ticks.append(self._clock() - t0)
        self.emitted.append(False)

    def process_joints(self, joints: JointSample) -> None:
        """Apply encoders (time added to the current tick)."""
        t0 = self._clock()
        self.inner.process_joints(joints)
        if self.ticks:
            self.ticks[-1] += self._clock() - t0

    def process_wrench(self, wrench: WrenchSample) -> None:
        """Apply a wrench (time added to the current tick)."""
        t0 = self._clock()
        self.inner.process_wrench(wrench)
        if self.ticks:
            self.ticks[-1] += self._clock() - t0

    def estimate(self) -> BaseState | None:
        """Return the estimate (time added to the current tick)."""
        t0 = self._clock()
        state = self.inner.estimate()
        if self.ticks:
            self.ticks[-1] += self._clock() - t0
            if state is not None:
                self.emitted[-1] = True
        return state

    def reset(self) -> None:
        """Reset the wrapped estimator."""
        self.inner.reset()


# Columns of the estimate log (one row per tick).
_COLS = {'t': (0, 1), 'position': (1, 4), 'quaternion': (4, 8), 'linear_velocity': (8, 11),
         'angular_velocity': (11, 14), 'pose_covariance': (14, 50),
         'twist_covariance': (50, 86), 'gyro_bias': (86, 89), 'accel_bias': (89, 92)}
_NCOLS = 92
_NCHECK = 86   # columns that must be finite (t to twist covariance)


class _EstimateLog:
    """Copy estimates into one preallocated array, a batch of them at a time.

    Besides the values, it keeps what the output bag needs to write the estimates later as if
    one by one: whether a row had biases, and the feet (in the estimate's order) of its
    contact dict, stored once per change of that key tuple.

    Args:
        capacity: Rows to allocate (the log doubles when more come).
        feet: Feet of the contact columns.
        shared: Allocate the arrays in shared memory, so that a writer process forked after
            this reads the rows in place (:class:`_Writer`); ``shared`` turns False when the
            log has to grow (the new arrays are this process's own).

    """

    def __init__(self, capacity: int, feet: tuple[str, ...], shared: bool = False):
        self.n = 0
        self.feet = feet
        self.cap = cap = max(capacity, 16)
        self.shared = shared
        if shared:
            nf = len(feet)
            memory = mmap.mmap(-1, cap * (8 * _NCOLS + nf + 1))
            self.rows = np.frombuffer(memory, np.float64, cap * _NCOLS).reshape(cap, _NCOLS)
            self.rows[:] = np.nan
            self.contacts = np.frombuffer(memory, bool, cap * nf, 8 * _NCOLS * cap).reshape(
                cap, nf)
            self.has_bias = np.frombuffer(memory, bool, cap, (8 * _NCOLS + nf) * cap)
        else:
            self.rows = np.full((cap, _NCOLS), np.nan)
            self.contacts = np.zeros((cap, len(feet)), dtype=bool)
            self.has_bias = np.zeros(cap, dtype=bool)
        self.contact_keys: list[tuple[int, tuple[str, ...]]] = []   # (first row, feet)
        self._keys: tuple[str, ...] | None = None

    def _grow(self) -> None:
        self.shared = False
        self.cap *= 2
        rows = np.full((self.cap, _NCOLS), np.nan)
        rows[:self.n] = self.rows[:self.n]
        contacts = np.zeros((self.cap, len(self.feet)), dtype=bool)
        contacts[:self.n] = self.contacts[:self.n]
        has_bias = np.zeros(self.cap, dtype=bool)
        has_bias[:self.n] = self.has_bias[:self.n]
        self.rows, self.contacts, self.has_bias = rows, contacts, has_bias

    def extend(self, states: list[BaseState]) -> int:
        """Copy estimates, a few numpy calls for all of them; return how many were dropped.

        An estimate is dropped (nothing of it kept) when the sum of its t, state and
        covariance values is not finite (NaN, Inf, or so large that the sum overflows): the
        test of copying them one by one, row by row. The estimates must not change after
        they were returned (the pipeline hands out several at once anyway).
        """
        m = len(states)
        if not m:
            return 0
        while self.n + m > self.cap:
            self._grow()
        block = np.empty((m, _NCHECK))
        block[:, 0] = [s.t for s in states]
        block[:, 1:4] = [s.position for s in states]
        block[:, 4:8] = [s.quaternion for s in states]
        block[:, 8:11] = [s.linear_velocity for s in states]
        block[:, 11:14] = [s.angular_velocity for s in states]
        block[:, 14:50] = np.reshape([s.pose_covariance for s in states], (m, 36))
        block[:, 50:86] = np.reshape([s.twist_covariance for s in states], (m, 36))
        # The row sums in the order of a 1-D sum of each row (pairwise, row by row).
        finite = np.isfinite(block.sum(axis=1))
        if not finite.all():
            keep = np.flatnonzero(finite)
            block = block[keep]
            states = [states[i] for i in keep.tolist()]
        k = len(states)
        n0 = self.n
        self.rows[n0:n0 + k, :_NCHECK] = block
        has_bias = self.has_bias
        rows = self.rows
        gyro = [s.gyro_bias for s in states]
        accel = [s.accel_bias for s in states]
        if k and not any(g is None for g in gyro) and not any(a is None for a in accel):
            rows[n0:n0 + k, 86:89] = gyro
            rows[n0:n0 + k, 89:92] = accel
            has_bias[n0:n0 + k] = True
        else:
            for i, (g, a) in enumerate(zip(gyro, accel, strict=True)):
                if g is not None:
                    rows[n0 + i, 86:89] = g
                if a is not None:
                    rows[n0 + i, 89:92] = a
                has_bias[n0 + i] = g is not None and a is not None
        last = self._keys
        feet = self.feet
        flags = []
        for i, s in enumerate(states):
            contacts = s.contacts
            keys = tuple(contacts)
            if keys != last:
                last = keys
                self.contact_keys.append((n0 + i, keys))
            flags.append([contacts.get(foot, False) for foot in feet])
        self._keys = last
        if k:
            self.contacts[n0:n0 + k] = np.array(flags, dtype=bool).reshape(k, len(feet))
        self.n = n0 + k
        return m - k

    def build(self) -> Estimates:
        rows = self.rows[:self.n]
        a = {k: rows[:, i:j] for k, (i, j) in _COLS.items()}
        has_bias = bool(np.any(np.isfinite(a['gyro_bias'])))
        return Estimates(
            rows[:, 0].copy(), a['position'].copy(), a['quaternion'].copy(),
            a['linear_velocity'].copy(), a['angular_velocity'].copy(),
            a['pose_covariance'].reshape(-1, 6, 6).copy(),
            a['twist_covariance'].reshape(-1, 6, 6).copy(),
            {f: self.contacts[:self.n, k].copy() for k, f in enumerate(self.feet)},
            a['gyro_bias'].copy() if has_bias else None,
            a['accel_bias'].copy() if has_bias else None)


# Odometry values in message order, as columns of the estimate log.
_ODOM_COLUMNS = np.r_[1:8, 14:50, 8:14, 50:86]


class _OutputBag:
    """Write estimates into an MCAP bag (topics in the module docstring).

    The estimates are taken from the log in blocks of :attr:`BLOCK` rows (and the rest at the
    end) and serialised with numpy; the messages, their order and their log times are those
    of writing each estimate as it came (odometry, then the contact changes in the estimate's
    foot order, then the bias when due).
    """

    BLOCK = 4096

    def __init__(self, path: Path, config: Config, robot: RobotModel):
        self.writer = bags.BagWriter(path)
        self.writer.__enter__()
        self.encode = cdr.OdometryEncoder(config['output.frame_id'], robot.base_frame)
        self.topics = [(config['output.topic'], bags.ODOMETRY), (BIAS_TOPIC, bags.IMU)] + [
            (CONTACT_TOPIC.format(foot=foot), bags.BOOL) for foot in FEET]
        self.contact: dict[str, bool] = {}
        self.last_bias_t = -math.inf
        self.written = 0
        T = self.writer.msg
        V3 = T('geometry_msgs/msg/Vector3')
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0
        zero = V3(x=0.0, y=0.0, z=0.0)
        template = self.writer._store.serialize_cdr(T(bags.IMU)(
            header=T('std_msgs/msg/Header')(stamp=T('builtin_interfaces/msg/Time')(
                sec=0, nanosec=0), frame_id=robot.imu_frame),
            orientation=T('geometry_msgs/msg/Quaternion')(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=no_orientation, angular_velocity=zero,
            angular_velocity_covariance=np.zeros(9), linear_acceleration=zero,
            linear_acceleration_covariance=np.zeros(9)), bags.IMU)
        layout = cdr.imu_layout(template)
        assert layout is not None
        self.bias_template = np.frombuffer(template, np.uint8)
        self.bias_at = layout.values

    def flush(self, log: _EstimateLog, final: bool = False) -> None:
        """Write the logged estimates not written yet (a whole block of them unless final)."""
        block = _block(self, log, final)
        if block is not None:
            self.write_block(block)

    def write_block(self, block: _Block) -> None:
        """Write a block of the estimate log."""
        n0, n1 = block.n0, block.n0 + block.rows.shape[0]
        rows = block.rows
        m = n1 - n0
        ns = np.rint(rows[:, 0] * 1e9).astype(np.int64)
        sec, nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        if sec.min() < -2**31 or sec.max() >= 2**31:
            raise BagError(f'estimate stamp {rows[0, 0]} s does not fit a ROS time')
        odom = self.encode.many(sec, nanosec, rows[:, _ODOM_COLUMNS])
        # Events: (row, rank within the row, topic, payload); rank 0 odometry, 1 + k the k-th
        # foot of the estimate's contact dict, 9 the bias.
        ev_row = [np.arange(m)]
        ev_rank = [np.zeros(m, dtype=np.int64)]
        ev_topic = [np.zeros(m, dtype=np.int64)]
        payloads: list[Any] = [odom]
        starts = [r for r, _ in block.contact_keys]
        for k, foot in enumerate(FEET):
            present = np.zeros(m, dtype=bool)
            rank = np.zeros(m, dtype=np.int64)
            for j, (first, keys) in enumerate(block.contact_keys):
                last = starts[j + 1] if j + 1 < len(starts) else n1
                lo, hi = max(first, n0) - n0, min(last, n1) - n0
                if hi > lo and foot in keys:
                    present[lo:hi] = True
                    rank[lo:hi] = 1 + keys.index(foot)
            idx = np.flatnonzero(present)
            if not idx.size:
                continue
            state = block.contacts[idx, k]
            prev = np.empty(idx.size, dtype=np.int8)
            prev[0] = -1 if foot not in self.contact else int(self.contact[foot])
            prev[1:] = state[:-1]
            changed = idx[state.astype(np.int8) != prev]
            self.contact[foot] = bool(state[-1])
            ev_row.append(changed)
            ev_rank.append(rank[changed])
            ev_topic.append(np.full(changed.size, 2 + k, dtype=np.int64))
            payloads.append([cdr.encode_bool(bool(v)) for v in block.contacts[changed, k]])
        due = []
        last = self.last_bias_t
        t = rows[:, 0].tolist()
        for i in np.flatnonzero(block.has_bias).tolist():
            if t[i] - last >= BIAS_PERIOD - 1e-9:
                last = t[i]
                due.append(i)
        self.last_bias_t = last
        if due:
            b = np.asarray(due)
            ev_row.append(b)
            ev_rank.append(np.full(b.size, 9, dtype=np.int64))
            ev_topic.append(np.ones(b.size, dtype=np.int64))
            payloads.append(self._bias(sec[b], nanosec[b], rows[b]))
        row, rank, topic = (np.concatenate(x) for x in (ev_row, ev_rank, ev_topic))
        flat = [p for group in payloads for p in group]
        order = np.lexsort((rank, row))
        self.writer.write_cdr_many(self.topics, topic[order].tolist(),
                                   [flat[i] for i in order.tolist()], ns[row[order]].tolist())

    def _bias(self, sec: np.ndarray, nanosec: np.ndarray, rows: np.ndarray) -> list[bytes]:
        n = sec.size
        out = np.empty((n, self.bias_template.size), dtype=np.uint8)
        out[:] = self.bias_template
        out[:, 4:8] = sec.astype('<i4').view(np.uint8).reshape(n, 4)
        out[:, 8:12] = nanosec.astype('<u4').view(np.uint8).reshape(n, 4)
        at = self.bias_at
        out[:, at + 13 * 8:at + 16 * 8] = np.ascontiguousarray(
            rows[:, 86:89], dtype='<f8').view(np.uint8)
        out[:, at + 25 * 8:at + 28 * 8] = np.ascontiguousarray(
            rows[:, 89:92], dtype='<f8').view(np.uint8)
        return cdr.split_rows(out)

    def close(self) -> None:
        """Finish the bag."""
        self.writer.__exit__(None, None, None)

    def abort(self) -> None:
        """Close and remove the bag (a replay that failed leaves no half-written bag)."""
        try:
            self.close()
        finally:
            shutil.rmtree(self.writer.path, ignore_errors=True)


class _Block(NamedTuple):
    """Rows ``n0`` on of the estimate log, to be written (see :class:`_EstimateLog`)."""

    n0: int
    rows: np.ndarray
    contacts: np.ndarray
    has_bias: np.ndarray
    contact_keys: list[tuple[int, tuple[str, ...]]]


def _due(output: Any, log: _EstimateLog, final: bool) -> tuple[int, int] | None:
    """Take the range of rows ``output`` has not written (a whole block unless final), or None."""
    n0, n1 = output.written, log.n
    if n1 == n0 or (n1 - n0 < output.BLOCK and not final):
        return None
    output.written = n1
    return n0, n1


def _block(output: Any, log: _EstimateLog, final: bool) -> _Block | None:
    """Take the rows ``output`` has not written (a whole block unless final), or None."""
    due = _due(output, log, final)
    if due is None:
        return None
    n0, n1 = due
    return _Block(n0, log.rows[n0:n1].copy(), log.contacts[n0:n1].copy(),
                  log.has_bias[n0:n1].copy(), list(log.contact_keys))


class _Writer:
    """Write the output bag in a forked process, block by block of the estimate log.

    The writer reads the rows of a log in shared memory in place (only their range goes by
    pipe), those of any other log are sent. The bag, its messages and bytes are those of
    :class:`_OutputBag` in this process (it runs there); an error creating or writing the bag
    is raised by :meth:`close`. ``cpu_s`` is the writer's CPU time.

    Args:
        path: Output bag directory (must not exist).
        config: The config (output topic and frames).
        robot: The robot model (frames).
        log: The estimate log (created before this, so that shared memory is inherited).

    Raises:
        BagError: The bag exists already.

    """

    BLOCK = _OutputBag.BLOCK

    def __init__(self, path: Path, config: Config, robot: RobotModel, log: _EstimateLog):
        if path.exists():     # the writer would say so too, but only once replaying
            raise BagError(f'output bag {path} exists already')
        ctx = multiprocessing.get_context('fork')
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_writer_main, args=(child, path, config, robot, log),
                                 daemon=True)
        self._proc.start()
        child.close()
        self.path = path
        self.written = 0
        self.cpu_s = 0.0

    def _reply(self) -> Any:
        try:
            kind, value = self._conn.recv()
        except (EOFError, OSError) as err:
            self._proc.join()
            raise BagError(f'output bag {self.path}: the writer process stopped unexpectedly '
                           f'(exit code {self._proc.exitcode})') from err
        if kind == 'error':
            self._proc.join()
            raise value
        return value

    def flush(self, log: _EstimateLog, final: bool = False) -> None:
        """Send the logged estimates not written yet (a whole block of them unless final).

        A log in shared memory is read by the writer in place: only the range of rows and the
        contact keys are sent.
        """
        message: tuple[str, Any]
        if log.shared:
            due = _due(self, log, final)
            if due is None:
                return
            message = ('rows', (*due, list(log.contact_keys)))
        else:
            block = _block(self, log, final)
            if block is None:
                return
            message = ('block', block)
        try:
            self._conn.send(message)
        except OSError:         # the writer stopped: close() says why
            pass

    def close(self) -> None:
        """Finish the bag; raise what went wrong creating or writing it."""
        try:
            self._conn.send(('close', None))
        except OSError:         # the writer stopped: its reply says why
            pass
        self._reply()           # 'ready'
        self.cpu_s = self._reply()
        self._conn.close()
        self._proc.join()

    def abort(self) -> None:
        """Stop the writer and remove the bag."""
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join()
        self._conn.close()
        shutil.rmtree(self.path, ignore_errors=True)


def _writer_main(conn: Any, path: Path, config: Config, robot: RobotModel,
                 log: _EstimateLog) -> None:
    """Serve :class:`_Writer`: ('ready'|'error'), then blocks until 'close' -> ('done', cpu).

    A block comes whole ('block') or as a range of the rows of ``log`` ('rows': the log in
    shared memory, as the replay fills it).
    """
    cpu0 = time.process_time()
    try:
        out = _OutputBag(path, config, robot)
    except BaseException as err:
        _send_error(conn, err, f'output bag {path}')
        return
    try:
        conn.send(('ready', None))
        while True:
            kind, block = conn.recv()
            if kind == 'close':
                break
            if kind == 'rows':
                n0, n1, keys = block
                block = _Block(n0, log.rows[n0:n1], log.contacts[n0:n1], log.has_bias[n0:n1],
                               keys)
            out.write_block(block)
        out.close()
        conn.send(('done', time.process_time() - cpu0))
    except (EOFError, BrokenPipeError, ConnectionResetError):
        pass                    # the replay stopped (it failed or was interrupted)
    except BaseException as err:
        _send_error(conn, err, f'output bag {path}')
    finally:
        conn.close()


def _send_error(conn: Any, err: BaseException, where: str) -> None:
    """Send ('error', err) (a BagError naming ``where`` when err cannot be pickled)."""
    try:
        pickle.dumps(err)
    except Exception:
        err = BagError(f'{where}: {type(err).__name__}: {err}')
    with contextlib.suppress(OSError):
        conn.send(('error', err))


class _Progress:
    """A one-line progress bar on stderr, redrawn at most 10 times a second."""

    def __init__(self, total: int, enabled: bool, label: str, duration: float):
        self.total = max(total, 1)
        self.duration = duration
        self.t0: float | None = None
        self.enabled = enabled
        self.label = label
        self.start = time.perf_counter()
        self.next_draw = self.start
        self.shown = False
        self.width = 0

    def update(self, done: int, bag_time: float) -> None:
        now = time.perf_counter()
        if self.t0 is None:
            self.t0 = bag_time
        if not self.enabled or now < self.next_draw:
            return
        self.next_draw = now + 0.1
        frac = min(done / self.total, 1.0)
        width = 30
        filled = int(frac * width)
        elapsed = now - self.start
        eta = f'{elapsed * (1 - frac) / frac:5.1f} s' if frac > 0.02 else '  -- s'
        line = (f'\r{self.label} [{"#" * filled}{"." * (width - filled)}] '
                f'{100 * frac:5.1f}%  {bag_time - self.t0:7.2f} of {self.duration:.2f} s of '
                f'bag  elapsed {elapsed:5.1f} s  eta {eta} ')
        self.width = len(line)
        sys.stderr.write(line)
        sys.stderr.flush()
        self.shown = True

    def clear(self) -> None:
        if self.shown:
            sys.stderr.write('\r' + ' ' * self.width + '\r')
            sys.stderr.flush()
            self.shown = False


def _counter_text(counts: dict[str, int]) -> str:
    return ', '.join(f'{k} {v}' for k, v in counts.items())


def _rejection_reason(err: MeasurementError) -> str:
    if isinstance(err, NonFiniteError):
        return 'NaN/Inf'
    if isinstance(err, JointNameError):
        return 'arrays do not match the names'
    return str(err)


def _check_topics(bag: Path, summary: BagSummary, config: Config,
                  warn: EventSink) -> dict[str, str]:
    """Return foot -> wrench topic of the feet present; raise for a missing required topic."""
    if summary.messages == 0:
        raise BagError(f'bag {bag} is empty (no messages)')
    topics = summary.topics
    for key, msgtype in (('imu.topic', bags.IMU), ('joint_states.topic', bags.JOINT_STATE)):
        topic = config[key]
        if topic not in topics:
            raise BagError(f'bag {bag} has no topic {topic} (config {key}); it holds: '
                           f'{", ".join(sorted(topics)) or "nothing"}')
        if topics[topic][0] != msgtype:
            raise BagError(f'bag {bag}: topic {topic} is {topics[topic][0]}, expected {msgtype}')
        if topics[topic][1] == 0:
            raise BagError(f'bag {bag}: topic {topic} (config {key}) has no messages')
    feet: dict[str, str] = {}
    for foot in FEET:
        key = f'feet.{foot}.wrench_topic'
        topic = config[key]
        if topic not in topics or topics[topic][1] == 0:
            warn('warn', f'bag {bag} has no messages on {topic} (config {key}): replaying '
                         f'without the {foot} foot wrench')
            continue
        if topics[topic][0] != bags.WRENCH:
            raise BagError(f'bag {bag}: topic {topic} is {topics[topic][0]}, '
                           f'expected {bags.WRENCH}')
        feet[foot] = topic
    return feet


def _check_torques(bag: Path, topic: str, estimator: str) -> None:
    """Raise a BagError when the bag's first JointState carries no efforts (joint torques)."""
    for _, _, _, msg in bags.read_messages(bag, [topic]):
        if len(msg.effort) == 0:
            raise BagError(f'bag {bag}: {topic} carries no joint torques (JointState.effort is '
                           f'empty) and the {estimator} estimator needs them; use --estimator '
                           'ins')
        return


class _Gaps:
    """Track the interval between samples of each stream; record gaps over the timeout."""

    def __init__(self, streams: tuple[str, ...], timeout: float, emit: EventSink):
        self.timeout = timeout
        self.emit = emit
        self.last: dict[str, float] = {}
        self.longest: dict[str, float] = dict.fromkeys(streams, 0.0)
        self.gaps: list[Gap] = []

    def see(self, stream: str, t: float) -> None:
        prev = self.last.get(stream)
        if prev is None:
            self.last[stream] = t
            return
        if t <= prev:
            return              # out of order: the pipeline counts it
        dt = t - prev
        if dt > self.longest[stream]:
            self.longest[stream] = dt
        if dt > self.timeout:
            self.gaps.append(Gap(stream, prev, dt))
            self.emit('warn', f'{stream} stream silent for {dt:.3f} s from t={prev:.3f} s')
        self.last[stream] = t

    def see_many(self, streams: np.ndarray, t: np.ndarray) -> bool:
        """Track a batch of samples as :meth:`see` on each would; False when one ends a gap.

        Args:
            streams: Stream of each sample, as indices into ``core.pipeline.STREAMS``.
            t: Stamp of each sample [s].

        Returns:
            True when done; False, with nothing changed, when a sample ends a gap over the
            timeout (:meth:`see` then takes them one by one, its warnings in order).

        """
        kinds, first = np.unique(streams, return_index=True)
        updates = []
        for k in kinds[np.argsort(first)].tolist():
            stream = STREAMS[k]
            ts = t[streams == k]
            prev = self.last.get(stream)
            if prev is None:            # the first stamp of a stream: nothing to compare yet
                prev, ts = float(ts[0]), ts[1:]
            longest = self.longest[stream]
            if ts.size:
                # The last stamp before each sample (see() skips the out-of-order ones).
                last = np.maximum.accumulate(np.concatenate(([prev], ts)))
                dt = ts - last[:-1]
                if (dt > self.timeout).any():
                    return False
                longest = max(longest, float(dt.max()))
                prev = float(last[-1])
            updates.append((stream, prev, longest))
        for stream, prev, longest in updates:
            self.last[stream] = prev
            self.longest[stream] = longest
        return True

    def finish(self, streams: tuple[str, ...], est: Estimates) -> None:
        """Record streams that stopped before the end; fill every gap's covariance growth."""
        end = max(self.last.values()) if self.last else 0.0
        for stream in streams:
            last = self.last.get(stream)
            if last is None:
                self.emit('warn', f'{stream} stream had no usable sample')
            elif end - last > self.timeout:
                self.gaps.append(Gap(stream, last, end - last, resumed=False))
                self.emit('warn', f'{stream} stream stopped at t={last:.3f} s, '
                                  f'{end - last:.3f} s before the end of the bag')
        for gap in self.gaps:
            _gap_covariance(gap, est)


class _Converter:
    """Turn decoded input messages into samples; count and report the ones rejected."""

    def __init__(self, bag: Path, config: Config, robot: RobotModel, pipeline: Pipeline,
                 emit: EventSink):
        self.bag = bag
        self.robot = robot
        self.pipeline = pipeline
        self.emit = emit
        self.joints = JointStateConverter(robot)
        self.wrenches = {foot: WrenchConverter(robot, foot, config['feet.max_force'])
                         for foot in FEET}
        self.sat_gyro = config['imu.saturation_gyro']
        self.sat_accel = config['imu.saturation_accel']
        self.frame_warned = False
        self.reported: set[tuple[str, str]] = set()

    def __call__(self, topic: str, stream: str, msg: Any, log_time: int) -> Any:
        """Return the sample of ``msg`` on ``stream``, or None when it was rejected (counted).

        Raises:
            BagError: A JointState lacks a configured joint.

        """
        try:
            if stream == 'imu':
                sample = imu_sample(msg, self.sat_gyro, self.sat_accel)
                if not self.frame_warned and msg.header.frame_id not in (
                        '', self.robot.imu_frame):
                    self.frame_warned = True
                    self.emit('warn', f'{topic}: header.frame_id {msg.header.frame_id!r} is '
                                      f'not the configured IMU frame {self.robot.imu_frame!r} '
                                      '(imu.frame); using the configured frame')
                return sample
            if stream == 'joints':
                try:
                    return self.joints(msg)
                except JointNameError as err:
                    self._missing_joints(topic, msg, err)
                    raise
            return self.wrenches[stream](msg)
        except MeasurementError as err:
            reason = _rejection_reason(err)
            self.pipeline.count_rejection(stream, reason)
            if (stream, reason) not in self.reported:
                self.reported.add((stream, reason))
                self.emit('warn', f'{topic}: message rejected ({reason}) at log time '
                                  f'{log_time * 1e-9:.3f} s; further ones are counted')
            return None

    def _missing_joints(self, topic: str, msg: Any, err: JointNameError) -> None:
        names = set(msg.name)
        missing = [j for j in self.robot.joint_names if j not in names]
        if missing:
            shown = ', '.join(missing[:8]) + (
                f' ... ({len(missing)} in all)' if len(missing) > 8 else '')
            raise BagError(f'bag {self.bag}: {topic} message at t='
                           f'{stamp_to_sec(msg.header.stamp):.3f} s lacks configured '
                           f'joint(s): {shown}') from err


_IMU_RATES = struct.Struct('<3d72x3d')   # angular_velocity, (its covariance), linear_acc.
_IMU_RATES_AT = 13 * 8                      # after orientation (4) and its covariance (9)
_WRENCH_VALUES = struct.Struct('<6d')


class _FastInputs:
    """Decode and convert the common, clean input messages in one step, without message objects.

    Each method returns the same sample as ``cdr`` decoding followed by ``_Converter``, or None
    whenever the message is anything but plain (unexpected frame, value not finite, saturated
    or beyond range, new joint-name list, short or big-endian payload): the caller then takes
    the general path, which converts it or counts and reports the rejection.

    Args:
        convert: The general converter (joint-name mapping, limits, frames).

    """

    def __init__(self, convert: _Converter):
        robot = convert.robot
        self.joints = convert.joints
        self.imu_frames = {b'', robot.imu_frame.encode()}
        self.sat_gyro = float(convert.sat_gyro)
        self.sat_accel = float(convert.sat_accel)
        self.feet = {foot: ({b'', c.sole_frame.encode()},
                            float(c.max_force) ** 2 * (1.0 - 1e-9))
                     for foot, c in convert.wrenches.items()}
        self.decode_joints = cdr.JointStateDecoder()
        self._names: tuple[str, ...] | None = None
        self._index: np.ndarray | None = None

    def imu(self, data: Any, stream: str) -> ImuSample | None:
        """Return the ImuSample of a sensor_msgs/Imu payload, or None (general path)."""
        try:
            sec, nanosec, frame, off = cdr.header_fields(data)
            gx, gy, gz, ax, ay, az = _IMU_RATES.unpack_from(
                data, cdr.align8(off) + _IMU_RATES_AT)
        except (cdr.CdrError, struct.error):
            return None
        sg, sa = self.sat_gyro, self.sat_accel
        # NaN and Inf fail these comparisons, so a True here also means finite.
        if not (frame in self.imu_frames and abs(gx) < sg and abs(gy) < sg and abs(gz) < sg
                and abs(ax) < sa and abs(ay) < sa and abs(az) < sa):
            return None
        return ImuSample(sec + nanosec * 1e-9, np.array((gx, gy, gz), dtype=float),
                         np.array((ax, ay, az), dtype=float))

    def wrench(self, data: Any, foot: str) -> WrenchSample | None:
        """Return the WrenchSample of a geometry_msgs/WrenchStamped payload, or None."""
        try:
            sec, nanosec, frame, off = cdr.header_fields(data)
            fx, fy, fz, tx, ty, tz = _WRENCH_VALUES.unpack_from(data, cdr.align8(off))
        except (cdr.CdrError, struct.error):
            return None
        frames, max_force2 = self.feet[foot]
        # A finite sum means finite values (an overflowing sum only sends it the long way);
        # a force near max_force is left to the general check.
        if not (frame in frames and math.isfinite(fx + fy + fz + tx + ty + tz)
                and fx * fx + fy * fy + fz * fz < max_force2):
            return None
        return WrenchSample(sec + nanosec * 1e-9, foot, np.array((fx, fy, fz), dtype=float),
                            np.array((tx, ty, tz), dtype=float))

    def joint_state(self, data: Any, stream: str) -> JointSample | None:
        """Return the JointSample of a sensor_msgs/JointState payload, or None."""
        try:
            msg = self.decode_joints(data)
        except cdr.CdrError:
            return None
        names = msg.name
        if names is not self._names:
            # A new name list: map it once through the general converter (which validates it).
            try:
                index = self.joints.indices(tuple(names))
            except JointNameError:
                return None
            self._names, self._index = names, index
        index = self._index
        pos, vel, eff = msg.position, msg.velocity, msg.effort
        n = len(names)
        if pos.size != n or vel.size != n or eff.size not in (0, n):
            return None
        q, v = pos[index], vel[index]
        tau = eff[index] if eff.size else None
        # A finite sum means every entry is finite; otherwise the general path decides.
        total = float(q.sum() + v.sum()) + (float(tau.sum()) if tau is not None else 0.0)
        if not math.isfinite(total):
            return None
        stamp = msg.header.stamp
        return JointSample(stamp.sec + stamp.nanosec * 1e-9, q, v, tau)


class _Sink:
    """Keep the estimates (and write them to the output bag); drop (and count) non-finite ones.

    Estimates are gathered as they come and copied into the log a batch at a time
    (:meth:`commit`, once per batch of the bag: one copy of many costs less than many copies).
    """

    def __init__(self, log: _EstimateLog, output: _OutputBag | _Writer | None):
        self.log = log
        self.output = output
        self.non_finite = 0
        self.pending: list[BaseState] = []

    def __call__(self, states: list[BaseState]) -> None:
        self.pending += states

    def commit(self) -> None:
        """Copy the gathered estimates into the log; send the output bag a full block."""
        if not self.pending:
            return
        log = self.log
        self.non_finite += log.extend(self.pending)
        self.pending = []
        output = self.output
        if output is not None and log.n - output.written >= output.BLOCK:
            output.flush(log)


class _TruthRows(TruthRecorder):
    """A TruthRecorder that also takes the rows of many messages at once."""

    def add_odometry_rows(self, rows: list[Any]) -> None:
        """Record rows (t, position 3, orientation xyzw 4, linear 3, angular 3)."""
        self._odom.extend(rows)

    def add_contact_rows(self, foot: str, rows: list[Any]) -> None:
        """Record rows (log time [s], in contact) of one foot."""
        self._contacts.setdefault(foot, []).extend(rows)

    def add_bias_rows(self, rows: list[Any]) -> None:
        """Record rows (t, gyro bias 3, accel bias 3)."""
        self._bias.extend(rows)


_NONE: tuple[np.ndarray, tuple[np.ndarray, ...]] = (np.zeros(0, dtype=np.int64), ())
# float64 words after the header: Imu angular_velocity, linear_acceleration (both, for the
# ground-truth bias); WrenchStamped force and torque; Odometry pose and twist (no covariance).
_WORDS = np.arange(6)
_IMU_RATES_WORDS = np.r_[13:16, 25:28]
_ODOM_TRUTH = np.r_[0:7, 43:49]


def _samples(kind: Any, *columns: Any) -> list[Any]:
    """Return ``kind`` NamedTuples made of the columns' items (array rows are views)."""
    return list(map(functools.partial(tuple.__new__, kind), zip(*columns, strict=True)))


class _Bulk:
    """Decode the plain messages of one topic in a batch at once, into sample columns.

    The layout (``cdr.Layout``) is taken from the topic's first message in the batch; the
    messages that repeat it byte for byte outside the stamp and the values, and whose values
    pass the same checks as :class:`_FastInputs`, give the very values (stamps, arrays) the
    per-message path would have made. The others are left to the per-message path, at their
    place in the bag order.

    Args:
        fast: The per-message fast path (frames, limits, joint mapping).

    """

    def __init__(self, fast: _FastInputs):
        self.fast = fast

    def inputs(self, role: int, stream: str, buf: bytes, arr: np.ndarray, start: np.ndarray,
               size: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """Return (positions into ``start``, sample columns) of the messages decoded in bulk.

        Columns: Imu (t, gyro, accel); WrenchStamped (t, force, torque); JointState (t, q, v,
        tau or nothing when the messages carry no efforts).
        """
        first = buf[int(start[0]):int(start[0] + size[0])]
        if role == _IMU:
            return self._imu(first, buf, arr, start, size)
        if role == _JOINTS:
            return self._joints(first, buf, arr, start, size)
        return self._wrench(first, stream, buf, arr, start, size)

    def _imu(self, first: bytes, buf: bytes, arr: np.ndarray, start: np.ndarray,
             size: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        fast = self.fast
        lay = cdr.imu_layout(first)
        if lay is None or lay.frame not in fast.imu_frames:
            return _NONE
        idx = np.flatnonzero(cdr.matching(buf, arr, start, size, lay))
        w = cdr.gather_f8(arr, start[idx] + lay.values, _IMU_RATES_WORDS)
        # NaN and Inf fail these comparisons: those messages go the general way.
        good = ((np.abs(w[:, :3]) < fast.sat_gyro).all(axis=1)
                & (np.abs(w[:, 3:]) < fast.sat_accel).all(axis=1))
        if not good.all():
            idx, w = idx[good], w[good]
        return idx, (cdr.gather_stamps(arr, start[idx]), w[:, :3], w[:, 3:])

    def _wrench(self, first: bytes, foot: str, buf: bytes, arr: np.ndarray, start: np.ndarray,
                size: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        frames, max_force2 = self.fast.feet[foot]
        lay = cdr.wrench_layout(first)
        if lay is None or lay.frame not in frames:
            return _NONE
        idx = np.flatnonzero(cdr.matching(buf, arr, start, size, lay))
        w = cdr.gather_f8(arr, start[idx] + lay.values, _WORDS)
        fx, fy, fz, tx, ty, tz = w.T
        # The fast path's own tests: a finite sum, the force below max_force.
        good = np.isfinite(fx + fy + fz + tx + ty + tz) & (fx * fx + fy * fy + fz * fz
                                                          < max_force2)
        if not good.all():
            idx, w = idx[good], w[good]
        return idx, (cdr.gather_stamps(arr, start[idx]), w[:, :3], w[:, 3:])

    def _joints(self, first: bytes, buf: bytes, arr: np.ndarray, start: np.ndarray,
                size: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        lay = cdr.joint_state_layout(first)
        if lay is None:
            return _NONE
        try:
            index = self.fast.joints.indices(lay.names)
        except JointNameError:
            return _NONE
        idx = np.flatnonzero(cdr.matching(buf, arr, start, size, lay))
        at = start[idx] + lay.values
        p0, v0, e0, ne = lay.arrays
        nj = index.size
        # One gather of q, v (and tau) side by side; each sample's arrays are row slices.
        w = cdr.gather_f8(arr, at, np.concatenate((p0 + index, v0 + index, e0 + index) if ne
                                                  else (p0 + index, v0 + index)))
        good = np.isfinite(w).all(axis=1)
        if not good.all():
            idx, w = idx[good], w[good]
        q, v = w[:, :nj], w[:, nj:2 * nj]
        tau = w[:, 2 * nj:] if ne else None
        t = cdr.gather_stamps(arr, start[idx])
        return idx, (t, q, v) if tau is None else (t, q, v, tau)

    def truth(self, role: int, buf: bytes, arr: np.ndarray, start: np.ndarray,
              size: np.ndarray, log_time: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (positions into ``start``, rows) of the ground truth decoded in bulk.

        Rows: odometry (t, position 3, orientation 4, linear 3, angular 3); contact (log time
        [s], state 0/1); bias (t, gyro 3, accel 3).
        """
        if role == _CONTACT:
            idx = np.flatnonzero((size == 5) & (arr[start] == 0) & (arr[start + 1] == 1))
            return idx, np.stack((log_time[idx] * 1e-9, arr[start[idx] + 4] != 0), axis=1)
        first = buf[int(start[0]):int(start[0] + size[0])]
        lay = cdr.odometry_layout(first) if role == _TRUTH else cdr.imu_layout(first)
        if lay is None:
            return _NONE[0], np.zeros((0, 1))
        idx = np.flatnonzero(cdr.matching(buf, arr, start, size, lay))
        w = cdr.gather_f8(arr, start[idx] + lay.values,
                          _ODOM_TRUTH if role == _TRUTH else _IMU_RATES_WORDS)
        return idx, np.hstack((cdr.gather_stamps(arr, start[idx])[:, None], w))


def _batch_columns(dec: _Decoded, topic_roles: list[tuple[int, str]], samples: list[Any]
                   ) -> tuple[list[Any], np.ndarray, np.ndarray, np.ndarray]:
    """Return the input samples of a batch decoded in bulk, in bag order, and their columns.

    Returns:
        The samples, their stamps [s], streams (indices into ``core.pipeline.STREAMS``) and
        wrench values (force, torque; zero for the other samples): ``Pipeline.push_many``'s
        arguments.

    """
    n = dec.which.size
    stamps = np.empty(n)
    streams = np.empty(n, dtype=np.int64)
    wrenches = np.zeros((n, 6))
    for k, pos, columns in dec.inputs:
        role, stream = topic_roles[k]
        stamps[pos] = columns[0]
        streams[pos] = STREAMS.index(stream)
        if role == _WRENCH:
            wrenches[pos, :3] = columns[1]
            wrenches[pos, 3:] = columns[2]
    visit = dec.visit
    return ([samples[i] for i in visit.tolist()], stamps[visit], streams[visit],
            wrenches[visit])


class _Decoded(NamedTuple):
    """A batch of the bag, decoded as far as it goes in bulk (see :func:`_decode`).

    Attributes:
        which: Topic index (into the replay's topic list) of each message (n,).
        log_time: Log time of each message [ns] (n,).
        visit: Positions the read loop visits, in bag order: every input message, and the
            ground-truth messages that need the per-message path.
        inputs: Per input topic with bulk-decoded messages: (topic index, positions, sample
            columns of ``_Bulk.inputs``).
        truth: Per ground-truth topic: (topic index, message count, positions of the rows
            decoded in bulk within the topic, rows, position -> index within the topic of the
            messages left to the per-message path).
        payloads: Position -> serialised bytes of the visited messages not decoded in bulk.

    """

    which: np.ndarray
    log_time: np.ndarray
    visit: np.ndarray
    inputs: list[tuple[int, np.ndarray, tuple[np.ndarray, ...]]]
    truth: list[tuple[int, int, np.ndarray, np.ndarray, dict[int, int]]]
    payloads: dict[int, bytes]


def _decode(batch: bags.RawBatch, topic_roles: list[tuple[int, str]],
            bulk: _Bulk | None) -> _Decoded:
    """Decode a batch's plain messages in bulk; keep the bytes of the others (None: all)."""
    buf = batch.buf
    arr = np.frombuffer(buf, np.uint8)
    n = batch.topic.size
    which = batch.topic
    visit = np.zeros(n, dtype=bool)
    done = np.zeros(n, dtype=bool)
    inputs, truth = [], []
    for k, (role, stream) in enumerate(topic_roles):
        pos = np.flatnonzero(which == k)
        if not pos.size:
            continue
        start, size = batch.start[pos], batch.size[pos]
        if role < _TRUTH:
            visit[pos] = True
            if bulk is not None:
                got, columns = bulk.inputs(role, stream, buf, arr, start, size)
                if got.size:
                    inputs.append((k, pos[got], columns))
                    done[pos[got]] = True
            continue
        if bulk is not None:
            got, rows = bulk.truth(role, buf, arr, start, size, batch.log_time[pos])
        else:
            got, rows = _NONE[0], np.zeros((0, 1))
        slow = np.ones(pos.size, dtype=bool)
        slow[got] = False
        local = np.flatnonzero(slow)
        visit[pos[local]] = True
        truth.append((k, int(pos.size), got, rows, dict(zip(pos[local].tolist(),
                                                            local.tolist(), strict=True))))
    payloads = {i: batch.payload(i) for i in np.flatnonzero(visit & ~done).tolist()}
    return _Decoded(which, batch.log_time, np.flatnonzero(visit), inputs, truth, payloads)


def _truth_rows(role: int, count: int, got: np.ndarray, rows: np.ndarray) -> list[Any]:
    """Return the list of ground-truth rows of one topic in a batch (None: not decoded yet)."""
    if not got.size:
        return [None] * count
    values = rows.tolist() if role != _CONTACT else list(zip(
        rows[:, 0].tolist(), (rows[:, 1] != 0).tolist(), strict=True))
    if got.size == count:
        return values
    out: list[Any] = [None] * count
    for i, row in zip(got.tolist(), values, strict=True):
        out[i] = row
    return out


def _roles(config: Config, summary: BagSummary, feet: dict[str, str]
           ) -> dict[str, tuple[int, str]]:
    """Return topic -> (role, stream or foot) of every topic the replay reads."""
    roles = {config['imu.topic']: (_IMU, 'imu'),
             config['joint_states.topic']: (_JOINTS, 'joints')}
    for foot, topic in feet.items():
        roles[topic] = (_WRENCH, foot)
    topics = summary.topics
    gt_topic = config['ground_truth.topic']
    if gt_topic in topics and topics[gt_topic][0] == bags.ODOMETRY:
        roles[gt_topic] = (_TRUTH, '')
    for foot in FEET:
        topic = bags.TRUE_CONTACT_TOPIC.format(foot=foot)
        if topic in topics and topics[topic][0] == bags.BOOL:
            roles[topic] = (_CONTACT, foot)
    if bags.TRUE_IMU_BIAS_TOPIC in topics and topics[bags.TRUE_IMU_BIAS_TOPIC][0] == bags.IMU:
        roles[bags.TRUE_IMU_BIAS_TOPIC] = (_BIAS, '')
    return roles


def run_bag(bag_path: str | Path, config: Config, estimator: str | Estimator = 'ins', *,
            robot: RobotModel | None = None, out_bag: str | Path | None = None,
            progress: bool = False, on_event: EventSink | None = None,
            max_truth_gap: float = 0.1, helpers: bool | None = None) -> ReplayResult:
    """Replay a bag through an estimator and score it against the bag's ground truth.

    Args:
        bag_path: rosbag2 directory (sqlite3 or MCAP storage).
        config: Estimator config (topics, frames, noise, time handling).
        estimator: Estimator name ('ins', 'dynamics') or a constructed estimator.
        robot: Robot model (built from the config when None; ignored with an estimator
            instance, whose model is used).
        out_bag: Directory of the output MCAP bag (must not exist), or None for no output.
        progress: Draw a progress bar on stderr.
        on_event: Called with (level, message) for warnings ('warn') and notes ('info') as they
            happen; they are also collected in ``ReplayResult.warnings``.
        max_truth_gap: Longest ground-truth interval interpolated across [s].
        helpers: Read and decode the bag, and write the output bag, in two helper processes
            overlapped with the estimation; None: when the bag is large
            (``_HELPER_MESSAGES``) and the machine has an idle core (``_spare_core``). The
            result is the same either way.

    Returns:
        The estimates, truth, metrics (None when the bag has no ground truth), counters,
        gaps and timing.

    Raises:
        BagError: The bag is missing, empty, corrupt or truncated, lacks the IMU or joint
            topic, has a topic of the wrong type, or a JointState lacks a configured joint.
        ModelError: The robot model cannot be built.

    """
    clock = time.perf_counter
    wall0 = clock()
    cpu0 = time.process_time()
    thread0 = time.thread_time()
    bag = Path(bag_path)
    events: list[tuple[str, str]] = []
    bars: list[_Progress] = []

    def emit(level: str, message: str) -> None:
        events.append((level, message))
        if on_event is not None:
            for bar in bars:
                bar.clear()       # the message gets its own line; the bar redraws after it
            on_event(level, message)

    summary = bag_summary(bag)
    feet = _check_topics(bag, summary, config, emit)
    if isinstance(estimator, Estimator):
        inner = estimator
        robot = inner.robot
    else:
        robot = robot or RobotModel(config)
        inner = make_estimator(estimator, robot, config)
    if inner.requires_torques:
        _check_torques(bag, config['joint_states.topic'], inner.name)
    timed = _TimedEstimator(inner)
    streams = ('imu', 'joints', *feet)
    pipeline = Pipeline(timed, config, streams=streams, on_event=emit)
    roles = _roles(config, summary, feet)
    convert = _Converter(bag, config, robot, pipeline, emit)
    truth_rec = _TruthRows()
    gaps = _Gaps(streams, float(config['time.stream_timeout']), emit)
    if helpers is None:
        helpers = summary.messages >= _HELPER_MESSAGES and _spare_core()
    output: _OutputBag | _Writer | None = None
    log = _EstimateLog(summary.topics[config['imu.topic']][1] + 16, FEET,
                       shared=helpers and out_bag is not None)
    if out_bag is not None:
        output = (_Writer(Path(out_bag), config, robot, log) if helpers else
                  _OutputBag(Path(out_bag), config, robot))
    sink = _Sink(log, output)
    bar = _Progress(sum(summary.topics[t][1] for t in roles), progress, f'replay {bag.name}',
                    summary.duration_s)
    bars.append(bar)
    decoders: dict[int, Callable[[Any], Any]] = {
        _IMU: cdr.decode_imu, _JOINTS: cdr.JointStateDecoder(), _WRENCH: cdr.decode_wrench,
        _TRUTH: cdr.decode_odometry, _CONTACT: cdr.decode_bool, _BIAS: cdr.decode_imu}
    fast = _FastInputs(convert)
    fast_paths: dict[int, Callable[[Any, str], Any]] = {
        _IMU: fast.imu, _JOINTS: fast.joint_state, _WRENCH: fast.wrench}
    topics = list(roles)
    topic_roles = [roles[t] for t in topics]
    bulk = _Bulk(fast) if _BULK else None
    t_decode = t_convert = t_estimate = t_write = 0.0
    count = 0
    setup_s = clock() - wall0
    loop0 = clock()
    source: _Reader | _LocalSource | None = None
    # Everything alive now (model, config, bag index, modules) lasts the whole replay: keep it
    # out of the cyclic collector's scans, which otherwise cost ~30 % of a tick on average.
    # (A caller that froze objects itself keeps them frozen.)
    thaw = gc.get_freeze_count() == 0
    gc.freeze()
    push = pipeline.push
    see = gaps.see
    kinds = {_IMU: ImuSample, _JOINTS: JointSample, _WRENCH: WrenchSample}
    try:
        source = (_Reader if helpers else _LocalSource)(bag, topics, topic_roles, bulk)
        for dec in source:
            c0 = clock()
            n = dec.which.size
            samples: list[Any] = [None] * n
            for k, pos, columns in dec.inputs:
                role, stream = topic_roles[k]
                t = columns[0].tolist()
                if role == _WRENCH:
                    columns = (columns[1], columns[2])
                    objs = _samples(WrenchSample, t, [stream] * len(t), *columns)
                elif role == _JOINTS and len(columns) == 3:
                    objs = _samples(JointSample, t, columns[1], columns[2], [None] * len(t))
                else:
                    objs = _samples(kinds[role], t, *columns[1:])
                for i, obj in zip(pos.tolist(), objs, strict=True):
                    samples[i] = obj
            truth_rows = {k: (_truth_rows(topic_roles[k][0], m, got, rows), local)
                          for k, m, got, rows, local in dec.truth}
            # A batch decoded in bulk throughout goes to the pipeline at once (unless a
            # sample of it ends a gap: the per-message loop then warns in order).
            columns = (_batch_columns(dec, topic_roles, samples)
                       if _BATCH and not dec.payloads else None)
            if columns is not None and not gaps.see_many(columns[2], columns[1]):
                columns = None
            c1 = clock()
            t_convert += c1 - c0
            t_side = 0.0      # general-path decoding, conversion and writing in this batch
            sample = None
            whichs = dec.which.tolist()
            payloads = dec.payloads
            visit = dec.visit.tolist()
            if columns is not None:
                visit = []      # nothing left for the per-message loop
                if columns[0]:
                    if bar.t0 is None:
                        bar.update(count, columns[0][0].t)
                    sink(pipeline.push_many(*columns))
                    sample = columns[0][-1]
            for i in visit:
                sample = samples[i]
                k = whichs[i]
                role, stream = topic_roles[k]
                if sample is None:
                    d0 = clock()
                    data = payloads[i]
                    # The per-message path: fast decoding and conversion in one step, else the
                    # general decoder (rosbags for anything unusual) and converter.
                    sample = fast_paths[role](data, stream) if role < _TRUTH else None
                    if sample is None:
                        topic = topics[k]
                        try:
                            msg = decoders[role](data)
                        except cdr.CdrError:
                            msg = _slow_decode(bag, topic, summary.topics[topic][0], role,
                                               data)
                        d1 = clock()
                        t_decode += d1 - d0
                        if role >= _TRUTH:
                            rows, local = truth_rows[k]
                            rows[local[i]] = _truth_row(role, msg, int(dec.log_time[i]))
                            d2 = clock()
                            t_convert += d2 - d1
                            t_side += d2 - d0
                            continue
                        sample = convert(topic, stream, msg, int(dec.log_time[i]))
                        d2 = clock()
                        t_convert += d2 - d1
                        t_side += d2 - d0
                        if sample is None:
                            continue
                    else:
                        d1 = clock()
                        t_decode += d1 - d0
                        t_side += d1 - d0
                see(stream, sample.t)
                states = push(sample)
                if states:
                    sink(states)
                if bar.t0 is None:
                    bar.update(count, sample.t)
            c2 = clock()
            t_estimate += c2 - c1 - t_side
            for k, (rows, _) in truth_rows.items():
                role, foot = topic_roles[k]
                if role == _TRUTH:
                    truth_rec.add_odometry_rows(rows)
                elif role == _CONTACT:
                    truth_rec.add_contact_rows(foot, rows)
                else:
                    truth_rec.add_bias_rows(rows)
            c3 = clock()
            t_convert += c3 - c2
            sink.commit()
            t_write += clock() - c3
            count += n
            if sample is not None:
                bar.update(count, sample.t)
        c0 = clock()
        states = pipeline.flush()
        c1 = clock()
        sink(states)
        sink.commit()
        t_estimate += c1 - c0
        t_write += clock() - c1
    except BaseException:
        bar.clear()
        if output is not None:
            output.abort()    # a replay that failed leaves no half-written bag behind
        raise
    finally:
        if source is not None:
            source.close()
        if thaw:
            gc.unfreeze()
    bar.clear()
    t_decode += source.decode_s
    if output is not None:
        c0 = clock()
        output.flush(log, final=True)
        if not isinstance(output, _Writer):
            _close(output)
        t_write += clock() - c0
    loop_s = clock() - loop0
    late = sum(pipeline.stats.late.values())
    if late:
        emit('warn', f'{late} sample(s) arrived later than time.tolerance '
                     f'({pipeline.tolerance * 1e3:.1f} ms) behind newer ones and were dropped '
                     f'({_counter_text(pipeline.stats.late)}); if the bag was recorded with '
                     'that much transport latency, raise time.tolerance')
    if sink.non_finite:
        emit('warn', f'{sink.non_finite} estimate(s) held NaN/Inf and were neither written '
                     'nor scored')

    estimates = log.build()
    gaps.finish(streams, estimates)
    truth = truth_rec.build()
    metrics = None
    if truth is not None and len(estimates):
        try:
            metrics = evaluate(estimates, truth, max_truth_gap)
        except ValueError as err:
            emit('warn', f'not scored: {err}')
    elif truth is None:
        emit('info', f'bag {bag} has no ground truth on {config["ground_truth.topic"]}: '
                     'not scored')
    if not len(estimates):
        emit('warn', 'the estimator produced no estimate (it never initialised)')
    t_close = 0.0
    if isinstance(output, _Writer):
        # The writer process finishes the bag while this one scored.
        c0 = clock()
        _close(output)
        t_close = clock() - c0
    wall = clock() - wall0
    stages = {'setup': setup_s, 'read': loop_s - t_decode - t_convert - t_estimate - t_write,
              'decode': t_decode, 'convert': t_convert, 'estimate': t_estimate,
              'write': t_write + t_close, 'score': wall - setup_s - loop_s - t_close}
    ticks = np.asarray(timed.ticks, dtype=float)[np.asarray(timed.emitted, dtype=bool)]
    reader_stats = source.stats if isinstance(source, _Reader) else None
    writer_cpu = output.cpu_s if isinstance(output, _Writer) else None
    timing = Timing(ticks, wall, time.process_time() - cpu0 + (
        reader_stats['cpu_s'] if reader_stats else 0.0) + (writer_cpu or 0.0),
        summary.duration_s, stages, reader_stats, time.thread_time() - thread0, writer_cpu)
    return ReplayResult(
        bag=bag, estimator=inner.name, estimates=estimates, truth=truth, metrics=metrics,
        pipeline=pipeline.stats, estimator_stats=inner.stats, timing=timing,
        longest_gap=gaps.longest, gaps=gaps.gaps, warnings=events, streams=streams,
        out_bag=Path(out_bag) if out_bag is not None else None,
        non_finite_estimates=sink.non_finite)


class _LocalSource:
    """Read and decode the bag batch by batch in this thread (see :class:`_Reader`)."""

    BATCH = 8192    # messages per batch at most (fewer numpy calls per message than smaller)

    def __init__(self, bag: Path, topics: list[str], topic_roles: list[tuple[int, str]],
                 bulk: _Bulk | None):
        self._batches = bags.read_batches(bag, topics, self.BATCH)
        self.topic_roles = topic_roles
        self.bulk = bulk
        self.decode_s = 0.0       # [s] spent decoding (the rest of the wait is reading)

    def __iter__(self) -> Iterator[_Decoded]:
        clock = time.perf_counter
        for batch in self._batches:
            c0 = clock()
            decoded = _decode(batch, self.topic_roles, self.bulk)
            self.decode_s += clock() - c0
            yield decoded

    def close(self) -> None:
        self._batches.close()


class _Reader:
    """Read and decode the bag in a forked process, a batch ahead of the replay.

    Reading (zstd, record parsing) and bulk decoding then run on another core while this
    process converts, estimates and writes. Batches arrive in bag order; an error of the reader
    is raised here when the replay reaches the batch it stopped at, as if read in this process.
    ``stats`` holds the reader's CPU, read and decode times once the bag is done.
    """

    AHEAD = 16   # batches received ahead of the replay at most (bounds the memory)

    def __init__(self, bag: Path, topics: list[str], topic_roles: list[tuple[int, str]],
                 bulk: _Bulk | None):
        ctx = multiprocessing.get_context('fork')
        self._conn, child = ctx.Pipe(duplex=False)
        _widen_pipe(child)
        self._proc = ctx.Process(target=_reader_main, args=(child, bag, topics, topic_roles,
                                                            bulk), daemon=True)
        self._proc.start()
        child.close()
        self.bag = bag
        self.decode_s = 0.0       # decoding in this process: none
        self.stats: dict[str, float] | None = None
        # A thread receives the batches (waiting on the pipe without the GIL), so the reader
        # never waits for the replay to ask for the next one.
        self._queue: queue.Queue[tuple[str, Any]] = queue.Queue(self.AHEAD)
        self._stop = threading.Event()
        self._pump = threading.Thread(target=self._receive, name='bag-reader', daemon=True)
        self._pump.start()

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                item = self._conn.recv()
            except (EOFError, OSError):
                item = ('died', self._proc.exitcode)
            while not self._stop.is_set():
                try:
                    self._queue.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if item[0] != 'batch':
                return

    def __iter__(self) -> Iterator[_Decoded]:
        while True:
            kind, value = self._queue.get()
            if kind == 'batch':
                yield value
            elif kind == 'error':
                raise value
            elif kind == 'died':
                self._proc.join()
                raise BagError(f'bag {self.bag}: the reader process stopped unexpectedly '
                               f'(exit code {self._proc.exitcode})')
            else:
                self.stats = value
                return

    def close(self) -> None:
        self._stop.set()
        if self._proc.is_alive():
            self._proc.terminate()
        self._pump.join()
        self._conn.close()
        self._proc.join()


def _widen_pipe(conn: Any) -> None:
    """Let the reader's pipe hold two batches (Linux; elsewhere, or if refused, it stays as is).

    Through the default 64 KiB a batch (~0.5 MB) crosses in many reads, for each of which the
    receiving thread has to take the GIL back from the replay, while the reader waits on the
    full pipe; the replay then waits for batches (measured on the walk bag: ~60 ms less).
    """
    try:
        import fcntl  # POSIX only
    except ImportError:
        return
    with contextlib.suppress(AttributeError, OSError):
        fcntl.fcntl(conn.fileno(), fcntl.F_SETPIPE_SZ, _PIPE_BYTES)


def _reader_main(conn: Any, bag: Path, topics: list[str], topic_roles: list[tuple[int, str]],
                 bulk: _Bulk | None) -> None:
    """Send ('batch', _Decoded)... then ('done', stats) or ('error', exception) on ``conn``."""
    clock = time.perf_counter
    cpu0 = time.process_time()
    read_s = decode_s = 0.0
    try:
        # Small batches: the replay starts on the first one sooner.
        batches = bags.read_batches(bag, topics, 2048)
        while True:
            c0 = clock()
            batch = next(batches, None)
            c1 = clock()
            read_s += c1 - c0
            if batch is None:
                break
            decoded = _decode(batch, topic_roles, bulk)
            decode_s += clock() - c1
            conn.send(('batch', decoded))
        conn.send(('done', {'cpu_s': time.process_time() - cpu0, 'read_s': read_s,
                            'decode_s': decode_s}))
    except (BrokenPipeError, ConnectionResetError):
        pass                    # the replay stopped reading (it failed or was interrupted)
    except BaseException as err:
        _send_error(conn, err, f'bag {bag}')
    finally:
        conn.close()


def _spare_core() -> bool:
    """Return True when helper processes can run beside this one on an idle core.

    That is: 2+ cores, a 1-minute load average (this process included) below the cores but
    one (on a machine already busy, helpers only compete for the same cores), and a process
    that is not itself a worker of a multiprocessing pool (``replay.batch`` already keeps
    the cores busy with one replay each).
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:      # not Linux
        cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = 0.0
    return (cores > 1 and load < cores - 0.5 and 'fork' in multiprocessing.get_all_start_methods()
            and multiprocessing.parent_process() is None)


def _close(output: _OutputBag | _Writer) -> None:
    """Finish the output bag; remove it when that fails."""
    try:
        output.close()
    except BaseException:
        output.abort()
        raise


def _truth_row(role: int, msg: Any, log_time: int) -> Any:
    """Return the ground-truth row (as ``_Bulk.truth`` makes) of a message decoded singly."""
    if role == _TRUTH:
        t, values = msg
        return [t, *values[0:7], *values[43:49]]
    if role == _CONTACT:
        return (log_time * 1e-9, bool(msg))
    g, a = msg.angular_velocity, msg.linear_acceleration
    return (stamp_to_sec(msg.header.stamp), g.x, g.y, g.z, a.x, a.y, a.z)


def _slow_decode(bag: Path, topic: str, msgtype: str, role: int, data: Any) -> Any:
    """Decode with rosbags what the fast decoder refused, in the fast decoder's output form."""
    msg = cdr.fallback(bags.typestore(), data, msgtype, f'bag {bag}: {topic}')
    if role == _TRUTH:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        v, w = msg.twist.twist.linear, msg.twist.twist.angular
        values = (p.x, p.y, p.z, q.x, q.y, q.z, q.w, *msg.pose.covariance,
                  v.x, v.y, v.z, w.x, w.y, w.z, *msg.twist.covariance)
        return stamp_to_sec(msg.header.stamp), values
    if role == _CONTACT:
        return bool(msg.data)
    return msg


def _gap_covariance(gap: Gap, est: Estimates) -> None:
    """Fill the covariance growth over a gap from the estimates around it."""
    if not len(est):
        return
    i0 = int(np.searchsorted(est.t, gap.start, side='right')) - 1
    i1 = int(np.searchsorted(est.t, gap.start + gap.duration, side='right')) - 1
    if i0 < 0 or i1 < 0:
        return
    P0, P1 = est.pose_covariance[i0], est.pose_covariance[i1]
    gap.sigma_position = (float(np.sqrt(np.trace(P0[:3, :3]))),
                          float(np.sqrt(np.trace(P1[:3, :3]))))
    gap.sigma_yaw = (float(np.sqrt(P0[5, 5])), float(np.sqrt(P1[5, 5])))
    V0, V1 = est.twist_covariance[i0], est.twist_covariance[i1]
    gap.sigma_velocity = (float(np.sqrt(np.trace(V0[:3, :3]))),
                          float(np.sqrt(np.trace(V1[:3, :3]))))

