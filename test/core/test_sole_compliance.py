"""The sole compliance model (core.contact.SoleCompliance) and what it buys both estimators.

The simulated Talos' soles tilt under their torque: a regression of the true sole tilt
(from the true base pose and joints) on the measured sole torque over the loaded part of
every stance of a walk gives -2.0e-5 rad/(N m) about x and -7.6e-6 about y (correlation
0.9-0.99), and the soles so corrected stay level within 0.01 mrad, where uncorrected they rock
by 0.2-0.3 mrad within a stance. Measured on the bundled bags (config/talos.yaml), tilt RMSE
without / with the model: ins walk 0.0085 / 0.0059 deg, dynamics sway 0.0042 / 0.0018 deg.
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

RIGID = {'contact.sole_roll_compliance': 0.0, 'contact.sole_pitch_compliance': 0.0}
STILL = {'contact.sole_creep': 0.0, 'contact.sole_twist_creep': 0.0}


def test_patch_is_the_sole_turned_back_by_its_torque(talos_config):
    comp = SoleCompliance(talos_config)
    assert comp.enabled
    cx, cy = (talos_config[f'contact.sole_{axis}_compliance'] for axis in ('roll', 'pitch'))
    np.testing.assert_array_equal(comp.patch_from_sole('left'), np.eye(3))
    tau = np.array([12.0, -30.0, 4.0])
    comp.set_torque('left', tau)
    # The loaded side sinks: the sole is at R_patch exp3(-c tau), so R_patch = R_sole exp3(c tau).
    np.testing.assert_allclose(comp.patch_from_sole('left'),
                               pin.exp3(np.array([cx * 12.0, -cy * 30.0, 0.0])), atol=1e-15)
    np.testing.assert_array_equal(comp.patch_from_sole('right'), np.eye(3))
    comp.reset()
    np.testing.assert_array_equal(comp.patch_from_sole('left'), np.eye(3))
    assert not SoleCompliance(talos_config.replace(**RIGID)).enabled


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


@pytest.mark.parametrize(('estimator', 'bag', 'gain'), [('ins', 'walk', 0.85),
                                                        ('dynamics', 'sway', 0.7)])
def test_the_model_lowers_the_tilt_error(talos_config, talos, estimator, bag, gain):
    if not (BAG_DIR / bag).is_dir():
        pytest.skip(f'bags/{bag} is not in the checkout')
    tilt = {}
    for name, config in (('compliant', talos_config), ('rigid', talos_config.replace(**RIGID))):
        m = run_bag(BAG_DIR / bag, config, estimator, robot=talos).metrics
        tilt[name] = m['tilt_rmse_deg']
    # Measured: ins 0.0059 / 0.0085 (0.69), dynamics 0.0018 / 0.0042 (0.43). A model with the
    # wrong sign makes it worse than rigid (ins: 0.0148 with 5e-4 rad of rotation noise).
    assert tilt['compliant'] < gain * tilt['rigid'], tilt
