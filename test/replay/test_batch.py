import json

import pytest

from humanoid_estimator.cli import main
from humanoid_estimator.replay.batch import ensemble_nees
from humanoid_estimator.replay.metrics import chi2_band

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
    summary = json.loads((out / 'summary.json').read_text())
    rows = summary['runs']
    assert len(rows) == 4
    assert {r['overrides']['contact.min_dwell'] for r in rows} == {0.01, 0.02}
    for row in rows:
        assert row['ate_rmse_m'] < 0.01     # the first 2 s: at rest, then shifting weight
        report = json.loads(open(row['report']).read())
        assert report['estimates'] > 1000
    # One ensemble per swept value, over the two bags.
    ensembles = summary['ensemble_nees']
    assert [e['runs'] for e in ensembles] == [2, 2]
    assert {e['overrides']['contact.min_dwell'] for e in ensembles} == {0.01, 0.02}
    printed = capsys.readouterr().out
    assert '4 replays, 0 failed' in printed
    assert printed.count('ensemble pose NEES over 2 runs') == 2


def test_ensemble_nees_weights_runs_by_their_effective_samples():
    def row(mean, n_eff, **extra):
        return {'overrides': {'k': 1}, 'pose_nees_mean': mean,
                'pose_nees_effective_samples': n_eff, **extra}

    rows = [row(5.0, 10.0), row(7.0, 30.0), row(100.0, 5.0, error='bag not found'),
            {**row(50.0, 5.0), 'overrides': {'k': 2}}]     # a setting with one run: left out
    (e,) = ensemble_nees(rows)
    assert e['runs'] == 2 and e['overrides'] == {'k': 1}
    assert e['mean'] == pytest.approx(6.5)
    assert e['band'] == pytest.approx(list(chi2_band(40.0, 6)))
    assert e['band'][0] < 6.0 < e['band'][1] and e['verdict'] == 'consistent'
    # Forty runs of 2.0 (far below 6 dof): the band of their 400 samples excludes them.
    (low,) = ensemble_nees([row(2.0, 10.0) for _ in range(40)])
    assert low['verdict'].startswith('under-confident')


def test_batch_rejects_a_bad_sweep_before_starting(tmp_path, short_bags, capsys):
    status = main(['batch', str(short_bags[0]), '--config', str(CONFIG_DIR / 'talos.yaml'),
                   '--out', str(tmp_path), '--set', 'contact.min_dwell=-1'])
    assert status == 2
    assert "contact.min_dwell" in capsys.readouterr().err
