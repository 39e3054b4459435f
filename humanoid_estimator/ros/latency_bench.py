"""Publish-to-Odometry latency of the node, measured from a separate process (a benchmark).

``python -m humanoid_estimator.ros.latency_bench [--estimators ins dynamics] [--seconds 10]``

For each case the node runs in its own process (config/talos.yaml; reliable inputs, so a lost
tick is the node's, not the transport's). This process publishes the walking bag's sensor
messages (their recorded CDR bytes, four per tick: JointState, Imu, two WrenchStamped) at a
fixed wall rate and subscribes to the node's Odometry; the latency of a tick is the time from
publishing its last message to receiving the Odometry stamped with it (CLOCK_MONOTONIC).

Cases:
- ``echo``: a trivial node in its own process that takes the same four raw subscriptions and
  publishes a pre-encoded Odometry on each tick's last message: the rclpy + DDS cost alone,
  with the EventsExecutor and with the SingleThreadedExecutor.
- ``ins node (events)``: the estimator node at 1 kHz with the EventsExecutor and the default
  (time-sharing) scheduling, ``node.thread_priority`` 0, as for any process;
- ``ins node (events, SCHED_FIFO N)``: the same with ``node.thread_priority`` N
  (:data:`RT_PRIORITY`): the executor thread runs under SCHED_FIFO and preempts the
  time-shared threads (this publisher, other processes) as soon as a message is ready for it
  (the middleware's receive threads keep the default scheduling); where the system refuses
  SCHED_FIFO the node warns, the case runs with the default scheduling and the table says so;
- ``ins node (single_threaded)``: default scheduling, the SingleThreadedExecutor;
- ``dynamics node (events)`` at 1 kHz and at 500 Hz, default scheduling.
The estimator nodes' own diagnostics give the estimator time per tick
(``tick_time_mean_ms``), which separates estimator time from rclpy overhead. The publisher and
the echo node always run with the default scheduling.

Prints one table (median and p99 latency, ticks without Odometry, estimator time, and the
machine's load average when the case started) and, with ``--json``, writes the figures to a
file. Not a test: timings depend on the machine's load.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from humanoid_estimator import bags  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config' / 'talos.yaml'
WALK = ROOT / 'bags' / 'walk'
TOPICS = ('/joint_states', '/imu', '/left_foot/wrench', '/right_foot/wrench')
TYPES = {'/joint_states': 'sensor_msgs/msg/JointState', '/imu': 'sensor_msgs/msg/Imu',
         '/left_foot/wrench': 'geometry_msgs/msg/WrenchStamped',
         '/right_foot/wrench': 'geometry_msgs/msg/WrenchStamped'}
_STAMP = struct.Struct('<iI')
RT_PRIORITY = 40   # node.thread_priority of the real-time case (below ros2_control's 50)


def _loadavg() -> str:
    """Return the 1, 5 and 15 minute load averages of the machine (as /proc/loadavg has them)."""
    try:
        return ' '.join(Path('/proc/loadavg').read_text().split()[:3])
    except OSError:
        return 'unknown'


def stamp_ns(data: bytes) -> int:
    """Return the header stamp [ns] of a CDR message that starts with a std_msgs/Header."""
    sec, nsec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


def load_ticks(bag: Path) -> list[tuple[int, list[tuple[str, bytes]]]]:
    """Return the bag's sensor messages grouped by header stamp: [(stamp [ns], [(topic, cdr)])]."""
    ticks: dict[int, list[tuple[str, bytes]]] = {}
    for m in bags.read_messages(bag, TOPICS, raw=TOPICS):
        data = bytes(m.msg)
        ticks.setdefault(stamp_ns(data), []).append((m.topic, data))
    order = {t: i for i, t in enumerate(TOPICS)}
    return [(s, sorted(msgs, key=lambda x: order[x[0]])) for s, msgs in sorted(ticks.items())]


def serve_echo(executor_name: str) -> int:
    """Run the echo node: publish a fixed Odometry stamped like each tick's last message."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from humanoid_estimator.replay.cdr import OdometryEncoder
    from humanoid_estimator.ros.messages import message_class

    rclpy.init()
    node = rclpy.create_node('latency_echo')
    pub = node.create_publisher(Odometry, '/estimator/odom', 100)
    encode = OdometryEncoder('odom', 'base_link')
    pose, cov = np.zeros(3), np.eye(6).ravel()
    quat = np.array([0.0, 0.0, 0.0, 1.0])
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)

    def on_last(data: bytes) -> None:
        sec, nsec = _STAMP.unpack_from(data, 4)
        pub.publish(encode(sec, nsec, pose, quat, cov, pose, pose, cov))

    for topic in TOPICS:
        node.create_subscription(message_class(TYPES[topic]), topic,
                                 on_last if topic == TOPICS[-1] else (lambda data: None), qos,
                                 raw=True)
    print('ready', flush=True)
    try:
        if executor_name == 'events':
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
            executor.add_node(node)
            while rclpy.ok():
                executor.spin_once(timeout_sec=0.5)
        else:
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def run_case(label: str, cmd: list[str], ticks: list, rate: float, seconds: float) -> dict:
    """Start ``cmd`` (a node), feed it ``rate`` ticks per second, return the latency figures."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from humanoid_estimator.ros.messages import message_class

    load = _loadavg()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('latency_bench', context=context)
    received: dict[int, int] = {}
    diag: list[dict[str, str]] = []

    def on_odom(data: bytes) -> None:
        received.setdefault(stamp_ns(data), time.monotonic_ns())

    def on_diag(msg) -> None:
        for status in msg.status:
            if status.name.endswith('filter'):
                diag.append({kv.key: kv.value for kv in status.values})

    from diagnostic_msgs.msg import DiagnosticArray
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {t: node.create_publisher(message_class(TYPES[t]), t, qos) for t in TOPICS}
    node.create_subscription(Odometry, '/estimator/odom', on_odom, qos, raw=True)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    sent: dict[int, int] = {}
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and not all(
                p.get_subscription_count() > 0 for p in pubs.values()):
            time.sleep(0.05)
        time.sleep(1.0)
        n = min(len(ticks), int(seconds * rate))
        period = 1.0 / rate
        start = time.perf_counter() + 0.1
        for k in range(n):
            due = start + k * period
            now = time.perf_counter()
            if due > now:
                time.sleep(due - now)
            stamp, msgs = ticks[k]
            for topic, data in msgs:
                pubs[topic].publish(data)
            sent[stamp] = time.monotonic_ns()
        time.sleep(1.5)
    finally:
        stop.set()
        spinner.join(2)
        node.destroy_node()
        rclpy.shutdown(context=context)
        proc.send_signal(2)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
    # Ticks before the filter initialised produce no output by design: count from the first.
    stamps = sorted(sent)
    first = min(received) if received else None
    scored = [s for s in stamps if first is not None and s >= first]
    lat = np.array([received[s] - sent[s] for s in scored if s in received]) * 1e-6
    missing = sum(1 for s in scored if s not in received)
    ticks_ms = [float(d['tick_time_mean_ms']) for d in diag if float(d.get('outputs', 0)) > 0
                and float(d['tick_time_mean_ms']) > 0]
    log = ''.join(lines)
    return {
        'case': label, 'rate_hz': rate, 'load': load,
        'realtime_refused': 'could not set SCHED_FIFO' in log,
        'ticks': len(scored), 'missing': missing,
        'median_ms': float(np.median(lat)) if lat.size else float('nan'),
        'p99_ms': float(np.percentile(lat, 99)) if lat.size else float('nan'),
        'max_ms': float(lat.max()) if lat.size else float('nan'),
        'estimator_ms': float(np.median(ticks_ms)) if ticks_ms else float('nan'),
        'node_log_tail': ''.join(lines[-3:]).strip(),
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--estimators', nargs='+', default=['ins', 'dynamics'])
    parser.add_argument('--seconds', type=float, default=8.0, help='input per case [s]')
    parser.add_argument('--no-echo', action='store_true', help='skip the echo cases')
    parser.add_argument('--json', type=Path, help='also write the figures to this file')
    parser.add_argument('--serve-echo', choices=('events', 'single_threaded'),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve_echo:
        return serve_echo(args.serve_echo)
    ticks = load_ticks(WALK)
    py = sys.executable
    cases = []
    if not args.no_echo:
        for ex in ('events', 'single_threaded'):
            cases.append((f'echo ({ex})', [py, '-m', 'humanoid_estimator.ros.latency_bench',
                                           '--serve-echo', ex], 1000.0))
    node = [py, '-m', 'humanoid_estimator.ros.node', '--ros-args', '--params-file', str(CONFIG),
            '-p', 'qos.reliability:=reliable', '-p', 'qos.depth:=100']
    for est in args.estimators:
        rates = (1000.0, 500.0) if est == 'dynamics' else (1000.0,)
        for rate in rates:
            cases.append((f'{est} node (events)', node + [
                '-p', f'estimator:={est}', '-p', 'node.thread_priority:=0'], rate))
        if est == 'ins':
            cases.append((f'ins node (events, SCHED_FIFO {RT_PRIORITY})', node + [
                '-p', 'estimator:=ins', '-p', f'node.thread_priority:={RT_PRIORITY}'], 1000.0))
        if est == 'ins' and not args.no_echo:
            cases.append(('ins node (single_threaded)', node + [
                '-p', 'estimator:=ins', '-p', 'node.executor:=single_threaded',
                '-p', 'node.thread_priority:=0'], 1000.0))
    results = []
    print(f'{"case":32s} {"rate":>6s} {"ticks":>6s} {"missing":>7s} {"median":>8s} '
          f'{"p99":>8s} {"max":>8s} {"estimator":>9s}  [ms]  load (1, 5, 15 min)', flush=True)
    for label, cmd, rate in cases:
        r = run_case(label, cmd, ticks, rate, args.seconds)
        results.append(r)
        print(f'{label:32s} {rate:6.0f} {r["ticks"]:6d} {r["missing"]:7d} '
              f'{r["median_ms"]:8.3f} {r["p99_ms"]:8.3f} {r["max_ms"]:8.2f} '
              f'{r["estimator_ms"]:9.3f}       {r["load"]}', flush=True)
        if r['realtime_refused']:
            print('    (SCHED_FIFO refused: this case ran with the default scheduling)',
                  flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
