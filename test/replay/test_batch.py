import json

import pytest

from humanoid_estimator.cli import main

from ..conftest import BAG_DIR, CONFIG_DIR, head_of_bag


@pytest.fixture(scope='module')
def short_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp('bags')
    out = []
    for name in ('walk', 'sway'):
        head_of_bag(BAG_DIR / name, root / name, 2.0)
        out.append(root / name)
    return out


def test_batch_runs_bags_and_a_sweep_in_parallel(tmp_path, short_bags, capsys):
    out = tmp_path / 'reports'
    status = main(['batch', *map(str, short_bags), '--config', str(CONFIG_DIR / 'talos.yaml'),
                   '--out', str(out), '--jobs', '2', '--set', 'contact.min_dwell=0.01,0.02'])
    assert status == 0
    rows = json.loads((out / 'summary.json').read_text())
    assert len(rows) == 4
    assert {r['overrides']['contact.min_dwell'] for r in rows} == {0.01, 0.02}
    for row in rows:
        assert row['ate_rmse_m'] < 0.01     # the first 2 s: at rest, then shifting weight
        report = json.loads(open(row['report']).read())
        assert report['estimates'] > 1000
    assert '4 replays, 0 failed' in capsys.readouterr().out


def test_batch_rejects_a_bad_sweep_before_starting(tmp_path, short_bags, capsys):
    status = main(['batch', str(short_bags[0]), '--config', str(CONFIG_DIR / 'talos.yaml'),
                   '--out', str(tmp_path), '--set', 'contact.min_dwell=-1'])
    assert status == 2
    assert "contact.min_dwell" in capsys.readouterr().err
