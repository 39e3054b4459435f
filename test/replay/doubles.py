"""A test double of the estimator interface: records what the pipeline hands it."""

from __future__ import annotations

import numpy as np

from humanoid_estimator.core.estimator import Estimator
from humanoid_estimator.core.measurements import BaseState, ImuSample, JointSample, WrenchSample


class RecordingEstimator(Estimator):
    """Record every sample (kind, stamp) and report a fixed state with contacts from the force.

    The state is valid from the first IMU sample: position ``position``, identity orientation,
    zero twist, covariances ``sigma**2 * I``; a foot is in contact when its last normal force
    exceeds 100 N. It lets the harness tests check ordering, counting and output writing
    independently of a real filter.
    """

    name = 'recording'

    def __init__(self, robot, config, position=(0.0, 0.0, 1.0), sigma=0.01):
        super().__init__(robot, config)
        self.position = np.array(position, dtype=float)
        self.sigma = sigma
        self.reset()

    def reset(self):
        self.calls: list[tuple[str, float]] = []
        self.t = None
        self.contacts = {'left': False, 'right': False}
        self.resets = getattr(self, 'resets', -1) + 1

    def process_imu(self, imu: ImuSample):
        self.calls.append(('imu', imu.t))
        self.t = imu.t

    def process_joints(self, joints: JointSample):
        self.calls.append(('joints', joints.t))

    def process_wrench(self, wrench: WrenchSample):
        self.calls.append((wrench.foot, wrench.t))
        self.contacts[wrench.foot] = wrench.force[2] > 100.0     # a numpy bool, on purpose

    def estimate(self):
        if self.t is None:
            return None
        cov = self.sigma ** 2 * np.eye(6)
        return BaseState(self.t, self.position.copy(), np.array([0.0, 0.0, 0.0, 1.0]),
                         np.zeros(3), np.zeros(3), cov, cov.copy(), dict(self.contacts),
                         np.full(3, 1e-3), np.full(3, 1e-2))
