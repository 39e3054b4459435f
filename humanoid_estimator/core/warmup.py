"""Warm an estimator's compiled kernels up before live data arrives.

The filters' numba kernels compile once per install and are then loaded from numba's disk
cache at their first call, which takes 20-150 ms per code path (initialisation, first update,
first lift-off and touch-down). In a node at 1 kHz that first-use stall delays tens of ticks
and, with a small input queue, drops some. ``warm_up`` runs a throwaway estimator of the same
kind through a short synthetic stand-still (both feet loaded, then one foot lifted and put
back) so that every kernel is loaded before the real estimator sees its first sample.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.estimator import make_estimator
from humanoid_estimator.core.measurements import ImuSample, JointSample, WrenchSample
from humanoid_estimator.core.robot import FEET, RobotModel


def warm_up(name: str, robot: RobotModel, config: Config, rate: float = 1000.0) -> float:
    """Feed a throwaway ``name`` estimator a synthetic stand-still with one step; return [s].

    The robot stands in its neutral configuration with the torques and foot wrenches of static
    equilibrium; after initialisation (``init.duration``) the right foot is unloaded for 50 ms
    and loaded again. The estimator is discarded: its numbers mean nothing.

    Args:
        name: Estimator name ('ins' or 'dynamics').
        robot: The robot model.
        config: The estimator config.
        rate: Sample rate of the synthetic stream [Hz].

    Returns:
        Wall time the warm-up took [s].

    """
    from humanoid_estimator.core.dynamics import DynamicsModel, standing_configuration

    start = time.perf_counter()
    est = make_estimator(name, robot, config)
    dyn = DynamicsModel(robot)
    q = standing_configuration(robot)
    tau, wrenches = dyn.static_torques(q)
    pin.framesForwardKinematics(robot.model, dyn.data, q)
    R_oi = dyn.data.oMf[robot.imu_frame_id].rotation
    accel = -R_oi.T @ dyn.gravity
    gyro = np.zeros(3)
    v = np.zeros(robot.nj)
    lift = float(config['init.duration']) + 0.05
    ticks = int((lift + 0.15) * rate)
    for k in range(ticks):
        t = k / rate
        est.process_imu(ImuSample(t, gyro, accel))
        est.process_joints(JointSample(t, q[7:].copy(), v, tau))
        for foot in FEET:
            w = wrenches[foot]
            if foot == FEET[-1] and lift <= t < lift + 0.05:
                w = np.zeros(6)
            est.process_wrench(WrenchSample(t, foot, w[:3].copy(), w[3:].copy()))
        est.estimate()
    return time.perf_counter() - start
