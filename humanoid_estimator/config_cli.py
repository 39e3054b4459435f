"""``humanoid-estimator config``: start a config for a new robot, or check one against its URDF.

``humanoid-estimator config template > config/myrobot.yaml`` prints every key with its meaning,
unit, range and default; ``humanoid-estimator config check config/myrobot.yaml`` loads the URDF,
resolves every configured frame and prints what the estimators will use, or one line naming
the key, frame or joint that is wrong.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from humanoid_estimator.core.config import TALOS_HEADER, load_config, render_yaml
from humanoid_estimator.core.robot import RobotModel


def shipped_configs() -> dict[str, str]:
    """Return file name -> text of the parameter files shipped in config/."""
    from humanoid_estimator.core.observability import toro_like_yaml
    return {'talos.yaml': render_yaml(header=TALOS_HEADER), 'toro_like.yaml': toro_like_yaml()}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the config subcommands."""
    sub = parser.add_subparsers(dest='action', required=True)
    template = sub.add_parser('template', help='print a commented parameter file')
    template.add_argument('--urdf', help='URDF path or package:// URL to put in the template')
    check = sub.add_parser('check', help='validate a parameter file against its URDF')
    check.add_argument('config', type=Path, help='ROS 2 parameter file')
    regen = sub.add_parser('regenerate', help='rewrite the shipped config/talos.yaml and '
                                              'config/toro_like.yaml from the schema')
    regen.add_argument('--dir', type=Path, default=Path(__file__).resolve().parent.parent /
                       'config', help='config directory (default: the repository\'s)')


def run(args: argparse.Namespace) -> int:
    """Print the template, or check the config and print the resolved model."""
    if args.action == 'template':
        values = {'urdf': args.urdf} if args.urdf else {}
        print(render_yaml(values, header='humanoid_estimator parameters (every key: meaning, '
                                         'unit, range, default)'), end='')
        return 0
    if args.action == 'regenerate':
        for name, text in shipped_configs().items():
            (args.dir / name).write_text(text)
            print(f'wrote {args.dir / name}')
        return 0
    config = load_config(args.config)
    robot = RobotModel(config)
    print(f'{args.config}: valid')
    print(f'  URDF            {robot.urdf_path}')
    print(f'  model           nq {robot.nq}, nv {robot.nv}, {robot.nj} joints, '
          f'{robot.mass:.2f} kg, gravity {robot.gravity} m/s^2')
    print(f"  base frame      {robot.base_frame}")
    imu_joint = robot.model.names[robot.model.frames[robot.imu_frame_id].parentJoint]
    print(f'  IMU frame       {robot.imu_frame} (on joint {imu_joint})')
    for foot in robot.feet.values():
        print(f'  {foot.name:5s} sole      {foot.frame} (on joint '
              f'{robot.model.names[foot.joint_id]})')
    print(f"  estimator       {config['estimator']}")
    print(f"  contact         on {config['contact.on_threshold'] * robot.mass * robot.gravity:.1f}"
          f" N, off {config['contact.off_threshold'] * robot.mass * robot.gravity:.1f} N, "
          f"dwell {config['contact.min_dwell'] * 1e3:.0f} ms")
    print('  JointState must name: ' + ', '.join(robot.joint_names))
    return 0
