"""The bag player and recorder over the middleware: what is played is what is recorded."""

from __future__ import annotations

import signal
import time

import numpy as np

from humanoid_estimator import bags
from humanoid_estimator.cli import main

from ..replay.synth import GT_TOPIC, T0, write_standing_bag
from .conftest import SENSOR_TOPICS


def test_play_then_record_round_trips_every_message(procs, tmp_path, talos):
    bag = write_standing_bag(tmp_path / 'stand', talos, duration=0.5, rate=200.0)
    topics = [*SENSOR_TOPICS, GT_TOPIC]
    out = tmp_path / 'copy'
    rec = procs.recorder(out, [*topics, '/clock'])
    # The recorder subscribes once the topics exist: the player creates them, then waits.
    player = procs.play(bag, '--topics', *topics, '--clock', '--qos-depth', '1000')
    for topic in topics:
        rec.wait_for(f'recording {topic} ', 60)
    assert player.wait(60) == 0
    assert 'played 500 messages on 5 topics' in player.output()
    time.sleep(0.5)
    assert rec.stop() == 0
    assert 'recorded' in rec.output()
    original = {}
    for m in bags.read_messages(bag, topics, raw=topics):
        original.setdefault(m.topic, []).append(bytes(m.msg))
    copied = {}
    for m in bags.read_messages(out, topics, raw=topics):
        copied.setdefault(m.topic, []).append(bytes(m.msg))
    # The player waited for the recorder's subscriptions: every message arrived, byte for byte.
    for topic in topics:
        assert copied[topic] == original[topic], topic
    clock = [m.msg.clock for m in bags.read_messages(out, ['/clock'])]
    sim = np.array([c.sec + c.nanosec * 1e-9 for c in clock])
    assert sim.size > 10 and np.all(np.diff(sim) > 0)
    assert T0 <= sim[0] and sim[-1] <= T0 + 0.5


def test_play_rejects_unknown_topic_and_bad_rate(tmp_path, talos, capsys):
    bag = write_standing_bag(tmp_path / 'stand', talos, duration=0.1)
    assert main(['play', str(bag), '--topics', '/nope']) == 2
    assert "no topic '/nope'" in capsys.readouterr().err
    assert main(['play', str(bag), '--rate', '0']) == 2
    assert '--rate must be positive' in capsys.readouterr().err


def test_node_stops_cleanly_on_sigterm(procs):
    node = procs.node()
    node.wait_for('ready', 60)
    node.popen.send_signal(signal.SIGTERM)
    assert node.wait(30) == 0
    assert 'Traceback' not in node.output()
