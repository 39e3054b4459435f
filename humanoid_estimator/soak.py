"""Soak benchmark: a bag's samples looped for minutes through the Pipeline and an estimator.

Not a test: it prints figures. The samples of a bag (the bundled walk by default) are
converted once, then fed again and again with their stamps shifted forward by the bag's length
per loop (the pipeline would reset on a backwards jump), so the robot walks on and on. The
ground truth is looped the same way: loop k is the bag's truth moved by k times the planar
motion (x, y, yaw) of one loop, as the replayed sensors restart each loop with the first
sample's tilt and height. Every minute of data it reports the
process memory (VmRSS from /proc/self/status), the per-tick compute time (median and p99 of the
Pipeline.push calls of one IMU stamp) and the estimate's drift against the looped truth
(horizontal error, % of distance walked, height and tilt error; the start is aligned in
position, as the odom frame starts at init.position).

Usage::

    python -m humanoid_estimator.soak --estimator ins --minutes 10 [--json OUT.json]
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

from humanoid_estimator import bags  # noqa: E402
from humanoid_estimator.core.config import load_config  # noqa: E402
from humanoid_estimator.core.convert import (  # noqa: E402
    JointStateConverter,
    WrenchConverter,
    imu_sample,
    stamp_to_sec,
)
from humanoid_estimator.core.estimator import make_estimator  # noqa: E402
from humanoid_estimator.core.measurements import ImuSample  # noqa: E402
from humanoid_estimator.core.pipeline import Pipeline  # noqa: E402
from humanoid_estimator.core.robot import RobotModel  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def rss_mib() -> float:
    """Return the resident set size of this process [MiB] from /proc/self/status."""
    with open('/proc/self/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    return math.nan


def planar(oMb: pin.SE3) -> pin.SE3:
    """Return the planar part of a pose: its yaw about z and its x, y translation."""
    R = oMb.rotation
    yaw = math.atan2(R[1, 0], R[0, 0])
    return pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, yaw),
                   np.array([oMb.translation[0], oMb.translation[1], 0.0]))


def load_samples(bag: Path, config, robot: RobotModel):
    """Return (samples in stamp order, truth stamps (N,), truth poses as SE3 list, duration)."""
    topics = {config['imu.topic']: 'imu', config['joint_states.topic']: 'joints',
              config['feet.left.wrench_topic']: 'left',
              config['feet.right.wrench_topic']: 'right'}
    gt_topic = config['ground_truth.topic']
    joints = JointStateConverter(robot)
    wrench = {f: WrenchConverter(robot, f, config['feet.max_force']) for f in ('left', 'right')}
    samples, t_truth, truth = [], [], []
    for m in bags.read_messages(bag, [*topics, gt_topic]):
        if m.topic == gt_topic:
            p, o = m.msg.pose.pose.position, m.msg.pose.pose.orientation
            t_truth.append(stamp_to_sec(m.msg.header.stamp))
            truth.append(pin.SE3(pin.Quaternion(o.w, o.x, o.y, o.z).matrix(),
                                 np.array([p.x, p.y, p.z])))
            continue
        stream = topics[m.topic]
        if stream == 'imu':
            samples.append(imu_sample(m.msg))
        elif stream == 'joints':
            samples.append(joints(m.msg))
        else:
            samples.append(wrench[stream](m.msg))
    samples.sort(key=lambda s: (s.t, 0 if type(s) is ImuSample else 1))
    imu_t = [s.t for s in samples if type(s) is ImuSample]
    period = imu_t[-1] - imu_t[0] + (imu_t[1] - imu_t[0])
    return samples, np.array(t_truth), truth, period


def soak(estimator: str, minutes: float, bag: Path, config_path: Path) -> dict[str, object]:
    """Run the soak; print one line per minute of data; return the figures."""
    config = load_config(config_path)
    robot = RobotModel(config)
    samples, t_truth, truth, period = load_samples(bag, config, robot)
    t0 = samples[0].t
    # Each loop replays the same sensor data: the robot restarts with the first sample's tilt
    # and height, so only the planar motion (x, y, yaw) of a loop carries over to the next.
    net = planar(truth[-1]) * planar(truth[0]).inverse()
    est = make_estimator(estimator, robot, config)
    events: list[tuple[str, str]] = []
    pipe = Pipeline(est, config, on_event=lambda level, msg: events.append((level, msg)))
    loops = max(1, math.ceil(minutes * 60.0 / period))
    per_minute = int(round(60.0 / (period / sum(type(s) is ImuSample for s in samples))))
    ticks = np.zeros(per_minute)
    n_tick = 0
    rows: list[dict[str, float]] = []
    dist_loop = float(sum(np.linalg.norm(truth[k + 1].translation[:2] - truth[k].translation[:2])
                          for k in range(len(truth) - 1)))
    clock = time.perf_counter_ns
    gc.collect()
    gc.freeze()
    rss0 = rss_mib()
    wall0 = time.perf_counter()
    last = None
    minute = 0
    tick_ns = 0
    pending = False
    offset = None

    def report(t_data: float, state) -> None:
        assert offset is not None or state is None
        nonlocal minute
        minute += 1
        row: dict[str, float] = {'minute': minute, 'data_s': round(t_data, 1),
                                 'rss_mib': round(rss_mib(), 2),
                                 'tick_median_us': round(float(np.median(ticks[:n_tick])) / 1e3,
                                                         1),
                                 'tick_p99_us': round(float(np.percentile(ticks[:n_tick], 99))
                                                      / 1e3, 1)}
        if state is not None:
            loop, u = divmod(state.t - t0, period)
            k = int(np.searchsorted(t_truth - t0, u).clip(0, len(truth) - 1))
            oMb = truth[k]
            for _ in range(int(loop)):
                oMb = net * oMb
            err = state.position - oMb.translation - offset
            q = state.quaternion
            R = pin.Quaternion(q[3], q[0], q[1], q[2]).matrix()
            rpy_e = pin.rpy.matrixToRpy(oMb.rotation.T @ R)
            walked = dist_loop * loop + float(sum(
                np.linalg.norm(truth[j + 1].translation[:2] - truth[j].translation[:2])
                for j in range(k)))
            row.update({'walked_m': round(walked, 2),
                        'horizontal_error_m': round(float(np.hypot(*err[:2])), 4),
                        'drift_pct': round(100.0 * float(np.hypot(*err[:2])) / max(walked, 1e-9),
                                           3),
                        'height_error_m': round(float(err[2]), 4),
                        'tilt_error_deg': round(float(np.degrees(np.hypot(*rpy_e[:2]))), 4),
                        'yaw_error_deg': round(float(np.degrees(rpy_e[2])), 3)})
        rows.append(row)
        print(json.dumps(row), flush=True)

    next_report = t0 + 60.0
    for loop in range(loops):
        shift = loop * period
        for s in samples:
            t = s.t + shift
            if type(s) is ImuSample and pending:
                ticks[n_tick % per_minute] = tick_ns
                n_tick = min(n_tick + 1, per_minute)
                tick_ns = 0
                if t >= next_report:
                    report(t - t0, last)
                    next_report += 60.0
                    n_tick = 0
            c0 = clock()
            out = pipe.push(s._replace(t=t))
            tick_ns += clock() - c0
            if type(s) is ImuSample:
                pending = True
            if out:
                last = out[-1]
                if offset is None:
                    # The odom frame starts at init.position: align the start in position.
                    k0 = int(np.searchsorted(t_truth, last.t).clip(0, len(truth) - 1))
                    offset = last.position - truth[k0].translation
        if (loop + 1) * period >= minutes * 60.0:
            break
    wall = time.perf_counter() - wall0
    rss = [r['rss_mib'] for r in rows]
    result = {
        'estimator': estimator, 'bag': str(bag), 'data_minutes': round(loops * period / 60.0, 2),
        'wall_s': round(wall, 1), 'speed_x_real_time': round(loops * period / wall, 2),
        'rss_start_mib': round(rss0, 2),
        'rss_growth_mib_after_minute_1': round(max(rss) - rss[0], 2) if rss else None,
        'pipeline': pipe.stats.as_dict(),
        'warnings': [m for level, m in events if level == 'warn'][:20],
        'per_minute': rows,
    }
    return result


def main(argv: list[str] | None = None) -> int:
    """Parse the command line, run the soak, print the summary."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--estimator', default='ins', choices=('ins', 'dynamics'))
    ap.add_argument('--minutes', type=float, default=10.0, help='minutes of data')
    ap.add_argument('--bag', type=Path, default=ROOT / 'bags' / 'walk')
    ap.add_argument('--config', type=Path, default=ROOT / 'config' / 'talos.yaml')
    ap.add_argument('--json', type=Path, help='write the figures here')
    args = ap.parse_args(argv)
    result = soak(args.estimator, args.minutes, args.bag, args.config)
    summary = {k: v for k, v in result.items() if k != 'per_minute'}
    print(json.dumps(summary, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
