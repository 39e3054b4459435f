"""The MuJoCo model built from the URDF matches Pinocchio's model of the same file."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.sim.model import SimModel, SimOptions


@pytest.fixture(scope='module')
def sim(talos):
    return SimModel(talos)


def _random_state(talos, rng):
    q = pin.randomConfiguration(talos.model, -np.ones(talos.nq), np.ones(talos.nq))
    q[7:] = rng.uniform(-1.0, 1.0, talos.nj)
    return q, rng.normal(size=talos.nv)


def test_sizes_and_mass(sim, talos):
    assert sim.model.nq == talos.nq and sim.model.nv == talos.nv
    assert sim.model.nu == talos.nj
    assert sim.mass == pytest.approx(talos.mass, rel=1e-12)
    # Only the two soles collide.
    colliding = [i for i in range(sim.model.ngeom)
                 if sim.model.geom_contype[i] or sim.model.geom_conaffinity[i]]
    assert sorted(colliding) == sorted([*sim.sole_geoms.values(), sim.floor_geom])


def test_mass_scale(talos, sim):
    scaled = SimModel(talos, SimOptions(mass_scale=1.1))
    assert scaled.mass == pytest.approx(1.1 * talos.mass, rel=1e-12)
    q, v = _random_state(talos, np.random.default_rng(11))
    mats = []
    for model in (sim.model, scaled.model):
        data = mujoco.MjData(model)
        sim.set_state(data, q, v)
        mujoco.mj_forward(model, data)
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)
        mats.append(full)
    np.testing.assert_allclose(mats[1], 1.1 * mats[0], rtol=1e-12, atol=1e-12)


def test_state_conversion_round_trip(sim, talos):
    rng = np.random.default_rng(3)
    data = mujoco.MjData(sim.model)
    for _ in range(3):
        q, v = _random_state(talos, rng)
        sim.set_state(data, q, v)
        q2, v2 = sim.pin_state(data)
        np.testing.assert_allclose(q2, q, atol=1e-15)
        np.testing.assert_allclose(v2, v, atol=1e-14)
        # The joint sensors read the joints in Pinocchio order.
        mujoco.mj_forward(sim.model, data)
        np.testing.assert_array_equal(data.sensordata[sim.s_q], q[7:])
        np.testing.assert_array_equal(data.sensordata[sim.s_v], v[6:])


def test_mass_matrix_and_bias_match_pinocchio(sim, talos):
    """M and the bias forces agree at random states, joints mapped by name.

    MuJoCo's free-joint linear velocity is in the world frame: qvel_mj = T v_pin with
    T = diag(R, I), so M_pin = T' M_mj T and h_pin = T' (h_mj + M_mj dT/dt v).
    """
    rng = np.random.default_rng(7)
    data = mujoco.MjData(sim.model)
    pdata = talos.create_data()
    perm = sim.dof_perm
    for _ in range(4):
        q, v = _random_state(talos, rng)
        sim.set_state(data, q, v)
        mujoco.mj_forward(sim.model, data)
        full = np.zeros((sim.model.nv, sim.model.nv))
        mujoco.mj_fullM(sim.model, data, full)
        m_mj = full[np.ix_(perm, perm)]
        t = sim.velocity_map(data)
        m_pin = pin.crba(talos.model, pdata, q)
        m_pin = np.triu(m_pin) + np.triu(m_pin, 1).T
        np.testing.assert_allclose(t.T @ m_mj @ t, m_pin, atol=1e-9)
        t_dot_v = np.zeros(talos.nv)
        t_dot_v[:3] = t[:3, :3] @ np.cross(v[3:6], v[:3])
        h_mj = t.T @ (data.qfrc_bias[perm] + m_mj @ t_dot_v)
        h_pin = pin.rnea(talos.model, pdata, q, v, np.zeros(talos.nv))
        np.testing.assert_allclose(h_mj, h_pin, atol=1e-8)
