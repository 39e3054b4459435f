"""``humanoid-estimator play BAG``: publish a bag's topics with their recorded timing.

What ``ros2 bag play`` does, which the pip-installed ROS 2 of this project lacks. Every message
is published as its recorded CDR bytes (exact: no field copy), at its log time scaled by
``--rate``. With ``--clock``, rosgraph_msgs/Clock is published on ``/clock`` (bag log time) so
nodes started with ``use_sim_time:=true`` follow the bag. ``--loop`` replays the bag again from
its start, as a looping ``ros2 bag play`` does: stamps (and the clock) jump back.

Publishers are reliable with depth 100 by default (they match best-effort subscribers too);
``--qos-history keep_all`` keeps every message until each reliable subscriber has it. With
reliable publishers the player waits at the end until every subscriber acknowledged every
message (as ``ros2 bag play --wait-for-all-acked``), since what is unacknowledged when the
process exits is lost.
SIGINT or SIGTERM stops the playback cleanly.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from typing import Any

from humanoid_estimator import bags
from humanoid_estimator.core.errors import BagError

# rclpy is imported inside run() so that building the CLI parser needs no ROS.
ACK_TIMEOUT = 30.0   # [s] to wait at the end for reliable subscribers to acknowledge everything


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``play`` options to ``parser``."""
    parser.add_argument('bag', type=Path, help='rosbag2 directory (MCAP or sqlite3)')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed factor (default 1: real time)')
    parser.add_argument('--clock', nargs='?', type=float, const=100.0, default=None,
                        metavar='HZ', help='publish /clock from the bag log time at HZ '
                        '(default 100 Hz when given without a value)')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='play only these topics (default: all)')
    parser.add_argument('--loop', nargs='?', type=int, const=0, default=1, metavar='N',
                        help='play N times (without N: until interrupted)')
    parser.add_argument('--delay', type=float, default=0.0, metavar='SEC',
                        help='sleep SEC after creating the publishers, before playing')
    parser.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='SEC',
                        help='wait up to SEC for every played topic to have a subscriber')
    parser.add_argument('--qos-reliability', choices=('reliable', 'best_effort'),
                        default='reliable', help='publisher reliability (default reliable)')
    parser.add_argument('--qos-depth', type=int, default=100, help='publisher queue depth')
    parser.add_argument('--qos-history', choices=('keep_last', 'keep_all'), default='keep_last',
                        help='publisher history; keep_all with reliable subscribers that keep '
                        'all too holds the playback back instead of losing messages when a '
                        'subscriber lags (default keep_last)')


Records = list[tuple[int, str, bytes]]


def load(path: Path, topics: list[str] | None) -> tuple[dict[str, str], Records]:
    """Read a bag's messages as (log_time [ns], topic, CDR bytes), in log-time order.

    Raises:
        BagError: Unreadable bag, or a requested topic it does not have.

    """
    available = bags.bag_topics(path)
    if topics:
        missing = [t for t in topics if t not in available]
        if missing:
            raise BagError(f'bag {path} has no topic {missing[0]!r} (it has '
                           f'{", ".join(sorted(available))})')
        available = {t: available[t] for t in topics}
    records = [(m.log_time, m.topic, m.msg if isinstance(m.msg, bytes) else bytes(m.msg))
               for m in bags.read_messages(path, available, raw=available)]
    return available, records


class StopFlag:
    """SIGINT/SIGTERM flag (rclpy's own handlers are not installed by the tools)."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = {s: signal.signal(s, self._handle) for s in (signal.SIGINT,
                                                                       signal.SIGTERM)}

    def _handle(self, signum: int, frame: Any) -> None:
        self.requested = True

    def restore(self) -> None:
        """Put the previous signal handlers back."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` [s], returning early once a stop was requested."""
        end = time.monotonic() + seconds
        while not self.requested:
            left = end - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(left, 0.05))


def run(args: argparse.Namespace) -> int:
    """Play the bag; return 0 (also when interrupted)."""
    if not args.rate > 0:
        raise BagError(f'--rate must be positive, got {args.rate}')
    topics, records = load(args.bag, args.topics)
    if not records:
        raise BagError(f'bag {args.bag} holds no message on the selected topics')

    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock

    from humanoid_estimator.ros.messages import message_class

    stop = StopFlag()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('humanoid_estimator_player')
    try:
        reliability = (ReliabilityPolicy.RELIABLE if args.qos_reliability == 'reliable'
                       else ReliabilityPolicy.BEST_EFFORT)
        history = (HistoryPolicy.KEEP_ALL if args.qos_history == 'keep_all'
                   else HistoryPolicy.KEEP_LAST)
        qos = QoSProfile(depth=args.qos_depth, reliability=reliability, history=history)
        pubs = {t: node.create_publisher(message_class(mt), t, qos) for t, mt in topics.items()}
        plan = [(log, pubs[topic], data) for log, topic, data in records]
        clock_pub = node.create_publisher(Clock, '/clock', 10) if args.clock else None
        if args.wait_for_subscribers > 0:
            _wait_for_subscribers(node, pubs, args.wait_for_subscribers, stop)
        stop.sleep(args.delay)
        played, worst, loops = _play(plan, args, clock_pub, Clock, stop)
        if reliability == ReliabilityPolicy.RELIABLE and not stop.requested:
            # Reliable samples still unacknowledged die with this process: wait for them.
            for topic, pub in pubs.items():
                if not pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT)):
                    print(f'humanoid-estimator play: {topic}: not every message was '
                          f'acknowledged within {ACK_TIMEOUT:g} s', file=sys.stderr, flush=True)
        span = (plan[-1][0] - plan[0][0]) * 1e-9
        print(f'played {played} messages on {len(pubs)} topics ({span:.2f} s of bag, '
              f'{loops} loop(s), rate {args.rate:g}); worst lateness {1e3 * worst:.1f} ms'
              + (' (interrupted)' if stop.requested else ''), flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
    return 0


def _wait_for_subscribers(node: Any, pubs: dict[str, Any], timeout: float, stop: StopFlag) -> None:
    end = time.monotonic() + timeout
    while not stop.requested and time.monotonic() < end:
        if all(p.get_subscription_count() > 0 for p in pubs.values()):
            stop.sleep(0.2)   # let the other matched endpoints settle
            return
        time.sleep(0.02)
    lonely = [t for t, p in pubs.items() if p.get_subscription_count() == 0]
    if lonely:
        print(f'humanoid-estimator play: no subscriber on {", ".join(lonely)} after '
              f'{timeout:g} s; playing anyway', file=sys.stderr, flush=True)


def _play(plan: list[tuple[int, Any, bytes]], args: argparse.Namespace, clock_pub: Any,
          clock_type: type, stop: StopFlag) -> tuple[int, float, int]:
    """Publish ``plan`` on schedule; return (messages published, worst lateness [s], loops)."""
    rate = float(args.rate)
    first = plan[0][0]
    span = (plan[-1][0] - first) * 1e-9 / rate
    clock_step = int(1e9 / args.clock) if args.clock else 0
    clock_msg = clock_type()
    played, worst, loops = 0, 0.0, 0
    start = time.perf_counter()
    while not stop.requested and (args.loop == 0 or loops < args.loop):
        next_clock = first
        for log, pub, data in plan:
            due = start + (log - first) * 1e-9 / rate
            now = time.perf_counter()
            if due > now:
                if stop.requested:
                    break
                time.sleep(due - now)
            else:
                worst = max(worst, now - due)
            if clock_pub is not None and log >= next_clock:
                clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(log, 1_000_000_000)
                clock_pub.publish(clock_msg)
                next_clock = log + clock_step
            _publish(pub, data, stop)
            played += 1
        loops += 1
        # The next loop starts one mean message interval after this one ended.
        start += span + (span / max(len(plan) - 1, 1))
    return played, worst, loops


def _publish(pub: Any, data: bytes, stop: StopFlag) -> None:
    """Publish ``data``; a keep-all writer whose history is full times out: retry until sent."""
    from rclpy._rclpy_pybind11 import RCLError

    while True:
        try:
            pub.publish(data)
            return
        except RCLError:
            if stop.requested:
                return
            time.sleep(0.001)
