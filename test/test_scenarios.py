"""Accuracy of both estimators on regenerated scenarios, side by side (issues 3 and 4).

The bundled bags are scored in test/core and test/replay; here the simulator regenerates two
scenarios the estimators were not tuned on: a curved walk (45 deg of yaw) and a straight walk of
a robot whose link masses and inertias are 5 % larger than the URDF the estimators use.
"""

import pytest

from humanoid_estimator.replay.run import run_bag
from humanoid_estimator.sim.cli import main as sim_main

SCENARIOS = {
    'turn': ['turn', '--turn-angle', '45', '--steps', '6', '--seed', '4'],
    'heavier': ['walk', '--mass-scale', '1.05', '--steps', '6', '--seed', '5'],
}


@pytest.fixture(scope='module', params=sorted(SCENARIOS))
def scored(request, tmp_path_factory, talos_config, talos):
    bag = tmp_path_factory.mktemp(request.param) / request.param
    assert sim_main([*SCENARIOS[request.param], '--out', str(bag)]) == 0
    return request.param, {name: run_bag(bag, talos_config, name, robot=talos).metrics
                           for name in ('ins', 'dynamics')}


def test_both_estimators_meet_the_targets(scored):
    name, metrics = scored
    for estimator, m in metrics.items():
        where = f'{estimator} on {name}'
        assert m['distance_m'] > 0.7, where
        assert m['final_horizontal_drift_percent'] < 1.0, where
        assert m['tilt_rmse_deg'] < 0.3, where
        assert abs(m['final_vertical_error_m']) < 0.01, where
        assert m['linear_velocity_rmse_mps'] < 0.01, where
        assert abs(m['final_yaw_error_deg']) < 0.5, where
    assert metrics['ins']['contacts']['overall'] > 0.98


def test_dynamics_at_least_as_good_on_velocity_and_tilt_below_0_1_deg(scored):
    name, metrics = scored
    ins, dyn = metrics['ins'], metrics['dynamics']
    assert dyn['linear_velocity_rmse_mps'] <= ins['linear_velocity_rmse_mps'], name
    # Tilt: both stay under 0.1 deg; ins is the better of the two here (0.02-0.03 vs 0.07 deg
    # measured): its flat-ground prior at touchdown is information the dynamics EKF lacks.
    assert dyn['tilt_rmse_deg'] < 0.1 and ins['tilt_rmse_deg'] < 0.1, name

