"""Filter health: divergence detection, and re-initialisation at the next rest.

The pipeline checks every estimate it is about to emit. The filter is divergent when

- the estimate holds NaN or Inf (state or covariance),
- its pose or twist covariance is not symmetric positive semi-definite (loss of definiteness),
- a standard deviation exceeds its limit (covariance blow-up: ``health.max_position_std``,
  ``health.max_tilt_std``, ``health.max_velocity_std``),
- at least ``health.max_gated_fraction`` of the measurement updates of the last
  ``health.nis_window`` seconds had an NIS above the chi-square gate (the filter no longer
  agrees with its sensors),
- at least ``health.max_isolated_fraction`` of the encoder channels offered in that window
  were dropped by the channel isolation of a failing encoder group (``EstimatorStats.isolated``,
  the ``dynamics`` EKF), or
- the estimator reset itself (an estimate disappears without a pipeline reset).

A divergent estimate is not emitted. The estimator is reset and withheld the IMU and joint
samples until the robot is at rest (IMU rate, specific force and joint velocities within the
``health.rest_*`` limits); it is then fed again and initialises as at start-up (it is reset
again whenever the rest ends before it has initialised). Every divergence and
re-initialisation is a logged event and a counter. The odom frame restarts at ``init.position``
and ``init.yaw`` after a re-initialisation, as after a clock jump.

Why isolated channels: an encoder group that fails its gate keeps the channels whose own NIS
passes and drops the others (a glitching encoder costs one joint). A joint whose state has left
its encoder, rather than an encoder that glitched, is dropped tick after tick: its residual grows
while its variance grows only by the process noise, so no gate ever lets it back, and the group
counts as accepted all along. With ``joints.torque_noise`` at a fifth of the simulated one the
arm, gripper and head joints of ``bags/walk`` are locked out within 0.1 s of the start (43 % of
the 64 rows dropped over the first 0.5 s), then the legs, and 1 s into the walk the base
estimate went to metres per second (402 m/s RMSE over the bag) before the covariance blow-up
fired; at 0.3 of the true noise, 21 % over the first 0.5 s, and garbage 3 s in. Since then
the dynamics EKF re-seeds a joint locked out for ``dynamics.encoder_gap`` from its encoder, and
such a filter walks on (32 % of the rows dropped at a fifth of the noise, 45 % at a tenth), so
the default 0.6 is a backstop; the bundled and scenario bags with the right noise drop 0-3
rows. The fraction is judged over windows that start after the first isolation of each group,
whose size (rows) is read from its last update.

Speed: the checks run on every emitted estimate, so their common outcome (healthy) is decided
by two compiled kernels that only ever confirm it: :func:`_bounded` (every entry of the state
vectors and of the covariance diagonals below 1e150 in magnitude, so the finiteness sum cannot
overflow) and :func:`_valid` (finite, symmetric within the tolerance, and a successful LAPACK
Cholesky factorisation, which puts the smallest eigenvalue far above the definiteness
tolerance). Whenever a kernel cannot confirm it, or an array is not a C-ordered float64 one,
the plain numpy checks decide, so the verdicts and messages are theirs in every case.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from humanoid_estimator.core import linalg
from humanoid_estimator.core.config import Config
from humanoid_estimator.core.estimator import EstimatorStats
from humanoid_estimator.core.measurements import BaseState, ImuSample, JointSample

# Full checks (covariance definiteness, NIS window) every this many ticks; non-finite every tick.
CHECK_EVERY = 10
_SYM_TOL = 1e-6     # relative asymmetry of a covariance that counts as not symmetric
_PSD_TOL = 1e-9     # relative negative eigenvalue that counts as loss of definiteness
_MIN_UPDATES = 10   # updates in the NIS window needed to judge the gated fraction
# Entries below this in magnitude (at most _MAX_ENTRIES of them) cannot make the finiteness sum
# of HealthMonitor.check overflow: squares < 1e300 each.
_BOUND = 1e150
_MAX_ENTRIES = 1_000_000


@dataclass
class HealthStats:
    """What the health monitor saw.

    Attributes:
        divergences: Divergences detected.
        reinitialisations: Re-initialisations completed after a divergence.
        withheld: IMU and joint samples withheld from the estimator while waiting for rest.
        waiting: True while the estimator waits for rest after a divergence.
        events: Divergences and re-initialisations as (t [s], text).

    """

    divergences: int = 0
    reinitialisations: int = 0
    withheld: int = 0
    waiting: bool = False
    events: list[tuple[float, str]] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        """Return the counters and events as plain JSON-serialisable data."""
        return {'divergences': self.divergences, 'reinitialisations': self.reinitialisations,
                'withheld': self.withheld, 'waiting': self.waiting,
                'events': [[t, text] for t, text in self.events[:50]]}


def _bounded(p: np.ndarray, q: np.ndarray, v: np.ndarray, w: np.ndarray, Cp: np.ndarray,
             Ct: np.ndarray) -> bool:
    """Return True when every entry of p, q, v, w and of the diagonals of Cp, Ct is below _BOUND.

    Then the sum of squares and traces that HealthMonitor.check tests is finite (NaN and Inf
    fail the comparison); False says nothing, the numpy test decides.
    """
    if p.size + q.size + v.size + w.size + Cp.shape[0] + Ct.shape[0] > _MAX_ENTRIES:
        return False
    for x in (p, q, v, w):
        for i in range(x.size):
            if not abs(x[i]) < _BOUND:
                return False
    for C in (Cp, Ct):
        for i in range(min(C.shape[0], C.shape[1])):
            if not abs(C[i, i]) < _BOUND:
                return False
    return True


def _valid(C: np.ndarray) -> bool:
    """Return True when :func:`covariance_problem` finds nothing wrong with C; False: not sure.

    True means: square and non-empty, every entry finite, the asymmetry within _SYM_TOL (the
    same floating-point operations as the numpy test), and LAPACK's Cholesky factorisation of
    the lower triangle (the one ``eigvalsh`` reads) succeeds. A successful factorisation means
    the matrix is within a backward error of about 1e-14 x scale of a positive definite one,
    so its smallest eigenvalue (as ``eigvalsh`` computes it) is far above -_PSD_TOL x scale. A
    positive semi-definite but singular C fails the factorisation: numpy then decides.
    """
    n = C.shape[0]
    if n == 0 or C.shape[1] != n:
        return False
    scale = 1.0
    for i in range(n):
        for j in range(n):
            if not np.isfinite(C[i, j]):
                return False
        a = abs(C[i, i])
        if a > scale:
            scale = a
    tol = _SYM_TOL * scale
    for i in range(n):
        for j in range(n):
            if abs(C[i, j] - C[j, i]) > tol:
                return False
    L = np.empty((n, n))
    for i in range(n):
        for j in range(i + 1):
            L[i, j] = C[i, j]
    return linalg.cholesky(L) == 0


_VEC = 'float64[::1]'
_MAT = 'float64[:, ::1]'
_SIGNATURES = {'bounded': f'boolean({_VEC}, {_VEC}, {_VEC}, {_VEC}, {_MAT}, {_MAT})',
               'valid': f'boolean({_MAT})'}


class _Kernels:
    """:func:`_bounded` and :func:`_valid` compiled for C-ordered float64 arrays only.

    Compiled (or loaded from numba's cache) at their first use, not at import. Called with
    any other array type they raise TypeError, and the numpy checks decide.
    """

    def __getattr__(self, name: str):
        if name not in _SIGNATURES:
            raise AttributeError(name)
        kernel = njit(_SIGNATURES[name], cache=True)(globals()['_' + name])
        setattr(self, name, kernel)
        return kernel


_kernels = _Kernels()


def covariance_problem(name: str, C: np.ndarray) -> str | None:
    """Return why ``C`` is not a valid covariance (non-finite, asymmetric, indefinite), or None.

    Args:
        name: Label used in the message ('pose', 'twist').
        C: Square covariance matrix.

    """
    try:
        if _kernels.valid(C):
            return None
    except TypeError:       # not a C-ordered float64 matrix: the numpy test below decides
        pass
    if not np.isfinite(C).all():
        return f'{name} covariance holds NaN or Inf'
    scale = max(1.0, float(np.abs(np.diag(C)).max()))
    if float(np.abs(C - C.T).max()) > _SYM_TOL * scale:
        return f'{name} covariance is not symmetric'
    low = float(np.linalg.eigvalsh(C)[0])
    if low < -_PSD_TOL * scale:
        return f'{name} covariance lost positive definiteness (eigenvalue {low:.3g})'
    return None


class RestDetector:
    """Tell whether the robot is at rest from low-passed IMU and joint samples.

    Sensor noise of a single sample is far above the rest limits (a gyro sample of a robot at
    rest may read 0.2 rad/s): the detector compares exponential moving averages (time constant
    ``TAU``) of the gyro, the specific force and the joint velocities with the limits, once
    they have settled (``SETTLE`` after the first sample of each stream); the robot is at rest
    once both have been within the limits for ``HOLD`` (a robot coming to a stop still sways).

    Args:
        config: Config (health.rest_gyro, health.rest_accel, health.rest_joint_velocity).
        gravity: Magnitude of gravity [m/s^2].

    """

    TAU = 0.05      # [s]
    SETTLE = 0.15   # [s]
    HOLD = 0.3      # [s]

    def __init__(self, config: Config, gravity: float):
        self.gyro = float(config['health.rest_gyro'])
        self.accel = float(config['health.rest_accel'])
        self.joint_velocity = float(config['health.rest_joint_velocity'])
        self.gravity = gravity
        self.reset()

    def reset(self) -> None:
        """Forget the averages (not at rest until both streams have settled at rest)."""
        self.imu_rest = False
        self.joints_rest = False
        self._imu: list[np.ndarray] | None = None     # [mean gyro, mean accel]
        self._joints: np.ndarray | None = None
        self._t = {'imu': (0.0, 0.0), 'joints': (0.0, 0.0)}     # (first, last) stamps
        self._since: float | None = None                          # both within limits since

    def _alpha(self, stream: str, t: float, first: bool) -> tuple[float, bool]:
        if first:
            self._t[stream] = (t, t)
            return 1.0, False
        t0, last = self._t[stream]
        self._t[stream] = (t0, t)
        return min(1.0, max(t - last, 0.0) / self.TAU), t - t0 >= self.SETTLE

    def see(self, sample: ImuSample | JointSample) -> bool:
        """Take one IMU or joint sample; return True when the robot is at rest."""
        if type(sample) is ImuSample:
            a, settled = self._alpha('imu', sample.t, self._imu is None)
            if self._imu is None:
                self._imu = [np.array(sample.gyro, dtype=float),
                             np.array(sample.accel, dtype=float)]
            else:
                g, f = self._imu
                g += a * (sample.gyro - g)
                f += a * (sample.accel - f)
            g, f = self._imu
            self.imu_rest = (settled and float(np.abs(g).max()) < self.gyro
                             and abs(math.sqrt(float(f @ f)) - self.gravity) < self.accel)
        else:
            v = np.asarray(sample.v, dtype=float)
            a, settled = self._alpha('joints', sample.t, self._joints is None)
            if self._joints is None or self._joints.shape != v.shape:
                self._joints = v.copy()
            else:
                self._joints += a * (v - self._joints)
            self.joints_rest = settled and bool(
                v.size == 0 or float(np.abs(self._joints).max()) < self.joint_velocity)
        if not (self.imu_rest and self.joints_rest):
            self._since = None
            return False
        if self._since is None:
            self._since = sample.t
        return sample.t - self._since >= self.HOLD


class HealthMonitor:
    """Judge each estimate; decide when a divergent filter may re-initialise.

    Args:
        config: Config (health.* keys).
        gravity: Magnitude of gravity [m/s^2] (rest detection).

    """

    def __init__(self, config: Config, gravity: float):
        self.window = float(config['health.nis_window'])
        self.max_gated = float(config['health.max_gated_fraction'])
        self.max_isolated = float(config['health.max_isolated_fraction'])
        self.max_pos2 = float(config['health.max_position_std']) ** 2
        self.max_tilt2 = float(config['health.max_tilt_std']) ** 2
        self.max_vel2 = float(config['health.max_velocity_std']) ** 2
        self.rest = RestDetector(config, gravity)
        self.stats = HealthStats()
        self._tick = 0
        # (t, accepted, gated, rows isolated, rows offered by the isolating groups, version)
        self._history: deque[tuple[float, int, int, int, int, int]] = deque()
        # Rows per update of each group that has isolated channels; the version counts its
        # additions (a window is judged on the groups its first entry knew of).
        self._rows: dict[str, int] = {}
        self._rows_version = 0
        self.restart()

    def restart(self) -> None:
        """Forget the update history (after any reset of the estimator)."""
        self._history.clear()
        self._tick = 0
        self.running = False     # an estimate was emitted since the last reset

    def check(self, state: BaseState | None, stats: EstimatorStats | None,
              t: float) -> str | None:
        """Return why the filter is divergent at this tick, or None when it is healthy.

        Args:
            state: The estimate of this tick (None before initialisation).
            stats: The estimator's counters (gated and accepted updates), or None.
            t: Filter time [s].

        """
        if state is None:
            return 'the estimator reset itself' if self.running else None
        self.running = True
        p, v = state.position, state.linear_velocity
        Cp, Ct = state.pose_covariance, state.twist_covariance
        try:
            bounded = _kernels.bounded(p, state.quaternion, v, state.angular_velocity, Cp, Ct)
        except TypeError:   # not C-ordered float64 arrays: the numpy test decides
            bounded = False
        if not bounded and not math.isfinite(float(
                p @ p + v @ v + state.quaternion @ state.quaternion
                + state.angular_velocity @ state.angular_velocity + Cp.trace() + Ct.trace())):
            return 'non-finite state or covariance'
        self._tick += 1
        if self._tick % CHECK_EVERY:
            return None
        for name, C in (('pose', Cp), ('twist', Ct)):
            problem = covariance_problem(name, C)
            if problem:
                return problem
        if max(Cp[0, 0], Cp[1, 1], Cp[2, 2]) > self.max_pos2:
            return (f'position covariance blow-up (std '
                    f'{math.sqrt(max(Cp[0, 0], Cp[1, 1], Cp[2, 2])):.3g} m)')
        if max(Cp[3, 3], Cp[4, 4]) > self.max_tilt2:
            return f'tilt covariance blow-up (std {math.sqrt(max(Cp[3, 3], Cp[4, 4])):.3g} rad)'
        if max(Ct[0, 0], Ct[1, 1], Ct[2, 2]) > self.max_vel2:
            return (f'velocity covariance blow-up (std '
                    f'{math.sqrt(max(Ct[0, 0], Ct[1, 1], Ct[2, 2])):.3g} m/s)')
        return self._nis(stats, t) if stats is not None else None

    def _nis(self, stats: EstimatorStats, t: float) -> str | None:
        accepted = sum(n for g, n in stats.accepted.items() if not g.endswith('_input'))
        gated = sum(n for g, n in stats.rejected.items() if not g.endswith('_input'))
        isolated = stats.isolated
        rows = self._rows
        if isolated and len(isolated) != len(rows):
            self._track(stats)
        dropped = sum(isolated.values())
        offered = sum((stats.accepted[g] + stats.rejected[g]) * m for g, m in rows.items())
        history = self._history
        history.append((t, accepted, gated, dropped, offered, self._rows_version))
        while len(history) > 1 and history[1][0] <= t - self.window:
            history.popleft()
        t0, a0, g0, i0, o0, version = history[0]
        if t - t0 < self.window:
            return None
        da, dg = accepted - a0, gated - g0
        if da + dg >= _MIN_UPDATES and dg >= self.max_gated * (da + dg):
            return (f'NIS above its gate in {dg} of {da + dg} updates over the last '
                    f'{t - t0:.2f} s')
        di, do = dropped - i0, offered - o0
        if (version == self._rows_version and do >= _MIN_UPDATES * max(rows.values(), default=1)
                and di >= self.max_isolated * do):
            return (f'{100.0 * di / do:.0f} % of the encoder channels ({di} of {do} rows of '
                    f'{", ".join(sorted(rows))}) failed their gate over the last '
                    f'{t - t0:.2f} s: the joint states have left their encoders (a process '
                    f'noise set too small, e.g. joints.torque_noise?)')
        return None

    def _track(self, stats: EstimatorStats) -> None:
        """Learn the rows per update of the groups that isolated channels for the first time."""
        last = stats.last
        for g in stats.isolated:
            if g not in self._rows and g in last:
                self._rows[g] = int(np.asarray(last[g].innovation).size)
                self._rows_version += 1

    def diverged(self, t: float, reason: str) -> str:
        """Record a divergence; return the warning to log."""
        st = self.stats
        st.divergences += 1
        st.waiting = True
        text = f'filter diverged ({reason}): reset, re-initialising at the next rest'
        st.events.append((t, text))
        self.rest.reset()
        self.restart()
        return text

    def recovered(self, t: float) -> str:
        """Record the re-initialisation after a divergence; return the note to log."""
        st = self.stats
        st.reinitialisations += 1
        st.waiting = False
        text = f're-initialised at rest at t={t:.3f} s after a divergence'
        st.events.append((t, text))
        self.restart()
        self.running = True
        return text
