# Talos (PAL Robotics), talos_reduced.urdf from example-robot-data: 90.3 kg, 32 joints.
# IMU on torso_2_link (imu_link, mounted upside down); soles left_sole_link / right_sole_link.
# The schema defaults are the Talos values: regenerate with `humanoid-estimator config regenerate`.
humanoid_estimator:
  ros__parameters:
    # Robot URDF: a path (relative to the config file) or package://PKG/... resolved against installed packages (read-only; default package://example-robot-data/robots/talos_data/robots/talos_reduced.urdf)
    urdf: package://example-robot-data/robots/talos_data/robots/talos_reduced.urdf
    # URDF frame of the floating base; it must be rigidly attached to the root link (read-only; default base_link)
    base_frame: base_link
    # URDF joints locked at locked_positions and removed from the model (e.g. to reduce Talos to a TORO-like 25-joint layout); [""] for none (read-only; default [''])
    locked_joints: ['']
    # Positions [rad] of locked_joints, same order; [0.0] when none are locked (read-only; default [0.0])
    locked_positions: [0.0]
    # Magnitude of gravity [m/s^2], along -z of the world (range [9.0, 10.5]; read-only; default 9.81)
    gravity: 9.81
    # Estimator: ins (inertial-kinematic EKF) or dynamics (multibody dynamics EKF) (one of ins, dynamics; default ins)
    estimator: ins
    joint_states:
      # sensor_msgs/JointState topic (read-only; default /joint_states)
      topic: /joint_states
    imu:
      # sensor_msgs/Imu topic (read-only; default /imu)
      topic: /imu
      # URDF frame of the IMU (Imu.header.frame_id) (read-only; default imu_link)
      frame: imu_link
      # Gyro white-noise density [rad/s/sqrt(Hz)] (range [0.0, 1.0]; default 0.002)
      gyro_noise: 0.002
      # Accelerometer white-noise density [m/s^2/sqrt(Hz)] (range [0.0, 10.0]; default 0.02)
      accel_noise: 0.02
      # Gyro bias random walk [rad/s^2/sqrt(Hz)] (range [0.0, 1.0]; default 1.0e-05)
      gyro_bias_walk: 1.0e-05
      # Accelerometer bias random walk [m/s^3/sqrt(Hz)] (range [0.0, 10.0]; default 0.0001)
      accel_bias_walk: 0.0001
      # Initial gyro bias standard deviation [rad/s] (range [0.0, 1.0]; default 0.01)
      gyro_bias_prior: 0.01
      # Initial accelerometer bias standard deviation [m/s^2] (range [0.0, 10.0]; default 0.1)
      accel_bias_prior: 0.1
      # Gyro range [rad/s]; |value| at or above it counts as saturated and the sample is rejected (range [0.0, 1000.0]; default 34.9)
      saturation_gyro: 34.9
      # Accelerometer range [m/s^2]; |value| at or above it counts as saturated (range [0.0, 10000.0]; default 156.9)
      saturation_accel: 156.9
    feet:
      left:
        # URDF sole frame of the left foot (contact frame, z normal to the sole) (read-only; default left_sole_link)
        frame: left_sole_link
        # geometry_msgs/WrenchStamped topic of the left foot (ground-on-foot wrench) (read-only; default /left_foot/wrench)
        wrench_topic: /left_foot/wrench
      right:
        # URDF sole frame of the right foot (read-only; default right_sole_link)
        frame: right_sole_link
        # geometry_msgs/WrenchStamped topic of the right foot (read-only; default /right_foot/wrench)
        wrench_topic: /right_foot/wrench
      # Foot force/torque sensor force noise [N] (range [0.0, 1000.0]; default 5.0)
      force_noise: 5.0
      # Foot force/torque sensor torque noise [N m] (range [0.0, 1000.0]; default 0.5)
      torque_noise: 0.5
      # Largest plausible foot force [N]; a larger wrench is rejected as absurd (range [1.0, 1000000.0]; default 10000.0)
      max_force: 10000.0
    ground_truth:
      # nav_msgs/Odometry ground truth (replay scoring only) (read-only; default /ground_truth/odom)
      topic: /ground_truth/odom
    output:
      # nav_msgs/Odometry output topic (read-only; default /estimator/odom)
      topic: /estimator/odom
      # Odometry header.frame_id (REP-105 odom frame) (read-only; default odom)
      frame_id: odom
    qos:
      # Input subscription reliability (sensor-data QoS is best_effort) (one of best_effort, reliable; read-only; default best_effort)
      reliability: best_effort
      # Input subscription queue depth [messages] (range [1, 1000]; read-only; default 10)
      depth: 10
      # Input subscription history: keep_last (the newest qos.depth messages; sensor-data QoS) or keep_all (with reliable: the queue drops nothing, a node that falls behind works through a backlog; for lossless tests) (one of keep_last, keep_all; read-only; default keep_last)
      history: keep_last
    joints:
      # Encoder position noise [rad] (range [0.0, 1.0]; default 5.0e-05)
      position_noise: 5.0e-05
      # Joint velocity noise [rad/s] (range [0.0, 10.0]; default 0.005)
      velocity_noise: 0.005
      # Joint torque noise [N m] (range [0.0, 1000.0]; default 0.5)
      torque_noise: 0.5
    contact:
      # Normal force to enter contact, as a fraction of the robot weight [-] (range [0.0, 2.0]; default 0.02)
      on_threshold: 0.02
      # Normal force to leave contact, as a fraction of the robot weight [-] (below on_threshold: hysteresis) (range [0.0, 2.0]; default 0.01)
      off_threshold: 0.01
      # Normal force from which a foot in contact starts a stance anchor, as a fraction of the robot weight [-] (both estimators): a sole touching down rolls flat while its load builds up, so the kinematics take it as a fixed ground patch only from this load on (the contact state itself switches at contact.on_threshold) (range [0.0, 2.0]; default 0.1)
      anchor_threshold: 0.1
      # Time a threshold crossing must persist before the contact state changes [s] (range [0.0, 1.0]; default 0.005)
      min_dwell: 0.005
      # Random walk of a stance foot position in the ground plane (what the creep model, contact.sole_creep, leaves of a loaded sole's slide; the slip of each single support is contact.support_slip_std; ins) [m/sqrt(s)]. The defaults of the contact noise keys are the simulated Talos's, fitted against its ground truth (README, "Consistency"); config/icub.yaml shows hardware margins (range [0.0, 1.0]; default 1.5e-05)
      foot_position_walk: 1.5e-05
      # Random walk of a stance foot height (what the sinking model, contact.sole_normal_compliance, leaves: the simulated Talos's soles keep their height within 1-2 um over a stance; ins) [m/sqrt(s)] (range [0.0, 1.0]; default 2.0e-06)
      foot_height_walk: 2.0e-06
      # Random walk of a stance foot tilt (roll and pitch about the sole axes; ins) [rad/sqrt(s)]: small, a sole rocks elastically (and returns) rather than drifts (range [0.0, 1.0]; default 1.0e-06)
      foot_orientation_walk: 1.0e-06
      # Extra noise of the foot position from leg kinematics in the sole plane (model error: link lengths, joint offsets) [m], on top of the encoder noise through the leg Jacobians (both estimators); along the sole normal it is contact.kinematics_vertical_noise, the rotational part contact.kinematics_rotation_noise. Raise it on hardware (0.5 mm to a few mm) (range [0.0, 1.0]; default 5.0e-05)
      kinematics_noise: 5.0e-05
      # Extra noise of the foot position from leg kinematics along the sole normal [m] (both estimators): the sinking of a sole is modelled (contact.sole_normal_compliance), and a loaded sole keeps its height better than its place in the plane: on the simulated Talos the height innovations were a fifteenth of what 5e-5 assumed; on hardware as contact.kinematics_noise (range [0.0, 1.0]; default 2.0e-05)
      kinematics_vertical_noise: 2.0e-05
      # Extra noise of the sole orientation from leg kinematics (model error; the tilt under the sole torque is modelled, contact.sole_*_compliance) [rad] (both estimators): 2e-5 on the simulated Talos, whose compensated soles stay level within 0.01 mrad; raise it on hardware (flexible joints, a compliance not identified) (range [0.0, 1.0]; default 2.0e-05)
      kinematics_rotation_noise: 2.0e-05
      # Kinematic updates rejected for this long re-anchor the stance feet at their measured pose (slip) [s] (range [0.0, 10.0]; default 0.1)
      slip_timeout: 0.1
      # In double stance, kinematic updates rejected for this long are tried sole by sole: when one sole alone passes the gate and the other does not, the other slipped and is re-anchored at once (ins) [s]; shorter rejections (an encoder glitch) are only rejected (range [0.0, 10.0]; default 0.002)
      slip_confirm: 0.002
      # Angular rate of a stance sole (rocking) for the output twist, which fuses the gyro with the rate the stance legs imply (with the sole's creep about its normal) [rad/s], on top of the joint-velocity noise through the legs; 0 uses the gyro alone. On the simulated Talos without sensor noise the stance legs' rate is off by 0.5-0.75 mrad/s about the sole axes and under 0.1 mrad/s about the normal (walk, turn); raise it on hardware (soft soles rock) (range [0.0, 10.0]; default 0.003)
      angular_rate_noise: 0.003
      # Flat-ground prior: tilt of a sole at touchdown [rad] (the flatness of the floor and the settling of a sole landing on it: the simulated soles land level within about 1e-5, a real floor wants some 5e-4; gated: a sole on a slope of more than a few tenths of a degree is not forced level; both estimators); 0 turns it off (range [0.0, 1.0]; default 2.0e-05)
      ground_tilt_std: 2.0e-05
      # Rotational compliance of a loaded sole about its x axis (rubber pad, soft contact) [rad/(N m)]: a ground-on-sole torque tau tilts the sole by -c tau about that axis, relative to the ground patch it stands on, and the leg kinematics are corrected by it (both estimators); 0: a rigid sole. The default is the simulated Talos sole, identified against its ground truth (range [0.0, 0.01]; default 2.0e-05)
      sole_roll_compliance: 2.0e-05
      # Rotational compliance of a loaded sole about its y axis [rad/(N m)] (see contact.sole_roll_compliance) (range [0.0, 0.01]; default 7.6e-06)
      sole_pitch_compliance: 7.6e-06
      # Normal compliance of a loaded sole [m/N]: the normal force f_n presses the sole by c_n f_n into the pad or the soft contact it stands on, and the leg kinematics are corrected by it (both estimators); 0: a rigid sole. The default is the simulated Talos sole (about 80 um under its weight), identified against its ground truth (range [0.0, 0.001]; default 8.9e-08)
      sole_normal_compliance: 8.9e-08
      # Creep of a loaded sole under the tangential ground force [m/s per N]: the sole slides at -k f_t in its plane (viscous friction of a rubber pad or a soft contact), and both estimators move their stance soles so (what remains is contact.support_slip_std and the random walks); 0: no creep. The default is the simulated Talos sole (MuJoCo), identified against its ground truth (range [0.0, 1.0]; default 3.13e-05)
      sole_creep: 3.13e-05
      # Creep of a loaded sole about its normal under the ground torque about it [rad/s per N m] (see contact.sole_creep) (range [0.0, 10.0]; default 0.00194)
      sole_twist_creep: 0.00194
      # Flat-ground prior: height of a sole at touchdown above the initial soles [m] (ins); 0 turns it off (range [0.0, 10.0]; default 0.0)
      ground_height_std: 0.0
      # Random walk of a stance foot about its sole normal (elastic twist of a loaded sole: a flat sole twists more easily than it tilts; the twist of each single support is contact.support_twist_std; ins) [rad/sqrt(s)] (range [0.0, 1.0]; default 2.0e-05)
      foot_yaw_walk: 2.0e-05
      # Horizontal creep of a sole over one single support (the other foot lifted: this sole alone carries the lateral force), added to the variance of its position at the lift-off [m]; 0 turns it off (range [0.0, 1.0]; default 1.0e-05)
      support_slip_std: 1.0e-05
      # Twist of a sole about its normal over one single support (the torque of the swing), added to the variance of its yaw at the other foot's lift-off [rad]; 0 turns it off (range [0.0, 1.0]; default 2.0e-05)
      support_twist_std: 2.0e-05
    filter:
      # Chi-square probability of the innovation gate; an update whose NIS exceeds the quantile is rejected and counted (range [0.5, 1.0]; default 0.9999)
      nis_gate: 0.9999
      # Dynamics EKF: model noise of the base's acceleration (its six free-flyer coordinates) [m/s^2 or rad/s^2 per sqrt(Hz)]: what the model errs beyond the base wrench bias (dynamics.base_wrench_bias); without the bias a model a few percent off needs about 0.02 (range [0.0, 1000.0]; default 0.005)
      dynamics_model_noise: 0.005
    init:
      # Initial base position in the odom frame [m]; z < 0 means "from leg kinematics, feet on the ground at z = 0" (default [0.0, 0.0, 0.0])
      position: [0.0, 0.0, 0.0]
      # Initial base yaw in the odom frame [rad] (range [-3.141592653589793, 3.141592653589793]; default 0.0)
      yaw: 0.0
      # Time at rest averaged to initialise tilt and biases [s] (range [0.0, 10.0]; default 0.2)
      duration: 0.2
      # Initial base position standard deviation [m]: the odom frame is the initial pose (REP 105), so its error is zero by definition; a micrometre keeps the covariance positive definite (range [0.0, 10.0]; default 1.0e-06)
      position_std: 1.0e-06
      # Initial base velocity standard deviation (at rest) [m/s] (range [0.0, 10.0]; default 0.01)
      velocity_std: 0.01
      # Initial base yaw standard deviation [rad] (zero by definition of the odom frame, as init.position_std) (range [0.0, 3.141592653589793]; default 1.0e-06)
      yaw_std: 1.0e-06
    dynamics:
      # Dynamics EKF: error of the IMU acceleration predicted by the dynamics model (mass, friction, compliance), added to the accelerometer noise [m/s^2] (range [0.0, 100.0]; default 0.5)
      accel_model_noise: 0.5
      # Dynamics EKF: a loaded sole (contact.anchor_threshold) starts its stance anchor only once it is at rest, its predicted velocity within the filter.nis_gate of the stance velocity constraint: a sole landing hard crosses the threshold in the impact while it still rolls or bounces (a millirad within tens of milliseconds), and an anchor taken then holds the legs and the base to a pose the sole leaves; false anchors at the threshold (default true)
      anchor_at_rest: true
      # Dynamics EKF (with dynamics.anchor_at_rest): time a sole must stay loaded and at rest before its stance anchor starts [s]: a sole landing hard bounces on its heel edge, its load dipping under contact.anchor_threshold and its rate through zero, before it settles flat; 0 anchors at the first update at rest (range [0.0, 1.0]; default 0.01)
      anchor_settle_time: 0.01
      # Dynamics EKF: normal force below which a stance anchor ends, as a fraction of the robot weight [-] (below contact.anchor_threshold): an unloading sole rolls onto its toe and lifts a dozen milliseconds before its force stays under contact.off_threshold, and a stance constraint held meanwhile pulls the legs and the base; 0 keeps the anchor for as long as the contact (range [0.0, 2.0]; default 0.05)
      anchor_release_threshold: 0.05
      # Dynamics EKF: linear velocity noise of a stance sole (the zero-velocity constraint) [m/s] (range [1e-06, 10.0]; default 0.003)
      foot_velocity_noise: 0.003
      # Dynamics EKF: angular velocity noise of a stance sole [rad/s] (range [1e-06, 10.0]; default 0.006)
      foot_angular_velocity_noise: 0.006
      # Dynamics EKF: use the foot pose constraint (a stance sole stays at the pose where its contact began; the anchor is estimated) (default true)
      foot_pose: true
      # Dynamics EKF: evaluate the process Jacobian at the corrected state (one more ABA-derivative call per tick); false reuses the ABA derivatives of the predicted state (same accuracy at 1 kHz) (default false)
      relinearise_process: false
      # Dynamics EKF: longest step of the forward dynamics integration [s]; a longer IMU interval is split (explicit steps of the stiff light links are unstable beyond a few ms) (range [0.0001, 0.05]; default 0.002)
      max_step: 0.002
      # Dynamics EKF: an IMU interval longer than this is bridged at constant velocity (torques and wrenches are stale) [s] (range [0.001, 10.0]; default 0.02)
      max_gap: 0.02
      # Dynamics EKF: generalised-acceleration noise while bridging an IMU gap or a joint-encoder outage (also added to the accelerometer noise during an outage) [m/s^2 or rad/s^2 per sqrt(Hz)] (range [0.0, 1000.0]; default 2.0)
      gap_accel_noise: 2.0
      # Dynamics EKF: random walk of a stance foot anchor position in the sole plane (slow creep; the slip of each single support is contact.support_slip_std) [m/sqrt(s)] (range [0.0, 1.0]; default 1.0e-05)
      anchor_position_walk: 1.0e-05
      # Dynamics EKF: random walk of a stance foot anchor along the sole normal (what the sinking model, contact.sole_normal_compliance, leaves) [m/sqrt(s)] (range [0.0, 1.0]; default 3.0e-06)
      anchor_height_walk: 3.0e-06
      # Dynamics EKF: random walk of a stance foot anchor tilt (roll and pitch about the sole axes) [rad/sqrt(s)]: small, a sole rocks elastically (and returns) rather than drifts, and the anchors are where this filter's tilt comes from (range [0.0, 1.0]; default 1.0e-06)
      anchor_orientation_walk: 1.0e-06
      # Dynamics EKF: random walk of a stance foot anchor about the sole normal (elastic twist of a loaded sole: a flat sole twists more easily than it tilts; the twist of each single support is contact.support_twist_std) [rad/sqrt(s)] (range [0.0, 1.0]; default 2.0e-05)
      anchor_yaw_walk: 2.0e-05
      # Dynamics EKF: joint encoders silent for longer leave the dynamics without joint states and torques: it is bridged at constant velocity (dynamics.gap_accel_noise) until they return, and then re-seed the joint positions and velocities [s] (range [0.001, 10.0]; default 0.05)
      encoder_gap: 0.05
      # Dynamics EKF: random walk of the stance anchors' position while the joint encoders are silent (longer than dynamics.encoder_gap): the legs then follow the forward dynamics with held torques and drift, and anchors held as firmly as with encoders drive the state unstable [m/sqrt(s)] (range [0.0, 1.0]; default 0.001)
      outage_anchor_walk: 0.001
      # Dynamics EKF: noise of the stance sole pose rows (position [m] and rotation [rad]) while the joint encoders are silent (longer than dynamics.encoder_gap): the soles then come from legs bridged at constant velocity, not from the encoders, and pose rows as firm as contact.kinematics_noise pull the bridged legs and the base off (range [0.0, 1.0]; default 0.0005)
      outage_pose_noise: 0.0005
      # Dynamics EKF: initial base position standard deviation [m] (init.position defines the odom frame: zero by definition, a micrometre keeps P positive definite) (range [0.0, 100.0]; default 1.0e-06)
      init_position_sigma: 1.0e-06
      # Dynamics EKF: initial base tilt (roll, pitch) standard deviation [rad] (levelled by the accelerometer at rest: about imu.accel_bias_prior / g) (range [0.0, 3.2]; default 0.01)
      init_attitude_sigma: 0.01
      # Dynamics EKF: initial base yaw standard deviation [rad] (init.yaw defines the odom frame: zero by definition) (range [0.0, 3.2]; default 1.0e-06)
      init_yaw_sigma: 1.0e-06
      # Dynamics EKF: initial base twist standard deviation at rest [m/s, rad/s] (range [0.0, 100.0]; default 0.05)
      init_velocity_sigma: 0.05
      # Dynamics EKF: model noise of the joint accelerations [rad/s^2 per sqrt(Hz)]: the encoders hold the joints, so it buys the base's accuracy nothing to be small, and it keeps the legs loose enough to ride out an encoder outage and re-converge after it (range [0.0, 1000.0]; default 0.02)
      joint_model_noise: 0.02
      # Dynamics EKF: estimate a slowly varying wrench on the base (6 more states: force and torque in the root-joint frame, added to the generalised torque of the free-flyer) standing for the model error of the URDF (link masses and inertias off by a few percent, cables, a payload); without it that error is left to the white acceleration noise filter.dynamics_model_noise, which must then be large enough for it and costs a correct model its accuracy (default true)
      base_wrench_bias: true
      # Dynamics EKF: estimate the accelerometer bias (3 more states, imu.accel_bias_prior and imu.accel_bias_walk); without it the base wrench bias takes the accelerometer's for a force, and the dynamics then push a standing robot's velocity off by millimetres per second against its stance constraints (default true)
      accel_bias: true
      # Dynamics EKF: random walk of the base force bias (dynamics.base_wrench_bias) [N/sqrt(s)] (range [0.0, 10000.0]; default 2.0)
      base_force_walk: 2.0
      # Dynamics EKF: random walk of the base torque bias [N m/sqrt(s)] (range [0.0, 10000.0]; default 0.5)
      base_torque_walk: 0.5
      # Dynamics EKF: initial standard deviation of the base force bias [N] (a few percent of the robot's weight) (range [0.0, 100000.0]; default 30.0)
      base_force_sigma: 30.0
      # Dynamics EKF: initial standard deviation of the base torque bias [N m] (range [0.0, 100000.0]; default 5.0)
      base_torque_sigma: 5.0
    node:
      # rclpy executor of the node: events (rclpy.experimental.EventsExecutor, several times cheaper per callback) or single_threaded (rclpy.executors.SingleThreadedExecutor) (one of events, single_threaded; read-only; default events)
      executor: events
      # SCHED_FIFO real-time priority of the executor thread (1-99, as ros2_control's thread_priority; 0 keeps the default scheduling). Off by default: it needs CAP_SYS_NICE or an rtprio limit, and the priority belongs to the robot's integrator (below the control loop: controller_manager runs at 50). When refused the node warns and runs with the default scheduling (range [0, 99]; read-only; default 0)
      thread_priority: 0
    diagnostics:
      # Period of the diagnostic_msgs/DiagnosticArray published on /diagnostics [s] (range [0.05, 60.0]; read-only; default 1.0)
      period: 1.0
    time:
      # Samples are buffered and ordered by stamp within this window; a later sample older than it is dropped and counted [s] (range [0.0, 1.0]; default 0.005)
      tolerance: 0.005
      # A stream silent for longer is reported stopped [s] (range [0.001, 60.0]; default 0.5)
      stream_timeout: 0.5
      # Longest IMU interval integrated in one step; a longer gap is bridged in steps of this size [s] (range [0.0001, 1.0]; default 0.05)
      max_dt: 0.05
      # An IMU stamp this far behind the filter time is a clock jump: the filter resets with a warning [s] (range [0.0, 3600.0]; default 0.5)
      jump_back_reset: 0.5
      # A stamp this far ahead of the newest stamp of every stream is rejected and counted (a corrupt stamp); a run of consistent IMU stamps that far ahead is a clock jump forward: the filter resets with a warning [s] (range [0.01, 3600.0]; default 2.0)
      max_future: 2.0
      # A foot wrench whose six values stay exactly constant for longer is reported stuck, and its samples are rejected (counted) until they change again (real force/torque sensors are never noise-free) [s]; 0 turns it off (range [0.0, 60.0]; default 0.5)
      stuck_timeout: 0.5
    health:
      # Window over which the gated fraction of the measurement updates is watched [s] (range [0.01, 60.0]; default 0.5)
      nis_window: 0.5
      # The filter is divergent when at least this fraction of its updates in health.nis_window exceeded the chi-square gate [-] (range [0.05, 1.0]; default 0.9)
      max_gated_fraction: 0.9
      # The filter is divergent when at least this fraction of the encoder channels offered in health.nis_window were dropped by the channel isolation of a failing encoder group (dynamics): its joint states have left their encoders. Joints locked out for longer than dynamics.encoder_gap are re-seeded from them, so a torque noise a tenth of the true one still walks with half of the channels dropped [-] (range [0.01, 1.0]; default 0.6)
      max_isolated_fraction: 0.6
      # Covariance blow-up: base position standard deviation beyond which the filter is divergent [m] (range [0.001, 1000000.0]; default 100.0)
      max_position_std: 100.0
      # Covariance blow-up: roll or pitch standard deviation beyond which the filter is divergent [rad] (range [0.001, 3.2]; default 1.5)
      max_tilt_std: 1.5
      # Covariance blow-up: base linear velocity standard deviation beyond which the filter is divergent [m/s] (range [0.001, 1000000.0]; default 10.0)
      max_velocity_std: 10.0
      # At rest (re-initialisation after a divergence): largest IMU angular rate [rad/s] (range [0.0001, 10.0]; default 0.05)
      rest_gyro: 0.05
      # At rest: largest deviation of the specific force norm from gravity [m/s^2] (range [0.001, 10.0]; default 0.5)
      rest_accel: 0.5
      # At rest: largest joint velocity (low-passed) [rad/s] (range [0.0001, 10.0]; default 0.02)
      rest_joint_velocity: 0.02
