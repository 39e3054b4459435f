"""``humanoid-estimator record OUT_BAG --topics ...``: write live topics to an MCAP bag.

What ``ros2 bag record`` does for named topics. Each topic is subscribed as soon as it appears
in the ROS graph, with its publishers' type; the subscription is reliable and keep-all when
every publisher offers reliable delivery, else best effort. Messages are stored as received
(serialised CDR bytes, no conversion) with the receipt time of the recorder's clock as log time
(``--use-sim-time`` takes it from ``/clock``). Stops on SIGINT/SIGTERM or after ``--duration``
and closes the bag cleanly.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from humanoid_estimator.bags import BagWriter
from humanoid_estimator.ros.player import StopFlag

POLL_PERIOD = 0.1   # [s] between looks at the ROS graph for topics not yet subscribed


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``record`` options to ``parser``."""
    parser.add_argument('out_bag', type=Path, help='output rosbag2 directory (must not exist)')
    parser.add_argument('--topics', nargs='+', required=True, metavar='TOPIC',
                        help='topics to record')
    parser.add_argument('--duration', type=float, default=None, metavar='SEC',
                        help='stop after SEC seconds (default: until interrupted)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='log times from /clock instead of the system clock')
    parser.add_argument('--qos-depth', type=int, default=1000,
                        help='subscription queue depth (default 1000)')


class Recorder:
    """Subscribe to topics as they appear and write every message to a bag.

    Args:
        node: The rclpy node to subscribe with.
        writer: An open BagWriter.
        topics: Topic names.
        depth: Subscription queue depth.

    """

    def __init__(self, node: Any, writer: BagWriter, topics: list[str], depth: int):
        self.node = node
        self.writer = writer
        self.pending = list(dict.fromkeys(topics))
        self.depth = depth
        self.counts: dict[str, int] = {}
        self.subscriptions: list[Any] = []
        self.poll()

    def poll(self) -> None:
        """Subscribe to every pending topic that has a publisher now."""
        if not self.pending:
            return
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from humanoid_estimator.ros.messages import message_class

        types = dict(self.node.get_topic_names_and_types())
        for topic in list(self.pending):
            if topic not in types or not types[topic]:
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            msgtype = types[topic][0]
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                           for i in infos)
            # Reliable topics are recorded keep-all: a recorder that lags loses nothing.
            qos = QoSProfile(depth=self.depth, reliability=ReliabilityPolicy.RELIABLE
                             if reliable else ReliabilityPolicy.BEST_EFFORT,
                             history=HistoryPolicy.KEEP_ALL if reliable
                             else HistoryPolicy.KEEP_LAST)
            self.subscriptions.append(self.node.create_subscription(
                message_class(msgtype), topic, self._callback(topic, msgtype), qos, raw=True))
            self.counts[topic] = 0
            self.pending.remove(topic)
            print(f'recording {topic} ({msgtype}, {"reliable" if reliable else "best effort"})',
                  flush=True)

    def _callback(self, topic: str, msgtype: str):
        clock = self.node.get_clock()
        write = self.writer.write_cdr

        def on_message(data: bytes) -> None:
            write(topic, msgtype, data, clock.now().nanoseconds)
            self.counts[topic] += 1

        return on_message


def run(args: argparse.Namespace) -> int:
    """Record until interrupted or ``--duration`` elapsed; return 0."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    stop = StopFlag()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('humanoid_estimator_recorder', parameter_overrides=[
        Parameter('use_sim_time', Parameter.Type.BOOL, bool(args.use_sim_time))])
    try:
        with BagWriter(args.out_bag) as writer:
            recorder = Recorder(node, writer, args.topics, args.qos_depth)
            # EventsExecutor: ~5x less overhead per callback than SingleThreadedExecutor,
            # so recording a 1 kHz topic does not slow a reliable publisher down.
            executor = EventsExecutor()
            executor.add_node(node)
            end = time.monotonic() + args.duration if args.duration else float('inf')
            next_poll = time.monotonic() + POLL_PERIOD
            while not stop.requested and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
                if recorder.pending and time.monotonic() >= next_poll:
                    recorder.poll()
                    next_poll = time.monotonic() + POLL_PERIOD
            executor.remove_node(node)
        total = sum(recorder.counts.values())
        shown = ', '.join(f'{t} {n}' for t, n in recorder.counts.items()) or 'none'
        print(f'recorded {total} messages to {args.out_bag} ({shown})', flush=True)
        if recorder.pending:
            print(f'never appeared: {", ".join(recorder.pending)}', flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
    return 0
