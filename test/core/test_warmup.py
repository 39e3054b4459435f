"""The warm-up loads every per-tick kernel of an estimator before live data arrives.

Checked in a fresh interpreter: in the test session other tests have loaded the kernels.
"""

import json
import subprocess
import sys

import pytest

from ..conftest import CONFIG_DIR

KERNELS = {
    'ins': ('ins_kernels', ['propagate', 'prepare_joints', 'kinematics', 'stance_residual',
                            'kinematic_update', 'apply_correction']),
    'dynamics': ('dynamics_kernels', ['propagate_covariance', 'measure', 'fuse',
                                      'output_covariances']),
}
SCRIPT = '''
import json, sys
from humanoid_estimator.core import {module} as kernels
from humanoid_estimator.core.config import load_config
from humanoid_estimator.core.robot import RobotModel
from humanoid_estimator.core.warmup import warm_up
config = load_config(sys.argv[1])
names = {names!r}
before = {{n: len(getattr(kernels, n).signatures) for n in names}}
took = warm_up({estimator!r}, RobotModel(config), config)
after = {{n: len(getattr(kernels, n).signatures) for n in names}}
print(json.dumps({{'before': before, 'after': after, 'took': took}}))
'''


@pytest.mark.parametrize('name', sorted(KERNELS))
def test_warm_up_loads_every_update_kernel(name, tmp_path):
    module, names = KERNELS[name]
    out = subprocess.run(
        [sys.executable, '-c', SCRIPT.format(module=module, names=names, estimator=name),
         str(CONFIG_DIR / 'talos.yaml')], capture_output=True, text=True, timeout=300,
        check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert not any(result['before'].values())
    assert all(result['after'].values()), result['after']
