"""``humanoid-estimator bench``: how fast each estimator is, and how far above Pinocchio's floor.

For each estimator, on one bag (default: the bundled walk), in one run:

- first use: the estimators' numba kernels are compiled (or loaded from numba's on-disk cache)
  the first time they run, which stalls the first ticks of a node or a replay. A first replay
  warms the estimator up and is compared call by call with the next one (same bag, same calls):
  the CPU time its construction and calls took beyond their counterparts, counting the calls
  clearly slower (:data:`FIRST_USE_MIN_S`, :data:`FIRST_USE_RATIO`: a compile or cache load
  takes milliseconds to seconds; smaller differences are noise), is the first-use cost, shown
  on its own with the number of kernel compilations (none: loaded from the cache) and the
  longest single call (any compilation during the timed replays is reported). numba's own
  start-up is paid by the first estimator of a bench run, and the kernels it shares with the
  next one (``core.linalg``) are loaded already then; the pipeline's health-check kernels
  (``core.health``) load at the first estimate of the run, in the first replay's speed but not
  in the first-use figure. Every other figure comes from replays after the warm-up;
- replay with bag I/O, decoding, conversion, the pipeline and the output bag: per-tick
  estimator time (median, p90, p99, max) and the speed relative to real time (wall and CPU
  time);
- a breakdown of a tick: propagation (``process_imu``), the joint update (``process_joints``),
  the wrench/contact step (``process_wrench``) and building the estimate, plus the estimator's
  own phase timings when it keeps them (the dynamics EKF: dynamics derivatives, measurement
  Jacobians, linear algebra);
- the Pinocchio kernels a tick cannot avoid, timed in the same process on the bag's own
  configurations right after each replay (each run's ticks over its own floor): forward
  kinematics with the joint Jacobians and frame placements (``ins``), and for the dynamics EKF
  ``computeABADerivatives`` with the foot wrenches, ``computeForwardKinematicsDerivatives``
  with the IMU's and the soles' frame derivatives, and the ``aba`` of the mean's step. The
  ratio tick / floor does not depend much on the machine;
- for the dynamics EKF, the linear algebra its covariance cannot avoid at the sizes of the bag's
  own ticks (:func:`linear_algebra_floor`): the two dense products of the propagation, the
  dense measurement rows' H P, H P H^T and H A over their nonzero columns, and, per
  sequential update stage, the Cholesky factor, the two triangular solves and the two
  rank-m products of the Joseph form, each one BLAS call timed alone in one compiled pass. With
  it, tick / (Pinocchio + linear-algebra floor) is the share of a tick spent on anything else.

The per-tick figures and the replay speed come from ``--repeat`` plain replays (no phase timer
in the way; ticks pooled, speed of the best and the median run), and the harness alone is timed
with a no-op estimator (:class:`NullEstimator`), so that what the estimator costs and what bag
I/O, decoding and the pipeline cost are told apart. The replay speed is always the wall time of
the whole replay (bag read, decode, estimate, write, score); large bags are read and decoded by a
second process (``replay.run``), so the CPU time of the process and of that reader, and of the
replaying thread alone, are shown beside it.

Figures are medians over many ticks; the machine is shared, so compare ratios, not absolutes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numba import njit
from numba.core import event

from humanoid_estimator.core.config import Config, load_config
from humanoid_estimator.core.estimator import Estimator, make_estimator
from humanoid_estimator.core.linalg import cholesky, gemm, solve_columns, syrk_t_lower
from humanoid_estimator.core.measurements import (
    BaseState,
    ImuSample,
    JointSample,
    WrenchSample,
)
from humanoid_estimator.core.robot import FEET, RobotModel

PHASES = ('process_imu', 'process_joints', 'process_wrench', 'estimate')
# A call of the first replay is first use when it took this much longer than its counterpart
# in the next replay [s], and this many times as long (a compile or a cache load takes
# milliseconds to seconds; contention with other processes slows a call down less).
FIRST_USE_MIN_S = 1e-3
FIRST_USE_RATIO = 3.0


class PhaseTimer(Estimator):
    """Wrap an estimator and time each call by phase; keep a few joint samples for the floor.

    Times are the thread's CPU time (``time.thread_time_ns``): on a shared machine they leave
    out the time the process waits for a core, which wall-clock ticks include.

    Args:
        inner: The estimator to time.
        keep_every: Keep every n-th joint sample (for timing Pinocchio on real states).

    """

    def __init__(self, inner: Estimator, keep_every: int = 20):
        super().__init__(inner.robot, inner.config)
        self.inner = inner
        self.name = inner.name
        self.samples: dict[str, list[int]] = {p: [] for p in PHASES}
        self.joints: list[JointSample] = []
        self.wrenches: dict[str, WrenchSample] = {}
        self.floor_inputs: list[tuple[JointSample, dict[str, WrenchSample]]] = []
        # Sizes of the covariance work of every n-th tick, when the estimator tells them.
        self.covariance_sizes: list[tuple[int, int, int, int, tuple[int, ...], int]] = []
        self._sizes = getattr(inner, 'covariance_sizes', None)
        self._keep_every = keep_every
        self._count = 0
        self.ticks: list[int] = []          # CPU time per IMU tick, all phases [ns]
        self.emitted: list[bool] = []
        self._clock = time.thread_time_ns

    @property
    def stats(self):  # type: ignore[override]
        """Return the inner estimator's statistics."""
        return self.inner.stats

    @stats.setter
    def stats(self, value) -> None:  # the base class assigns it once; keep the inner one
        pass

    def process_imu(self, imu: ImuSample) -> None:
        """Time the inner call."""
        t0 = self._clock()
        self.inner.process_imu(imu)
        dt = self._clock() - t0
        self.samples['process_imu'].append(dt)
        self.ticks.append(dt)
        self.emitted.append(False)
        if self._sizes is not None and len(self.ticks) % self._keep_every == 0:
            sizes = self._sizes()
            if sizes is not None:
                self.covariance_sizes.append(sizes)

    def process_joints(self, joints: JointSample) -> None:
        """Time the inner call; keep every n-th sample with the latest wrenches."""
        t0 = self._clock()
        self.inner.process_joints(joints)
        dt = self._clock() - t0
        self.samples['process_joints'].append(dt)
        if self.ticks:
            self.ticks[-1] += dt
        self._count += 1
        if self._count % self._keep_every == 0 and joints.tau is not None:
            self.floor_inputs.append((joints, dict(self.wrenches)))

    def process_wrench(self, wrench: WrenchSample) -> None:
        """Time the inner call."""
        self.wrenches[wrench.foot] = wrench
        t0 = self._clock()
        self.inner.process_wrench(wrench)
        dt = self._clock() - t0
        self.samples['process_wrench'].append(dt)
        if self.ticks:
            self.ticks[-1] += dt

    def estimate(self) -> BaseState | None:
        """Time the inner call."""
        t0 = self._clock()
        state = self.inner.estimate()
        dt = self._clock() - t0
        self.samples['estimate'].append(dt)
        if self.ticks:
            self.ticks[-1] += dt
            self.emitted[-1] = state is not None
        return state

    def reset(self) -> None:
        """Reset the inner estimator."""
        self.inner.reset()

    def tick_cpu(self) -> dict[str, float]:
        """Return the percentiles of the CPU time of the ticks that gave an estimate [us]."""
        ticks = np.asarray(self.ticks, float)[np.asarray(self.emitted, bool)]
        return _percentiles(ticks * 1e-3) if ticks.size else {}

    def longest_call_s(self) -> float:
        """Return the CPU time of the longest single call [s] (0 without calls)."""
        return max((max(v) for v in self.samples.values() if v), default=0) * 1e-9

    def breakdown(self) -> dict[str, dict[str, float]]:
        """Return phase -> {'median', 'mean', 'p99'} [us] per call."""
        return {p: _percentiles(np.asarray(v, float) * 1e-3) for p, v in self.samples.items()
                if v}


def _first_use_s(cold: PhaseTimer, warm: PhaseTimer) -> float:
    """Return the CPU time [s] the calls of ``cold`` took beyond those of ``warm``.

    Calls are paired in order per phase (two replays of one bag make the same calls); only
    pairs differing by more than :data:`FIRST_USE_MIN_S` and :data:`FIRST_USE_RATIO` count.
    """
    extra = 0.0
    for phase, samples in cold.samples.items():
        n = min(len(samples), len(warm.samples[phase]))
        c = np.asarray(samples[:n], float) * 1e-9
        w = np.asarray(warm.samples[phase][:n], float) * 1e-9
        d = c - w
        extra += float(d[(d > FIRST_USE_MIN_S) & (c > FIRST_USE_RATIO * w)].sum())
    return extra


def _percentiles(us: np.ndarray) -> dict[str, float]:
    return {'median': float(np.median(us)), 'mean': float(np.mean(us)),
            'p90': float(np.percentile(us, 90)), 'p99': float(np.percentile(us, 99)),
            'max': float(np.max(us))}


def _time_call(fn: Any, args_list: list[tuple[Any, ...]], repeat: int) -> np.ndarray:
    clock = time.perf_counter_ns
    out = np.empty(len(args_list) * repeat)
    k = 0
    for _ in range(repeat):
        for args in args_list:
            t0 = clock()
            fn(*args)
            out[k] = clock() - t0
            k += 1
    return out * 1e-3


def pinocchio_floor(robot: RobotModel, inputs: list[tuple[JointSample, dict[str, WrenchSample]]],
                    repeat: int = 5, kinematic_model: tuple[pin.Model, np.ndarray] | None = None
                    ) -> dict[str, np.ndarray]:
    """Time the Pinocchio kernels a tick cannot avoid, on the given joint states [us].

    Args:
        robot: The robot model.
        inputs: Joint samples with the latest wrenches.
        repeat: Timed passes over the inputs.
        kinematic_model: The model an estimator runs its kinematics on and its joints'
            indices in the joint vector (``ins``: the joints that move the IMU, base and
            soles), for the kinematics floor; None for the full model.

    Returns:
        'kinematics' (forwardKinematics with velocities, computeJointJacobians,
        updateFramePlacements: the ``ins`` tick's), 'aba_derivatives' (computeABADerivatives
        with the foot wrenches as external forces, on the full model), and the dynamics
        EKF's other two: 'kinematics_derivatives' (computeForwardKinematicsDerivatives, the
        IMU frame's acceleration derivatives and each sole's velocity derivatives: its
        measurement Jacobians) and 'aba' (the forward dynamics of the mean's step) -> the
        time of each call [us].

    """
    model = robot.model
    data = model.createData()
    kmodel, kcols = kinematic_model or (model, np.arange(robot.nj))
    kdata = kmodel.createData()
    oMb = pin.SE3.Identity()
    kin_args, aba_args = [], []
    for joints, wrenches in inputs:
        q = robot.configuration(oMb, joints.q)
        v = np.concatenate((np.zeros(6), joints.v))
        kin_args.append((np.r_[q[:7], joints.q[kcols]], np.r_[v[:6], joints.v[kcols]]))
        tau = np.concatenate((np.zeros(6), joints.tau))
        fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            fext.append(pin.Force.Zero())
        for foot in FEET:
            w = wrenches.get(foot)
            if w is None:
                continue
            frame = model.frames[robot.feet[foot].frame_id]
            fext[frame.parentJoint] = frame.placement.act(pin.Force(w.force, w.torque))
        aba_args.append((q, v, tau, fext))

    def kinematics(q: np.ndarray, v: np.ndarray) -> None:
        pin.forwardKinematics(kmodel, kdata, q, v)
        pin.computeJointJacobians(kmodel, kdata, q)
        pin.updateFramePlacements(kmodel, kdata)

    def aba_derivatives(q, v, tau, fext) -> None:
        pin.computeABADerivatives(model, data, q, v, tau, fext)

    zero_a = np.zeros(model.nv)
    imu = robot.imu_frame_id
    soles = [f.frame_id for f in robot.feet.values()]

    def kinematics_derivatives(q, v, tau, fext) -> None:
        pin.computeForwardKinematicsDerivatives(model, data, q, v, zero_a)
        pin.getFrameAccelerationDerivatives(model, data, imu, pin.LOCAL)
        for fid in soles:
            pin.getFrameVelocityDerivatives(model, data, fid, pin.LOCAL)

    def aba(q, v, tau, fext) -> None:
        pin.aba(model, data, q, v, tau, fext)

    floor = {}
    if kin_args:
        floor['kinematics'] = _time_call(kinematics, kin_args, repeat)
    if aba_args:
        floor['aba_derivatives'] = _time_call(aba_derivatives, aba_args, repeat)
        floor['kinematics_derivatives'] = _time_call(kinematics_derivatives, aba_args, repeat)
        floor['aba'] = _time_call(aba, aba_args, repeat)
    return floor


# The Pinocchio kernels each estimator's tick runs (its floor is their sum).
FLOOR_KERNELS = {'ins': ('kinematics',),
                 'dynamics': ('aba_derivatives', 'kinematics_derivatives', 'aba')}


def _floors(robot: RobotModel, timer: PhaseTimer
            ) -> tuple[dict[str, np.ndarray], dict[str, Any] | None]:
    """Time the Pinocchio floor and, when the estimator gave its sizes, the linear algebra's."""
    inner = timer.inner
    kinematic = ((inner.model, inner.kinematic_joints)
                 if hasattr(inner, 'kinematic_joints') else None)
    return (pinocchio_floor(robot, timer.floor_inputs, kinematic_model=kinematic),
            linear_algebra_floor(timer.covariance_sizes) if timer.covariance_sizes else None)


def covariance_multiply_adds(sizes: tuple[int, int, int, int, tuple[int, ...], int]) -> int:
    """Return the multiply-adds of the linear-algebra floor of one tick of these sizes.

    Propagation (n, nv, nb; nz = 2 nv + nb, the coordinates the dynamics rows of F read):
    Fv P[:nz] (nv x nz by nz x n) and Y Fv^T (2nv x nz by nz x nv). The dense rows (the first
    stage, md rows, reading ``reads`` row-columns in all): H P and H A over the active
    indices (reads x a each) and H P H^T (reads x md). Each update stage of m rows over the a
    active indices: the Cholesky factor of S (m^3 / 6), the two triangular solves of the
    n x m gain (m^2 a in all), and the two rank-m products of the Joseph form on the lower
    triangle of P (a (a + 1) m / 2 each).
    """
    n, nv, nb, a, stages, reads = sizes
    nx = 2 * nv
    nz = nx + nb
    total = nv * nz * n + nx * nz * nv
    if reads:
        total += reads * (2 * a + stages[0])
    for m in stages:
        total += m ** 3 // 6 + m * m * a + a * (a + 1) * m
    return total


@njit(cache=True)
def _covariance_floor(P: np.ndarray, Fv: np.ndarray, Y: np.ndarray, G: np.ndarray,
                      M: np.ndarray, A: np.ndarray, WT0: np.ndarray, WT: np.ndarray,
                      S0: np.ndarray, S: np.ndarray, stages: np.ndarray, Hc: np.ndarray,
                      Pc: np.ndarray, HP: np.ndarray, HPc: np.ndarray, Sd: np.ndarray
                      ) -> None:
    """Run the BLAS calls of :func:`covariance_multiply_adds` once (the values are random).

    The solves' right-hand sides and S are copied from fixed ones first, so that repeated
    passes neither factor a factor nor drift into denormals; the rank-m products subtract
    a tiny multiple from A, which stays positive definite for any number of passes. The
    dense rows' products are one dgemm each over their mean number of nonzero columns
    (``Hc``: md x c, ``Pc``: c x a; ``HPc``: md x c, H P's columns that H P H^T reads), the
    same multiply-adds as the filter's per-group ones.
    """
    gemm(1.0, Fv, False, P[:Fv.shape[1]], False, 0.0, G)
    gemm(1.0, Y, False, Fv, True, 0.0, M)
    if Hc.shape[1] > 0:
        gemm(1.0, Hc, False, Pc, False, 0.0, HP)             # H P
        gemm(1.0, HPc, False, Hc, True, 0.0, Sd)              # H P H^T
        gemm(1.0, Hc, False, Pc, False, 0.0, HP)             # H A (the Joseph form's)
    for m in stages:
        Sm = S[:m, :m]
        Sm[:] = S0[:m, :m]
        Wm = WT[:m]
        Wm[:] = WT0[:m]
        cholesky(Sm)
        solve_columns(Sm, Wm, True)
        syrk_t_lower(-1e-9, Wm, A)
        # The back substitution, as the filter does it (``solve_columns_back``): dtrsm's
        # forward variant, OpenBLAS's faster one (here without the reversed copies).
        solve_columns(Sm, Wm, True)
        syrk_t_lower(-1e-9, Wm, A)      # the Joseph product's lower triangle: same work


def linear_algebra_floor(samples: list[tuple[int, int, int, int, tuple[int, ...], int]],
                         repeat: int = 200
                         ) -> dict[str, Any]:
    """Time the linear algebra a dynamics tick cannot avoid, at the sizes of ``samples``.

    What is left out is small (the 6 x 6 blocks of the root, the gathers, the residuals and
    the corrections): the figure is a lower bound of the covariance work of a tick, as BLAS
    does it on this machine.

    Args:
        samples: Sizes of sampled ticks (``DynamicsEstimator.covariance_sizes``).
        repeat: Timed passes per distinct size (the median is taken).

    Returns:
        'us' (percentiles over the sampled ticks of the floor at each tick's sizes),
        'multiply_adds' (median per tick), 'dense_reads' (median of the dense rows' reads,
        see ``DynamicsEstimator.covariance_sizes``) and 'gflops' (2 multiply-adds / median
        time).

    """
    rng = np.random.default_rng(0)
    clock = time.perf_counter_ns
    per_size: dict[tuple[int, int, int, int, tuple[int, ...], int], float] = {}
    for sizes in sorted(set(samples)):
        n, nv, nb, a, stages, reads = sizes
        nx, m_max = 2 * nv, max(stages, default=1)
        nz = nx + nb
        md = stages[0] if reads else 0
        c = round(reads / md) if md else 0      # mean nonzero columns of a dense row
        X = rng.standard_normal((n, n))
        P = X @ X.T + n * np.eye(n)
        A = P[:a, :a].copy()
        S0 = P[:m_max, :m_max].copy()
        WT0 = rng.standard_normal((m_max, a))
        args = (P, rng.standard_normal((nv, nz)), rng.standard_normal((nx, nz)),
                np.empty((nv, n)), np.empty((nx, nv)), A, WT0, np.empty_like(WT0), S0,
                np.empty_like(S0), np.array(stages, dtype=np.int64),
                rng.standard_normal((md, c)), rng.standard_normal((c, a)), np.empty((md, a)),
                rng.standard_normal((md, c)), np.empty((md, md)))
        _covariance_floor(*args)
        times = np.empty(repeat)
        for k in range(repeat):
            t0 = clock()
            _covariance_floor(*args)
            times[k] = clock() - t0
        per_size[sizes] = float(np.median(times)) * 1e-3
    us = np.array([per_size[s] for s in samples])
    fma = np.array([covariance_multiply_adds(s) for s in samples], float)
    return {'us': _percentiles(us), 'multiply_adds': float(np.median(fma)),
            'dense_reads': float(np.median([s[5] for s in samples])),
            'gflops': float(np.median(2e-3 * fma / us))}


class NullEstimator(Estimator):
    """Do nothing and report a fixed, valid estimate each tick: times the harness alone.

    The estimate's arrays are made once and shared by every estimate (they never change), so
    that what is timed is the harness, not allocations of the no-op estimator.

    Args:
        robot: The robot model.
        config: The config.

    """

    name = 'null'

    def __init__(self, robot: RobotModel, config: Config):
        super().__init__(robot, config)
        self.t: float | None = None
        self._cov = np.eye(6) * 1e-4
        self._zero = np.zeros(3)
        self._identity = np.array([0.0, 0.0, 0.0, 1.0])

    def process_imu(self, imu: ImuSample) -> None:
        """Keep the stamp."""
        self.t = imu.t

    def process_joints(self, joints: JointSample) -> None:
        """Ignore the sample."""

    def process_wrench(self, wrench: WrenchSample) -> None:
        """Ignore the sample."""

    def estimate(self) -> BaseState | None:
        """Return the base at rest at the origin (None before the first IMU sample)."""
        if self.t is None:
            return None
        zero = self._zero
        return BaseState(self.t, zero, self._identity, zero, zero, self._cov, self._cov)

    def reset(self) -> None:
        """Forget the stamp."""
        self.t = None


def _replay_speed(bag: Path, config: Config, make: Any, repeat: int,
                  after_each: Any = None) -> tuple[list[Any], dict[str, float]]:
    """Replay ``repeat`` times with fresh estimators; return the results and the speeds.

    Each replay writes its output bag (into a temporary directory), as ``replay --out`` does;
    ``after_each`` (when given) is called after each replay, before the next one starts.
    """
    from humanoid_estimator.replay.run import run_bag

    results = []
    with tempfile.TemporaryDirectory(prefix='bench-') as tmp:
        for k in range(repeat):
            results.append(run_bag(bag, config, make(), out_bag=Path(tmp) / f'out{k}'))
            if after_each is not None:
                after_each()
    timings = [r.timing.summary() for r in results]
    wall = [t['realtime_factor'] or 0.0 for t in timings]
    cpu = [t['realtime_factor_cpu'] or 0.0 for t in timings]
    best = timings[int(np.argmax(wall))]
    return results, {'realtime_factor_median': float(np.median(wall)),
                     'realtime_factor_best': float(max(wall)),
                     'realtime_factor_cpu_median': float(np.median(cpu)),
                     'wall_s_best': float(min(t['wall_s'] for t in timings)),
                     'wall_s_median': float(np.median([t['wall_s'] for t in timings])),
                     'cpu_s_median': float(np.median([t['cpu_s'] for t in timings])),
                     'cpu_main_s_median': float(np.median([t['cpu_main_s'] for t in timings])),
                     'stages_s_best': best['stages_s'],
                     'reader_process_s_best': best['reader_process_s'],
                     'writer_process_cpu_s_best': best['writer_process_cpu_s'],
                     'runs': repeat}


def bench_harness(bag: Path, config: Config, robot: RobotModel, repeat: int = 1
                  ) -> dict[str, float]:
    """Return the replay speed of the harness alone (bag I/O, decoding, pipeline, output).

    The estimator is :class:`NullEstimator`, so the figures are what the harness costs: the
    wall time of the whole replay (bag read, decode, pipeline, output, scoring), the CPU time
    (this process and the reader process) and the CPU time of the replaying thread alone.
    """
    _, speed = _replay_speed(bag, config, lambda: NullEstimator(robot, config), repeat)
    return speed


def bench_estimator(bag: Path, config: Config, name: str, robot: RobotModel,
                    repeat: int = 1) -> dict[str, Any]:
    """Replay ``bag`` with estimator ``name`` and return its timing figures.

    A first replay warms the estimator up (its kernels compiled or loaded from the cache: the
    'first_use' figures, the extra CPU time over the next replay). That one runs with every
    phase timed (the breakdown, the Pinocchio floor inputs, the accuracy); ``repeat`` more run
    plainly, as ``humanoid-estimator replay`` does, for the per-tick percentiles (pooled over
    the runs) and the replay speed (median and best run). The floors are timed right after
    each plain replay, and tick / floor is the median over the runs of each run's median tick
    over its own floor: on a shared machine whose speed drifts within minutes, a floor timed
    once, minutes away from most ticks, can be off by a factor of two.
    """
    from humanoid_estimator.replay.run import run_bag

    config = config.replace(estimator=name)

    def phase_replay() -> tuple[PhaseTimer, Any, float]:
        c0 = time.thread_time()
        estimator = make_estimator(name, robot, config)
        made = time.thread_time() - c0
        timer = PhaseTimer(estimator)
        return timer, run_bag(bag, config, timer), made

    # Warm-up: the first replay compiles the kernels or loads them from the cache.
    with event.install_recorder('numba:compile') as compiles:
        cold, cold_result, cold_made = phase_replay()
        # The floors' own kernel too (compiled once per install), so that the count of
        # compilations in the timed replays below, whose floors are timed, is the filter's.
        if cold.covariance_sizes:
            linear_algebra_floor(cold.covariance_sizes[:1], repeat=1)
    # Compiles in the timed replays (a code path the warm-up did not take) are counted too.
    # Timed right after each replay: the machine's speed drifts within minutes, so each run's
    # ticks are set against the floors of its own moment.
    floors: list[tuple[dict[str, np.ndarray], dict[str, Any] | None]] = []
    with event.install_recorder('numba:compile') as late:
        timer, result, made = phase_replay()
        runs, speed = _replay_speed(bag, config, lambda: make_estimator(name, robot, config),
                                    max(repeat, 1), lambda: floors.append(_floors(robot, timer)))
    cold_summary = cold_result.timing.summary()
    first_use = {
        'cpu_s': _first_use_s(cold, timer) + (cold_made - made if (
            cold_made - made > FIRST_USE_MIN_S and cold_made > FIRST_USE_RATIO * made) else 0.0),
        'compilations': sum(1 for _, ev in compiles.buffer if ev.is_start),
        'construct_cpu_s': cold_made,
        'longest_call_cpu_s': cold.longest_call_s(),
        'cold_replay_wall_s': cold_summary['wall_s'],
        'cold_realtime_factor': cold_summary['realtime_factor'],
        'compilations_after_warm_up': sum(1 for _, ev in late.buffer if ev.is_start),
    }
    best = max(runs, key=lambda r: r.timing.summary()['realtime_factor'] or 0.0)
    timing = best.timing.summary()
    ticks = _percentiles(np.concatenate([r.timing.tick_ns for r in runs]) * 1e-3)
    # Per run: its median tick over the floors timed right after it.
    run_ticks = [float(np.median(r.timing.tick_ns)) * 1e-3 for r in runs]
    run_floor, run_full = [], []
    for samples, la in floors:
        f = sum(float(np.median(samples[k])) for k in FLOOR_KERNELS.get(name, ('kinematics',)))
        run_floor.append(f)
        run_full.append(f + la['us']['median'] if la else None)
    floor = {k: _percentiles(np.concatenate([s[k] for s, _ in floors])) for k in floors[0][0]}
    floor_us = float(np.median(run_floor))
    over = [t / f for t, f in zip(run_ticks, run_floor, strict=True) if f > 0]
    la_floor = full_floor_us = None
    over_full: list[float] = []
    if floors[0][1] is not None:
        la_us = np.array([la['us']['median'] for _, la in floors])
        la_floor = {'us': _percentiles(la_us), 'runs': len(floors),
                    'multiply_adds': floors[0][1]['multiply_adds'],
                    'dense_reads': floors[0][1]['dense_reads'],
                    'gflops': float(np.median([la['gflops'] for _, la in floors]))}
        full_floor_us = float(np.median(run_full))
        over_full = [t / f for t, f in zip(run_ticks, run_full, strict=True)]
    inner_timings = getattr(timer.inner, 'timings', None)
    return {
        'estimator': name,
        'first_use': first_use,
        'ticks': ticks,
        'ticks_cpu': timer.tick_cpu(),
        'replay': {'realtime_factor': timing['realtime_factor'],
                   'realtime_factor_cpu': timing['realtime_factor_cpu'],
                   'wall_s': timing['wall_s'], 'bag_duration_s': timing['bag_duration_s'],
                   'stages_s': timing['stages_s'], **speed},
        'breakdown': timer.breakdown(),
        'estimator_phases': inner_timings.summary() if inner_timings is not None else None,
        'pinocchio_floor': floor,
        'floor_us': floor_us,
        'tick_over_floor': float(np.median(over)) if over else None,
        'tick_over_floor_runs': over,
        'linear_algebra_floor': la_floor,
        'full_floor_us': full_floor_us,
        'tick_over_full_floor': float(np.median(over_full)) if over_full else None,
        'tick_over_full_floor_runs': over_full,
        'accuracy': {k: (result.metrics or {}).get(k) for k in (
            'ate_rmse_m', 'final_horizontal_drift_percent', 'tilt_rmse_deg',
            'linear_velocity_rmse_mps')},
    }


def format_report(results: list[dict[str, Any]], harness: dict[str, float] | None = None) -> str:
    """Return the printable table of a bench run (and of the harness alone, when given)."""
    lines = []
    for r in results:
        t, rp = r['ticks'], r['replay']
        lines.append(f"== {r['estimator']} ==")
        fu = r.get('first_use')
        if fu:
            how = (f"{fu['compilations']} kernel compilations" if fu['compilations'] else
                   "kernels loaded from numba's cache")
            lines.append(f"  first use            {fu['cpu_s']:.2f} s CPU ({how}; longest call "
                         f"{fu['longest_call_cpu_s']:.2f} s; first replay "
                         f"{fu['cold_realtime_factor']:.2f}x real time), not in the figures "
                         'below')
            if fu.get('compilations_after_warm_up'):
                lines.append(f"  warning              {fu['compilations_after_warm_up']} kernel "
                             'compilations during the timed replays: their ticks include them')
        lines.append(f"  per tick [us]        median {t['median']:7.1f}   p90 {t['p90']:7.1f}   "
                     f"p99 {t['p99']:7.1f}   max {t['max']:8.1f}")
        tc = r.get('ticks_cpu')
        if tc:
            lines.append(f"  per tick CPU [us]    median {tc['median']:7.1f}   p90 "
                         f"{tc['p90']:7.1f}   p99 {tc['p99']:7.1f}   max {tc['max']:8.1f}   "
                         '(thread CPU time)')
        lines.append(f"  replay (with I/O)    {rp['realtime_factor']:.2f}x real time wall, "
                     f"{rp['realtime_factor_cpu']:.2f}x by CPU time "
                     f"({rp['bag_duration_s']:.1f} s of bag in {rp['wall_s']:.2f} s; best of "
                     f"{rp['runs']}, median {rp['realtime_factor_median']:.2f}x wall, "
                     f"{rp['realtime_factor_cpu_median']:.2f}x CPU)")
        lines.append(f"  replay CPU [s]       {rp['cpu_s_median']:.2f} (median), of which the "
                     f"replaying thread {rp['cpu_main_s_median']:.2f}"
                     + _reader_text(rp['reader_process_s_best']))
        stages = ', '.join(f'{k} {v:.2f}' for k, v in rp['stages_s'].items())
        lines.append(f'  replay stages [s]    {stages} (main thread wall, best run)')
        lines.append('  tick breakdown [us]  ' + ', '.join(
            f"{p} {v['median']:.1f}" for p, v in r['breakdown'].items())
            + ' (median CPU per call)')
        if r['estimator_phases']:
            lines.append('  estimator phases     ' + ', '.join(
                f"{p} {v['median']:.1f}" for p, v in r['estimator_phases'].items()) + ' us')
        floor = ', '.join(f"{k} {v['median']:.1f}" for k, v in r['pinocchio_floor'].items())
        lines.append(f'  Pinocchio floor [us] {floor}')
        if r['tick_over_floor'] is not None:
            lines.append(f"  tick / floor         {r['tick_over_floor']:.2f}x "
                         f"({_runs_text(r['tick_over_floor_runs'])}floor {r['floor_us']:.1f} us, "
                         'timed after each replay)')
        la = r.get('linear_algebra_floor')
        if la:
            lines.append(f"  linear-algebra floor {la['us']['median']:.1f} us median "
                         f"({la['multiply_adds'] / 1e6:.2f} M multiply-adds per tick at "
                         f"{la['gflops']:.1f} GFLOP/s: propagation, dense rows and "
                         'Joseph-form stages, BLAS alone)')
            lines.append(f"  tick / full floor    {r['tick_over_full_floor']:.2f}x "
                         f"({_runs_text(r['tick_over_full_floor_runs'])}Pinocchio + linear "
                         f"algebra {r['full_floor_us']:.1f} us)")
        acc = r['accuracy']
        shown = [(label, acc[key] * scale, unit) for key, label, scale, unit in (
            ('ate_rmse_m', 'ATE', 1e3, '.1f} mm'),
            ('final_horizontal_drift_percent', 'drift', 1.0, '.2f} %'),
            ('tilt_rmse_deg', 'tilt', 1.0, '.3f} deg'),
            ('linear_velocity_rmse_mps', 'velocity', 1e3, '.1f} mm/s')) if acc[key] is not None]
        if shown:   # a short bag has no drift figure (no distance walked)
            lines.append('  accuracy             ' + ', '.join(
                ('{} {:' + unit).format(label, value) for label, value, unit in shown))
    if harness is not None:
        h = harness
        stages = ', '.join(f'{k} {v:.2f}' for k, v in h['stages_s_best'].items())
        lines.append(f"== harness alone (no-op estimator) ==\n  replay (with I/O)    "
                     f"{h['realtime_factor_best']:.2f}x real time wall (best of "
                     f"{h['runs']}, median {h['realtime_factor_median']:.2f}x), "
                     f"{h['realtime_factor_cpu_median']:.2f}x by CPU time\n"
                     f"  wall [s]             best {h['wall_s_best']:.2f}, median "
                     f"{h['wall_s_median']:.2f}; CPU {h['cpu_s_median']:.2f}, replaying thread "
                     f"{h['cpu_main_s_median']:.2f} (medians)"
                     + _reader_text(h['reader_process_s_best'])
                     + f'\n  stages [s]           {stages} (main thread wall, best run)')
    return '\n'.join(lines)


def _runs_text(ratios: list[float]) -> str:
    """Return 'runs 4.9-5.3x; ' for several per-run ratios, '' for one."""
    if len(ratios) < 2:
        return ''
    return f'runs {min(ratios):.2f}-{max(ratios):.2f}x; '


def _reader_text(reader: dict[str, float] | None) -> str:
    if not reader:
        return ''
    return (f"; reader process CPU {reader['cpu_s']:.2f} (read {reader['read_s']:.2f}, "
            f"decode {reader['decode_s']:.2f} s wall, overlapped)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the bench options."""
    root = Path(__file__).resolve().parent.parent
    parser.add_argument('--bag', type=Path, default=root / 'bags' / 'walk',
                        help='bag to replay (default: the bundled walk)')
    parser.add_argument('--config', type=Path, default=root / 'config' / 'talos.yaml',
                        help='ROS 2 parameter file (default config/talos.yaml)')
    parser.add_argument('--estimators', nargs='+', default=['ins', 'dynamics'],
                        choices=['ins', 'dynamics'], help='estimators to time')
    parser.add_argument('--repeat', type=int, default=3,
                        help='plain replays per estimator for the tick and speed figures '
                             '(the machine may be shared: the best and the median are shown)')
    parser.add_argument('--no-harness', dest='harness', action='store_false',
                        help='skip timing the harness alone (no-op estimator)')
    parser.add_argument('--out', type=Path, help='write the figures as JSON here')


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; print the table and write the JSON."""
    config = load_config(args.config)
    robot = RobotModel(config)
    results = [bench_estimator(args.bag, config, name, robot, args.repeat)
               for name in args.estimators]
    harness = bench_harness(args.bag, config, robot, args.repeat) if args.harness else None
    print(format_report(results, harness))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        machine = {'python': platform.python_version(), 'machine': platform.machine(),
                   'cpus': os.cpu_count(), 'load_average': os.getloadavg()}
        args.out.write_text(json.dumps({'bag': str(args.bag), 'machine': machine,
                                        'results': results, 'harness': harness}, indent=2))
        print(f'figures written to {args.out}')
    return 0
