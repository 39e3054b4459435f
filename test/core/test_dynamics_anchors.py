"""When the dynamics EKF starts and ends its stance anchors (touch-down impacts, toe-off).

Synthetic standing data (``test_dynamics.Standing``): the left foot is unloaded without
lifting, and loaded again with its sole moving or still as its leg's encoders say.
"""

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core.dynamics import DynamicsEstimator
from humanoid_estimator.core.measurements import ImuSample, JointSample, WrenchSample
from humanoid_estimator.core.robot import FEET

from .test_dynamics import DT, Standing


@pytest.fixture(scope='module')
def config(talos_config):
    # Rigid soles: the synthetic kinematics do not tilt the soles under their torques.
    return talos_config.replace(**{'init.position': [0.0, 0.0, -1.0],
                                   'contact.sole_roll_compliance': 0.0,
                                   'contact.sole_pitch_compliance': 0.0,
                                   'contact.sole_creep': 0.0, 'contact.sole_twist_creep': 0.0,
                                   'dynamics.anchor_at_rest': True,
                                   'dynamics.anchor_settle_time': 0.01,
                                   'dynamics.anchor_release_threshold': 0.05})


def static_inputs(talos, q, left_force):
    """Return joint torques and foot wrenches holding ``q``, the left foot pushing ``left_force``.

    The left sole carries a vertical force [N] only, the right sole the rest of the weight
    (and the moment): g(q) = S^T tau + J_l^T w_l + J_r^T w_r, exactly.
    """
    model, data = talos.model, talos.model.createData()
    g = pin.computeGeneralizedGravity(model, data, q).copy()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J = {f: pin.getFrameJacobian(model, data, talos.feet[f].frame_id, pin.LOCAL) for f in FEET}
    w_l = np.array([0.0, 0.0, left_force, 0.0, 0.0, 0.0])
    w_r = np.linalg.solve(J['right'][:, :6].T, g[:6] - J['left'][:, :6].T @ w_l)
    tau = g[6:] - J['left'][:, 6:].T @ w_l - J['right'][:, 6:].T @ w_r
    return tau, {'left': w_l, 'right': w_r}


def feed(sim, est, k, inputs=None, left_leg_rate=0.0, left_leg_offset=0.0):
    """One tick of the standing robot, with other static inputs, the left leg turning.

    ``inputs``: (joint torques, foot wrenches) instead of the standing ones.
    ``left_leg_rate`` [rad/s] and ``left_leg_offset`` [rad] are added to the measured
    velocity and position of the left leg's six joints (Talos's first six): its sole moves,
    as it does while it rolls down after an impact.
    """
    tau, wrenches = (sim.tau, sim.wrenches) if inputs is None else inputs
    rng, sd, nj = sim.rng, sim.sd, sim.robot.nj
    t = k * DT
    est.process_imu(ImuSample(t, rng.normal(0, sd['imu.gyro_noise'] / np.sqrt(DT), 3),
                              sim.f_imu + rng.normal(0, sd['imu.accel_noise'] / np.sqrt(DT), 3)))
    v = rng.normal(0, sd['joints.velocity_noise'], nj)
    v[:6] += left_leg_rate
    q = sim.q[7:] + rng.normal(0, sd['joints.position_noise'], nj)
    q[:6] += left_leg_offset
    est.process_joints(JointSample(t, q,
                                   v, tau + rng.normal(0, sd['joints.torque_noise'], nj)))
    for foot in FEET:
        w = wrenches[foot] + rng.normal(0, 1, 6) * (
            [sd['feet.force_noise']] * 3 + [sd['feet.torque_noise']] * 3)
        est.process_wrench(WrenchSample(t, foot, w[:3], w[3:]))
    return est.estimate()


def standing(talos, config, seed=0):
    """Return (sim, est): the filter after 0.4 s standing, both feet anchored."""
    sim = Standing(talos, config, seed=seed)
    est = DynamicsEstimator(talos, config)
    for k in range(400):
        feed(sim, est, k)
    assert est.anchors['left'] is not None and est.anchors['right'] is not None
    return sim, est


def unload(sim, est, k0, talos, ticks=20):
    """Unload the left foot to 3 % of the weight for ``ticks`` (still in contact)."""
    inputs = static_inputs(talos, sim.q, 0.03 * talos.mass * talos.gravity)
    for k in range(k0, k0 + ticks):
        feed(sim, est, k, inputs)
    assert est.contacts.in_contact('left') and not est.contacts.loaded('left')
    return k0 + ticks


def test_an_unloading_sole_releases_its_anchor_before_the_lift_off(talos, config):
    assert config['contact.off_threshold'] < 0.03 < config['dynamics.anchor_release_threshold']
    sim, est = standing(talos, config, seed=3)
    unload(sim, est, 400, talos)
    assert est.anchors['left'] is None and est.anchors['right'] is not None
    # With the release off, the anchor stays for as long as the contact.
    cfg = config.replace(**{'dynamics.anchor_release_threshold': 0.0})
    sim, est = standing(talos, cfg, seed=3)
    unload(sim, est, 400, talos)
    assert est.anchors['left'] is not None


def test_a_moving_sole_waits_until_it_has_settled(talos, config):
    sim, est = standing(talos, config)
    k0 = unload(sim, est, 400, talos)
    # Loaded again while its leg still turns at 0.03 rad/s: no anchor.
    rate = 0.03
    for k in range(k0, k0 + 20):
        feed(sim, est, k, left_leg_rate=rate, left_leg_offset=rate * (k - k0) * DT)
        assert est.anchors['left'] is None, k
    assert est.contacts.loaded('left')
    # At rest: the anchor starts after dynamics.anchor_settle_time, not before.
    k0 += 20
    start = None
    for k in range(k0, k0 + 40):
        feed(sim, est, k, left_leg_offset=rate * 20 * DT)
        if est.anchors['left'] is not None and start is None:
            start = k
    assert start is not None
    settle = config['dynamics.anchor_settle_time'] / DT
    assert settle <= start - k0 <= settle + 10
    assert est.anchors['right'] is not None


def test_without_the_rest_test_the_anchor_starts_at_the_load(talos, config):
    cfg = config.replace(**{'dynamics.anchor_at_rest': False})
    sim, est = standing(talos, cfg)
    k0 = unload(sim, est, 400, talos)
    feed(sim, est, k0, left_leg_rate=0.03)
    feed(sim, est, k0 + 1, left_leg_rate=0.03, left_leg_offset=0.03 * DT)
    assert est.contacts.loaded('left') and est.anchors['left'] is not None


def test_the_initial_stance_anchors_at_once(talos, config):
    sim = Standing(talos, config, seed=2)
    est = DynamicsEstimator(talos, config)
    k = 0
    while est.q is None:
        feed(sim, est, k)
        k += 1
    feed(sim, est, k)     # the first update after the initialisation
    assert all(est.anchors[f] is not None for f in FEET)
