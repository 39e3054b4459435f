"""``humanoid-estimator-sim``: simulate Talos in MuJoCo and record a bag with ground truth.

Examples (the sample bags; each is regenerated bit for bit)::

    humanoid-estimator-sim walk --seed 1 --out bags/walk
    humanoid-estimator-sim sway --seed 2 --out bags/sway
    humanoid-estimator-sim turn --turn-angle 45 --seed 3 --out out/turn

``--check`` regenerates into a temporary directory and compares the files byte for byte with
the existing bag at ``--out`` (exit status 1 when they differ)::

    humanoid-estimator-sim walk --seed 1 --out bags/walk --check

Prints one summary line (distance, fall, tracking error, stance-foot slip, timings) on stdout.
An invalid option or model problem prints one line ``humanoid-estimator-sim: error: ...`` on
stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from dataclasses import fields
from pathlib import Path

from humanoid_estimator.core.errors import EstimatorError

PROG = 'humanoid-estimator-sim'
SENSOR_HELP = {
    'gyro_noise': 'gyro white-noise density [rad/s/sqrt(Hz)]',
    'gyro_bias': 'std of the constant gyro bias per axis [rad/s]',
    'gyro_bias_walk': 'gyro bias random walk [rad/s^2/sqrt(Hz)]',
    'accel_noise': 'accelerometer white-noise density [m/s^2/sqrt(Hz)]',
    'accel_bias': 'std of the constant accelerometer bias per axis [m/s^2]',
    'accel_bias_walk': 'accelerometer bias random walk [m/s^3/sqrt(Hz)]',
    'joint_position': 'joint position noise before the encoder [rad]',
    'encoder_bits': 'encoder resolution [bits per turn], 0: none',
    'joint_velocity': 'joint velocity noise [rad/s]',
    'joint_torque': 'joint torque noise [N m]',
    'force': 'foot force noise per axis [N]',
    'torque': 'foot torque noise per axis [N m]',
}


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f'{PROG}: error: {message}', file=sys.stderr)
        raise SystemExit(2)


def default_config() -> Path:
    """Return the package's Talos config: the source tree's, else the installed share's."""
    here = Path(__file__).resolve().parent.parent.parent / 'config' / 'talos.yaml'
    if here.is_file():
        return here
    share = Path(sys.prefix) / 'share' / 'humanoid_estimator' / 'config' / 'talos.yaml'
    return share


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    from humanoid_estimator.sim.scenarios import SCENARIOS, ScenarioOptions
    from humanoid_estimator.sim.sensors import SensorNoise

    scen = ScenarioOptions()
    noise = SensorNoise()
    p = _Parser(prog=PROG, description=__doc__.split('\n')[0])
    p.add_argument('scenario', choices=SCENARIOS, help='what the robot does')
    p.add_argument('--out', type=Path, required=True, help='output bag directory (must not '
                   'exist)')
    p.add_argument('--seed', type=int, default=1, help='seed of the sensor noise (default 1)')
    p.add_argument('--check', action='store_true',
                   help='regenerate and compare byte for byte with the existing bag at --out')
    p.add_argument('--config', type=Path, default=None,
                   help='ROS 2 parameter file (URDF, frames, topics; default config/talos.yaml)')
    g = p.add_argument_group('motion')
    g.add_argument('--steps', type=int, default=scen.steps, help='number of steps (walk, turn)')
    g.add_argument('--step-length', type=float, default=scen.step_length,
                   help='forward advance per step [m]')
    g.add_argument('--turn-angle', type=float, default=45.0,
                   help='total heading change of turn [deg] (default 45)')
    g.add_argument('--single-support', type=float, default=scen.single_support,
                   help='single-support duration [s]')
    g.add_argument('--double-support', type=float, default=scen.double_support,
                   help='double-support duration [s]')
    g.add_argument('--step-height', type=float, default=scen.step_height,
                   help='swing-foot clearance [m]')
    g.add_argument('--duration', type=float, default=scen.duration,
                   help='motion duration of stand and sway [s]')
    g.add_argument('--sway-amplitude', type=float, default=scen.sway_amplitude,
                   help='lateral CoM sway amplitude of sway [m]')
    g.add_argument('--squat-depth', type=float, default=scen.squat_depth,
                   help='CoM lowering of the squats of sway [m]')
    g.add_argument('--arm-amplitude', type=float, default=scen.arm_amplitude,
                   help='arm waving amplitude of sway [rad]')
    g.add_argument('--rest-start', type=float, default=scen.rest_start,
                   help='time at rest at the start [s] (>= 1)')
    g.add_argument('--rest-end', type=float, default=scen.rest_end,
                   help='time at rest at the end [s]')
    g = p.add_argument_group('simulated robot')
    g.add_argument('--mass-scale', type=float, default=1.0,
                   help='factor on every simulated link mass and inertia (model mismatch)')
    g.add_argument('--friction', type=float, default=1.0, help='sole friction coefficient')
    g = p.add_argument_group('sensors')
    for f in fields(SensorNoise):
        if f.name == 'quantise':
            continue
        kind = int if f.name == 'encoder_bits' else float
        g.add_argument('--' + f.name.replace('_', '-'), type=kind,
                       default=getattr(noise, f.name),
                       help=f'{SENSOR_HELP[f.name]} (default {getattr(noise, f.name)})')
    g.add_argument('--no-noise', action='store_true',
                   help='record the simulator values (no noise, bias or rounding)')
    g.add_argument('--truth-rate', type=float, default=1000.0,
                   help='ground-truth odometry rate [Hz] (a divisor of 1000)')
    g.add_argument('--start-time', type=float, default=100.0, help='first stamp [s]')
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the simulator command line; return the exit status."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return run(args)
    except EstimatorError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def run(args: argparse.Namespace) -> int:
    """Simulate the scenario and write the bag (errors raise EstimatorError)."""
    from humanoid_estimator.core.config import load_config
    from humanoid_estimator.core.robot import RobotModel
    from humanoid_estimator.sim.metrics import evaluate
    from humanoid_estimator.sim.model import SimOptions
    from humanoid_estimator.sim.run import record, run_scenario
    from humanoid_estimator.sim.scenarios import ScenarioOptions
    from humanoid_estimator.sim.sensors import SensorNoise

    if args.check and not args.out.is_dir():
        raise EstimatorError(f'--check: no bag at {args.out} to compare with')
    if args.out.exists() and not args.check:
        raise EstimatorError(f'output bag {args.out} exists already')
    for name in ('mass_scale', 'friction'):
        value = getattr(args, name)
        if not (math.isfinite(value) and 0.1 <= value <= 10.0):
            raise EstimatorError(f'--{name.replace("_", "-")} {value!r} must be between '
                                 '0.1 and 10')
    config = load_config(args.config or default_config())
    robot = RobotModel(config)
    options = ScenarioOptions(
        steps=args.steps, step_length=args.step_length,
        turn_angle=math.radians(args.turn_angle) if args.scenario == 'turn' else 0.0,
        single_support=args.single_support, double_support=args.double_support,
        step_height=args.step_height, rest_start=args.rest_start, rest_end=args.rest_end,
        duration=args.duration, sway_amplitude=args.sway_amplitude,
        squat_depth=args.squat_depth, arm_amplitude=args.arm_amplitude)
    if args.no_noise:
        noise = SensorNoise.off()
    else:
        noise = SensorNoise(**{f.name: getattr(args, f.name) for f in fields(SensorNoise)
                               if f.name != 'quantise'})
    result = run_scenario(robot, args.scenario, options,
                          SimOptions(mass_scale=args.mass_scale, friction=args.friction),
                          noise, args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / args.out.name if args.check else args.out
        count = record(result, out, robot, config, noise, args.start_time, args.truth_rate,
                       quantise_truth=not args.no_noise)
        if args.check:
            return _compare(out, args.out)
    m = evaluate(robot, result.plan, result.log)
    timing = ' '.join(f'{k} {v:.1f} s' for k, v in result.timing.items())
    print(f'{args.scenario}: {result.log.n * result.log.dt:.1f} s simulated, {count} messages '
          f'-> {args.out}; distance {m.distance:.3f} m, yaw {math.degrees(m.yaw):.1f} deg, '
          f'fell {m.fell}, base error {1e3 * m.base_error:.1f} mm, stance slip '
          f'{1e3 * m.slip:.2f} mm, peak torque {100 * m.effort_ratio:.0f} % of the URDF '
          f'limit, joint-limit excess {m.position_excess:.3f} rad; {timing}')
    return 0 if not m.fell else 1


def _compare(new: Path, old: Path) -> int:
    """Print whether two bag directories hold identical files; return 0 if they do, else 1."""
    names = sorted(p.name for p in new.iterdir())
    old_names = sorted(p.name for p in old.iterdir())
    if names != old_names:
        print(f'{old}: files differ from a regenerated bag ({old_names} vs {names})')
        return 1
    for name in names:
        if (new / name).read_bytes() != (old / name).read_bytes():
            print(f'{old}: {name} differs from a regenerated bag')
            return 1
    print(f'{old}: identical to a regenerated bag ({", ".join(names)})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
