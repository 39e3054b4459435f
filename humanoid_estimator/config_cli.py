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

ICUB_HEADER = ('iCub (IIT), icub_reduced.urdf from example-robot-data: 28.4 kg, 29 joints; soles '
               'l_sole / r_sole, IMU\nimu_frame on the torso. The sensor values are the iCub\'s, '
               'not Talos\'s: joint positions quantised to 0.0015 rad\n(noise = quantum / '
               'sqrt(12)), soft soles whose pitch follows a centre-of-mass shift by ~0.5 deg '
               'under load\n(contact.kinematics_*). They were checked on a real iCub recording '
               'with Vicon and that robot\'s own\nURDF: 0.14 % drift and 0.59 deg tilt RMSE with '
               'them, 1.5 % and 1.5 deg with Talos\'s values.')

# What a port to the iCub changes from the schema (Talos) defaults: frames and sensor noise.
ICUB_VALUES = {
    'urdf': 'package://example-robot-data/robots/icub_description/robots/icub_reduced.urdf',
    'base_frame': 'root_link',
    'imu.frame': 'imu_frame',
    'feet.left.frame': 'l_sole',
    'feet.right.frame': 'r_sole',
    'joints.position_noise': 4.3e-4,
    'joints.velocity_noise': 0.05,
    'contact.kinematics_noise': 2.0e-3,
    'contact.kinematics_vertical_noise': 2.0e-3,
    'contact.kinematics_rotation_noise': 5.0e-3,
    # Hardware margins the simulated Talos's defaults leave out: a real floor is not flat to
    # 0.05 mrad, and a real sole slides and twists more than the creep model says.
    'contact.ground_tilt_std': 5.0e-4,
    'contact.foot_position_walk': 1.0e-5,
    # Its soles' sinking is not modelled (below): their height walks as freely as the rest.
    'contact.foot_height_walk': 1.0e-5,
    'dynamics.anchor_height_walk': 1.0e-5,
    'contact.foot_orientation_walk': 1.0e-5,
    'contact.foot_yaw_walk': 2.0e-4,
    'contact.support_slip_std': 1.5e-4,
    'contact.support_twist_std': 3.0e-4,
    # Its soft soles rock under the centre-of-mass shifts (above): the stance legs' rate is
    # held as loosely as before the simulated Talos's default was fitted.
    'contact.angular_rate_noise': 0.01,
    'dynamics.anchor_orientation_walk': 1.0e-5,
    'dynamics.anchor_yaw_walk': 2.0e-4,
    # Its feet measure the normal force only: no sole torque or tangential force to use, and
    # its soles' stiffness is not identified.
    'contact.sole_roll_compliance': 0.0,
    'contact.sole_pitch_compliance': 0.0,
    'contact.sole_normal_compliance': 0.0,
    'contact.sole_creep': 0.0,
    'contact.sole_twist_creep': 0.0,
}


def shipped_configs() -> dict[str, str]:
    """Return file name -> text of the parameter files shipped in config/."""
    from humanoid_estimator.core.observability import toro_like_yaml
    return {'talos.yaml': render_yaml(header=TALOS_HEADER), 'toro_like.yaml': toro_like_yaml(),
            'icub.yaml': render_yaml(ICUB_VALUES, header=ICUB_HEADER)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the config subcommands."""
    sub = parser.add_subparsers(dest='action', required=True)
    template = sub.add_parser('template', help='print a commented parameter file')
    template.add_argument('--urdf', help='URDF path or package:// URL to put in the template')
    check = sub.add_parser('check', help='validate a parameter file against its URDF')
    check.add_argument('config', type=Path, help='ROS 2 parameter file')
    regen = sub.add_parser('regenerate', help='rewrite the shipped config/talos.yaml, '
                                              'toro_like.yaml and icub.yaml from the schema')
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
