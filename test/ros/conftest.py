"""Shared set-up of the tests over real middleware (rclpy with Fast DDS).

Isolation: this module runs before any test creates a ROS context and puts the whole session
(this process and every child it starts) in a ROS domain of its own, derived from the process
id, with discovery restricted to this machine, so parallel runs do not see each other.

Processes: :class:`Proc` starts a child (the node, the player, the recorder) in its own process
group with its output in files; the ``procs`` fixture stops every child a test started (SIGINT,
then SIGKILL after a grace period), so no process outlives its test.
"""

from __future__ import annotations

import ctypes
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from humanoid_estimator import bags
from humanoid_estimator.replay import cdr

from ..conftest import CONFIG_DIR, ROOT

os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 100)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
os.environ['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'
os.environ['PYTHONUNBUFFERED'] = '1'

PR_SET_PDEATHSIG = 1
PYTHON = sys.executable
CONFIG = str(CONFIG_DIR / 'talos.yaml')
SENSOR_TOPICS = ['/imu', '/joint_states', '/left_foot/wrench', '/right_foot/wrench']
NODE_CMD = [PYTHON, '-m', 'humanoid_estimator.ros.node']
CLI_CMD = [PYTHON, '-m', 'humanoid_estimator.cli']


def _die_with_parent() -> None:
    """Have the kernel SIGTERM the child if the test process dies (killed pytest, timeout)."""
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


class Proc:
    """A child process in its own process group, output captured in ``<dir>/<name>.log``.

    Args:
        name: Label (log file name).
        cmd: Command line.
        log_dir: Directory of the log file.
        env: Extra environment variables.
        cwd: Working directory (default: the repository root).

    """

    def __init__(self, name: str, cmd: list[str], log_dir: Path,
                 env: dict[str, str] | None = None, cwd: Path | None = None):
        self.name = name
        self.log_path = log_dir / f'{name}.log'
        self._log = self.log_path.open('wb')
        self.popen = subprocess.Popen(
            cmd, cwd=cwd or ROOT, stdin=subprocess.DEVNULL, stdout=self._log,
            stderr=subprocess.STDOUT, env={**os.environ, **(env or {})}, start_new_session=True,
            preexec_fn=_die_with_parent)

    def output(self) -> str:
        """Return everything the process printed so far."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def wait_for(self, pattern: str, timeout: float) -> str:
        """Wait until the output matches ``pattern`` (regex); return the output.

        Raises:
            AssertionError: Timeout, or the process ended first.

        """
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            text = self.output()
            if re.search(pattern, text, re.DOTALL):
                return text
            if self.popen.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f'{self.name}: no {pattern!r} within {timeout} s '
                             f'(exit {self.popen.poll()}):\n{self.output()[-3000:]}')

    def wait_for_last(self, pattern: str, value: str, timeout: float) -> str:
        """Wait until the last match of ``pattern``'s group 1 in the output is ``value``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            text = self.output()
            found = re.findall(pattern, text)
            if found and found[-1] == value:
                return text
            time.sleep(0.05)
        raise AssertionError(f'{self.name}: last {pattern!r} is not {value!r} after '
                             f'{timeout} s:\n{self.output()[-3000:]}')

    def wait(self, timeout: float) -> int:
        """Wait for the process to end by itself; return its exit status."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired as err:
            raise AssertionError(f'{self.name} still running after {timeout} s:\n'
                                 f'{self.output()[-3000:]}') from err

    def stop(self, grace: float = 10.0) -> int:
        """SIGINT the process (group), SIGKILL it after ``grace`` s; return the exit status."""
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                self.popen.wait(grace)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait(5)
        self._log.close()
        return self.popen.returncode


class Procs:
    """Start children for one test and stop all of them at its end."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.started: list[Proc] = []

    def start(self, name: str, cmd: list[str], env: dict[str, str] | None = None,
              cwd: Path | None = None) -> Proc:
        """Start ``cmd`` as child ``name``."""
        proc = Proc(name, cmd, self.log_dir, env, cwd)
        self.started.append(proc)
        return proc

    def node(self, *ros_args: str, name: str = 'node', cmd: list[str] | None = None) -> Proc:
        """Start the estimator node with config/talos.yaml and extra ``--ros-args``."""
        return self.start(name, (cmd or NODE_CMD) + ['--ros-args', '--params-file', CONFIG,
                                                     *ros_args])

    def recorder(self, out: Path, topics: list[str], name: str = 'recorder') -> Proc:
        """Start ``humanoid-estimator record`` and wait until it is running."""
        proc = self.start(name, CLI_CMD + ['record', str(out), '--topics', *topics,
                                           '--duration', '120'])
        return proc

    def play(self, bag: Path, *args: str, name: str = 'player') -> Proc:
        """Start ``humanoid-estimator play`` on the sensor topics of ``bag``."""
        return self.start(name, CLI_CMD + ['play', str(bag), '--wait-for-subscribers', '20',
                                           *args])

    def stop_all(self) -> None:
        """Stop every child still running (last started first)."""
        for proc in reversed(self.started):
            proc.stop()


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    p.stop_all()


def wait_for_subscription(topic: str, timeout: float) -> None:
    """Wait until some process subscribes to ``topic`` (seen from a helper node)."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('test_graph_probe', context=context)
    try:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if node.count_subscribers(topic) > 0:
                return
            time.sleep(0.05)
        raise AssertionError(f'nobody subscribed to {topic} within {timeout} s')
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def read_odometry(path: Path, topic: str = '/estimator/odom') -> tuple[np.ndarray, np.ndarray]:
    """Return (stamps [s] (N,), values (N, 85)) of a recorded Odometry topic, in record order."""
    stamps, rows = [], []
    for m in bags.read_messages(path, [topic], raw=[topic]):
        t, values = cdr.decode_odometry(m.msg)
        stamps.append(t)
        rows.append(values)
    return np.array(stamps), np.array(rows).reshape(-1, 85)


def read_diagnostics(path: Path) -> list[Diagnostics]:
    """Return the recorded /diagnostics, in record order."""
    from humanoid_estimator.core.convert import stamp_to_sec
    from humanoid_estimator.ros.messages import diagnostic_level, diagnostic_values

    out = []
    for m in bags.read_messages(path, ['/diagnostics']):
        out.append(Diagnostics(m.log_time, stamp_to_sec(m.msg.header.stamp), {
            s.name: (diagnostic_level(s), s.message, diagnostic_values(s))
            for s in m.msg.status}))
    return out


class Diagnostics(NamedTuple):
    """One recorded DiagnosticArray.

    Attributes:
        log_time: Receipt time at the recorder [ns, system clock].
        stamp: header.stamp [s] (the node clock: sim time with use_sim_time).
        status: Status name -> (level, message, key/values).

    """

    log_time: int
    stamp: float
    status: dict[str, tuple[int, str, dict[str, str]]]


FILTER = 'humanoid_estimator: filter'


def wait_until_drained(node: Proc, timeout: float = 120.0) -> None:
    """Wait until the node has worked through its input (its last IMU event is 'stopped')."""
    node.wait_for_last(r'imu input (stopped|resumed)', 'stopped', timeout)
