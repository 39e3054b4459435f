"""``humanoid-estimator batch``: replay many bags in parallel and tabulate their scores.

One process per bag (a fleet's logs, or a parameter sweep over one bag with ``--set``): locally
with the standard library's process pool (``--engine local``, the default), or on a cluster with
Ray (``--engine ray``: ``ray.init()`` joins the cluster named by ``RAY_ADDRESS``, or starts a local
one); no scheduler of our own. Each bag's report is written to ``OUT/<name>.json`` and a summary
table to ``OUT/summary.json``.

With several bags of one scenario (e.g. simulator seeds: independent noise and bias draws) the
summary also gives the ensemble pose NEES per setting, the Monte Carlo consistency test: one
run's mean NEES has few effective samples for errors that stay constant over the run (a tilt
from the accelerometer bias at rest is one draw per run), so a single run can pass or fail its
band by chance; the mean over runs, weighted by their effective samples, against the band of
their total (:func:`ensemble_nees`), does not.
"""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from humanoid_estimator.core.config import load_config
from humanoid_estimator.core.errors import ConfigError, EstimatorError
from humanoid_estimator.replay.metrics import chi2_band

SUMMARY_KEYS = ('ate_rmse_m', 'final_horizontal_drift_percent', 'tilt_rmse_deg',
                'final_vertical_error_m', 'linear_velocity_rmse_mps')


@dataclass(frozen=True)
class Job:
    """One replay: a bag, a config file with overrides, an estimator, a report path."""

    bag: str
    config: str
    overrides: tuple[tuple[str, Any], ...]
    estimator: str
    report: str


def run_job(job: Job) -> dict[str, Any]:
    """Replay one bag and write its report; return a summary row (errors become a row)."""
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    from humanoid_estimator.replay.run import run_bag

    row: dict[str, Any] = {'bag': job.bag, 'estimator': job.estimator,
                           'overrides': dict(job.overrides), 'report': job.report}
    try:
        config = load_config(job.config, dict(job.overrides))
        result = run_bag(job.bag, config, job.estimator)
    except EstimatorError as err:
        row['error'] = str(err)
        return row
    report = result.report()
    Path(job.report).write_text(json.dumps(report, indent=2, default=float))
    metrics = result.metrics or {}
    row.update({k: metrics.get(k) for k in SUMMARY_KEYS})
    pose = metrics.get('nees', {}).get('pose', {})
    row['pose_nees_mean'] = pose.get('mean')
    row['pose_nees_effective_samples'] = pose.get('effective_samples')
    row['realtime_factor'] = report['timing']['realtime_factor']
    return row


def make_jobs(bags: list[Path], config: Path, estimator: str, sweep: list[str],
              out: Path) -> list[Job]:
    """Return one job per bag and per value of the swept key (``key=v1,v2,...``)."""
    settings: list[tuple[tuple[str, Any], ...]] = [()]
    for item in sweep:
        key, sep, values = item.partition('=')
        if not sep or not values:
            raise ConfigError(f'--set {item!r}: expected KEY=VALUE[,VALUE...]')
        parsed = [yaml.safe_load(v) for v in values.split(',')]
        settings = [s + ((key, v),) for s in settings for v in parsed]
    jobs = []
    for bag in bags:
        for setting in settings:
            suffix = ''.join(f'__{k}={v}' for k, v in setting)
            name = f'{bag.name}_{estimator}{suffix}'.replace('/', '_')
            jobs.append(Job(str(bag), str(config), setting, estimator,
                            str(out / f'{name}.json')))
    # Validate every setting before starting processes: a typo fails at once.
    for setting in settings:
        load_config(config, dict(setting))
    return jobs


def run_local(jobs: list[Job], workers: int) -> list[dict[str, Any]]:
    """Run the jobs in a pool of ``workers`` processes."""
    rows = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_job, job) for job in jobs]
        for future in as_completed(futures):
            row = future.result()
            _print_row(row)
            rows.append(row)
    return rows


def run_ray(jobs: list[Job]) -> list[dict[str, Any]]:
    """Run the jobs as Ray tasks (one CPU each) on the cluster ``ray.init()`` connects to.

    Raises:
        EstimatorError: Ray is not installed.

    """
    try:
        import ray
    except ImportError as err:
        raise EstimatorError('--engine ray needs Ray: pip install "ray==2.60.0"') from err
    ray.init(ignore_reinit_error=True, log_to_driver=False)
    task = ray.remote(num_cpus=1)(run_job)
    pending = [task.remote(job) for job in jobs]
    rows = []
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        row = ray.get(done[0])
        _print_row(row)
        rows.append(row)
    return rows


def ensemble_nees(rows: list[dict[str, Any]], dof: int = 6) -> list[dict[str, Any]]:
    """Return the ensemble pose NEES of the runs of each setting (two or more runs).

    The runs' mean NEES weighted by their effective samples N_i is the mean of sum N_i
    independent chi-square(dof) values when the filter is consistent, so its 95 % band is
    that of ``metrics.chi2_band(sum N_i, dof)``.

    Args:
        rows: Summary rows of :func:`run_job` (failed runs and runs without ground truth are
            left out).
        dof: Degrees of freedom of the pose error.

    Returns:
        One entry per setting (the ``overrides`` of its rows): ``overrides``, ``runs``,
        ``mean``, ``effective_samples``, ``band`` and ``verdict``.

    """
    groups: dict[tuple[tuple[str, Any], ...], list[tuple[float, float]]] = {}
    for row in rows:
        mean, n_eff = row.get('pose_nees_mean'), row.get('pose_nees_effective_samples')
        if 'error' in row or mean is None or not n_eff:
            continue
        key = tuple(sorted(row['overrides'].items()))
        groups.setdefault(key, []).append((float(mean), float(n_eff)))
    out = []
    for key, runs in sorted(groups.items()):
        if len(runs) < 2:
            continue
        total = sum(n for _, n in runs)
        mean = sum(m * n for m, n in runs) / total
        lo, hi = chi2_band(total, dof)
        verdict = ('over-confident (covariance too small)' if mean > hi else
                   'under-confident (covariance too large)' if mean < lo else 'consistent')
        out.append({'overrides': dict(key), 'runs': len(runs), 'mean': mean,
                    'effective_samples': total, 'band': [lo, hi], 'verdict': verdict})
    return out


def _print_row(row: dict[str, Any]) -> None:
    name = Path(row['bag']).name + ''.join(f' {k}={v}' for k, v in row['overrides'].items())
    if 'error' in row:
        print(f'{name:40s} error: {row["error"]}', flush=True)
        return
    print(f'{name:40s} ATE {row["ate_rmse_m"] * 1e3:6.1f} mm  drift '
          f'{row["final_horizontal_drift_percent"]:5.2f} %  tilt {row["tilt_rmse_deg"]:.3f} '
          f'deg  {row["realtime_factor"]:.1f}x real time', flush=True)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the batch options."""
    parser.add_argument('bags', nargs='+', type=Path, help='rosbag2 directories')
    parser.add_argument('--config', type=Path, required=True, help='ROS 2 parameter file')
    parser.add_argument('--estimator', default='ins', choices=['ins', 'dynamics'])
    parser.add_argument('--out', type=Path, required=True, help='directory for the reports')
    parser.add_argument('--jobs', type=int, default=os.cpu_count() or 1,
                        help='parallel processes (local engine; default: one per core)')
    parser.add_argument('--engine', choices=['local', 'ray'], default='local',
                        help='local process pool, or Ray (RAY_ADDRESS selects the cluster)')
    parser.add_argument('--set', dest='sweep', action='append', default=[],
                        metavar='KEY=V1[,V2...]',
                        help='config key to sweep (repeatable: the cross product is run)')


def run(args: argparse.Namespace) -> int:
    """Run the batch; return 1 when any job failed."""
    for bag in args.bags:
        if not bag.exists():
            raise EstimatorError(f'bag not found: {bag}')
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = make_jobs(args.bags, args.config, args.estimator, args.sweep, args.out)
    rows = run_ray(jobs) if args.engine == 'ray' else run_local(jobs, max(1, args.jobs))
    rows.sort(key=lambda r: (r['bag'], sorted(r['overrides'].items())))
    ensembles = ensemble_nees(rows)
    (args.out / 'summary.json').write_text(
        json.dumps({'runs': rows, 'ensemble_nees': ensembles}, indent=2, default=float))
    for e in ensembles:
        setting = ' '.join(f'{k}={v}' for k, v in e['overrides'].items()) or 'config as given'
        lo, hi = e['band']
        print(f'ensemble pose NEES over {e["runs"]} runs ({setting}): {e["mean"]:.2f}, 95 % '
              f'band [{lo:.2f}, {hi:.2f}] ({e["effective_samples"]:.0f} effective samples): '
              f'{e["verdict"]}')
    print(f'{len(rows)} replays, {sum("error" in r for r in rows)} failed; '
          f'summary in {args.out / "summary.json"}')
    return 1 if any('error' in r for r in rows) else 0
