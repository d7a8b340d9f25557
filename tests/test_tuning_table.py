"""scripts/tuning_table.py: tuning tables generated from run folders, tuning seeds only."""
import json
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / 'scripts'))
import tuning_table  # noqa: E402


def _run(folder, seed, setting, final):
    folder.mkdir(parents=True)
    (folder / 'summary.json').write_text(json.dumps({
        'task': 'swingup2', 'seed': seed, 'parameters': {'initial_heights': setting},
        'final_greedy_return': final, 'best_greedy_return': final + 0.5,
        'worst_of_last_10': final - 1.0, 'final_fraction_of_optimum': -12.0 / final}))
    return folder


def test_runs_group_by_setting_with_mean_spread_and_worst(tmp_path):
    folders = [_run(tmp_path / 'a', 100, 'bounds', -14.0), _run(tmp_path / 'b', 101, 'bounds', -16.0),
               _run(tmp_path / 'c', 100, 'full', -13.0)]
    out = tmp_path / 'docs' / 'table.md'
    assert tuning_table.main([*map(str, folders), '--by', 'initial_heights', '--out', str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0].startswith('Written by `python scripts/tuning_table.py ')
    bounds = next(line for line in lines if '| bounds |' in line)
    assert '| 100 101 |' in bounds and '-15.000 ± 1.414' in bounds and '| 0.750 |' in bounds
    assert '| 100 |' in next(line for line in lines if '| full |' in line)


def test_a_run_on_a_report_seed_is_refused(tmp_path):
    with pytest.raises(SystemExit, match='seed 1000 is not a tuning seed'):
        tuning_table.main([str(_run(tmp_path / 'a', 1000, 'bounds', -14.0))])
