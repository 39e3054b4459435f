"""Observability of the linearised dynamics EKF: rank, unobservable directions, per sensor set.

ROS-free. The discrete-time linearised system of core/dynamics.py at a state is

    dx+ = F dx,        y_g = C_g dx   (one C per measurement group, whitened by R^-1/2)

with F the one-step error-state transition (core.dynamics.DynamicsModel.transition). Rather than
the rank of the Krylov matrix [C; C F; ...; C F^(n-1)], whose rows shrink like dt^k and lose
the rank test in rounding, the unobservable subspace is computed directly as the largest
F-invariant subspace inside null(C): N_0 = null(C), N_(k+1) = {x in N_k : A x in span N_k} with
A = (F - I) / dt (same invariant subspaces as F, but of order one). Each step is an SVD; the
singular values on either side of the threshold (relative to the matrix norm) are reported as
the gap, so that a reader sees how clear-cut each rank decision was. The rank is n - dim N.

Stance-foot anchors (the foot-pose constraint) are analysed in two ways:
``estimated`` -- the anchors are constant states of the model (what core/dynamics.py does; the
state is x, the base wrench bias when ``bias`` is set, the accelerometer bias when
``accel_bias`` is, then 6 per stance foot), ``known`` --
the anchors are treated as exact, known constants, which is what an EKF that stores the anchor
without its uncertainty implicitly assumes.

Directions are named in words by projecting physical motions onto the unobservable subspace:
moving the whole robot (and its anchors) along world x, y, z, turning it about the vertical
through the base ("yaw about gravity") or about horizontal axes ("tilt"), changing the base's
velocity along world axes, moving single joints, or offsetting one bias coordinate (a wrench
in the root frame, an accelerometer offset in the IMU frame: neither changes when the whole
robot moves).

At a moving state one frozen F breaks those symmetries by O(v dt) (the error coordinates
follow the base), so ``trajectory_system`` also offers the time-varying test: the SVD of the
stacked C_k Phi_k along the model's trajectory over a short window (the default of the CLI).

Results without the biases (``humanoid-estimator observability --config config/toro_like.yaml
--no-bias --no-accel-bias``, standing on both feet, x in R^62; the walk bag in single support
gives the same answer for Talos' R^76):

- Every group at once, anchors known: rank 62 of 62. The anchor fixes the stance sole's full
  pose in the world, and the leg kinematics carry it to the base.
- Every group, anchors estimated (the filter): rank 70 of 74; unobservable are world x, world y,
  world z and yaw about gravity, i.e. moving robot and anchors together. No measurement is
  absolute: uniform gravity is invariant under translations and rotations about the vertical,
  and every sensor measures in body frames. "Rank 62" with known anchors is the same fact seen
  by a filter that forgets the anchor's uncertainty: it would claim to know where it is.
- IMU and encoders without contact constraints: tilt, base velocity and position are all
  unobservable (rank 53 of 62), besides yaw. The dynamics with measured wrenches are those of a
  body in free fall; by the equivalence principle neither the joint motion nor the specific
  force depends on the direction of gravity. The zero foot velocity of a stance sole breaks
  the symmetry: with it, tilt and velocity become observable (rank 58: only x, y, z and yaw
  remain), the foot pose adds nothing else with estimated anchors.
- Without joint encoders the arm joints are only weakly observable through the dynamics
  within the window: those rows show no clear singular-value gap (kept and dropped values within
  a factor of ten of each other), and their rank is not a sharp statement.

With the base wrench bias (``dynamics.base_wrench_bias``, on in toro_like.yaml and talos.yaml;
x in R^62 + b in R^6, ``--no-accel-bias``; time-varying test over 0.1 s; "bias k/6": how many
of the six bias directions are observable; gap: worst kept / worst dropped singular value over
the subsets of the row):

    groups                  standing, both feet           walk bag at 2 s, left foot only
    all six                 76/80 est., 68/68 known;      70/74 est., 68/68 known;
                            bias 6/6; 2.8e-6 / 2.7e-16    bias 6/6; 7.7e-7 / 1.5e-16
    any with qj (32 sets)   rank without bias + 6;        rank without bias + 6;
                            bias 6/6; 2.4e-6 / 2.8e-16    bias 6/6; 6.3e-7 / 1.7e-16
    vj, no qj (16 sets)     + 4; bias 4/6: torque about   + 6; bias 6/6; 1.2e-7 / 4.4e-16
                            root x, y unobservable (vj
                            alone 3/6); 1.8e-8 / 4.4e-16
    no encoders (15 sets)   no sharp decision: the smallest kept singular value sits at the
                            threshold (1.0e-9 to 1.2e-8 for tol 1e-9), as without the bias

- With the joint positions measured every bias direction is observable, in every subset: with
  qj alone, and without contacts (qj+vj+gyro+acc: tilt, yaw, position and base velocity stay
  unobservable exactly as without the bias; the bias does not). A root wrench is not a uniform
  field: it accelerates the root and the limbs lag (M^-1[6:, :6] has rank 6, singular values
  8.8 to 0.05 in SI units at standing), which the encoders see, while a tilt changes gravity on
  every body alike. The accelerometer reads the bias too (J_imu M^-1[:, :6]) but is not needed.
- At rest without joint-position encoders the torque bias about the root's x and y is
  unobservable: the posture is then seen only through the torques that hold it still, and the
  moment m g x dc of a centre-of-mass shift dc (a joint-position error) is what a torque bias
  about a horizontal axis exerts. The force bias and the vertical torque have no such double
  (gravity's resultant is fixed and has no moment about the vertical). This is exact only at
  v = 0: the bag's double support at 0.5 s (filter estimate, |v| <= 7 mm/s) already gives 6/6
  (7.3e-7 / 9.0e-17), but weakly: with the window's measurements alone (no prior, no process
  noise) the torque bias about x, y has a standard deviation of 0.11-0.13 N m, against
  0.012 N m with the joint positions.
- The bias lowers the smallest kept singular value (1.2e-4 to 2.4e-6 at standing with qj; newtons
  are a large unit next to metres and radians: 1 N moves the 90 kg robot by 56 um in the 0.1 s
  window), still 10 decades above the dropped ones.
  Talos (talos.yaml, R^76 + 6) at 2 s: 84/88 estimated, 82/82 known, bias 6/6.

With the accelerometer bias as well (``dynamics.accel_bias``, on in both configs: the filter's
state and the CLI's default; x in R^62 + b in R^6 + b_a in R^3, IMU frame; "acc-b k/3";
compared row by row with the table above; the encoder rows, 48 of the 63 subsets):

    groups                  standing, both feet           walk bag at 2 s, left foot only
    all six                 79/83 est., 71/71 known;      73/77 est., 71/71 known;
                            acc-b 3/3; 2.8e-6 / 1.8e-16   acc-b 3/3; 7.7e-7 / 1.5e-16
    encoders + acc (24)     rank + 3, acc-b 3/3, bias as  rank + 3, acc-b 3/3, bias as
                            before; 1.8e-8 / 4.4e-16;     before; 1.2e-7 / 4.4e-16
                            except vj+acc: rank + 2,
                            acc-b 2/3, bias 3/6 (was 4/6)
    encoders, no acc (24)   rank + 0, acc-b 0/3           the same
    no encoders (15)        no sharp decision, as before

- The accelerometer bias is read by the accelerometer alone (f_pred + b_a), so without it the
  three directions are unobservable and compensated by nothing ("alone").
- It is not confused with tilt, with or without contacts: the model predicts the specific force
  from the measured wrenches (non-gravitational force per mass), which a tilt does not change
  (|C_acc d_tilt| / |C_acc d_b_a| < 1e-14 at standing; equivalence principle again). The
  classical tilt/bias ambiguity (f = -R^T g + b_a at rest, the accelerometer as inclinometer)
  needs an accelerometer that reads gravity; here the dynamics read the tilt (a tilted robot
  accelerates by g = 9.81 m/s^2 per rad against its measured wrenches), so the stance
  constraints fix it, and in free fall it stays unobservable while b_a does not
  (qj+vj+gyro+acc: 62/71, b_a 3/3). With the window's measurements alone (standing, anchors
  known) b_a has a standard deviation of 0.081 m/s^2 per axis with all six groups, with
  qj+vj+gyro+acc, vj+gyro+acc, qj+acc and qj+acc+fvel alike: the accelerometer's 0.81 m/s^2
  per sample / sqrt(100), the other states cost it nothing.
- Its only double among the states is the wrench bias, chiefly its force: the accelerometer
  reads J_imu M^-1 b + b_a. Any group that sees the force bias's motion separates them: the
  joint positions (the limbs lag), the stance constraints (the robot would leave its feet),
  or the gyro besides the joint velocities. At rest with only joint velocities and the
  accelerometer one combination remains, b_a along IMU z with a root force of 160 N per
  m/s^2 (the robot weighs 90 kg): the wrench-bias direction the accelerometer resolved
  before. The bag's motion removes it.
  Talos (R^76 + 6 + 3) at 2 s: 87/91 estimated, 85/85 known, bias 6/6, acc-b 3/3.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.contact import kinematics_sd
from humanoid_estimator.core.dynamics import GROUPS, DynamicsModel, standing_configuration
from humanoid_estimator.core.robot import FEET, RobotModel

# Talos reduced to TORO's layout (12 leg + 1 torso + 12 arm joints): q in R^31, x in R^62.
TORO_LIKE_LOCKED = ('head_1_joint', 'head_2_joint', 'gripper_left_joint', 'gripper_right_joint',
                    'arm_left_7_joint', 'arm_right_7_joint', 'torso_2_joint')
TORO_LIKE_HEADER = (
    'Talos (PAL Robotics) reduced to a TORO-like 25-joint layout: 12 leg + 1 torso + 12 arm\n'
    'joints. Locked at 0 rad and removed with pinocchio.buildReducedModel: head_1/2,\n'
    'gripper_left/right, arm_left/right_7, torso_2 (imu_link then rides on torso_1_link).\n'
    'q has 31 coordinates (nq = 32 with the quaternion), v in R^31, so the dynamics EKF state\n'
    'x = (q, v) has the 62-dimensional error state of the thesis TORO.\n'
    'Generated by humanoid_estimator.core.observability.toro_like_yaml().')

SHORT = {'joint_position': 'qj', 'joint_velocity': 'vj', 'gyro': 'gyro', 'accel': 'acc',
         'foot_velocity': 'fvel', 'foot_pose': 'fpose'}


@dataclass
class LinearSystem:
    """A linearised system: transition, whitened measurement rows per group, names of states.

    Attributes:
        F: Error-state transition (n, n).
        C: Group -> whitened measurement Jacobian (m_g, n).
        dt: Step of F [s].
        n_x: Size of the robot state part (2 nv); the bias, then the anchors follow.
        anchors: Feet whose anchors are states (in order after x and the bias).
        directions: Name -> error-state direction (n,) of a physical motion.
        anchor_poses: Anchor (sole pose at contact onset) per stance foot.
        sequence: For a time-varying analysis, (F_k, C_k) along a trajectory starting at
            this state (k = 0 is this state); None for the time-invariant test.
        n_b: Size of the base wrench bias part (6 or 0), right after x.
        n_ab: Size of the accelerometer bias part (3 or 0), right after the wrench bias;
            the anchors start at n_x + n_b + n_ab.

    """

    F: np.ndarray
    C: dict[str, np.ndarray]
    dt: float
    n_x: int
    anchors: tuple[str, ...]
    directions: dict[str, np.ndarray] = field(default_factory=dict)
    anchor_poses: dict[str, pin.SE3] = field(default_factory=dict)
    sequence: list[tuple[np.ndarray, dict[str, np.ndarray]]] | None = None
    n_b: int = 0
    n_ab: int = 0

    @property
    def n(self) -> int:
        """State dimension."""
        return self.F.shape[0]


@dataclass
class Result:
    """Observability of one set of measurement groups.

    Attributes:
        groups: Groups used.
        n: State dimension.
        rank: Dimension of the observable subspace.
        unobservable: Named motions lying in the unobservable subspace.
        other: Dimensions of the unobservable subspace not explained by the named motions.
        other_description: Dominant coordinates of those extra directions.
        gap: (smallest singular value kept, largest discarded), relative to the matrix norm,
            over every rank decision of the recursion (discarded 0.0 when none was).
        bias_unobservable: Number of independent base-wrench-bias functionals c^T b that are
            not observable (the rank of the bias rows of the unobservable basis; 0 when every
            bias direction is observable or the system has no bias).
        bias_directions: Those bias directions c (unit, root frame), in words, each with the
            state motion that compensates it (``_block_directions``).
        accel_bias_unobservable: The same count for the accelerometer bias (of 3).
        accel_bias_directions: Those accelerometer-bias directions (unit, IMU frame).

    """

    groups: tuple[str, ...]
    n: int
    rank: int
    unobservable: list[str]
    other: int
    other_description: list[str]
    gap: tuple[float, float]
    bias_unobservable: int = 0
    bias_directions: list[str] = field(default_factory=list)
    accel_bias_unobservable: int = 0
    accel_bias_directions: list[str] = field(default_factory=list)


def linear_system(dyn: DynamicsModel, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                  wrenches: dict[str, np.ndarray], stance: tuple[str, ...], config: Config,
                  dt: float = 1e-3, anchors: str = 'estimated',
                  anchor_poses: dict[str, pin.SE3] | None = None, bias: bool = False,
                  base_wrench: np.ndarray | None = None, accel_bias: bool = False
                  ) -> LinearSystem:
    """Linearise the dynamics EKF at a state.

    The error state is (dq, dv) (2 nv), then with ``bias`` the base wrench bias db (6: force
    [N], torque [N m] on the root joint, its frame), then with ``accel_bias`` the
    accelerometer bias db_a (3 [m/s^2], IMU frame), then 6 per estimated anchor, as in
    core.dynamics.DynamicsEstimator (nw, nb, na). The wrench bias reaches v+ through
    M^-1[:, :6] dt and q+ through L (F's columns L M^-1[:, :6] dt), is a random walk (identity
    rows), and enters the accelerometer rows as J_imu[:3] M^-1[:, :6]; the other groups do not
    read it. The accelerometer bias adds to the predicted specific force (I_3 in the
    accelerometer rows, no other group reads it) and does not move the robot (zero columns in
    the dynamics rows, identity rows: a random walk).

    Args:
        dyn: The dynamics model.
        q: Configuration (nq,).
        v: Generalised velocity (nv,).
        tau: Joint torques [N m] (nj,).
        wrenches: Foot -> wrench in the sole frame (6,).
        stance: Feet in contact (foot velocity and pose constraints).
        config: Config (noise levels used to whiten C).
        dt: Time step of the discrete system [s].
        anchors: 'estimated' (anchors are states) or 'known' (exact constants).
        anchor_poses: Anchor per stance foot; None puts them at the current sole poses.
        bias: Carry the base wrench bias as a state (``dynamics.base_wrench_bias``).
        base_wrench: Value of the bias at the linearisation point (6,) (the filter's
            estimate); None: zero. Used whether or not ``bias`` is set.
        accel_bias: Carry the accelerometer bias as a state (``dynamics.accel_bias``). Its
            value does not enter any Jacobian (the measurement is affine in it).

    Returns:
        The linear system with named directions.

    Raises:
        ValueError: Unknown anchors mode.

    """
    if anchors not in ('estimated', 'known'):
        raise ValueError(f'anchors must be estimated or known, not {anchors!r}')
    robot = dyn.robot
    nv, nj = robot.nv, robot.nj
    nx = 2 * nv
    nb = 6 if bias else 0
    nab = 3 if accel_bias else 0
    na = nx + nb + nab                # first anchor coordinate
    lin = dyn.linearise(q, v, tau, wrenches, base_wrench)
    Fx, L = dyn.transition(lin, dt)
    anchor_feet = tuple(stance) if anchors == 'estimated' else ()
    n = na + 6 * len(anchor_feet)
    F = np.eye(n)                     # anchors and bias: constants (random walks)
    F[:nx, :nx] = Fx
    a_db = lin.minv[:, :nb]           # d a / d b: the base columns of M^-1
    F[:nx, nx:nx + nb] = L @ a_db * dt   # the accelerometer bias's columns stay zero
    c = config
    rate = 1.0 / dt
    C: dict[str, np.ndarray] = {}
    H = np.zeros((nj, n))
    H[:, 6:nv] = np.eye(nj) / c['joints.position_noise']
    C['joint_position'] = H
    H = np.zeros((nj, n))
    H[:, nv + 6:nx] = np.eye(nj) / c['joints.velocity_noise']
    C['joint_velocity'] = H
    sd = np.sqrt(c['imu.gyro_noise'] ** 2 * rate + c['imu.gyro_bias_prior'] ** 2)
    _, hq, hv = dyn.gyro(lin)
    C['gyro'] = _rows(hq, hv, n, nv) / sd
    sd = np.sqrt(c['imu.accel_noise'] ** 2 * rate + c['dynamics.accel_model_noise'] ** 2)
    _, hq, hv = dyn.accel(lin)
    H = _rows(hq, hv, n, nv)
    H[:, nx:nx + nb] = lin.imu_jac[:3] @ a_db
    H[:, nx + nb:na] = np.eye(3)[:, :nab]    # f + b_a
    C['accel'] = H / sd
    vsd = np.array([c['dynamics.foot_velocity_noise']] * 3
                   + [c['dynamics.foot_angular_velocity_noise']] * 3)
    psd = kinematics_sd(c)
    vel, pose = [], []
    poses = dict(anchor_poses) if anchor_poses is not None else {
        foot: lin.oMf[foot].copy() for foot in stance}
    for foot in stance:
        _, hq, hv = dyn.foot_velocity(lin, foot)
        vel.append(_rows(hq, hv, n, nv) / vsd[:, None])
        _, hq, ha = dyn.foot_pose(lin, foot, poses[foot])
        rows = _rows(hq, None, n, nv)
        if foot in anchor_feet:
            k = na + 6 * anchor_feet.index(foot)
            rows[:, k:k + 6] = ha
        pose.append(rows / psd[:, None])
    if stance:
        C['foot_velocity'] = np.vstack(vel)
        C['foot_pose'] = np.vstack(pose)
    system = LinearSystem(F, C, dt, nx, anchor_feet, anchor_poses=poses, n_b=nb, n_ab=nab)
    system.directions = _directions(robot, lin, anchor_feet, n, poses, nb, nab)
    return system


def trajectory_system(dyn: DynamicsModel, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                      wrenches: dict[str, np.ndarray], stance: tuple[str, ...],
                      config: Config, dt: float = 1e-3, steps: int = 100,
                      anchors: str = 'estimated', bias: bool = False,
                      base_wrench: np.ndarray | None = None, accel_bias: bool = False
                      ) -> LinearSystem:
    """Linearise along the model's own trajectory from a state (time-varying analysis).

    At a moving state the error coordinates move with the base (F maps errors at step k to
    errors at step k + 1, in the frame of the new state), so the time-invariant test at one
    linearisation would break symmetries by O(v dt). This follows the nominal trajectory
    (inputs held) for ``steps`` steps and keeps every (F_k, C_k); ``unobservable_subspace``
    then uses the stacked C_k Phi_k, Phi_k = F_(k-1) ... F_0, over the window.

    Args:
        dyn: The dynamics model.
        q: Configuration at the start (nq,).
        v: Generalised velocity at the start (nv,).
        tau: Joint torques [N m] (nj,), held over the window.
        wrenches: Foot -> wrench in the sole frame (6,), held over the window.
        stance: Feet in contact (their anchors are the sole poses at the start).
        config: Config (noise levels used to whiten C).
        dt: Time step [s].
        steps: Number of steps of the window (steps * dt seconds).
        anchors: 'estimated' or 'known', as for ``linear_system``.
        bias: Carry the base wrench bias as a state, as for ``linear_system``.
        base_wrench: Value of the bias (6,), held over the window; None: zero.
        accel_bias: Carry the accelerometer bias as a state, as for ``linear_system``.

    Returns:
        The system at the first state, with ``sequence`` filled.

    """
    first = linear_system(dyn, q, v, tau, wrenches, stance, config, dt, anchors, bias=bias,
                          base_wrench=base_wrench, accel_bias=accel_bias)
    sequence = [(first.F, first.C)]
    qk, vk = q, v
    for _ in range(1, steps):
        qk, vk = dyn.step(qk, vk, dyn.acceleration(qk, vk, tau, wrenches, base_wrench), dt)
        sk = linear_system(dyn, qk, vk, tau, wrenches, stance, config, dt, anchors,
                           anchor_poses=first.anchor_poses, bias=bias, base_wrench=base_wrench,
                           accel_bias=accel_bias)
        sequence.append((sk.F, sk.C))
    first.sequence = sequence
    return first


def _rows(hq: np.ndarray, hv: np.ndarray | None, n: int, nv: int) -> np.ndarray:
    out = np.zeros((hq.shape[0], n))
    out[:, :nv] = hq
    if hv is not None:
        out[:, nv:2 * nv] = hv
    return out


_WRENCH_AXES = ('fx', 'fy', 'fz', 'tx', 'ty', 'tz')   # short labels of the wrench bias
BIAS_NAMES = tuple(f'base {kind} bias {axis} (root frame)'
                   for kind in ('force', 'torque') for axis in 'xyz')
ACCEL_BIAS_NAMES = tuple(f'accelerometer bias {axis} (IMU frame)' for axis in 'xyz')


def _directions(robot: RobotModel, lin, anchor_feet: tuple[str, ...], n: int,
                poses: dict[str, pin.SE3], nb: int = 0, nab: int = 0) -> dict[str, np.ndarray]:
    """Return named physical motions as error-state directions.

    The wrench bias is a wrench in the root frame and the accelerometer bias a vector in the
    IMU frame, so moving the whole robot leaves both unchanged.
    """
    nv = robot.nv
    na = 2 * nv + nb + nab
    oMr = pin.XYZQUATToSE3(lin.q[:7])  # world-from-root joint
    centre = oMr.translation
    out: dict[str, np.ndarray] = {}

    def rigid(xi_world: np.ndarray) -> np.ndarray:
        """Move the whole robot and its anchors by the world twist xi (v unchanged)."""
        d = np.zeros(n)
        d[:6] = oMr.inverse().toActionMatrix() @ xi_world
        for k, foot in enumerate(anchor_feet):
            a = poses[foot]
            d[na + 6 * k:na + 6 * k + 6] = a.inverse().toActionMatrix() @ xi_world
        return d

    axes = np.eye(3)
    for i, name in enumerate('xyz'):
        out[f'world {name}'] = rigid(np.concatenate([axes[i], np.zeros(3)]))
    for i, name in enumerate(('tilt about world x (roll)', 'tilt about world y (pitch)',
                              'yaw about gravity')):
        w = axes[i]
        out[name] = rigid(np.concatenate([np.cross(centre, w), w]))
    R = oMr.rotation
    for i, name in enumerate('xyz'):
        d = np.zeros(n)
        d[nv:nv + 3] = R.T @ axes[i]
        out[f'base velocity world {name}'] = d
    for i, name in enumerate('xyz'):
        d = np.zeros(n)
        d[nv + 3:nv + 6] = R.T @ axes[i]
        out[f'base angular velocity world {name}'] = d
    for j, joint in enumerate(robot.joint_names):
        d = np.zeros(n)
        d[6 + j] = 1.0
        out[f'joint position {joint}'] = d
        d = np.zeros(n)
        d[nv + 6 + j] = 1.0
        out[f'joint velocity {joint}'] = d
    for i, name in enumerate(BIAS_NAMES[:nb]):
        d = np.zeros(n)
        d[2 * nv + i] = 1.0
        out[name] = d
    for i, name in enumerate(ACCEL_BIAS_NAMES[:nab]):
        d = np.zeros(n)
        d[2 * nv + nb + i] = 1.0
        out[name] = d
    for k, foot in enumerate(anchor_feet):
        for i, name in enumerate(('x', 'y', 'z', 'roll', 'pitch', 'yaw')):
            d = np.zeros(n)
            d[na + 6 * k + i] = 1.0
            out[f'{foot} anchor {name} (sole frame)'] = d
    return out


def coordinate_names(robot: RobotModel, anchor_feet: tuple[str, ...], n_b: int = 0,
                     n_ab: int = 0) -> list[str]:
    """Return a name for each error-state coordinate (local base frame for the base).

    Args:
        robot: The robot model.
        anchor_feet: Feet whose anchors are states.
        n_b: Size of the base wrench bias part (6 or 0; ``LinearSystem.n_b``).
        n_ab: Size of the accelerometer bias part (3 or 0; ``LinearSystem.n_ab``).

    """
    base = ['base x', 'base y', 'base z', 'base rot x', 'base rot y', 'base rot z']
    names = base + [f'q {j}' for j in robot.joint_names]
    names += ['base vel ' + b.split(' ', 1)[1] for b in base]
    names += [f'v {j}' for j in robot.joint_names]
    names += ['bias ' + c for c in _WRENCH_AXES][:n_b]
    names += ['accel bias ' + c for c in 'xyz'][:n_ab]
    for foot in anchor_feet:
        names += [f'{foot} anchor {c}' for c in ('x', 'y', 'z', 'rx', 'ry', 'rz')]
    return names


def _null(M: np.ndarray, tol: float, gaps: list[tuple[float, float]],
          scale: float | None = None) -> np.ndarray:
    """Return an orthonormal basis of the null space of M (columns), recording the gap.

    Singular values are compared with ``tol * scale`` (scale defaults to the largest one).
    """
    k = M.shape[1]
    if M.shape[0] == 0:
        return np.eye(k)
    _, s, Vt = np.linalg.svd(M, full_matrices=True)
    if scale is None:
        scale = s[0] if s.size else 0.0
    scale = max(scale, 1e-300)
    sv = np.zeros(k)
    sv[:s.size] = s
    rel = sv / scale
    rank = int(np.sum(rel > tol))
    kept = rel[rank - 1] if rank > 0 else np.inf
    dropped = rel[rank] if rank < k else 0.0
    gaps.append((float(kept), float(dropped)))
    return Vt[rank:].T


def unobservable_subspace(system: LinearSystem, groups: tuple[str, ...], tol: float = 1e-9
                          ) -> tuple[np.ndarray, tuple[float, float]]:
    """Return an orthonormal basis (n, k) of the unobservable subspace and the gap.

    Args:
        system: The linearised system.
        groups: Measurement groups used (absent ones are skipped).
        tol: Relative singular-value threshold of each rank decision.

    Returns:
        The basis and (smallest kept, largest discarded) relative singular values.

    """
    n = system.n
    gaps: list[tuple[float, float]] = []
    if system.sequence is not None:
        blocks = [_stacked(system, g) for g in groups if g in system.C]
        obs_matrix = np.vstack(blocks) if blocks else np.zeros((0, n))
        N = _null(obs_matrix, tol, gaps)
        return N, gaps[0] if gaps else (float('inf'), 0.0)
    rows = [system.C[g] for g in groups if g in system.C]
    C = np.vstack(rows) if rows else np.zeros((0, n))
    N = _null(C, tol, gaps)
    A = (system.F - np.eye(n)) / system.dt
    a_norm = np.linalg.norm(A, 2)
    while N.shape[1] > 0:
        M = A @ N
        M -= N @ (N.T @ M)
        # Compare with ||A||: the projected block itself may be small or zero.
        Y = _null(M, tol, gaps, scale=a_norm)
        if Y.shape[1] == N.shape[1]:
            break
        N = N @ Y
        N, _ = np.linalg.qr(N)
    kept = min((g[0] for g in gaps), default=np.inf)
    dropped = max((g[1] for g in gaps), default=0.0)
    return N, (float(kept), float(dropped))


def _stacked(system: LinearSystem, group: str) -> np.ndarray:
    """Return the R factor of [C_0; C_1 Phi_1; ...] of one group (same row space, n columns).

    Cached on the system: the subsets of the table reuse it.
    """
    cache = system.__dict__.setdefault('_stack_cache', {})
    if group not in cache:
        assert system.sequence is not None
        phi = np.eye(system.n)
        rows = []
        for F, C in system.sequence:
            rows.append(C[group] @ phi)
            phi = F @ phi
        cache[group] = np.linalg.qr(np.vstack(rows), mode='r')
    return cache[group]


def _block_directions(N: np.ndarray, start: int, labels: tuple[str, ...],
                      coords: list[str]) -> list[str]:
    """Describe the unobservable functionals of one block of the state (a bias), in words.

    A functional c^T z of the block z = x[start:start + k] is observable when (0, c, 0) lies
    in the row space of the observability matrix, i.e. c is orthogonal to the block's rows
    N_z of the unobservable basis N. The unobservable ones are the left singular vectors u of
    N_z whose singular value s is not negligible (> 1e-6: N is orthonormal, so s = 1 is a pure
    block direction, and observable ones come out at rounding level, 1e-11 or below, in this
    model). Each comes with the rest of its unobservable state direction N w (w the right
    singular vector), which is what compensates it: its three largest coordinates (in the
    units of the state: per N m, per m/s^2 of the block direction), "alone" when none reaches
    1e-3 (no measurement reads that block direction).
    """
    k = len(labels)
    U, s, Wt = np.linalg.svd(N[start:start + k], full_matrices=False)
    out = []
    for i in np.flatnonzero(s > 1e-6):
        sign = np.sign(U[np.argmax(np.abs(U[:, i])), i])
        u = U[:, i] * sign
        top = [j for j in np.argsort(-np.abs(u)) if abs(u[j]) >= 0.1]
        text = ' '.join(f'{u[j]:+.2f} {labels[j]}' for j in top) + f' (sv {s[i]:.2f}'
        rest = (N @ Wt[i]) * sign / s[i]        # scaled so that its block part is u
        rest[start:start + k] = 0.0
        top = [j for j in np.argsort(-np.abs(rest))[:3] if abs(rest[j]) >= 1e-3]
        if top:
            text += ', with ' + ' '.join(f'{rest[j]:+.2g} {coords[j]}' for j in top) + ')'
        else:
            text += ', alone)'
        out.append(text)
    return out


def analyse(system: LinearSystem, groups: tuple[str, ...], coords: list[str],
            tol: float = 1e-9) -> Result:
    """Return rank, named unobservable motions and the gap for one set of groups.

    The unobservable functionals of the base wrench bias and of the accelerometer bias are
    counted and described by ``_block_directions``.
    """
    N, gap = unobservable_subspace(system, groups, tol)
    k = N.shape[1]
    bias_dirs: list[str] = []
    accel_dirs: list[str] = []
    if k and system.n_b:
        bias_dirs = _block_directions(N, system.n_x, _WRENCH_AXES, coords)
    if k and system.n_ab:
        accel_dirs = _block_directions(N, system.n_x + system.n_b, ('ax', 'ay', 'az'), coords)
    named = []
    explained = np.zeros((system.n, 0))
    for name, d in system.directions.items():
        norm = np.linalg.norm(d)
        if norm == 0.0 or k == 0:
            continue
        if np.linalg.norm(N.T @ d) / norm > 1.0 - 1e-6:
            named.append(name)
            explained = np.column_stack([explained, d / norm])
    other_desc: list[str] = []
    other = k
    if k:
        rank_named = np.linalg.matrix_rank(explained, tol=1e-6) if explained.size else 0
        other = k - int(rank_named)
        if other > 0:
            # Directions of N orthogonal to the named ones, described by dominant coordinates.
            if explained.size:
                Q, _ = np.linalg.qr(explained)
                rest = N - Q @ (Q.T @ N)
            else:
                rest = N
            U, s, _ = np.linalg.svd(rest, full_matrices=False)
            for i in range(other):
                u = U[:, i]
                top = np.argsort(-np.abs(u))[:3]
                other_desc.append(' + '.join(f'{u[j]:+.2f} {coords[j]}' for j in top))
    return Result(tuple(groups), system.n, system.n - k, named, other, other_desc, gap,
                  len(bias_dirs), bias_dirs, len(accel_dirs), accel_dirs)


def standing_state(robot: RobotModel, dyn: DynamicsModel
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray],
                              tuple[str, ...]]:
    """Return (q, v, tau, wrenches, stance) of the robot standing still on both feet."""
    q = standing_configuration(robot)
    tau, wrenches = dyn.static_torques(q)
    return q, np.zeros(robot.nv), tau, wrenches, FEET


def subsets(groups: tuple[str, ...] = GROUPS) -> list[tuple[str, ...]]:
    """Return every non-empty subset of ``groups`` (in GROUPS order, smallest first)."""
    return [c for r in range(1, len(groups) + 1) for c in itertools.combinations(groups, r)]


def table(system: LinearSystem, coords: list[str], groups: tuple[str, ...] = GROUPS,
          tol: float = 1e-9) -> list[Result]:
    """Analyse every non-empty subset of ``groups`` present in the system."""
    present = tuple(g for g in groups if g in system.C)
    return [analyse(system, s, coords, tol) for s in subsets(present)]


def compress(names: list[str]) -> str:
    """Return a short text for a list of named directions (joints summarised by count)."""
    jp = [n for n in names if n.startswith('joint position ')]
    jv = [n for n in names if n.startswith('joint velocity ')]
    anchors = [n for n in names if ' anchor ' in n]
    bias = [n for n in names if n in BIAS_NAMES]
    accel = [n for n in names if n in ACCEL_BIAS_NAMES]
    rest = [n for n in names if n not in jp and n not in jv and n not in anchors
            and n not in bias and n not in accel]
    parts = list(rest)
    if jp:
        parts.append(f'{len(jp)} joint positions')
    if jv:
        parts.append(f'{len(jv)} joint velocities')
    if bias:
        parts.append('bias ' + ' '.join(n.split()[1][0] + n.split()[3] for n in bias))
    if accel:
        parts.append('accel bias ' + ' '.join(n.split()[2] for n in accel))
    if anchors:
        parts.append(f'{len(anchors)} anchor coordinates')
    return ', '.join(parts) if parts else '-'


def toro_like_yaml() -> str:
    """Return the text of config/toro_like.yaml (every key commented, via render_yaml)."""
    from humanoid_estimator.core.config import render_yaml
    values = {'locked_joints': list(TORO_LIKE_LOCKED),
              'locked_positions': [0.0] * len(TORO_LIKE_LOCKED),
              'estimator': 'dynamics', 'init.position': [0.0, 0.0, -1.0]}
    return render_yaml(values, TORO_LIKE_HEADER)
