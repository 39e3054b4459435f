"""Motion planning: footsteps, ZMP reference, LIPM centre of mass, swing feet, IK, ID feedforward.

A plan is sampled at the control period (1 kHz). The chain is the classic one for position-
controlled humanoids: a footstep list gives a piecewise-linear ZMP reference; the LIPM centre of
mass that tracks it is found by banded least squares (ZMP tracking plus a small jerk penalty,
with the CoM held exactly at rest before the first and after the last motion); swing feet follow
minimum-jerk curves; Pinocchio's inverse kinematics turns CoM, base orientation, feet and an
upper-body posture into joint references at every tick; and inverse dynamics with the contact
wrench split between the feet in proportion to the ZMP's position gives the feedforward torques.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from humanoid_estimator.core.errors import ModelError
from humanoid_estimator.core.robot import FEET, RobotModel

HALF_SITTING = 'half_sitting'


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Return the minimum-jerk blend 10 s^3 - 15 s^4 + 6 s^5 of s in [0, 1] (clipped)."""
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10.0 - 15.0 * s + 6.0 * s ** 2)


def bump(s: np.ndarray) -> np.ndarray:
    """Return 64 s^3 (1 - s)^3: 0 at both ends (to second order), 1 at s = 0.5."""
    s = np.clip(s, 0.0, 1.0)
    return 64.0 * s ** 3 * (1.0 - s) ** 3


def half_sitting(robot: RobotModel) -> np.ndarray:
    """Return the SRDF ``half_sitting`` configuration with the soles' mean at the origin.

    The base is translated so that the mean of the two sole frames is at (0, 0, 0).

    Raises:
        ModelError: No SRDF with a ``half_sitting`` state next to the URDF.

    """
    srdf = Path(robot.urdf_path).parent.parent / 'srdf' / 'talos.srdf'
    model = robot.model.copy()
    try:
        pin.loadReferenceConfigurations(model, str(srdf), False)
        q = np.array(model.referenceConfigurations[HALF_SITTING])
    except (RuntimeError, KeyError, ValueError) as err:
        raise ModelError(f'no {HALF_SITTING!r} configuration in {srdf}: {err}') from err
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    mid = 0.5 * sum(data.oMf[robot.feet[f].frame_id].translation for f in FEET)
    q[:3] -= mid
    return q


@dataclass
class Reference:
    """Task-space references sampled at the control period.

    Attributes:
        dt: Sample period [s].
        com: Centre of mass in the world (N, 3) [m].
        zmp: ZMP reference on the floor (N, 2) [m].
        feet: World-from-sole placement of each foot, per sample (N lists of pin.SE3).
        yaw: Base yaw (N,) [rad]; base roll and pitch are zero.
        posture: Upper-body joint references {joint name: (N,) [rad]}.
        support: Fraction of the weight carried by each foot {foot: (N,) in [0, 1]};
            a foot with support 0 carries no planned force (swing or unloaded).
        swing: True where a foot is planned in the air {foot: (N,) bool}.

    """

    dt: float
    com: np.ndarray
    zmp: np.ndarray
    feet: dict[str, list[pin.SE3]]
    yaw: np.ndarray
    posture: dict[str, np.ndarray]
    support: dict[str, np.ndarray]
    swing: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.yaw)


def lipm_com(zmp: np.ndarray, height: float, gravity: float, dt: float, c0: np.ndarray,
             rest_start: int, rest_end: int, jerk_weight: float = 1.0e-5) -> np.ndarray:
    """Return the LIPM centre-of-mass path tracking a ZMP reference, at rest at both ends.

    Minimises sum |c - (h/g) c'' - p|^2 + w sum |c'''|^2 per axis (banded least squares), with
    c fixed at ``c0`` for the first ``rest_start`` and at the last ZMP for the last ``rest_end``
    samples.

    Args:
        zmp: ZMP reference (N, 2) [m].
        height: CoM height above the floor [m].
        gravity: Gravity magnitude [m/s^2].
        dt: Sample period [s].
        c0: Initial CoM xy [m].
        rest_start: Samples held at c0.
        rest_end: Samples held at the final ZMP.
        jerk_weight: Weight of the squared jerk [s^6].

    Returns:
        CoM xy (N, 2) [m].

    """
    n = len(zmp)
    k = height / gravity / dt ** 2
    # ZMP operator: p_i = c_i - k (c_{i+1} - 2 c_i + c_{i-1}), rows 1..n-2.
    rows = n - 2
    zop = sp.diags([np.full(rows, -k), np.full(rows, 1.0 + 2.0 * k), np.full(rows, -k)],
                   [0, 1, 2], shape=(rows, n), format='csr')
    jrows = n - 3
    s = np.sqrt(jerk_weight) / dt ** 3
    jop = sp.diags([np.full(jrows, -s), np.full(jrows, 3 * s), np.full(jrows, -3 * s),
                    np.full(jrows, s)], [0, 1, 2, 3], shape=(jrows, n), format='csr')
    a = sp.vstack([zop, jop]).tocsc()
    fixed = np.zeros(n, dtype=bool)
    fixed[:rest_start] = True
    fixed[n - rest_end:] = True
    free = ~fixed
    out = np.empty((n, 2))
    for axis in range(2):
        c_fixed = np.where(np.arange(n) < rest_start, c0[axis], zmp[-1, axis])
        b = np.concatenate([zmp[1:-1, axis], np.zeros(jrows)])
        rhs = b - a[:, fixed] @ c_fixed[fixed]
        af = a[:, free]
        sol = spla.spsolve((af.T @ af).tocsc(), af.T @ rhs)
        c = c_fixed.copy()
        c[free] = sol
        out[:, axis] = c
    return out


class InverseKinematics:
    """Square Newton IK: both soles (6 + 6), CoM (3), base orientation (3), upper-body posture.

    Args:
        robot: Robot model.
        posture_joints: Joints held by a posture task (every joint not in the legs).

    """

    def __init__(self, robot: RobotModel, posture_joints: list[str]):
        self.robot = robot
        self.model = robot.model
        self.data = robot.create_data()
        self.posture_idx = np.array([robot.joint_index[j] for j in posture_joints])
        ntask = 12 + 3 + 3 + len(self.posture_idx)
        if ntask != robot.nv:
            raise ModelError(f'IK tasks ({ntask}) do not match nv ({robot.nv}): the legs must '
                             'have 6 joints each')
        self.jac = np.zeros((robot.nv, robot.nv))
        self.jac[18:, 6 + self.posture_idx] = np.eye(len(self.posture_idx))
        self.foot_ids = [robot.feet[f].frame_id for f in FEET]

    def solve(self, q: np.ndarray, feet: list[pin.SE3], com: np.ndarray, rot: np.ndarray,
              posture: np.ndarray, tol: float = 1.0e-10, max_iter: int = 20) -> np.ndarray:
        """Return q reaching the targets, starting from ``q``.

        Args:
            q: Initial guess (nq).
            feet: World-from-sole targets, in FEET order.
            com: CoM target [m, world].
            rot: Base orientation target (world-from-base rotation).
            posture: Posture targets of the posture joints [rad].
            tol: Stop when the largest task error is below [m or rad].
            max_iter: Iteration limit.

        Raises:
            ModelError: The targets are not reached (out of reach, singular legs).

        """
        model, data, jac = self.model, self.data, self.jac
        err = np.zeros(self.robot.nv)
        for _ in range(max_iter):
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            for i, fid in enumerate(self.foot_ids):
                d_m = data.oMf[fid].actInv(feet[i])
                e = pin.log6(d_m).vector
                err[6 * i:6 * i + 6] = e
                jf = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
                jac[6 * i:6 * i + 6] = pin.Jlog6(d_m.inverse()) @ jf
            err[12:15] = com - pin.centerOfMass(model, data, q, False)
            jac[12:15] = pin.jacobianCenterOfMass(model, data, q, False)
            r_base = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
            d_r = r_base.T @ rot
            err[15:18] = pin.log3(d_r)
            jac[15:18] = 0.0
            jac[15:18, 3:6] = pin.Jlog3(d_r.T)
            err[18:] = posture - q[7 + self.posture_idx]
            if np.max(np.abs(err)) < tol:
                return q
            q = pin.integrate(model, q, np.linalg.solve(jac, err))
        raise ModelError(f'inverse kinematics did not converge (error {np.max(np.abs(err)):.2e})')


@dataclass
class JointPlan:
    """Joint-space plan sampled at the control period.

    Attributes:
        dt: Sample period [s].
        q: Configurations (N, nq), Pinocchio order.
        v: Velocities (N, nv), base twist in the base frame.
        a: Accelerations (N, nv).
        tau: Feedforward joint torques (N, nj) [N m].
        wrench: Planned ground-on-sole wrenches {foot: (N, 6)} (force, torque) in the sole
            frame [N, N m].
        reference: The task-space reference it was solved from.

    """

    dt: float
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    wrench: dict[str, np.ndarray]
    reference: Reference


def solve_joint_plan(robot: RobotModel, ref: Reference, q0: np.ndarray,
                     progress: Callable[[int], None] | None = None,
                     mass_scale: float = 1.0) -> JointPlan:
    """Solve IK at every sample, differentiate, and compute the ID feedforward.

    Args:
        robot: Robot model.
        ref: Task-space reference.
        q0: Initial guess of the first sample (nq).
        progress: Called with the sample index every 1000 samples.
        mass_scale: Scale of the simulated robot's masses and inertias: the robot's own
            controller knows its body (only the estimator keeps the URDF).

    Returns:
        The joint plan.

    """
    model = robot.model
    posture_names = list(ref.posture)
    ik = InverseKinematics(robot, posture_names)
    n = ref.n
    qs = np.empty((n, robot.nq))
    q = q0.copy()
    posture = np.stack([ref.posture[j] for j in posture_names], axis=1)
    for k in range(n):
        c, s = np.cos(ref.yaw[k]), np.sin(ref.yaw[k])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        q = ik.solve(q, [ref.feet[f][k] for f in FEET], ref.com[k], rot, posture[k])
        qs[k] = q
        if progress is not None and k % 1000 == 0:
            progress(k)
    dt = ref.dt
    # Velocities and accelerations by central differences on the configuration manifold.
    dq = np.array([pin.difference(model, qs[k], qs[k + 1]) for k in range(n - 1)]) / dt
    v = np.zeros((n, robot.nv))
    v[1:-1] = 0.5 * (dq[:-1] + dq[1:])
    a = np.zeros((n, robot.nv))
    a[1:-1] = (dq[1:] - dq[:-1]) / dt
    tau, wrench = feedforward(robot, qs, v, a, ref.support, mass_scale)
    return JointPlan(dt, qs, v, a, tau, wrench, ref)


def feedforward(robot: RobotModel, q: np.ndarray, v: np.ndarray, a: np.ndarray,
                support: dict[str, np.ndarray], mass_scale: float = 1.0
                ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Return inverse-dynamics torques with the contact wrench split between the feet.

    The floating-base rows of M a + h = S^T tau + sum J_f^T w_f fix the total contact wrench;
    it is split by the weighted least-norm solution, foot f weighted by its support fraction
    (torques scaled by a foot-sized length), so an unloaded foot gets no wrench.

    Args:
        robot: Robot model.
        q: Configurations (N, nq).
        v: Velocities (N, nv).
        a: Accelerations (N, nv).
        support: Support fraction per foot {foot: (N,)}.
        mass_scale: Factor on every link mass and inertia of the model used.

    Returns:
        Joint torques (N, nj) [N m] and sole wrenches {foot: (N, 6)} in the sole frames.

    """
    model = robot.model
    if mass_scale != 1.0:
        model = model.copy()
        for i, inertia in enumerate(model.inertias):
            model.inertias[i] = pin.Inertia(inertia.mass * mass_scale, inertia.lever,
                                            inertia.inertia * mass_scale)
    data = model.createData()
    n = len(q)
    tau = np.empty((n, robot.nj))
    wrench = {f: np.zeros((n, 6)) for f in FEET}
    length = 0.1   # [m]: relative weight of sole torques vs forces
    scale = np.array([1.0, 1.0, 1.0, length ** 2, length ** 2, length ** 2])
    for k in range(n):
        gen = pin.rnea(model, data, q[k], v[k], a[k])
        pin.computeJointJacobians(model, data, q[k])
        pin.updateFramePlacements(model, data)
        jacs = {f: pin.getFrameJacobian(model, data, robot.feet[f].frame_id, pin.LOCAL)
                for f in FEET}
        blocks, weights = [], []
        for f in FEET:
            blocks.append(jacs[f][:, :6].T)
            weights.append(support[f][k] * scale)
        amat = np.hstack(blocks)
        winv = np.concatenate(weights)
        lhs = (amat * winv) @ amat.T
        f_all = winv * (amat.T @ np.linalg.solve(lhs, gen[:6]))
        total = gen.copy()
        for i, f in enumerate(FEET):
            w = f_all[6 * i:6 * i + 6]
            wrench[f][k] = w
            total -= jacs[f].T @ w
        tau[k] = total[6:]
    return tau, wrench
