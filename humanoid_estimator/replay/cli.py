r"""``humanoid-estimator replay``: estimate the base from a bag and score it against ground truth.

Example::

    humanoid-estimator replay bags/walk --config config/talos.yaml --estimator ins \
        --out out/walk_estimate --report out/walk_report.json --plot out/walk.png

Prints a metrics table on stdout; warnings and the progress bar (on a terminal only) go to
stderr. The report JSON is ``ReplayResult.report()``:

- ``metrics`` (``replay.metrics.evaluate``; null without ground truth): ``distance_m``,
  ``final_horizontal_drift_m`` / ``_percent``, ``ate_rmse_m``, ``height_rmse_m``,
  ``final_vertical_error_m``,
  ``roll_rmse_deg``, ``pitch_rmse_deg``, ``tilt_rmse_deg``, ``yaw_rmse_deg``,
  ``final_yaw_error_deg``, ``linear_velocity_rmse_mps``, ``angular_velocity_rmse_radps``,
  ``nees.{pose,position,orientation,velocity}`` (``mean``, ``band`` for the effective sample
  count, ``band_independent``, ``effective_samples``, ``verdict``), ``contacts.{left,right}``
  (``agreement``, touchdown counts and detection delays) and ``contacts.overall``, ``bias``;
- ``pipeline``: samples ``received`` / ``processed``, ``late``, ``duplicate``, ``rejected``
  (per stream and reason), ``resets``; ``estimator_stats``: updates ``accepted`` and gated
  (``rejected``) per group, events;
- ``longest_gap_s`` per stream and ``gaps`` (longer than ``time.stream_timeout``, with the
  covariance growth); ``non_finite_estimates``; ``warnings``;
- ``timing``: ``tick_median_us``, ``tick_p99_us`` (estimator work per IMU tick), ``wall_s``,
  ``cpu_s``, ``bag_duration_s``, ``realtime_factor`` (bag duration / wall time, I/O included),
  ``stages_s``.

Exit status: 0, 1 when the estimator produced no estimate, 2 on an error (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from humanoid_estimator.core.config import load_config
from humanoid_estimator.core.errors import EstimatorError
from humanoid_estimator.replay.run import ReplayResult, run_bag


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the replay options to ``parser``."""
    parser.add_argument('bag', type=Path, help='input rosbag2 directory (sqlite3 or MCAP)')
    parser.add_argument('--config', type=Path, required=True,
                        help='ROS 2 parameter file, e.g. config/talos.yaml')
    parser.add_argument('--estimator', choices=('ins', 'dynamics'), default=None,
                        help='estimator (default: the config key "estimator")')
    parser.add_argument('--out', type=Path, default=None, metavar='OUT_BAG',
                        help='write the estimates to this MCAP bag directory (must not exist)')
    parser.add_argument('--report', type=Path, default=None, metavar='OUT.json',
                        help='write the metrics and counters as JSON')
    parser.add_argument('--plot', type=Path, default=None, metavar='OUT.png',
                        help='draw estimate vs ground truth (needs matplotlib)')
    bar = parser.add_mutually_exclusive_group()
    bar.add_argument('--progress', dest='progress', action='store_true', default=None,
                     help='always draw the progress bar (default: only on a terminal)')
    bar.add_argument('--no-progress', dest='progress', action='store_false',
                     help='never draw the progress bar')
    parser.add_argument('--quiet', action='store_true', help='do not print the metrics table')


def run(args: argparse.Namespace) -> int:
    """Run the replay; return 0, or 1 when the estimator produced no estimate.

    Errors (bad config, unreadable bag, missing topic or joint) raise EstimatorError, which the
    ``humanoid-estimator`` dispatcher prints as one line (exit status 2).
    """
    config = load_config(args.config)
    estimator = args.estimator or config['estimator']
    if args.out is not None and args.out.exists():
        raise EstimatorError(f'output bag {args.out} exists already')
    progress = sys.stderr.isatty() if args.progress is None else args.progress

    def on_event(level: str, message: str) -> None:
        print(f'{level}: {message}', file=sys.stderr)

    result = run_bag(args.bag, config, estimator, out_bag=args.out, progress=progress,
                     on_event=on_event)
    report = result.report()
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(jsonable(report), indent=2) + '\n')
    if args.plot is not None:
        if result.metrics is None:
            print('warn: no ground truth: --plot skipped', file=sys.stderr)
        else:
            from humanoid_estimator.replay.plots import plot_replay
            args.plot.parent.mkdir(parents=True, exist_ok=True)
            plot_replay(result, args.plot)
    if not args.quiet:
        print(format_table(result))
    return 0 if len(result.estimates) else 1


def jsonable(value: Any) -> Any:
    """Return ``value`` with NaN/Inf replaced by None (strict JSON), recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value


def _num(value: Any, fmt: str, unit: str = '') -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return 'n/a'
    return f'{value:{fmt}}{unit}'


def _mm(value: Any, fmt: str = '.3f', per: str = '') -> str:
    """Format a length [m] (a speed with ``per='/s'``) in millimetres: the errors are small."""
    return _num(None if value is None else 1e3 * value, fmt, ' mm' + per)


def format_table(result: ReplayResult) -> str:
    """Return the metrics, counters and timing of a replay as a text table."""
    rep = result.report()
    tim: dict[str, Any] = rep['timing']  # type: ignore[assignment]
    lines = [f'replay of {result.bag} with {result.estimator}: {len(result.estimates)} '
             f'estimates on streams {", ".join(result.streams)}']
    rows: list[tuple[str, str]] = []
    m = result.metrics
    if m is not None:
        nees: dict[str, Any] = m['nees']  # type: ignore[assignment]
        drift_pct = m['final_horizontal_drift_percent']
        rows += [
            ('ground-truth distance (horizontal)', _num(m['distance_m'], '.3f', ' m')),
            ('final horizontal drift', f'{_mm(m["final_horizontal_drift_m"])} '
                                       f'({_num(drift_pct, ".3f", " % of distance")})'),
            ('ATE (position RMSE, start aligned)', _mm(m['ate_rmse_m'])),
            ('height RMSE', _mm(m['height_rmse_m'])),
            ('final vertical error', _mm(m['final_vertical_error_m'], '+.3f')),
            ('roll / pitch RMSE', f'{_num(m["roll_rmse_deg"], ".4f")} / '
                                  f'{_num(m["pitch_rmse_deg"], ".4f", " deg")}'),
            ('tilt RMSE', _num(m['tilt_rmse_deg'], '.4f', ' deg')),
            ('final yaw error', _num(m['final_yaw_error_deg'], '+.4f', ' deg')),
            ('base linear velocity RMSE', _mm(m['linear_velocity_rmse_mps'], '.2f', '/s')),
        ]
        for key, label in (('pose', 'pose'), ('position', '  position block'),
                           ('orientation', '  orientation block'), ('velocity', 'velocity')):
            n = nees[key]
            band = n['band']
            band_text = (f'[{band[0]:.2f}, {band[1]:.2f}]' if band else 'n/a')
            rows.append((f'mean NEES {label} ({n["dof"]} dof)',
                         f'{_num(n["mean"], ".2f")}  95 % band {band_text} '
                         f'(N_eff {_num(n["effective_samples"], ".0f")} of {n["samples"]}): '
                         f'{n["verdict"]}'))
        contacts: dict[str, Any] = m['contacts']  # type: ignore[assignment]
        for foot in ('left', 'right'):
            if foot in contacts:
                c = contacts[foot]
                rows.append((f'contact agreement {foot}',
                             f'{100 * c["agreement"]:.2f} % (touchdowns: est '
                             f'{c["estimated_touchdowns"]}, true {c["true_touchdowns"]}; '
                             f'median delay touchdown '
                             f'{_num(c["touchdown_delay_ms"], "+.0f", " ms")}, lift-off '
                             f'{_num(c["liftoff_delay_ms"], "+.0f", " ms")})'))
        bias = m.get('bias')
        if isinstance(bias, dict):
            rows.append(('final bias error gyro / accel',
                         f'{bias["final_gyro_error_radps"]:.2e} rad/s / '
                         f'{bias["final_accel_error_mps2"]:.2e} m/s^2'))
    elif not len(result.estimates):
        rows.append(('metrics', 'not scored: the estimator produced no estimate'))
    elif result.truth is None:
        rows.append(('metrics', 'no ground truth in the bag: not scored'))
    else:
        rows.append(('metrics', 'not scored: no estimate lies within the ground truth'))
    pipe: dict[str, Any] = rep['pipeline']  # type: ignore[assignment]
    est: dict[str, Any] = rep['estimator_stats']  # type: ignore[assignment]
    rows += [
        ('samples received', _counter(pipe['received'])),
        ('rejected (conversion)', _counter(pipe['rejected']) or 'none'),
        ('late / duplicate stamps', f'{_counter(pipe["late"]) or "0"} / '
                                    f'{_counter(pipe["duplicate"]) or "0"}'),
        ('updates accepted', _counter(est['accepted']) or 'none'),
        ('updates gated (NIS)', _counter(est['rejected']) or 'none'),
        ('encoder rows isolated', _counter(est.get('isolated_rows', {})) or 'none'),
        ('filter resets (clock jumps)', str(pipe['resets'])),
        ('longest gap per stream', ', '.join(f'{s} {g * 1e3:.1f} ms'
                                             for s, g in result.longest_gap.items())),
    ]
    for gap in result.gaps:
        growth = ''
        if gap.sigma_position is not None:
            growth = (f'; position sigma {gap.sigma_position[0] * 1e3:.2f} -> '
                      f'{gap.sigma_position[1] * 1e3:.2f} mm')
        if gap.sigma_velocity is not None:
            growth += (f', velocity sigma {gap.sigma_velocity[0] * 1e3:.2f} -> '
                       f'{gap.sigma_velocity[1] * 1e3:.2f} mm/s')
        rows.append((f'gap on {gap.stream}',
                     f'{gap.duration:.3f} s from t={gap.start:.3f} s'
                     f'{"" if gap.resumed else " (never resumed)"}{growth}'))
    rows += [
        ('per-tick compute median / p99', f'{_num(tim["tick_median_us"], ".1f")} / '
                                          f'{_num(tim["tick_p99_us"], ".1f", " us")}'),
        ('speed', f'{tim["bag_duration_s"]:.2f} s of bag in {tim["wall_s"]:.2f} s = '
                  f'{_num(tim["realtime_factor"], ".1f", "x real time")} '
                  f'(CPU time {tim["cpu_s"]:.2f} s: '
                  f'{_num(tim["realtime_factor_cpu"], ".1f", "x")})'),
        ('wall time by stage', ', '.join(f'{k} {v:.2f} s'
                                         for k, v in tim['stages_s'].items())),
    ]
    width = max(len(label) for label, _ in rows)
    lines += [f'  {label:<{width}}  {value}' for label, value in rows]
    return '\n'.join(lines)


def _counter(counts: dict[str, int]) -> str:
    return ', '.join(f'{k} {v}' for k, v in counts.items())
