"""The benchmark runs end to end and its figures are coherent (no timing assertions)."""

import time
from types import SimpleNamespace

import numpy as np
import pytest

from humanoid_estimator import bench
from humanoid_estimator.bench import bench_estimator, format_report
from humanoid_estimator.core.estimator import Estimator, make_estimator

from .conftest import BAG_DIR, head_of_bag
from .core.test_dynamics import Standing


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
    first = result['first_use']
    assert first['cpu_s'] >= 0 and first['compilations'] >= 0
    assert first['compilations_after_warm_up'] == 0      # the warm-up took every code path
    assert 0 < first['longest_call_cpu_s'] and first['cold_realtime_factor'] > 0
    # the walk's first 2.5 s are at rest then shifting weight: the estimate stays within 1 cm
    assert result['accuracy']['ate_rmse_m'] < 0.01
    text = format_report([result])
    assert '== ins ==' in text and 'Pinocchio floor' in text and 'first use' in text


class _SlowFirstUse(Estimator):
    """The ins estimator, with a first call that spends BURN s of CPU (a JIT compile)."""

    BURN = 0.4      # [s] of thread CPU time
    burnt = False   # once per process, as numba compiles once

    def __init__(self, robot, config):
        self.inner = make_estimator('ins', robot, config)
        super().__init__(robot, config)
        self.stats = self.inner.stats
        self.name = 'ins'

    def process_imu(self, imu):
        if not _SlowFirstUse.burnt:
            _SlowFirstUse.burnt = True
            end = time.thread_time() + self.BURN
            while time.thread_time() < end:
                pass
        self.inner.process_imu(imu)

    def process_joints(self, joints):
        self.inner.process_joints(joints)

    def process_wrench(self, wrench):
        self.inner.process_wrench(wrench)

    def estimate(self):
        return self.inner.estimate()

    def reset(self):
        self.inner.reset()


def test_first_use_is_reported_apart_and_kept_out_of_the_tick_figures(tmp_path, talos_config,
                                                                      talos, monkeypatch):
    bag = tmp_path / 'head'
    head_of_bag(BAG_DIR / 'walk', bag, 1.5)
    monkeypatch.setattr(_SlowFirstUse, 'burnt', False)
    monkeypatch.setattr(bench, 'make_estimator', lambda name, robot, config: _SlowFirstUse(
        robot, config))
    result = bench_estimator(bag, talos_config, 'ins', talos, repeat=1)
    burn = _SlowFirstUse.BURN
    # The spent CPU is the first-use figure (plus whatever the cold run paid besides) ...
    assert result['first_use']['cpu_s'] > 0.75 * burn
    assert result['first_use']['longest_call_cpu_s'] >= burn
    # ... and in none of the timed ticks: a tick of ins is well under a tenth of it.
    assert result['ticks_cpu']['max'] * 1e-6 < 0.5 * burn


def test_first_use_counts_only_the_calls_clearly_slower_than_their_warm_counterpart():
    rng = np.random.default_rng(4)
    warm = {p: rng.integers(20_000, 60_000, 1000).tolist() for p in bench.PHASES}
    cold = {p: [t + int(rng.integers(-15_000, 15_000)) for t in v] for p, v in warm.items()}
    cold['process_imu'][0] += 3_000_000_000          # a 3 s compile in the first call
    cold['process_joints'][5] += 40_000_000          # a 40 ms cache load later on
    cold['estimate'] = cold['estimate'][:-1]          # a call fewer: paired in order
    warm['process_wrench'][7] = 2_000_000            # a slow call, as slow as its cold one
    cold['process_wrench'][7] = 4_000_000            # (contention): not first use
    extra = bench._first_use_s(SimpleNamespace(samples=cold), SimpleNamespace(samples=warm))
    assert extra == pytest.approx(3.04, abs=3e-5)     # those two calls, their noise included


def test_dynamics_bench_times_its_linear_algebra_floor_at_the_ticks_sizes(tmp_path,
                                                                          talos_config, talos):
    bag = tmp_path / 'head'
    head_of_bag(BAG_DIR / 'walk', bag, 1.5)
    result = bench_estimator(bag, talos_config, 'dynamics', talos, repeat=1)
    la = result['linear_algebra_floor']
    assert la is not None and 0 < la['us']['median'] <= la['us']['max']
    # At rest on both feet: 97 error-state coordinates (x, the base wrench and accelerometer
    # biases and two anchors), all active; the dynamics rows of F read x and the biases (85);
    # the dense stage is the gyro, the accelerometer and each sole's velocity and pose (6 + 24
    # rows), then the two encoder groups of Talos' 32 joints.
    n, nv, a, stages = 97, 38, 97, (30, 32, 32)
    nx = 2 * nv
    # The dense rows read the active columns where their Jacobian is nonzero (counted in
    # test_covariance_sizes_count_the_dense_rows_nonzero_columns): 987 at rest on both feet.
    reads = la['dense_reads']
    assert reads == 3 * 7 + 3 * 82 + 2 * 12 * 30
    expected = nv * (nx + 9) * n + nx * (nx + 9) * nv + reads * (2 * a + 30) + sum(
        m ** 3 // 6 + m * m * a + a * (a + 1) * m for m in stages)
    assert la['multiply_adds'] == expected
    assert la['gflops'] > 0
    assert result['full_floor_us'] > result['floor_us'] > 0
    # The Pinocchio floor of a dynamics tick: the ABA derivatives, the kinematics and frame
    # derivatives of its measurement rows and the mean's ABA (one run: its own medians).
    kernels = result['pinocchio_floor']
    assert result['floor_us'] == pytest.approx(sum(
        kernels[k]['median'] for k in ('aba_derivatives', 'kinematics_derivatives', 'aba')))
    assert result['tick_over_full_floor'] == pytest.approx(
        result['ticks']['median'] / result['full_floor_us'])
    text = format_report([result])
    assert 'linear-algebra floor' in text and 'tick / full floor' in text


def test_covariance_sizes_follow_the_stance(talos_config, talos):
    est = make_estimator('dynamics', talos, talos_config)
    assert est.covariance_sizes() is None           # before the first update
    est._last_layout = est._layout(True, True, ['left'], ['left'], ['left'])
    assert est.covariance_sizes()[:5] == (97, 38, 9, 91, (18, 32, 32))
    est._last_layout = est._layout(True, False, [], [], [])
    assert est.covariance_sizes() == (97, 38, 9, 85, (32, 32), 0)   # no dense rows


def test_covariance_sizes_count_the_dense_rows_nonzero_columns(talos_config, talos):
    est = make_estimator('dynamics', talos, talos_config)
    sim = Standing(talos, talos_config)
    states = [sim.feed(est, k) for k in range(400)]
    assert states[-1] is not None
    n, nv, nb, a, stages, reads = est.covariance_sizes()
    assert (n, a, stages) == (97, 97, (30, 32, 32))
    # Per group, rows x the columns fuse multiplies over (its runs of nonzero columns); the
    # dense groups' rows of Hd start at 0, theirs in the residual after the encoders' (ms).
    lay = est._last_layout
    Hd = est._Hd[:30, :a]
    per_group = {name: (e - o) * int(np.count_nonzero(Hd[o - lay.ms:e - lay.ms].any(axis=0)))
                 for name, o, e, *_ in lay.spans[2:]}
    assert reads == sum(per_group.values())
    # Talos' IMU is on its torso: the gyro reads the base's angular velocity and the two
    # torso joints (angle and rate); the accelerometer reads every coordinate of x and the
    # biases but the base position (85 - 3). Both soles' rows read the base and the legs,
    # in position or velocity, and the pose rows the anchors (6 + 12 + 12 columns).
    assert per_group['gyro'] == 3 * 7
    assert per_group['accel'] == 3 * (2 * nv + nb - 3)
    assert per_group['foot_velocity'] == per_group['foot_pose'] == 12 * 30
