"""The latency benchmark's plumbing: the bag's ticks, one short echo case, the summary table."""

from __future__ import annotations

import sys

import numpy as np

from humanoid_estimator.ros import latency_bench as lb


def test_ticks_hold_the_four_sensor_messages_of_one_stamp_in_topic_order():
    ticks = lb.load_ticks(lb.WALK)
    assert len(ticks) > 10000
    stamps = [s for s, _ in ticks]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    for stamp, msgs in ticks[100:110]:
        assert tuple(t for t, _ in msgs) == lb.TOPICS
        assert all(lb.stamp_ns(data) == stamp for _, data in msgs)


def test_an_echo_case_measures_every_tick():
    ticks = lb.load_ticks(lb.WALK)
    cmd = [sys.executable, '-m', 'humanoid_estimator.ros.latency_bench', '--serve-echo',
           'events']
    r = lb.run_case('echo (events)', cmd, ticks, 200.0, 1.0)
    # Reliable both ways: a tick can be late on a busy machine, not lost.
    assert r['ticks'] == 200 and r['missing'] == 0
    assert 0.0 < r['median_ms'] <= r['p99_ms'] <= r['max_ms']
    assert not r['realtime_refused'] and len(r['load'].split()) == 3


def test_summary_gives_the_medians_over_the_rounds(capsys):
    runs = [{'case': 'ins node (events)', 'rate_hz': 1000.0, 'median_ms': m, 'p99_ms': p,
             'missing': n} for m, p, n in ((0.5, 1.0, 0), (0.7, 9.0, 3), (0.4, 2.0, 0))]
    lb.print_summary(runs)
    row = capsys.readouterr().out.splitlines()[-1].split()
    assert row[-5:-1] == ['3', '3', f'{np.median([0.5, 0.7, 0.4]):.3f}', '2.000']
    assert row[-1] == '1.00-9.00'
