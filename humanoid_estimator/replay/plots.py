"""The replay figure: estimate vs ground truth (matplotlib Agg; imported for --plot only)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use('Agg')

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from humanoid_estimator.replay.groundtruth import step_values  # noqa: E402
from humanoid_estimator.replay.metrics import score, wrap_angle  # noqa: E402

if TYPE_CHECKING:
    from humanoid_estimator.replay.run import ReplayResult

EST = dict(color='tab:blue', lw=1.2)
TRUE = dict(color='black', lw=1.0, ls='--', zorder=3)
AXES = ('x', 'y', 'z')
AXIS_COLORS = ('tab:red', 'tab:green', 'tab:blue')


def _runs(t: np.ndarray, state: np.ndarray) -> list[tuple[float, float]]:
    """Return (start, width) of the stretches where a boolean signal is True."""
    if t.size == 0:
        return []
    s = state.astype(np.int8)
    edges = np.flatnonzero(np.diff(s)) + 1
    starts = np.concatenate(([0], edges))
    ends = np.concatenate((edges, [t.size - 1]))
    return [(float(t[a]), float(t[b] - t[a])) for a, b in zip(starts, ends, strict=True)
            if state[a]]


def _error_panel(ax, t: np.ndarray, err: np.ndarray, sig: np.ndarray, scale: float,
                 labels: list[str], ylabel: str, title: str) -> None:
    """Draw three error components with their +-3 sigma bands on one axis."""
    for i in range(3):
        _band(ax, t, err[:, i], sig[:, i], scale, AXIS_COLORS[i], labels[i])
    ax.set(xlabel='time [s]', ylabel=ylabel, title=title)
    ax.legend(loc='best', fontsize=8, ncol=3)


def _band(ax, t, err, sigma, scale, color, label):
    ax.plot(t, scale * err, color=color, lw=1.0, label=label)
    ax.fill_between(t, -3 * scale * sigma, 3 * scale * sigma, color=color, alpha=0.15,
                    lw=0)


def plot_replay(result: ReplayResult, path: str | Path, dpi: int = 110) -> Path:
    """Draw the estimate against the ground truth and save it as a PNG.

    Panels: top-down path, height, roll/pitch, yaw, base-frame velocity, position, rotation
    and velocity errors with their +-3 sigma bands from the filter's covariance, and the
    estimated vs true contact phases.

    Args:
        result: A replay with ground truth.
        path: Output PNG file.
        dpi: Resolution.

    Returns:
        The path written.

    Raises:
        ValueError: The replay has no ground truth to compare with.

    """
    if result.truth is None or result.metrics is None:
        raise ValueError('the replay has no ground truth to plot against')
    truth = result.truth
    est = result.estimates
    s = score(est, truth)
    if s is None:
        raise ValueError('no estimate stamp lies within the ground truth')
    t0 = s.t[0]
    t = s.t - t0
    m = result.metrics
    fig, axs = plt.subplots(5, 2, figsize=(14, 17), constrained_layout=True)
    drift = m['final_horizontal_drift_percent']
    drift_txt = f'{drift:.2f} %' if isinstance(drift, float) else 'n/a'
    fig.suptitle(
        f'{result.bag.name}: {result.estimator} estimate vs ground truth  |  '
        f'ATE {1e3 * m["ate_rmse_m"]:.1f} mm, drift {drift_txt} of '
        f'{m["distance_m"]:.2f} m, tilt RMSE {m["tilt_rmse_deg"]:.3f} deg, '
        f'velocity RMSE {1e3 * m["linear_velocity_rmse_mps"]:.1f} mm/s', fontsize=12)

    ax = axs[0, 0]
    ax.plot(s.p_est[:, 0], s.p_est[:, 1], label='estimate (start aligned)', **EST)
    ax.plot(s.p_true[:, 0], s.p_true[:, 1], label='ground truth', **TRUE)
    ax.plot(*s.p_true[0, :2], 'o', color='black', ms=5, label='start')
    ax.set(xlabel='x [m] (world)', ylabel='y [m] (world)', title='Top-down base path')
    ax.set_aspect('equal', adjustable='datalim')
    ax.legend(loc='best', fontsize=8)

    ax = axs[0, 1]
    ax.plot(t, s.p_est[:, 2], label='estimate', **EST)
    ax.plot(t, s.p_true[:, 2], label='ground truth', **TRUE)
    ax.set(xlabel='time [s]', ylabel='z [m]', title='Base height')
    ax.legend(loc='best', fontsize=8)

    deg = np.degrees
    ax = axs[1, 0]
    for i, name, color in ((0, 'roll', 'tab:red'), (1, 'pitch', 'tab:green')):
        ax.plot(t, deg(s.rpy_true[:, i]), color=color, lw=1.0, ls='--', label=f'{name} true')
        ax.plot(t, deg(s.rpy_est[:, i]), color=color, lw=1.2, alpha=0.7, label=f'{name} est')
    ax.set(xlabel='time [s]', ylabel='angle [deg]', title='Roll and pitch')
    ax.legend(loc='best', fontsize=8, ncol=2)

    ax = axs[1, 1]
    ax.plot(t, deg(np.unwrap(s.rpy_est[:, 2])), label='estimate (start aligned)', **EST)
    ax.plot(t, deg(np.unwrap(s.rpy_true[:, 2])), label='ground truth', **TRUE)
    ax.set(xlabel='time [s]', ylabel='yaw [deg]', title='Yaw')
    ax.legend(loc='best', fontsize=8)

    ax = axs[2, 0]
    for i in range(3):
        ax.plot(t, s.v_true[:, i], color=AXIS_COLORS[i], lw=1.0, ls='--',
                label=f'v{AXES[i]} true')
        ax.plot(t, s.v_est[:, i], color=AXIS_COLORS[i], lw=1.2, alpha=0.7,
                label=f'v{AXES[i]} est')
    ax.set(xlabel='time [s]', ylabel='velocity [m/s]', title='Base linear velocity (base frame)')
    ax.legend(loc='best', fontsize=8, ncol=3)

    sig_p = np.sqrt(np.maximum(np.diagonal(s.pose_covariance, axis1=1, axis2=2), 0.0))
    sig_v = np.sqrt(np.maximum(np.diagonal(s.velocity_covariance, axis1=1, axis2=2), 0.0))
    _error_panel(axs[2, 1], t, -s.pose_error[:, :3], sig_p[:, :3], 1e3,
                 [f'{a} error' for a in AXES], 'estimate - truth [mm]',
                 'Position error (world axes) with +-3 sigma')
    _error_panel(axs[3, 0], t, -s.pose_error[:, 3:6], sig_p[:, 3:6], np.degrees(1.0),
                 [f'about {a}' for a in AXES], 'rotation error [deg]',
                 'Orientation error (log3(R_est R_true^T), world axes) with +-3 sigma')
    _error_panel(axs[3, 1], t, -s.velocity_error[:, :3], sig_v[:, :3], 1e3,
                 [f'v{a} error' for a in AXES], 'estimate - truth [mm/s]',
                 'Velocity error (base frame) with +-3 sigma')

    ax = axs[4, 0]
    rows = []
    for foot in ('left', 'right'):
        if foot in truth.contacts:
            stamps, states = truth.contacts[foot]
            valid, tr = step_values(stamps, states, s.t)
            rows.append((f'{foot} true', _runs(t[valid], tr[valid]), 'black'))
        if foot in est.contacts:
            rows.append((f'{foot} estimated', _runs(t, est.contacts[foot][s.index]),
                         'tab:blue'))
    for k, (_, runs, color) in enumerate(rows):
        ax.broken_barh(runs, (k - 0.35, 0.7), facecolors=color, alpha=0.8)
    ax.set_yticks(range(len(rows)), [r[0] for r in rows])
    ax.set_ylim(-0.7, len(rows) - 0.3)
    ax.invert_yaxis()
    c = m['contacts']
    agree = f'{100 * c["overall"]:.2f} % agreement' if 'overall' in c else 'no true contacts'
    ax.set(xlabel='time [s]', title=f'Contact phases (bars: in contact; {agree})')

    ax = axs[4, 1]
    yaw_err = wrap_angle(s.rpy_est[:, 2] - s.rpy_true[:, 2])
    ax.plot(t, np.linalg.norm(s.pose_error[:, :2], axis=1) * 1e3, color='tab:purple',
            label='horizontal position error [mm]')
    ax.set(xlabel='time [s]', ylabel='horizontal error [mm]', title='Drift')
    ax2 = ax.twinx()
    ax2.plot(t, np.degrees(yaw_err), color='tab:orange', label='yaw error [deg]')
    ax2.set_ylabel('yaw error [deg]')
    lines = ax.get_lines() + ax2.get_lines()
    ax.legend(lines, [ln.get_label() for ln in lines], loc='best', fontsize=8)

    for a in axs.flat:
        a.grid(True, alpha=0.3)
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
