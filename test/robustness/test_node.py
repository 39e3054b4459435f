"""Bad-input catalogue, node rows: the catalogue bag played into the node over real middleware.

Reuses the harness of test/ros (child-process node in an isolated ROS domain, player and
recorder). One run covers every message-level fault of test_replay.Catalogue: each is counted
in /diagnostics, and no NaN or Inf is ever published.
"""

from __future__ import annotations

import time

import numpy as np

from humanoid_estimator import bags
from humanoid_estimator.ros.monitor import ERROR

from ..replay.synth import T0, write_standing_bag
from ..ros.conftest import FILTER, SENSOR_TOPICS, read_diagnostics
from ..ros.test_live import NODE_ARGS, RATE, filter_levels, run_live
from .test_replay import Catalogue


def test_node_counts_every_message_fault_and_publishes_only_finite_values(
        procs, tmp_path, talos, talos_config):
    hook = Catalogue(talos_config['imu.saturation_accel'])
    duration = 2.5
    bag = write_standing_bag(tmp_path / 'catalogue', talos, duration=duration, rate=RATE,
                             hook=hook)
    log, (t, odom), diags, _ = run_live(procs, tmp_path / 'out', bag, SENSOR_TOPICS)
    assert 'Traceback' not in log
    assert np.isfinite(odom).all() and np.isfinite(t).all()
    assert t.size >= 0.95 * (duration - 0.2) * RATE
    values = diags[-1].status[FILTER][2]
    rejected = {k[len('rejected.'):]: int(v) for k, v in values.items()
                if k.startswith('rejected.')}

    def count(stream, words):
        return sum(n for k, n in rejected.items() if k.startswith(stream) and words in k)

    assert count('imu', 'NaN or Inf') == hook.expect['imu: NaN/Inf']
    assert count('joints', 'NaN or Inf') == hook.expect['joints: NaN/Inf']
    assert count('left', 'NaN or Inf') == hook.expect['left: NaN/Inf']
    assert count('imu', 'saturated') == 1
    assert count('joints', 'do not match') == 1
    assert count('left', 'beyond 10000 N') == duration * RATE // 100
    stuck = count('right', 'stuck constant')
    assert abs(stuck - (400 - talos_config['time.stuck_timeout'] * RATE)) <= 2
    assert 'right foot wrench stuck' in log
    assert values['duplicate'] == '1' and values['resets'] == '0'
    # The hour-ahead IMU stamp froze nothing: the stamps run on to the end of the bag.
    assert t.max() < t.min() + duration and np.all(np.diff(t) > 0)


def test_node_with_joint_names_the_urdf_lacks_rejects_them_and_says_so(procs, tmp_path, talos):
    renamed = [f'robot_{n}' for n in talos.joint_names]      # another robot's naming
    bag = write_standing_bag(tmp_path / 'renamed', talos, duration=1.5, rate=RATE,
                             joint_names=renamed)
    node = procs.node(*NODE_ARGS)
    node.wait_for('ready', 60)
    out = tmp_path / 'out'
    rec = procs.recorder(out, ['/estimator/odom', '/diagnostics'])
    rec.wait_for('recording /diagnostics', 30)
    time.sleep(0.5)
    player = procs.play(bag, '--topics', *SENSOR_TOPICS, '--qos-history', 'keep_all')
    assert player.wait(120) == 0, player.output()
    time.sleep(1.0)
    assert rec.stop() == 0 and node.stop() == 0
    log = node.output()
    assert 'lacks 32 model joint(s)' in log and 'Traceback' not in log
    # No kinematics, no initialisation: nothing is published on /estimator/odom.
    assert not [m for m in bags.read_messages(out) if m.topic == '/estimator/odom']
    diags = read_diagnostics(out)
    values = diags[-1].status[FILTER][2]
    n = sum(int(v) for k, v in values.items() if k.startswith('rejected.joints')
            and 'lacks 32 model joint' in k)
    assert n >= 100, values          # counted (the last period may not have closed yet)
    assert values['initialised'] == 'false'


def test_node_reports_a_divergence_and_the_reinitialisation_in_diagnostics(procs, tmp_path,
                                                                          talos):
    """A long run of wrong kinematics (both knee encoders oscillating by 0.2 rad for 1 s).

    Both legs: with one, the other sole holds the base and the wrong one is re-anchored as
    slipping (InsEstimator._isolate_slip), which is no divergence.
    """
    knees = [list(talos.joint_names).index(f'leg_{side}_4_joint') for side in ('left', 'right')]

    def wrong_kinematics(topic, k, msg):
        if topic == '/joint_states' and RATE <= k < 2 * RATE:
            for sign, knee in zip((1.0, -1.0), knees, strict=True):
                msg.position[knee] += sign * 0.2 * np.sin(2.0 * np.pi * 3.0 * k / RATE)
        return msg

    bag = write_standing_bag(tmp_path / 'knee', talos, duration=3.5, rate=RATE,
                             hook=wrong_kinematics)
    log, (t, odom), diags, end = run_live(procs, tmp_path / 'out', bag, SENSOR_TOPICS)
    assert 'filter diverged (NIS above its gate' in log
    assert 're-initialised at rest' in log
    assert np.isfinite(odom).all()
    levels = filter_levels(diags)
    assert any(lv == ERROR and 'filter diverged' in msg for _, lv, msg, _ in levels), levels
    final = levels[-1][3]
    assert final['health.divergences'] == '1' and final['health.reinitialisations'] == '1'
    assert final['health.waiting'] == 'false'
    # Nothing was published while the filter waited, and it published again afterwards.
    rel = t - T0
    assert np.max(np.diff(rel)) > 0.3 and np.sum(rel > 2.5) >= 0.9 * RATE
