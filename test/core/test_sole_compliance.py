"""The sole model (core.contact.SoleCompliance: compliance, sinking and creep) and what it buys.

The simulated Talos' soles tilt under their torque: a regression of the true sole tilt
(from the true base pose and joints) on the measured sole torque over the loaded part of
every stance of a walk gives -2.0e-5 rad/(N m) about x and -7.6e-6 about y (correlation
0.9-0.99), and the soles so corrected stay level within 0.01 mrad, where uncorrected they rock
by 0.2-0.3 mrad within a stance. Measured on the bundled bags (config/talos.yaml), tilt RMSE
without / with the model: ins walk 0.0082 / 0.0054 deg, dynamics sway 0.0042 / 0.0017 deg.

They sink, too: the true sole height falls by 8.9e-8 m/N times the normal force (correlation
-1.00, about 80 um under the robot's weight); modelled, the height RMSE of the bundled walk
falls from 0.035 to 0.015 mm (ins), and of the sway from 0.011 to 0.002 mm (dynamics).

They also creep: the sole velocity is -3.13e-5 (m/s)/N times the tangential ground force and its
yaw rate -1.94e-3 (rad/s)/(N m) times the torque about the normal (correlation -1.00). ATE on the
bundled bags without / with the creep: ins walk 0.61 / 0.10 mm, dynamics sway 0.10 / 0.05 mm.
"""

import math

import numpy as np
import pinocchio as pin
import pytest

from humanoid_estimator.core.contact import SoleCompliance
from humanoid_estimator.core.ins import InsEstimator
from humanoid_estimator.core.measurements import WrenchSample
from humanoid_estimator.replay.run import run_bag

from ..conftest import BAG_DIR

RIGID = {'contact.sole_roll_compliance': 0.0, 'contact.sole_pitch_compliance': 0.0,
         'contact.sole_normal_compliance': 0.0}
STILL = {'contact.sole_creep': 0.0, 'contact.sole_twist_creep': 0.0}
FIRM = {'contact.sole_normal_compliance': 0.0}


def test_patch_is_the_sole_turned_back_by_its_torque(talos_config):
    comp = SoleCompliance(talos_config)
    assert comp.enabled
    cx, cy = (talos_config[f'contact.sole_{axis}_compliance'] for axis in ('roll', 'pitch'))
    np.testing.assert_array_equal(comp.patch_from_sole('left'), np.eye(3))
    tau = np.array([12.0, -30.0, 4.0])
    comp.set_wrench('left', np.zeros(3), tau)
    # The loaded side sinks: the sole is at R_patch exp3(-c tau), so R_patch = R_sole exp3(c tau).
    np.testing.assert_allclose(comp.patch_from_sole('left'),
                               pin.exp3(np.array([cx * 12.0, -cy * 30.0, 0.0])), atol=1e-15)
    np.testing.assert_array_equal(comp.patch_from_sole('right'), np.eye(3))
    comp.reset()
    np.testing.assert_array_equal(comp.patch_from_sole('left'), np.eye(3))
    assert not SoleCompliance(talos_config.replace(**RIGID)).enabled


def test_patch_is_above_the_sole_by_its_sinking(talos_config):
    comp = SoleCompliance(talos_config)
    c_n = talos_config['contact.sole_normal_compliance']
    assert c_n > 0.0
    tau = np.array([12.0, -30.0, 4.0])
    comp.set_wrench('right', np.array([20.0, -5.0, 700.0]), tau)
    np.testing.assert_array_equal(comp.patch_se3('right').translation, [0.0, 0.0, 700.0 * c_n])
    np.testing.assert_array_equal(comp.patch_se3('left').translation, np.zeros(3))
    # patch = sole * X: the surface is c_n f_n up the sole's normal, however the sole is turned.
    sole = pin.SE3(pin.exp3(np.array([0.1, -0.2, 0.7])), np.array([0.3, -0.1, 0.02]))
    patch = sole * comp.patch_se3('right')
    np.testing.assert_allclose(patch.translation,
                               sole.translation + 700.0 * c_n * sole.rotation[:, 2], atol=1e-15)
    np.testing.assert_allclose(patch.rotation, sole.rotation @ comp.patch_from_sole('right'),
                               atol=1e-15)
    # A negative reading (a sole pulled off the ground) does not lift the sole out of it.
    comp.set_wrench('right', np.array([0.0, 0.0, -15.0]), tau)
    np.testing.assert_array_equal(comp.patch_se3('right').translation, np.zeros(3))
    comp.set_wrench('right', np.array([0.0, 0.0, 700.0]), tau)
    comp.reset()
    np.testing.assert_array_equal(comp.patch_se3('right').translation, np.zeros(3))


def test_creep_is_the_viscous_slide_of_the_sole(talos_config):
    comp = SoleCompliance(talos_config)
    assert comp.creep_enabled
    k, k_z = talos_config['contact.sole_creep'], talos_config['contact.sole_twist_creep']
    comp.set_wrench('right', np.array([20.0, -5.0, 700.0]), np.array([3.0, -8.0, 0.5]))
    np.testing.assert_allclose(comp.creep('right'),
                               [-20.0 * k, 5.0 * k, 0.0, 0.0, 0.0, -0.5 * k_z], rtol=1e-15)
    np.testing.assert_array_equal(comp.creep('left'), np.zeros(6))
    comp.reset()
    np.testing.assert_array_equal(comp.creep('right'), np.zeros(6))
    assert not SoleCompliance(talos_config.replace(**STILL)).creep_enabled


def test_ins_rejects_a_non_finite_torque_when_it_uses_the_torque(talos_config, talos):
    est = InsEstimator(talos, talos_config)
    est.process_wrench(WrenchSample(0.0, 'left', np.array([0.0, 0.0, 400.0]),
                                    np.array([math.nan, 0.0, 0.0])))
    assert est.stats.rejected['wrench_input'] == 1
    np.testing.assert_array_equal(est.compliance.patch_from_sole('left'), np.eye(3))
    rigid = InsEstimator(talos, talos_config.replace(**RIGID, **STILL))
    rigid.process_wrench(WrenchSample(0.0, 'left', np.array([0.0, 0.0, 400.0]),
                                      np.array([math.nan, 0.0, 0.0])))
    assert rigid.stats.rejected['wrench_input'] == 0     # the torque is not read then


# (what the model is switched off with, the metric, estimator, bag, largest ratio on/off).
# Measured: compliance, tilt: ins 0.0054 / 0.0082 deg (0.66), dynamics 0.0017 / 0.0042
# (0.40); a compliance of the wrong sign makes it worse than rigid (ins: 0.0148 with 5e-4 rad
# of rotation noise). Creep, ATE: ins 0.10 / 0.61 mm (0.16), dynamics 0.050 / 0.103 mm (0.49).
# Sinking, height RMSE: ins walk 0.014 / 0.023 mm (0.62; 0.015 / 0.035 before the initial tilt
# was linearised about the level soles, ins.level_soles, which took 10 um off the rigid sole's
# error), dynamics sway 0.002 / 0.011 mm (0.18).
GAINS = [(RIGID, 'tilt_rmse_deg', 'ins', 'walk', 0.85),
         (RIGID, 'tilt_rmse_deg', 'dynamics', 'sway', 0.7),
         (STILL, 'ate_rmse_m', 'ins', 'walk', 0.4),
         (STILL, 'ate_rmse_m', 'dynamics', 'sway', 0.75),
         (FIRM, 'height_rmse_m', 'ins', 'walk', 0.75),
         (FIRM, 'height_rmse_m', 'dynamics', 'sway', 0.4)]


@pytest.mark.parametrize(('off', 'metric', 'estimator', 'bag', 'gain'), GAINS)
def test_the_sole_model_lowers_the_error(talos_config, talos, off, metric, estimator, bag, gain):
    if not (BAG_DIR / bag).is_dir():
        pytest.skip(f'bags/{bag} is not in the checkout')
    on, without = (run_bag(BAG_DIR / bag, config, estimator, robot=talos).metrics[metric]
                   for config in (talos_config, talos_config.replace(**off)))
    assert on < gain * without, (metric, on, without)
