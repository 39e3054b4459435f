"""``ros2 run`` for real: build the package with colcon in a temporary workspace and run it.

``ros2 run humanoid_estimator estimator_node`` executes
``install/humanoid_estimator/lib/humanoid_estimator/estimator_node`` (setup.cfg's script_dir);
this test builds a copy of the package with colcon, sources ``install/setup.bash`` and starts
that file against a short bag, checking that it imports the installed copy and publishes.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from humanoid_estimator import bags

from ..conftest import ROOT
from ..replay.synth import write_standing_bag
from .conftest import SENSOR_TOPICS, wait_until_drained

PACKAGE_FILES = ('setup.py', 'setup.cfg', 'package.xml', 'resource', 'config',
                 'humanoid_estimator')
COLCON = shutil.which('colcon', path=str(Path(sys.executable).parent))


@pytest.mark.skipif(COLCON is None, reason='colcon-common-extensions is not installed')
def test_colcon_built_estimator_node_runs(tmp_path, procs, talos):
    ws = tmp_path / 'ws'
    src = ws / 'src' / 'humanoid_estimator'
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns('__pycache__'))
        else:
            shutil.copy2(path, src / name)
    env_path = f'{Path(sys.executable).parent}:/usr/bin:/bin'
    build = subprocess.run([COLCON, 'build', '--base-paths', 'src'], cwd=ws, timeout=300,
                           capture_output=True, text=True, env={'PATH': env_path,
                                                                'HOME': str(tmp_path)})
    assert build.returncode == 0, build.stdout + build.stderr
    exe = ws / 'install/humanoid_estimator/lib/humanoid_estimator/estimator_node'
    config = ws / 'install/humanoid_estimator/share/humanoid_estimator/config/talos.yaml'
    assert exe.is_file() and config.is_file()

    where = subprocess.run(
        ['bash', '-c', f'source install/setup.bash && {sys.executable} -c "import '
         'humanoid_estimator.ros.node as n; print(n.__file__)"'],
        cwd=ws, timeout=60, capture_output=True, text=True)
    assert where.returncode == 0, where.stderr
    assert where.stdout.strip().startswith(str(ws / 'install')), where.stdout

    bag = write_standing_bag(tmp_path / 'stand', talos, duration=1.0)
    # Reliable keep-all inputs: a busy machine delays the node instead of dropping samples.
    node = procs.start('ros2_run', ['bash', '-c', f'source install/setup.bash && exec {exe} '
                                    f'--ros-args --params-file {config} -p '
                                    'qos.reliability:=reliable -p qos.history:=keep_all'], cwd=ws)
    node.wait_for('ready', 60)
    out = tmp_path / 'out'
    rec = procs.recorder(out, ['/estimator/odom'])
    rec.wait_for('recording /estimator/odom', 30)
    time.sleep(0.5)
    assert procs.play(bag, '--topics', *SENSOR_TOPICS, '--qos-history', 'keep_all').wait(60) == 0
    wait_until_drained(node)
    time.sleep(0.5)
    assert rec.stop() == 0
    assert node.stop() == 0
    assert 'Traceback' not in node.output()
    n = sum(1 for _ in bags.read_messages(out, ['/estimator/odom'], raw=['/estimator/odom']))
    assert n >= 0.99 * 0.8 * 500   # 1 s at 500 Hz less the 0.2 s initialisation
