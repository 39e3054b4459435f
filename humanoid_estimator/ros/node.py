"""The estimator node: subscribe to the robot's sensors, estimate every IMU tick, publish Odometry.

``ros2 run humanoid_estimator estimator_node --ros-args --params-file config/talos.yaml``

Subscriptions (topics from the parameters; sensor-data QoS, i.e. best effort with a small depth,
unless ``qos.reliability`` / ``qos.depth`` / ``qos.history`` say otherwise):
``imu.topic`` (sensor_msgs/Imu), ``joint_states.topic`` (sensor_msgs/JointState),
``feet.{left,right}.wrench_topic`` (geometry_msgs/WrenchStamped).

Publications:
- ``output.topic`` (nav_msgs/Odometry, reliable, depth 1000): one per IMU tick that produced a
  (finite) estimate; header.frame_id ``output.frame_id``, child_frame_id ``base_frame``, twist
  in the base frame, pose and twist covariances.
- ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every ``diagnostics.period``: the filter's
  health (OK/WARN/ERROR, rules in :mod:`humanoid_estimator.ros.monitor`), rates, dropped and
  rejected counts, contact states, last NIS per measurement group and tick time, and one status
  per input stream. Status ``humanoid_estimator: filter`` has the keys ``estimator``,
  ``initialised``, ``outputs``, ``output_rate_hz``, ``resets``, ``late``, ``duplicate``,
  ``rejected``, ``nonfinite_withheld``, ``streams_awaited``, ``tick_time_mean_ms`` /
  ``tick_time_max_ms`` (estimator time per estimate in the period), ``publish_time_mean_ms``,
  ``contact.{left,right}``, ``nis.<group>``, ``accepted.<group>``, ``gated.<group>`` and
  ``rejected.<stream>: <reason>``; each ``humanoid_estimator: input <stream>`` status has
  ``topic``, ``status`` (waiting/ok/missing/stopped), ``rate_hz`` (from header stamps),
  ``since_last_s``, ``received``, ``processed``, ``late``, ``duplicate``, ``rejected`` and
  ``publishers``.
- Parameter changes at run time (``ros2 param set``): conversion and supervision keys apply at
  once; any other key rebuilds the estimator, which re-initialises (at rest) with a warning.

Inputs are taken as serialised CDR and read with the contract's fixed-layout decoders
(``replay.cdr``: the same field names as rclpy messages, ~5-10x cheaper than rclpy's conversion
to Python objects; anything unexpected falls back to ``rclpy.serialization``). The callbacks
only convert messages (``core.convert``) and push the samples into
``core.pipeline.Pipeline``, the same core the replay harness drives: time ordering within
``time.tolerance``, late and duplicate counting, and the filter reset on a backwards clock jump
all happen there. A message that cannot be converted is counted as a rejection with a throttled
warning. Stream silence is judged on the monotonic clock (receipt time); stamps, rates and
``use_sim_time`` follow the messages and the node clock.

Scheduling: ``node.thread_priority`` > 0 puts the executor thread (and the threads the
executor starts) under SCHED_FIFO at that priority, as ros2_control's controller_manager does
with its ``thread_priority``; where the system refuses it the node warns and runs on with the
default scheduling (:func:`set_thread_priority`).
"""

from __future__ import annotations

import gc
import math
import os
import sys
import time
from collections import Counter
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, JointState

from humanoid_estimator.core.config import NODE_NAME, Config
from humanoid_estimator.core.convert import (
    JointStateConverter,
    WrenchConverter,
    imu_sample,
    odometry_fill,
    sec_to_stamp,
    stamp_to_sec,
)
from humanoid_estimator.core.errors import EstimatorError, MeasurementError
from humanoid_estimator.core.estimator import Estimator, make_estimator
from humanoid_estimator.core.measurements import BaseState, Sample
from humanoid_estimator.core.pipeline import STREAMS, Pipeline, PipelineStats
from humanoid_estimator.core.robot import FEET, RobotModel
from humanoid_estimator.core.warmup import warm_up
from humanoid_estimator.replay import cdr
from humanoid_estimator.replay.cdr import OdometryEncoder
from humanoid_estimator.ros.messages import diagnostic_array, diagnostic_status
from humanoid_estimator.ros.monitor import (
    ERROR,
    OK,
    REQUIRED,
    WARN,
    PeriodCounts,
    StreamMonitor,
    TickTimes,
    assess,
)
from humanoid_estimator.ros.params import EstimatorParameters

DIAGNOSTICS_TOPIC = '/diagnostics'
OUTPUT_DEPTH = 1000   # history of the Odometry publisher (1 s at 1 kHz, ~0.7 MB)
WARN_THROTTLE = 5.0   # [s] between repeated warnings of one kind
# Keys the node applies without rebuilding the estimator (conversion and supervision only).
NODE_ONLY_KEYS = frozenset({'time.stream_timeout', 'imu.saturation_gyro', 'imu.saturation_accel',
                            'feet.max_force'})


def input_qos(config: Config) -> QoSProfile:
    """Return the QoS of the sensor subscriptions (sensor-data QoS by default)."""
    reliability = (ReliabilityPolicy.BEST_EFFORT if config['qos.reliability'] == 'best_effort'
                   else ReliabilityPolicy.RELIABLE)
    history = (HistoryPolicy.KEEP_ALL if config['qos.history'] == 'keep_all'
               else HistoryPolicy.KEEP_LAST)
    return QoSProfile(history=history, depth=int(config['qos.depth']),
                      reliability=reliability, durability=DurabilityPolicy.VOLATILE)


class EstimatorNode(Node):
    """Floating-base estimator node (ins or dynamics), a thin skin over the core pipeline.

    Args:
        estimator: An estimator to use instead of building the one the ``estimator``
            parameter names (tests and benchmarks).
        **kwargs: Passed to rclpy's Node (e.g. parameter_overrides, context).

    Raises:
        ConfigError: A parameter is invalid (the message names it).
        ModelError: The URDF or a configured frame cannot be loaded.

    """

    def __init__(self, estimator: Estimator | None = None, **kwargs: Any):
        super().__init__(NODE_NAME, **kwargs)
        try:
            self._setup(estimator)
        except BaseException:
            self.destroy_node()
            raise

    # --- set-up -----------------------------------------------------------------------------

    def _setup(self, estimator: Estimator | None) -> None:
        self.params = EstimatorParameters(self, on_change=self._on_parameters)
        config = self.params.config
        self.config = config
        self.robot = RobotModel(config)
        self.monitor = StreamMonitor(float(config['time.stream_timeout']))
        self.topics = {
            'imu': config['imu.topic'], 'joints': config['joint_states.topic'],
            'left': config['feet.left.wrench_topic'], 'right': config['feet.right.wrench_topic']}
        self._nonfinite = 0
        self._had_output = False
        self._period = PeriodCounts()
        self._period_start = time.monotonic()
        self._ticks = TickTimes()
        self._publish_time = TickTimes()
        self._configure(config, estimator)

        # Odometry is serialised straight to CDR (replay.cdr, cross-checked against rclpy's
        # serialisation of messages.OdometryFiller in the tests): ~10x cheaper than filling an
        # rclpy message, which rclpy then converts field by field.
        self._encode_odom = OdometryEncoder(config['output.frame_id'], config['base_frame'])
        self._odom_values = self._encode_odom.values
        # Reliable with a deep history: a reliable subscriber that falls behind for a moment
        # does not make publish() wait for its acknowledgements.
        self.odom_pub = self.create_publisher(Odometry, config['output.topic'], OUTPUT_DEPTH)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        qos = input_qos(config)
        decode_joints = cdr.JointStateDecoder()
        inputs = [('imu', Imu, cdr.decode_imu, self._on_imu),
                  ('joints', JointState, decode_joints, self._on_joints)]
        inputs += [(f, WrenchStamped, cdr.decode_wrench, self._wrench_callback(f)) for f in FEET]
        for stream, msg_class, decode, handler in inputs:
            self.create_subscription(msg_class, self.topics[stream],
                                     self._raw_callback(stream, msg_class, decode, handler),
                                     qos, raw=True)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        timeout = float(config['time.stream_timeout'])
        self.create_timer(min(0.1, timeout / 2), self._check_streams, clock=steady)
        self.create_timer(float(config['diagnostics.period']), self._publish_diagnostics,
                          clock=steady)
        self.get_logger().info(
            f'ready: estimator {self.estimator.name}, inputs {self.topics["imu"]}, '
            f'{self.topics["joints"]}, {self.topics["left"]}, {self.topics["right"]} '
            f'({config["qos.reliability"]}, {config["qos.history"]}, depth '
            f'{config["qos.depth"]}), output '
            f'{config["output.topic"]}')

    def _configure(self, config: Config, estimator: Estimator | None = None,
                   rebuild: bool = True) -> None:
        """(Re)build converters and, if ``rebuild``, the estimator and its pipeline."""
        self.config = config
        self.monitor.timeout = float(config['time.stream_timeout'])
        self._sat_gyro = float(config['imu.saturation_gyro'])
        self._sat_accel = float(config['imu.saturation_accel'])
        self.joint_converter = JointStateConverter(self.robot)
        max_force = float(config['feet.max_force'])
        self.wrench_converters = {f: WrenchConverter(self.robot, f, max_force) for f in FEET}
        if not rebuild:
            return
        previous: Pipeline | None = getattr(self, 'pipeline', None)
        old: PipelineStats | None = previous.stats if previous is not None else None
        self.estimator = estimator or make_estimator(config['estimator'], self.robot, config)
        # Load the compiled kernels now rather than at the first live ticks (a 50-150 ms
        # stall there backs up the input queue at 1 kHz); then freeze what lives on.
        took = warm_up(config['estimator'], self.robot, config)
        gc.freeze()
        self.get_logger().debug(f'estimator kernels warmed up in {took:.3f} s')
        self.pipeline = Pipeline(self.estimator, config, streams=self.monitor.active(),
                                 on_event=self._on_event)
        if old is not None:
            old.newest.clear()
            self.pipeline.stats = old

    def _on_parameters(self, config: Config, changed: list[str]) -> None:
        rebuild = not set(changed) <= NODE_ONLY_KEYS
        self._configure(config, rebuild=rebuild)
        what = 'estimator rebuilt, the filter re-initialises' if rebuild else 'applied'
        self.get_logger().warning(f'parameters changed ({", ".join(sorted(changed))}): {what}')

    # --- input callbacks: convert and delegate ----------------------------------------------

    def _raw_callback(self, stream: str, msg_class: type, decode: Any, handler: Any):
        def on_raw(data: bytes) -> None:
            try:
                msg = decode(data)
            except cdr.CdrError:
                try:
                    msg = deserialize_message(data, msg_class)
                except Exception as err:  # rclpy raises several types for a bad payload
                    self._reject(stream, MeasurementError(f'undecodable message: {err}'))
                    return
            handler(msg)

        return on_raw

    def _on_imu(self, msg: Imu) -> None:
        self._seen('imu', msg)
        try:
            sample = imu_sample(msg, self._sat_gyro, self._sat_accel)
        except MeasurementError as err:
            self._reject('imu', err)
            return
        self._push(sample)

    def _on_joints(self, msg: JointState) -> None:
        self._seen('joints', msg)
        try:
            sample = self.joint_converter(msg)
        except MeasurementError as err:
            self._reject('joints', err)
            return
        self._push(sample)

    def _wrench_callback(self, foot: str):
        def on_wrench(msg: WrenchStamped) -> None:
            self._seen(foot, msg)
            try:
                sample = self.wrench_converters[foot](msg)
            except MeasurementError as err:
                self._reject(foot, err)
                return
            self._push(sample)

        return on_wrench

    def _seen(self, stream: str, msg: Any) -> None:
        note = self.monitor.seen(stream, time.monotonic(), stamp_to_sec(msg.header.stamp))
        if note is not None:
            self.pipeline.streams = self.monitor.active()
            self.get_logger().info(f'{note} ({self.topics[stream]})')

    def _reject(self, stream: str, err: MeasurementError) -> None:
        self.pipeline.count_rejection(stream, str(err))
        self.get_logger().warning(f'{self.topics[stream]}: message rejected: {err}',
                                  throttle_duration_sec=WARN_THROTTLE)

    def _push(self, sample: Sample) -> None:
        start = time.perf_counter()
        try:
            states = self.pipeline.push(sample)
        except EstimatorError as err:
            self.pipeline.count_rejection('imu', f'estimator error: {err}')
            self.get_logger().error(f'estimator failed on a sample: {err}',
                                    throttle_duration_sec=WARN_THROTTLE)
            return
        if not states:
            return
        mid = time.perf_counter()
        for state in states:
            self._publish(state)
        end = time.perf_counter()
        self._ticks.add(mid - start, len(states))
        self._publish_time.add(end - mid, len(states))

    def _publish(self, state: BaseState) -> None:
        values = self._odom_values
        odometry_fill(state, values)
        # One reduction over the message's contiguous fields: NaN and Inf propagate into it.
        if not math.isfinite(values.sum()):
            self._nonfinite += 1
            self.get_logger().error(f'non-finite estimate at t = {state.t:.3f} s withheld',
                                    throttle_duration_sec=WARN_THROTTLE)
            return
        if not self._had_output:
            # Everything built so far (model, kernels loaded at the first estimate, rclpy
            # and message types) lives as long as the node: out of the collector's sight, a
            # full collection scans only what the ticks allocate (~1 ms instead of ~100 ms,
            # which at 1 kHz delays a hundred ticks).
            gc.freeze()
        self._had_output = True
        self.odom_pub.publish(self._encode_odom.encode(*sec_to_stamp(state.t)))

    def _on_event(self, level: str, message: str) -> None:
        if level == 'warn':
            self.get_logger().warning(message)
        else:
            self.get_logger().info(message)

    # --- supervision --------------------------------------------------------------------------

    def _check_streams(self) -> None:
        """Re-judge stream silence; log every state change; set the streams awaited."""
        for level, stream, text in self.monitor.update(time.monotonic()):
            topic = self.topics[stream]
            if self.monitor.states[stream].status == 'missing':
                publishers = self.count_publishers(topic)
                text = f'{text} on {topic} ({publishers} publisher(s))'
                if stream not in REQUIRED:
                    text += f': running without the {stream} foot'
            else:
                text = f'{text} on {topic}'
            # rclpy refuses two severities from one call site: one call per level.
            if level == ERROR:
                self.get_logger().error(text)
            else:
                self.get_logger().warning(text)
        self.pipeline.streams = self.monitor.active()

    def diagnostics(self) -> DiagnosticArray:
        """Return the diagnostics of the period since the last call, and start a new period."""
        self._check_streams()
        now = time.monotonic()
        stats = self.pipeline.stats
        late, duplicate = sum(stats.late.values()), sum(stats.duplicate.values())
        rejected = sum(stats.rejected.values())
        p = self._period
        period_outputs = stats.outputs - p.outputs
        future, health = sum(stats.future.values()), stats.health
        problems = Counter({'late': late - p.late, 'duplicate': duplicate - p.duplicate,
                            'rejected': rejected - p.rejected, 'future': future - p.future,
                            'nonfinite': self._nonfinite - p.nonfinite,
                            'divergence': health.divergences - p.divergences,
                            'waiting': int(health.waiting)})
        resets = stats.resets - p.resets
        level, message = assess(self.monitor, outputs=period_outputs,
                                had_output=self._had_output, resets=resets, problems=problems)
        est = self.estimator
        elapsed = max(now - self._period_start, 1e-9)
        values: dict[str, Any] = {
            'estimator': est.name,
            'initialised': est.estimate() is not None,
            'outputs': stats.outputs,
            'output_rate_hz': period_outputs / elapsed,
            'resets': stats.resets,
            'late': late, 'duplicate': duplicate, 'rejected': rejected, 'future': future,
            'health.divergences': health.divergences,
            'health.reinitialisations': health.reinitialisations,
            'health.waiting': health.waiting, 'health.withheld': health.withheld,
            'nonfinite_withheld': self._nonfinite,
            'streams_awaited': ' '.join(self.pipeline.streams),
            'tick_time_mean_ms': 1e3 * self._ticks.mean(),
            'tick_time_max_ms': 1e3 * self._ticks.worst,
            'publish_time_mean_ms': 1e3 * self._publish_time.mean(),
        }
        for foot in FEET:
            contact = est.stats.contacts.get(foot)
            values[f'contact.{foot}'] = 'unknown' if contact is None else contact
        for group, info in sorted(est.stats.last.items()):
            values[f'nis.{group}'] = float(info.nis)
        for group in sorted(set(est.stats.accepted) | set(est.stats.rejected)):
            values[f'accepted.{group}'] = est.stats.accepted[group]
            values[f'gated.{group}'] = est.stats.rejected[group]
        for group, n in sorted(est.stats.isolated.items()):
            values[f'isolated_rows.{group}'] = n
        for (stream, reason), n in sorted(stats.rejected.items()):
            values[f'rejected.{stream}: {reason}'] = n
        statuses = [diagnostic_status(f'{NODE_NAME}: filter', level, message,
                                      self.robot.urdf_path.stem, values)]
        for stream in STREAMS:
            st = self.monitor.states[stream]
            topic = self.topics[stream]
            s_level = {'ok': OK, 'waiting': WARN, 'stopped': ERROR}.get(
                st.status, ERROR if stream in REQUIRED else WARN)
            age = now - st.last_receipt if st.last_receipt is not None else float('nan')
            statuses.append(diagnostic_status(
                f'{NODE_NAME}: input {stream}', s_level, f'{st.status} ({topic})',
                self.robot.urdf_path.stem, {
                    'topic': topic, 'status': st.status, 'rate_hz': st.rate(),
                    'since_last_s': age, 'received': stats.received[stream],
                    'processed': stats.processed[stream], 'late': stats.late[stream],
                    'duplicate': stats.duplicate[stream],
                    'rejected': sum(n for (s, _), n in stats.rejected.items() if s == stream),
                    'publishers': self.count_publishers(topic)}))
        self._period = PeriodCounts(stats.outputs, stats.resets, late, duplicate, rejected,
                                    self._nonfinite, future, health.divergences)
        self._period_start = now
        self._ticks = TickTimes()
        self._publish_time = TickTimes()
        self.monitor.start_period()
        self.last_level = level
        return diagnostic_array(self.get_clock().now().to_msg(), statuses)

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(self.diagnostics())


def set_thread_priority(priority: int, logger: Any) -> bool:
    """Put the calling thread under SCHED_FIFO at ``priority``, as ros2_control's node does.

    Only the calling thread changes (Linux schedules threads: pid 0 is the caller), not the
    middleware's threads. The kernel's RT throttling (``/proc/sys/kernel/sched_rt_runtime_us``,
    95 % by default) bounds what a runaway RT thread can take from the rest of the machine.

    Args:
        priority: SCHED_FIFO priority, 1-99; 0 leaves the scheduling as it is.
        logger: Where to report the outcome (an rclpy logger).

    Returns:
        True when the thread now runs under SCHED_FIFO at ``priority``. When the system refuses
        (no CAP_SYS_NICE, rtprio limit too low, no SCHED_FIFO) the node warns and keeps the
        default scheduling.

    """
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as err:     # AttributeError: no SCHED_FIFO on this OS
        logger.warning(
            f'node.thread_priority {priority}: could not set SCHED_FIFO real-time scheduling '
            f'({err}); running with default scheduling. Allow it with CAP_SYS_NICE or an '
            f'rtprio limit >= {priority} (limits.conf; docker run --cap-add=sys_nice '
            '--ulimit rtprio=99)')
        return False
    logger.info(f'executor thread under SCHED_FIFO real-time scheduling, priority {priority}')
    return True


def spin(node: Node, executor_name: str = 'events', priority: int = 0) -> None:
    """Spin ``node`` until the context shuts down (SIGINT/SIGTERM or rclpy.shutdown).

    Args:
        node: The node.
        executor_name: 'events' (rclpy.experimental.EventsExecutor) or 'single_threaded'.
        priority: SCHED_FIFO priority of the spinning (calling) thread; 0 keeps the default
            scheduling (:func:`set_thread_priority`).

    Raises:
        ExternalShutdownException: The context was shut down while spinning.

    """
    set_thread_priority(priority, node.get_logger())
    if executor_name == 'events':
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor(context=node.context)
        executor.add_node(node)
        # EventsExecutor.spin() does not return on shutdown with these wheels; spin_once is
        # woken by the context's shutdown and raises ExternalShutdownException.
        while rclpy.ok(context=node.context):
            executor.spin_once(timeout_sec=0.5)
        return
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    executor.spin()


def main(args: list[str] | None = None) -> int:
    """Run the estimator node until SIGINT/SIGTERM; return the exit status (2: bad config)."""
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = EstimatorNode()
        spin(node, node.config['node.executor'], node.config['node.thread_priority'])
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except EstimatorError as err:
        rclpy.logging.get_logger(NODE_NAME).fatal(f'cannot start: {err}')
        status = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
