"""node.thread_priority: SCHED_FIFO for the executor thread, refused gracefully, validated."""

from __future__ import annotations

import os
import threading

import pytest
import rclpy
from rclpy.parameter import Parameter

from humanoid_estimator.core.errors import ConfigError
from humanoid_estimator.ros import node as node_module
from humanoid_estimator.ros.node import EstimatorNode, set_thread_priority


class Log:
    """Collect what a logger was told."""

    def __init__(self):
        self.warnings: list[str] = []
        self.infos: list[str] = []

    def warning(self, text: str) -> None:
        self.warnings.append(text)

    def info(self, text: str) -> None:
        self.infos.append(text)


def in_thread(fn):
    """Run ``fn`` in a new thread (this one keeps its scheduling); return its result."""
    out = {}
    worker = threading.Thread(target=lambda: out.update(result=fn()))
    worker.start()
    worker.join(10)
    return out['result']


def test_zero_leaves_the_scheduling_alone(monkeypatch):
    def refuse(*args):
        raise AssertionError('sched_setscheduler must not be called for priority 0')

    monkeypatch.setattr(node_module.os, 'sched_setscheduler', refuse)
    log = Log()
    assert set_thread_priority(0, log) is False
    assert not log.warnings and not log.infos


def test_a_refusal_warns_and_the_node_carries_on(monkeypatch):
    calls = []

    def refuse(pid, policy, param):
        calls.append((pid, policy, param.sched_priority))
        raise PermissionError(1, 'Operation not permitted')

    monkeypatch.setattr(node_module.os, 'sched_setscheduler', refuse)
    log = Log()
    assert set_thread_priority(40, log) is False
    assert calls == [(0, os.SCHED_FIFO, 40)]         # the calling thread, FIFO, as asked
    (text,) = log.warnings
    assert 'node.thread_priority 40' in text and 'Operation not permitted' in text
    assert 'default scheduling' in text and 'CAP_SYS_NICE' in text


def test_the_calling_thread_runs_fifo_when_permitted():
    main_policy = os.sched_getscheduler(0)
    log = Log()

    def raise_priority():
        ok = set_thread_priority(10, log)
        return ok, os.sched_getscheduler(0), os.sched_getparam(0).sched_priority

    ok, policy, priority = in_thread(raise_priority)
    if not ok:
        pytest.skip(f'SCHED_FIFO not permitted here: {log.warnings}')
    assert (policy, priority) == (os.SCHED_FIFO, 10)
    assert 'SCHED_FIFO' in log.infos[0] and 'priority 10' in log.infos[0]
    assert os.sched_getscheduler(0) == main_policy      # only that thread changed


@pytest.mark.parametrize(('value', 'words'), [
    (100, 'above|out of range'), (-1, 'below|out of range'), (10.0, 'expecting type|type')])
def test_bad_priorities_are_rejected_naming_the_parameter(value, words):
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(ConfigError, match=words) as err:
            EstimatorNode(context=context, parameter_overrides=[
                Parameter('node.thread_priority', value=value)])
        assert 'node.thread_priority' in str(err.value)
    finally:
        rclpy.shutdown(context=context)


def test_node_process_runs_its_executor_thread_fifo_or_says_why_not(procs):
    node = procs.node('-p', 'node.thread_priority:=10')
    text = node.wait_for('SCHED_FIFO', 60)
    node.wait_for('ready', 60)
    if 'could not set SCHED_FIFO' in text:
        assert node.popen.poll() is None, text             # it warned and runs on
    else:
        # The node spins in its main thread, whose id is the process id.
        assert os.sched_getscheduler(node.popen.pid) == os.SCHED_FIFO
        assert os.sched_getparam(node.popen.pid).sched_priority == 10
    assert node.stop() == 0
    assert 'Traceback' not in node.output()
