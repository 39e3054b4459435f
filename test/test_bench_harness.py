"""The harness-alone benchmark and repeated replays give coherent figures (no timing bounds)."""

from humanoid_estimator.bench import NullEstimator, bench_estimator, bench_harness, format_report
from humanoid_estimator.replay.run import run_bag

from .conftest import BAG_DIR, head_of_bag


def test_harness_alone_and_repeats(tmp_path, talos_config, talos):
    bag = tmp_path / 'head'
    head_of_bag(BAG_DIR / 'walk', bag, 1.0)
    # The no-op estimator emits one valid estimate per IMU tick: the harness runs in full.
    result = run_bag(bag, talos_config, NullEstimator(talos, talos_config))
    assert len(result.estimates) == result.pipeline.processed['imu']
    assert result.pipeline.health.divergences == 0
    harness = bench_harness(bag, talos_config, talos, repeat=2)
    assert harness['runs'] == 2
    assert 0 < harness['realtime_factor_median'] <= harness['realtime_factor_best']
    est = bench_estimator(bag, talos_config, 'ins', talos, repeat=2)
    assert est['replay']['runs'] == 2
    assert est['replay']['realtime_factor'] == est['replay']['realtime_factor_best']
    # The floor is timed after each replay, and each run's ticks are set against its own.
    runs = est['tick_over_floor_runs']
    assert len(runs) == 2 and min(runs) <= est['tick_over_floor'] <= max(runs)
    text = format_report([est], harness)
    assert 'harness alone' in text and 'best of 2' in text and 'timed after each replay' in text


def test_harness_report_shows_wall_cpu_and_the_reader(tmp_path, talos_config, talos):
    bag = tmp_path / 'head'
    head_of_bag(BAG_DIR / 'walk', bag, 0.5)
    harness = bench_harness(bag, talos_config, talos, repeat=1)
    assert 0 < harness['wall_s_best'] <= harness['wall_s_median']
    assert harness['cpu_s_median'] > 0 and harness['cpu_main_s_median'] > 0
    assert set(harness['stages_s_best']) == {'setup', 'read', 'decode', 'convert', 'estimate',
                                             'write', 'score'}
    assert harness['reader_process_s_best'] is None          # a small bag is read in-process
    text = format_report([], harness)
    assert 'replaying thread' in text and 'stages [s]' in text
    reader = {'cpu_s': 0.2, 'read_s': 0.1, 'decode_s': 0.1}
    assert 'reader process CPU 0.20' in format_report([], {**harness,
                                                            'reader_process_s_best': reader})
