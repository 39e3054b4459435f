"""Estimator configuration: the one schema of every key, and loading of ROS 2 parameter files.

The schema below is the single place where a key is declared: its type, default, unit, range and
meaning. The YAML loader, the ROS 2 node's parameter declarations (with descriptors) and the
documentation of ``config/*.yaml`` are all driven by it.

A config file is a ROS 2 parameter file::

    humanoid_estimator:
      ros__parameters:
        urdf: package://example-robot-data/robots/talos_data/robots/talos_reduced.urdf
        imu:
          frame: imu_link

Nested keys are flattened with dots (``imu.frame``), as ROS 2 does.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from humanoid_estimator.core.errors import ConfigError

NODE_NAME = 'humanoid_estimator'


@dataclass(frozen=True)
class Param:
    """Declaration of one configuration key.

    Attributes:
        name: Dotted key, as in the YAML file and the ROS 2 parameter name.
        default: Default value; its Python type is the key's type (float keys accept ints).
        description: Meaning of the key, with its unit.
        low: Smallest allowed value (numbers; each element for lists), or None.
        high: Largest allowed value, or None.
        choices: Allowed values for string keys, or None.
        read_only: True for keys fixed at start-up (robot model, frames, topics).
        length: Required length for list keys, or None.

    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    length: int | None = None

    @property
    def kind(self) -> type:
        """Return the Python type of the value (bool, int, float, str or list)."""
        return type(self.default)


TALOS_URDF = 'package://example-robot-data/robots/talos_data/robots/talos_reduced.urdf'
TALOS_HEADER = ('Talos (PAL Robotics), talos_reduced.urdf from example-robot-data: 90.3 kg, '
                '32 joints.\nIMU on torso_2_link (imu_link, mounted upside down); soles '
                'left_sole_link / right_sole_link.\nThe schema defaults are the Talos values: '
                'regenerate with `humanoid-estimator config regenerate`.')

SCHEMA: tuple[Param, ...] = (
    # --- robot model and frames (read-only) ---
    Param('urdf', TALOS_URDF,
          'Robot URDF: a path (relative to the config file) or package://PKG/... resolved '
          'against installed packages', read_only=True),
    Param('base_frame', 'base_link',
          'URDF frame of the floating base; it must be rigidly attached to the root link',
          read_only=True),
    Param('locked_joints', [''],
          'URDF joints locked at locked_positions and removed from the model (e.g. to reduce '
          'Talos to a TORO-like 25-joint layout); [""] for none', read_only=True),
    Param('locked_positions', [0.0],
          'Positions [rad] of locked_joints, same order; [0.0] when none are locked',
          read_only=True),
    Param('gravity', 9.81, 'Magnitude of gravity [m/s^2], along -z of the world', 9.0, 10.5,
          read_only=True),
    Param('estimator', 'ins', 'Estimator: ins (inertial-kinematic EKF) or dynamics (multibody '
          'dynamics EKF)', choices=('ins', 'dynamics')),
    # --- ROS wiring: topics and frames ---
    Param('joint_states.topic', '/joint_states', 'sensor_msgs/JointState topic', read_only=True),
    Param('imu.topic', '/imu', 'sensor_msgs/Imu topic', read_only=True),
    Param('imu.frame', 'imu_link', 'URDF frame of the IMU (Imu.header.frame_id)',
          read_only=True),
    Param('feet.left.frame', 'left_sole_link', 'URDF sole frame of the left foot (contact '
          'frame, z normal to the sole)', read_only=True),
    Param('feet.left.wrench_topic', '/left_foot/wrench', 'geometry_msgs/WrenchStamped topic of '
          'the left foot (ground-on-foot wrench)', read_only=True),
    Param('feet.right.frame', 'right_sole_link', 'URDF sole frame of the right foot',
          read_only=True),
    Param('feet.right.wrench_topic', '/right_foot/wrench', 'geometry_msgs/WrenchStamped topic '
          'of the right foot', read_only=True),
    Param('ground_truth.topic', '/ground_truth/odom', 'nav_msgs/Odometry ground truth (replay '
          'scoring only)', read_only=True),
    Param('output.topic', '/estimator/odom', 'nav_msgs/Odometry output topic', read_only=True),
    Param('output.frame_id', 'odom', 'Odometry header.frame_id (REP-105 odom frame)',
          read_only=True),
    Param('qos.reliability', 'best_effort', 'Input subscription reliability (sensor-data QoS '
          'is best_effort)', choices=('best_effort', 'reliable'), read_only=True),
    Param('qos.depth', 10, 'Input subscription queue depth [messages]', 1, 1000,
          read_only=True),
    # --- sensor noise (continuous-time densities and discrete sigmas) ---
    Param('imu.gyro_noise', 2.0e-3, 'Gyro white-noise density [rad/s/sqrt(Hz)]', 0.0, 1.0),
    Param('imu.accel_noise', 2.0e-2, 'Accelerometer white-noise density [m/s^2/sqrt(Hz)]',
          0.0, 10.0),
    Param('imu.gyro_bias_walk', 1.0e-5, 'Gyro bias random walk [rad/s^2/sqrt(Hz)]', 0.0, 1.0),
    Param('imu.accel_bias_walk', 1.0e-4, 'Accelerometer bias random walk [m/s^3/sqrt(Hz)]',
          0.0, 10.0),
    Param('imu.gyro_bias_prior', 1.0e-2, 'Initial gyro bias standard deviation [rad/s]',
          0.0, 1.0),
    Param('imu.accel_bias_prior', 1.0e-1, 'Initial accelerometer bias standard deviation '
          '[m/s^2]', 0.0, 10.0),
    Param('imu.saturation_gyro', 34.9, 'Gyro range [rad/s]; |value| at or above it counts as '
          'saturated and the sample is rejected', 0.0, 1.0e3),
    Param('imu.saturation_accel', 156.9, 'Accelerometer range [m/s^2]; |value| at or above it '
          'counts as saturated', 0.0, 1.0e4),
    Param('joints.position_noise', 5.0e-5, 'Encoder position noise [rad]', 0.0, 1.0),
    Param('joints.velocity_noise', 5.0e-3, 'Joint velocity noise [rad/s]', 0.0, 10.0),
    Param('joints.torque_noise', 0.5, 'Joint torque noise [N m]', 0.0, 1.0e3),
    Param('feet.force_noise', 5.0, 'Foot force/torque sensor force noise [N]', 0.0, 1.0e3),
    Param('feet.torque_noise', 0.5, 'Foot force/torque sensor torque noise [N m]', 0.0, 1.0e3),
    Param('feet.max_force', 1.0e4, 'Largest plausible foot force [N]; a larger wrench is '
          'rejected as absurd', 1.0, 1.0e6),
    # --- contact ---
    Param('contact.on_threshold', 0.02, 'Normal force to enter contact, as a fraction of the '
          'robot weight [-]', 0.0, 2.0),
    Param('contact.off_threshold', 0.01, 'Normal force to leave contact, as a fraction of the '
          'robot weight [-] (below on_threshold: hysteresis)', 0.0, 2.0),
    Param('contact.anchor_threshold', 0.1, 'Normal force from which a foot in contact starts '
          'a stance anchor, as a fraction of the robot weight [-] (both estimators): a sole '
          'touching down rolls flat while its load builds up, so the kinematics take it as a '
          'fixed ground patch only from this load on (the contact state itself switches at '
          'contact.on_threshold)', 0.0, 2.0),
    Param('contact.min_dwell', 0.005, 'Time a threshold crossing must persist before the '
          'contact state changes [s]', 0.0, 1.0),
    Param('contact.foot_position_walk', 1.5e-5, 'Random walk of a stance foot position in '
          'the ground plane (what '
          'the creep model, contact.sole_creep, leaves of a loaded sole\'s slide; the slip of '
          'each single support is contact.support_slip_std; ins) [m/sqrt(s)]. The defaults of '
          'the contact noise keys are the simulated Talos\'s, fitted against its ground truth '
          '(README, "Consistency"); config/icub.yaml shows hardware margins', 0.0, 1.0),
    Param('contact.foot_height_walk', 2.0e-6, 'Random walk of a stance foot height (what '
          'the sinking model, contact.sole_normal_compliance, leaves: the simulated Talos\'s '
          'soles keep their height within 1-2 um over a stance; ins) [m/sqrt(s)]', 0.0, 1.0),
    Param('contact.foot_orientation_walk', 1.0e-6, 'Random walk of a stance foot tilt (roll '
          'and pitch about the sole axes; ins) [rad/sqrt(s)]: small, a sole rocks '
          'elastically (and returns) rather than drifts', 0.0, 1.0),
    Param('contact.kinematics_noise', 5.0e-5, 'Extra noise of the foot position from leg '
          'kinematics in the sole plane (model error: link lengths, joint offsets) [m], on '
          'top of the encoder noise through the leg Jacobians (both estimators); along the '
          'sole normal it is contact.kinematics_vertical_noise, the rotational part '
          'contact.kinematics_rotation_noise. Raise it on hardware (0.5 mm to a few mm)',
          0.0, 1.0),
    Param('contact.kinematics_vertical_noise', 2.0e-5, 'Extra noise of the foot position from '
          'leg kinematics along the sole normal [m] (both estimators): the sinking of a sole '
          'is modelled (contact.sole_normal_compliance), and a loaded sole keeps its height '
          'better than its place in the plane: on the simulated Talos the height innovations '
          'were a fifteenth of what 5e-5 assumed; on hardware as contact.kinematics_noise',
          0.0, 1.0),
    # --- filter ---
    Param('filter.nis_gate', 0.9999, 'Chi-square probability of the innovation gate; an update '
          'whose NIS exceeds the quantile is rejected and counted', 0.5, 1.0),
    Param('filter.dynamics_model_noise', 0.005, 'Dynamics EKF: model noise of the base\'s '
          'acceleration (its six free-flyer coordinates) [m/s^2 or rad/s^2 per sqrt(Hz)]: what '
          'the model errs beyond the base wrench bias (dynamics.base_wrench_bias); without the '
          'bias a model a few percent off needs about 0.02', 0.0, 1.0e3),
    Param('init.position', [0.0, 0.0, 0.0], 'Initial base position in the odom frame [m]; '
          'z < 0 means "from leg kinematics, feet on the ground at z = 0"', length=3),
    Param('init.yaw', 0.0, 'Initial base yaw in the odom frame [rad]', -math.pi, math.pi),
    Param('init.duration', 0.2, 'Time at rest averaged to initialise tilt and biases [s]',
          0.0, 10.0),
    # --- keys added for the ins estimator (core/ins.py, core/contact.py) ---
    Param('contact.kinematics_rotation_noise', 2.0e-5, 'Extra noise of the sole orientation '
          'from leg kinematics (model error; the tilt under the sole torque is modelled, '
          'contact.sole_*_compliance) [rad] (both estimators): 2e-5 on the simulated Talos, whose '
          'compensated soles stay level within 0.01 mrad; raise it on hardware (flexible '
          'joints, a compliance not identified)', 0.0, 1.0),
    Param('contact.slip_timeout', 0.1, 'Kinematic updates rejected for this long re-anchor the '
          'stance feet at their measured pose (slip) [s]', 0.0, 10.0),
    Param('contact.slip_confirm', 0.002, 'In double stance, kinematic updates rejected for this '
          'long are tried sole by sole: when one sole alone passes the gate and the other does '
          'not, the other slipped and is re-anchored at once (ins) [s]; shorter rejections '
          '(an encoder glitch) are only rejected', 0.0, 10.0),
    Param('contact.angular_rate_noise', 0.003, 'Angular rate of a stance sole (rocking) '
          'for the output twist, which fuses the gyro with the rate the stance legs imply '
          '(with the sole\'s creep about its normal) [rad/s], on top of the joint-velocity '
          'noise through the legs; 0 uses the gyro alone. On the simulated Talos without '
          'sensor noise the stance legs\' rate is off by 0.5-0.75 mrad/s about the sole axes '
          'and under 0.1 mrad/s about the normal (walk, turn); raise it on hardware (soft '
          'soles rock)', 0.0, 10.0),
    Param('contact.ground_tilt_std', 2.0e-5, 'Flat-ground prior: tilt of a sole at touchdown '
          '[rad] (the flatness of the floor and the settling of a sole landing on it: the '
          'simulated soles land level within about 1e-5, a real floor wants some 5e-4; gated: '
          'a sole on a slope of '
          'more than a few tenths of a degree is not forced level; both estimators); 0 turns '
          'it off', 0.0, 1.0),
    Param('contact.sole_roll_compliance', 2.0e-5, 'Rotational compliance of a loaded sole '
          'about its x axis (rubber pad, soft contact) [rad/(N m)]: a ground-on-sole torque tau '
          'tilts the sole by -c tau about that axis, relative to the ground patch it stands on, '
          'and the leg kinematics are corrected by it (both estimators); 0: a rigid sole. '
          'The default is the simulated Talos sole, identified against its ground truth',
          0.0, 1.0e-2),
    Param('contact.sole_pitch_compliance', 7.6e-6, 'Rotational compliance of a loaded sole '
          'about its y axis [rad/(N m)] (see contact.sole_roll_compliance)', 0.0, 1.0e-2),
    Param('contact.sole_normal_compliance', 8.9e-8, 'Normal compliance of a loaded sole '
          '[m/N]: the normal force f_n presses the sole by c_n f_n into the pad or the soft '
          'contact it stands on, and the leg kinematics are corrected by it (both estimators); '
          '0: a rigid sole. The default is the simulated Talos sole (about 80 um under its '
          'weight), identified against its ground truth', 0.0, 1.0e-3),
    Param('contact.sole_creep', 3.13e-5, 'Creep of a loaded sole under the tangential '
          'ground force [m/s per N]: the sole slides at -k f_t in its plane (viscous friction '
          'of a rubber pad or a soft contact), and both estimators move their stance soles so '
          '(what remains is contact.support_slip_std and the random walks); 0: no creep. The '
          'default is the simulated Talos sole (MuJoCo), identified against its ground truth',
          0.0, 1.0),
    Param('contact.sole_twist_creep', 1.94e-3, 'Creep of a loaded sole about its normal under '
          'the ground torque about it [rad/s per N m] (see contact.sole_creep)', 0.0, 10.0),
    Param('contact.ground_height_std', 0.0, 'Flat-ground prior: height of a sole at touchdown '
          'above the initial soles [m] (ins); 0 turns it off', 0.0, 10.0),
    Param('contact.foot_yaw_walk', 2.0e-5, 'Random walk of a stance foot about its sole '
          'normal (elastic twist of a loaded sole: a flat sole twists more easily than it '
          'tilts; the twist of each single support is contact.support_twist_std; ins) '
          '[rad/sqrt(s)]', 0.0, 1.0),
    # --- single-support slip (both estimators: core/contact.py support_variance) ---
    Param('contact.support_slip_std', 1.0e-5, 'Horizontal creep of a sole over one single '
          'support (the other foot lifted: this sole alone carries the lateral force), added '
          'to the variance of its position at the lift-off [m]; 0 turns it off', 0.0, 1.0),
    Param('contact.support_twist_std', 2.0e-5, 'Twist of a sole about its normal over one '
          'single support (the torque of the swing), added to the variance of its yaw at the '
          "other foot's lift-off [rad]; 0 turns it off", 0.0, 1.0),
    Param('init.position_std', 1.0e-6, 'Initial base position standard deviation [m]: the '
          'odom frame is the initial pose (REP 105), so its error is zero by definition; '
          'a micrometre keeps the covariance positive definite', 0.0, 10.0),
    Param('init.velocity_std', 1.0e-2, 'Initial base velocity standard deviation (at rest) '
          '[m/s]', 0.0, 10.0),
    Param('init.yaw_std', 1.0e-6, 'Initial base yaw standard deviation [rad] (zero by '
          'definition of the odom frame, as init.position_std)', 0.0, math.pi),
    # --- keys added for the dynamics estimator (core/dynamics.py, core/observability.py) ---
    Param('dynamics.accel_model_noise', 0.5, 'Dynamics EKF: error of the IMU acceleration '
          'predicted by the dynamics model (mass, friction, compliance), added to the '
          'accelerometer noise [m/s^2]', 0.0, 100.0),
    Param('dynamics.anchor_at_rest', True, 'Dynamics EKF: a loaded sole (contact.'
          'anchor_threshold) starts its stance anchor only once it is at rest, its predicted '
          'velocity within the filter.nis_gate of the stance velocity constraint: a sole '
          'landing hard crosses the threshold in the impact while it still rolls or bounces '
          '(a millirad within tens of milliseconds), and an anchor taken then holds the legs '
          'and the base to a pose the sole leaves; false anchors at the threshold'),
    Param('dynamics.anchor_settle_time', 0.01, 'Dynamics EKF (with dynamics.anchor_at_rest): '
          'time a sole must stay loaded and at rest before its stance anchor starts [s]: a '
          'sole landing hard bounces on its heel edge, its load dipping under contact.'
          'anchor_threshold and its rate through zero, before it settles flat; 0 anchors at '
          'the first update at rest', 0.0, 1.0),
    Param('dynamics.anchor_release_threshold', 0.05, 'Dynamics EKF: normal force below which '
          'a stance anchor ends, as a fraction of the robot weight [-] (below contact.'
          'anchor_threshold): an unloading sole rolls onto its toe and lifts a dozen '
          'milliseconds before its force stays under contact.off_threshold, and a stance '
          'constraint held meanwhile pulls the legs and the base; 0 keeps the anchor for as '
          'long as the contact', 0.0, 2.0),
    Param('dynamics.foot_velocity_noise', 0.003, 'Dynamics EKF: linear velocity noise of a '
          'stance sole (the zero-velocity constraint) [m/s]', 1.0e-6, 10.0),
    Param('dynamics.foot_angular_velocity_noise', 0.006, 'Dynamics EKF: angular velocity '
          'noise of a stance sole [rad/s]', 1.0e-6, 10.0),
    Param('dynamics.foot_pose', True, 'Dynamics EKF: use the foot pose constraint (a stance '
          'sole stays at the pose where its contact began; the anchor is estimated)'),
    Param('dynamics.relinearise_process', False, 'Dynamics EKF: evaluate the process '
          'Jacobian at the corrected state (one more ABA-derivative call per tick); false '
          'reuses the ABA derivatives of the predicted state (same accuracy at 1 kHz)'),
    Param('dynamics.max_step', 0.002, 'Dynamics EKF: longest step of the forward dynamics '
          'integration [s]; a longer IMU interval is split (explicit steps of the stiff light '
          'links are unstable beyond a few ms)', 1.0e-4, 0.05),
    Param('dynamics.max_gap', 0.02, 'Dynamics EKF: an IMU interval longer than this is '
          'bridged at constant velocity (torques and wrenches are stale) [s]', 1.0e-3, 10.0),
    Param('dynamics.gap_accel_noise', 2.0, 'Dynamics EKF: generalised-acceleration noise '
          'while bridging an IMU gap or a joint-encoder outage (also added to the '
          'accelerometer noise during an outage) [m/s^2 or rad/s^2 per sqrt(Hz)]', 0.0, 1.0e3),
    Param('dynamics.anchor_position_walk', 1.0e-5, 'Dynamics EKF: random walk of a stance '
          'foot anchor position in the sole plane (slow creep; the slip of each single '
          'support is contact.support_slip_std) [m/sqrt(s)]', 0.0, 1.0),
    Param('dynamics.anchor_height_walk', 3.0e-6, 'Dynamics EKF: random walk of a stance '
          'foot anchor along the sole normal (what the sinking model, '
          'contact.sole_normal_compliance, leaves) [m/sqrt(s)]', 0.0, 1.0),
    Param('dynamics.anchor_orientation_walk', 1.0e-6, 'Dynamics EKF: random walk of a stance '
          'foot anchor tilt (roll and pitch about the sole axes) [rad/sqrt(s)]: small, a sole '
          'rocks elastically (and returns) rather than drifts, and the anchors are where this '
          "filter's tilt comes from", 0.0, 1.0),
    Param('dynamics.anchor_yaw_walk', 2.0e-5, 'Dynamics EKF: random walk of a stance foot '
          'anchor about the sole normal (elastic twist of a loaded sole: a flat sole twists '
          'more easily than it tilts; the twist of each single support is '
          'contact.support_twist_std) [rad/sqrt(s)]', 0.0, 1.0),
    Param('dynamics.encoder_gap', 0.05, 'Dynamics EKF: joint encoders silent for longer '
          'leave the dynamics without joint states and torques: it is bridged at constant '
          'velocity (dynamics.gap_accel_noise) until they return, and then re-seed the joint '
          'positions and velocities [s]', 1.0e-3, 10.0),
    Param('dynamics.outage_anchor_walk', 1.0e-3, 'Dynamics EKF: random walk of the stance '
          'anchors\' position while the joint encoders are silent (longer than '
          'dynamics.encoder_gap): the legs then follow the forward dynamics with held torques '
          'and drift, and anchors held as firmly as with encoders drive the state unstable '
          '[m/sqrt(s)]', 0.0, 1.0),
    Param('dynamics.outage_pose_noise', 5.0e-4, 'Dynamics EKF: noise of the stance sole pose '
          'rows (position [m] and rotation [rad]) while the joint encoders are silent (longer '
          'than dynamics.encoder_gap): the soles then come from legs bridged at constant '
          'velocity, not from the encoders, and pose rows as firm as contact.kinematics_noise '
          'pull the bridged legs and the base off', 0.0, 1.0),
    Param('dynamics.init_position_sigma', 1.0e-6, 'Dynamics EKF: initial base position '
          'standard deviation [m] (init.position defines the odom frame: zero by definition, '
          'a micrometre keeps P positive definite)', 0.0, 100.0),
    Param('dynamics.init_attitude_sigma', 0.01, 'Dynamics EKF: initial base tilt (roll, '
          'pitch) standard deviation [rad] (levelled by the accelerometer at rest: about '
          'imu.accel_bias_prior / g)', 0.0, 3.2),
    Param('dynamics.init_yaw_sigma', 1.0e-6, 'Dynamics EKF: initial base yaw standard '
          'deviation [rad] (init.yaw defines the odom frame: zero by definition)', 0.0, 3.2),
    Param('dynamics.init_velocity_sigma', 0.05, 'Dynamics EKF: initial base twist standard '
          'deviation at rest [m/s, rad/s]', 0.0, 100.0),
    Param('dynamics.joint_model_noise', 0.02, 'Dynamics EKF: model noise of the joint '
          'accelerations [rad/s^2 per sqrt(Hz)]: the encoders hold the joints, so it buys the '
          'base\'s accuracy nothing to be small, and it keeps the legs loose enough to ride out '
          'an encoder outage and re-converge after it', 0.0, 1.0e3),
    Param('dynamics.base_wrench_bias', True, 'Dynamics EKF: estimate a slowly varying wrench '
          'on the base (6 more states: force and torque in the root-joint frame, added to the '
          'generalised torque of the free-flyer) standing for the model error of the URDF '
          '(link masses and inertias off by a few percent, cables, a payload); without it '
          'that error is left to the white acceleration noise filter.dynamics_model_noise, '
          'which must then be large enough for it and costs a correct model its accuracy'),
    Param('dynamics.accel_bias', True, 'Dynamics EKF: estimate the accelerometer bias (3 more '
          'states, imu.accel_bias_prior and imu.accel_bias_walk); without it the base wrench '
          'bias takes the accelerometer\'s for a force, and the dynamics then push a standing '
          'robot\'s velocity off by millimetres per second against its stance constraints'),
    Param('dynamics.base_force_walk', 2.0, 'Dynamics EKF: random walk of the base force '
          'bias (dynamics.base_wrench_bias) [N/sqrt(s)]', 0.0, 1.0e4),
    Param('dynamics.base_torque_walk', 0.5, 'Dynamics EKF: random walk of the base torque '
          'bias [N m/sqrt(s)]', 0.0, 1.0e4),
    Param('dynamics.base_force_sigma', 30.0, 'Dynamics EKF: initial standard deviation of '
          'the base force bias [N] (a few percent of the robot\'s weight)', 0.0, 1.0e5),
    Param('dynamics.base_torque_sigma', 5.0, 'Dynamics EKF: initial standard deviation of '
          'the base torque bias [N m]', 0.0, 1.0e5),
    # --- keys added for the ROS 2 node (ros/) ---
    Param('node.executor', 'events', 'rclpy executor of the node: events '
          '(rclpy.experimental.EventsExecutor, several times cheaper per callback) or '
          'single_threaded (rclpy.executors.SingleThreadedExecutor)',
          choices=('events', 'single_threaded'), read_only=True),
    Param('node.thread_priority', 0, 'SCHED_FIFO real-time priority of the executor thread '
          '(1-99, as ros2_control\'s thread_priority; 0 keeps the default scheduling). Off by '
          'default: it needs CAP_SYS_NICE or an rtprio limit, and the priority belongs to the '
          'robot\'s integrator (below the control loop: controller_manager runs at 50). When '
          'refused the node warns and runs with the default scheduling',
          0, 99, read_only=True),
    Param('qos.history', 'keep_last', 'Input subscription history: keep_last (the newest '
          'qos.depth messages; sensor-data QoS) or keep_all (with reliable: the queue drops '
          'nothing, a node that falls behind works through a backlog; for lossless tests)',
          choices=('keep_last', 'keep_all'), read_only=True),
    Param('diagnostics.period', 1.0, 'Period of the diagnostic_msgs/DiagnosticArray published '
          'on /diagnostics [s]', 0.05, 60.0, read_only=True),
    # --- time handling ---
    Param('time.tolerance', 0.005, 'Samples are buffered and ordered by stamp within this '
          'window; a later sample older than it is dropped and counted [s]', 0.0, 1.0),
    Param('time.stream_timeout', 0.5, 'A stream silent for longer is reported stopped [s]',
          0.001, 60.0),
    Param('time.max_dt', 0.05, 'Longest IMU interval integrated in one step; a longer gap is '
          'bridged in steps of this size [s]', 1.0e-4, 1.0),
    Param('time.jump_back_reset', 0.5, 'An IMU stamp this far behind the filter time is a '
          'clock jump: the filter resets with a warning [s]', 0.0, 3600.0),
    # --- robustness: future stamps, stuck sensors, filter health (core/health.py) ---
    Param('time.max_future', 2.0, 'A stamp this far ahead of the newest stamp of every stream '
          'is rejected and counted (a corrupt stamp); a run of consistent IMU stamps that far '
          'ahead is a clock jump forward: the filter resets with a warning [s]', 0.01, 3600.0),
    Param('time.stuck_timeout', 0.5, 'A foot wrench whose six values stay exactly constant for '
          'longer is reported stuck, and its samples are rejected (counted) until they change '
          'again (real force/torque sensors are never noise-free) [s]; 0 turns it off',
          0.0, 60.0),
    Param('health.nis_window', 0.5, 'Window over which the gated fraction of the measurement '
          'updates is watched [s]', 0.01, 60.0),
    Param('health.max_gated_fraction', 0.9, 'The filter is divergent when at least this '
          'fraction of its updates in health.nis_window exceeded the chi-square gate [-]',
          0.05, 1.0),
    Param('health.max_isolated_fraction', 0.6, 'The filter is divergent when at least this '
          'fraction of the encoder channels offered in health.nis_window were dropped by the '
          'channel isolation of a failing encoder group (dynamics): its joint states have left '
          'their encoders. Joints locked out for longer than dynamics.encoder_gap are re-seeded '
          'from them, so a torque noise a tenth of the true one still walks with half of the '
          'channels dropped [-]', 0.01, 1.0),
    Param('health.max_position_std', 100.0, 'Covariance blow-up: base position standard '
          'deviation beyond which the filter is divergent [m]', 1.0e-3, 1.0e6),
    Param('health.max_tilt_std', 1.5, 'Covariance blow-up: roll or pitch standard deviation '
          'beyond which the filter is divergent [rad]', 1.0e-3, 3.2),
    Param('health.max_velocity_std', 10.0, 'Covariance blow-up: base linear velocity standard '
          'deviation beyond which the filter is divergent [m/s]', 1.0e-3, 1.0e6),
    Param('health.rest_gyro', 0.05, 'At rest (re-initialisation after a divergence): largest '
          'IMU angular rate [rad/s]', 1.0e-4, 10.0),
    Param('health.rest_accel', 0.5, 'At rest: largest deviation of the specific force norm '
          'from gravity [m/s^2]', 1.0e-3, 10.0),
    Param('health.rest_joint_velocity', 0.02, 'At rest: largest joint velocity (low-passed) '
          '[rad/s]', 1.0e-4, 10.0),
)

# Parameters every ROS 2 node has; a parameter file may set them, the core ignores them.
ROS_RESERVED = frozenset({'use_sim_time', 'start_type_description_service'})

_BY_NAME: dict[str, Param] = {p.name: p for p in SCHEMA}


def schema_param(name: str) -> Param:
    """Return the declaration of key ``name``.

    Raises:
        ConfigError: No such key.

    """
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ConfigError(f'unknown config key {name!r}') from None


def validate_value(name: str, value: Any) -> Any:
    """Check ``value`` against the declaration of ``name`` and return it normalised.

    Ints are accepted for float keys; lists are returned as tuples are not (ROS 2 keeps lists).

    Raises:
        ConfigError: Unknown key, wrong type, out of range or not an allowed choice; the
            message names the key.

    """
    param = schema_param(name)
    kind = param.kind
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if kind is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f'config key {name!r}: expected a list, got {value!r}')
        value = list(value)
        if param.length is not None and len(value) != param.length:
            raise ConfigError(
                f'config key {name!r}: expected {param.length} elements, got {len(value)}')
        elem = type(param.default[0])
        if elem is float:
            value = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                     for v in value]
        for item in value:
            if type(item) is not elem:
                raise ConfigError(
                    f'config key {name!r}: elements must be {elem.__name__}, got {item!r}')
            if elem is float:
                _check_number(name, item, param)
        return value
    if type(value) is not kind:
        raise ConfigError(
            f'config key {name!r}: expected {kind.__name__}, got {type(value).__name__} '
            f'{value!r}')
    if kind in (int, float):
        _check_number(name, value, param)
    if param.choices is not None and value not in param.choices:
        raise ConfigError(f'config key {name!r}: {value!r} is not one of {list(param.choices)}')
    return value


def _check_number(name: str, value: float, param: Param) -> None:
    if not math.isfinite(value):
        raise ConfigError(f'config key {name!r}: {value!r} is not finite')
    if param.low is not None and value < param.low:
        raise ConfigError(f'config key {name!r}: {value!r} is below the minimum {param.low}')
    if param.high is not None and value > param.high:
        raise ConfigError(f'config key {name!r}: {value!r} is above the maximum {param.high}')


class Config(Mapping[str, Any]):
    """A validated, immutable set of all configuration keys.

    Read values by dotted key: ``config['imu.frame']``. Every key of the schema is present
    (defaults fill what the file leaves out).

    Args:
        values: Dotted key to value; unknown keys and bad values raise ConfigError.
        base_dir: Directory that relative paths (the URDF) are resolved against.

    """

    def __init__(self, values: Mapping[str, Any] | None = None, base_dir: Path | None = None):
        merged = {p.name: p.default for p in SCHEMA}
        for name, value in (values or {}).items():
            merged[name] = validate_value(name, value)
        if merged['contact.off_threshold'] > merged['contact.on_threshold']:
            raise ConfigError(
                "config key 'contact.off_threshold': must not exceed contact.on_threshold")
        locked = [j for j in merged['locked_joints'] if j]
        if locked and len(locked) != len(merged['locked_positions']):
            raise ConfigError("config key 'locked_positions': needs one value per locked joint")
        self._values = merged
        self.base_dir = Path(base_dir) if base_dir is not None else Path.cwd()

    def __getitem__(self, key: str) -> Any:
        return self._values[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def replace(self, **changes: Any) -> Config:
        """Return a copy with keys changed; pass dotted keys via ``**{'imu.frame': 'x'}``."""
        values = dict(self._values)
        values.update(changes)
        return Config(values, self.base_dir)

    def __repr__(self) -> str:
        return f'Config({self._values!r})'


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Flatten nested mappings into dotted keys, as ROS 2 names nested parameters."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key repeated in one mapping (YAML would keep the last)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f'key {key!r} appears twice', key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def load_config(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Config:
    """Load and validate a ROS 2 parameter file.

    Args:
        path: YAML file with a ``humanoid_estimator: ros__parameters:`` section (or ``/**``).
        overrides: Dotted keys that replace the file's values.

    Returns:
        The validated config; relative paths resolve against the file's directory.

    Raises:
        ConfigError: The file cannot be read or parsed, lacks the section, or holds an
            unknown or invalid key (named in the message).

    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f'cannot read config file {path}: {err.strerror}') from err
    try:
        doc = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as err:
        raise ConfigError(f'config file {path} is not valid YAML: {err}') from err
    if not isinstance(doc, Mapping):
        raise ConfigError(f'config file {path}: expected a mapping at the top level')
    section = doc.get(NODE_NAME, doc.get('/**'))
    if not isinstance(section, Mapping) or not isinstance(
            section.get('ros__parameters'), Mapping):
        raise ConfigError(f'config file {path}: no "{NODE_NAME}: ros__parameters:" section')
    values = {k: v for k, v in flatten(section['ros__parameters']).items()
              if k not in ROS_RESERVED}
    values.update(overrides or {})
    try:
        return Config(values, path.resolve().parent)
    except ConfigError as err:
        raise ConfigError(f'{path}: {err}') from err


def render_yaml(values: Mapping[str, Any] | None = None, header: str = '') -> str:
    """Render a commented ROS 2 parameter file of every key (a template for a new robot).

    Args:
        values: Dotted keys whose values replace the defaults.
        header: Comment lines put at the top (without the leading '# ').

    Returns:
        YAML text: each key preceded by a comment with its meaning, unit, range and default.

    """
    values = dict(values or {})
    lines = [f'# {line}'.rstrip() for line in header.splitlines()]
    lines += [f'{NODE_NAME}:', '  ros__parameters:']
    # Group keys under their parents (first appearance order) so no mapping repeats.
    tree: dict[str, Any] = {}
    for param in SCHEMA:
        *parents, leaf = param.name.split('.')
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = param
    _render(tree, values, 2, lines)
    return '\n'.join(lines) + '\n'


def _render(tree: dict[str, Any], values: dict[str, Any], depth: int, lines: list[str]) -> None:
    indent = '  ' * depth
    for key, node in tree.items():
        if isinstance(node, dict):
            lines.append(f'{indent}{key}:')
            _render(node, values, depth + 1, lines)
            continue
        param: Param = node
        extra = []
        if param.choices:
            extra.append('one of ' + ', '.join(param.choices))
        if param.low is not None or param.high is not None:
            extra.append(f'range [{param.low}, {param.high}]')
        if param.read_only:
            extra.append('read-only')
        extra.append(f'default {_yaml_value(param.default)}')
        lines.append(f'{indent}# {param.description} ({"; ".join(extra)})')
        lines.append(f'{indent}{key}: {_yaml_value(values.get(param.name, param.default))}')


def _yaml_value(value: Any) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, width=1000).strip()
    return text.removesuffix('...').strip()
