"""Closed-loop simulation: feedforward torques plus a stiff joint PD, stepped in MuJoCo at 1 kHz.

Each tick runs ``mj_step1`` (positions and velocities), computes the torques from the state at
that tick, and runs ``mj_step2`` (forces, accelerations, integration). Sensor values, contact
forces and the logged state therefore all belong to the same instant.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from humanoid_estimator.core.robot import FEET
from humanoid_estimator.sim.model import SimModel
from humanoid_estimator.sim.walking import JointPlan

# PD bandwidth of each joint: kp = I w^2, kd = 2 zeta I w, with I the joint's effective inertia
# 1 / (M^-1)_ii of the floating-base mass matrix at the initial posture (floored at MIN_INERTIA),
# so that the explicit 1 kHz loop stays well inside its stability limit.
PD_BANDWIDTH = 2.0 * np.pi * 12.0   # [rad/s]
PD_DAMPING = 1.0                    # [-]
MIN_INERTIA = 1.0e-4                # [kg m^2]
# Smallest stiffness of the joints that carry the body [N m/rad]: the legs must hold the whole
# robot as an inverted pendulum (m g h ~ 800 N m/rad), the torso the upper body.
KP_MIN = {'leg_': 3000.0, 'torso_': 1000.0}
CONTACT_FORCE_MIN = 1.0             # [N]: a foot with more normal force is in contact


@dataclass
class SimLog:
    """What the simulation produced, one row per control tick (time t = k dt).

    Attributes:
        dt: Tick period [s].
        q: Pinocchio configurations (N, nq): base pose (xyzw quaternion) and joints.
        v: Pinocchio velocities (N, nv): base twist in the base frame, joint velocities.
        tau: Applied joint torques (N, nj) [N m].
        gyro: Gyro at the IMU site (N, 3) [rad/s, IMU frame].
        accel: Accelerometer (specific force) at the IMU site (N, 3) [m/s^2, IMU frame].
        wrench: Ground-on-sole wrench (force, torque) in each sole frame {foot: (N, 6)}.
        normal: Total floor normal force on each sole from MuJoCo's contacts {foot: (N,)} [N].
        contact: True contact state of each foot {foot: (N,) bool}.

    """

    dt: float
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    wrench: dict[str, np.ndarray]
    normal: dict[str, np.ndarray]
    contact: dict[str, np.ndarray]

    @property
    def n(self) -> int:
        """Number of ticks."""
        return len(self.q)


def pd_gains(sim: SimModel, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return joint PD gains (kp [N m/rad], kd [N m s/rad]) in Pinocchio joint order."""
    robot = sim.robot
    data = robot.create_data()
    mass = pin.crba(robot.model, data, q0)
    mass = np.triu(mass) + np.triu(mass, 1).T
    inertia = np.maximum(1.0 / np.diag(np.linalg.inv(mass))[6:], MIN_INERTIA)
    kp = inertia * PD_BANDWIDTH ** 2
    for i, name in enumerate(robot.joint_names):
        for prefix, low in KP_MIN.items():
            if name.startswith(prefix):
                kp[i] = max(kp[i], low)
    return kp, 2.0 * PD_DAMPING * np.sqrt(kp * inertia)


def simulate(sim: SimModel, plan: JointPlan) -> SimLog:
    """Run the plan in MuJoCo with feedforward + PD control.

    Args:
        sim: The simulated robot.
        plan: Joint references and feedforward torques at the tick period.

    Returns:
        The log of states, torques, sensors and contacts.

    """
    m = sim.model
    d = mujoco.MjData(m)
    n = len(plan.q)
    robot = sim.robot
    sim.set_state(d, plan.q[0], np.zeros(robot.nv))
    mujoco.mj_forward(m, d)
    kp, kd = pd_gains(sim, plan.q[0])
    log = SimLog(plan.dt, np.empty((n, robot.nq)), np.empty((n, robot.nv)),
                 np.empty((n, robot.nj)), np.empty((n, 3)), np.empty((n, 3)),
                 {f: np.empty((n, 6)) for f in FEET}, {f: np.empty(n) for f in FEET},
                 {f: np.empty(n, dtype=bool) for f in FEET})
    qref_j = plan.q[:, 7:]
    vref_j = plan.v[:, 6:]
    for k in range(n):
        mujoco.mj_step1(m, d)
        q, v = sim.pin_state(d)
        tau = plan.tau[k] + kp * (qref_j[k] - q[7:]) + kd * (vref_j[k] - v[6:])
        d.ctrl[sim.act] = tau
        mujoco.mj_step2(m, d)
        log.q[k] = q
        log.v[k] = v
        log.tau[k] = d.sensordata[sim.s_tau]
        log.gyro[k] = d.sensordata[sim.s_gyro]
        log.accel[k] = d.sensordata[sim.s_accel]
        normal = sim.foot_contact_force(d)
        for f in FEET:
            # MuJoCo's force/torque sensor gives the leg-on-sole wrench: negate it.
            log.wrench[f][k, :3] = -d.sensordata[sim.s_force[f]]
            log.wrench[f][k, 3:] = -d.sensordata[sim.s_torque[f]]
            log.normal[f][k] = normal[f]
            log.contact[f][k] = normal[f] > CONTACT_FORCE_MIN
    return log
