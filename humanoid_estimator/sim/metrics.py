"""Figures of merit of a simulated run: distance walked, fall, tracking error, stance-foot slip."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from humanoid_estimator.core.robot import FEET, RobotModel
from humanoid_estimator.sim.controller import SimLog
from humanoid_estimator.sim.walking import JointPlan

FALL_HEIGHT = 0.2   # [m]: a base this far below its plan means a fall
FALL_TILT = 0.5     # [rad]: a base tilted this much means a fall


@dataclass(frozen=True)
class RunMetrics:
    """Summary of a run.

    Attributes:
        distance: Horizontal distance of the base from start to end [m].
        yaw: Change of base yaw from start to end [rad].
        fell: True when the base dropped or tilted beyond the fall limits.
        base_error: Largest distance of the base from its planned position [m].
        slip: Largest horizontal drift of a sole while it is a loaded stance foot [m].
        slip_yaw: Largest yaw drift of a sole while it is a loaded stance foot [rad].
        min_normal: Smallest total normal force over the run / (m g) [-], m the URDF mass.
        position_excess: Largest excursion of a joint beyond its URDF position limits [rad]
            (MuJoCo's limits are disabled, so 0 means the motion respected them).
        effort_ratio: Largest |applied torque| / URDF effort limit over all joints [-]
            (above 1: the motion needs more torque than the real actuator has).

    """

    distance: float
    yaw: float
    fell: bool
    base_error: float
    slip: float
    slip_yaw: float
    min_normal: float
    position_excess: float
    effort_ratio: float


def _yaw(rot: np.ndarray) -> float:
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def evaluate(robot: RobotModel, plan: JointPlan, log: SimLog) -> RunMetrics:
    """Return the metrics of a simulation against its plan.

    A foot is a stance foot where the plan does not swing it and MuJoCo reports contact;
    its slip is measured from the start of each such interval.
    """
    model, data = robot.model, robot.create_data()
    n = log.n
    soles = {f: np.empty((n, 3)) for f in FEET}
    yaws = {f: np.empty(n) for f in FEET}
    tilt = np.empty(n)
    for k in range(n):
        pin.framesForwardKinematics(model, data, log.q[k])
        for f in FEET:
            oMf = data.oMf[robot.feet[f].frame_id]
            soles[f][k] = oMf.translation
            yaws[f][k] = _yaw(oMf.rotation)
        tilt[k] = np.arccos(np.clip(robot.base_placement(log.q[k]).rotation[2, 2], -1.0, 1.0))
    slip, slip_yaw = 0.0, 0.0
    ref = plan.reference
    for f in FEET:
        swing = ref.swing.get(f, np.zeros(n, dtype=bool))
        stance = log.contact[f] & ~swing & (ref.support[f] > 0.0)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], stance.astype(int), [0]])))
        for start, end in zip(edges[::2], edges[1::2], strict=True):
            drift = soles[f][start:end, :2] - soles[f][start, :2]
            slip = max(slip, float(np.max(np.linalg.norm(drift, axis=1))))
            dyaw = np.angle(np.exp(1j * (yaws[f][start:end] - yaws[f][start])))
            slip_yaw = max(slip_yaw, float(np.max(np.abs(dyaw))))
    base = log.q[:, :3]
    base_error = float(np.max(np.linalg.norm(base - plan.q[:, :3], axis=1)))
    fell = bool(np.any(plan.q[:, 2] - base[:, 2] > FALL_HEIGHT) or np.any(tilt > FALL_TILT))
    r0 = robot.base_placement(log.q[0]).rotation
    r1 = robot.base_placement(log.q[-1]).rotation
    total = sum(log.normal[f] for f in FEET)
    joints = log.q[:, 7:]
    excess = np.maximum(joints - model.upperPositionLimit[7:],
                        model.lowerPositionLimit[7:] - joints)
    effort = np.abs(log.tau) / model.effortLimit[6:]
    return RunMetrics(
        distance=float(np.linalg.norm(base[-1, :2] - base[0, :2])),
        yaw=float(np.angle(np.exp(1j * (_yaw(r1) - _yaw(r0))))),
        fell=fell, base_error=base_error, slip=slip, slip_yaw=slip_yaw,
        min_normal=float(np.min(total[10:]) / (robot.mass * robot.gravity)),
        position_excess=float(max(np.max(excess), 0.0)), effort_ratio=float(np.max(effort)))
