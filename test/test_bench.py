"""The benchmark runs end to end and its figures are coherent (no timing assertions)."""

from humanoid_estimator.bench import bench_estimator, format_report

from .conftest import BAG_DIR, head_of_bag


def test_bench_figures(tmp_path, talos_config, talos):
    bag = tmp_path / 'head'
    head_of_bag(BAG_DIR / 'walk', bag, 2.5)
    result = bench_estimator(bag, talos_config, 'ins', talos)
    ticks = result['ticks']
    assert 0 < ticks['median'] <= ticks['p90'] <= ticks['p99'] <= ticks['max']
    assert result['replay']['realtime_factor'] > 0
    assert set(result['breakdown']) == {'process_imu', 'process_joints', 'process_wrench',
                                        'estimate'}
    assert result['pinocchio_floor']['kinematics']['median'] > 0
    assert result['tick_over_floor'] > 1.0
    # the walk's first 2.5 s are at rest then shifting weight: the estimate stays within 1 cm
    assert result['accuracy']['ate_rmse_m'] < 0.01
    text = format_report([result])
    assert '== ins ==' in text and 'Pinocchio floor' in text
