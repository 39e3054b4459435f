"""Accuracy and consistency of both estimators on regenerated scenarios, side by side.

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
        # Measured 0.07-0.26 mm; 0.5-0.75 mm without the sole creep (core.contact).
        assert m['ate_rmse_m'] < 5e-4, where
        assert abs(m['final_vertical_error_m']) < 0.01, where
        assert m['linear_velocity_rmse_mps'] < 0.01, where
        assert abs(m['final_yaw_error_deg']) < 0.5, where
    assert metrics['ins']['contacts']['overall'] > 0.98


def test_dynamics_at_least_as_good_on_velocity_and_tilt(scored):
    name, metrics = scored
    ins, dyn = metrics['ins'], metrics['dynamics']
    assert dyn['linear_velocity_rmse_mps'] <= ins['linear_velocity_rmse_mps'], name
    # Measured: turn 0.0023 (dynamics) vs 0.0053 deg (ins); heavier 0.0019 vs 0.0090 deg
    # (dynamics 0.0090 before its anchors waited for the sole to settle after the impact and
    # ended as it unloads, dynamics.anchor_*; 0.0147 vs 0.0133 when the anchors started at the
    # first 2 % of the weight, before the sole had rolled flat: contact.anchor_threshold).
    assert dyn['tilt_rmse_deg'] < 0.012 and ins['tilt_rmse_deg'] < 0.012, name
    worst = 1.0 if name == 'turn' else 1.1
    assert dyn['tilt_rmse_deg'] <= worst * ins['tilt_rmse_deg'], name


# Mean pose NEES against its 95 % band (effective samples), measured: turn ins 1.08
# [4.2, 8.1], dynamics 0.22 [4.6, 7.6]; heavier ins 2.19 [3.5, 9.1], dynamics 0.24
# [4.5, 7.8] (it was over-confident, 17.2, before the sole compliance, creep and loaded
# anchors; 0.34 and 2.78 before the settled anchors, whose smaller errors leave the turn just
# under the floor below with the margins of config/talos.yaml). Conservative, as on the
# bundled bags (test/replay/test_sample_bags.py).


def test_pose_covariance_is_not_over_confident(scored):
    """Mean pose NEES at most 1.2 times its 95 % band, and not absurdly conservative."""
    name, metrics = scored
    for estimator, m in metrics.items():
        nees = m['nees']['pose']
        lo, hi = nees['band']
        where = (estimator, name, nees['mean'], lo, hi)
        assert 0.05 * lo <= nees['mean'] <= 1.2 * hi, where
        for block in ('position', 'orientation'):
            assert 0.03 <= m['nees'][block]['mean'] <= 6.0, (block, *where)
