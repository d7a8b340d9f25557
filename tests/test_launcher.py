"""run_graph.py's parameter handling, without starting nodes."""
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'scripts'))

import run_graph  # noqa: E402
from mt_learner.config import config_from_parameters  # noqa: E402


def learner_config(argv, tmp_path):
    params = run_graph.build_parameters(run_graph.parse_args(argv), tmp_path)
    flat = run_graph._flat_parameters(params)
    return config_from_parameters(flat, bool(flat['flat']), flat['beta'])


def test_flat_gets_flat_lawer_settings_whatever_the_task_file_says(tmp_path):
    # config/swingup1.yaml's learner section asks for the tree kernel and interpolation
    mt = learner_config(['swingup1'], tmp_path)
    assert mt.kernel == 'tree' and mt.interpolate and mt.weighting == 'optimized'
    flat = learner_config(['swingup1', '--flat'], tmp_path)
    assert flat.kernel == 'gauss' and flat.weighting == 'tau' and flat.tau == 4.0
    assert not flat.interpolate


def test_explicit_choices_still_win_over_the_flat_settings(tmp_path):
    cfg = learner_config(['swingup1', '--flat', '--kernel', 'tree', '--set', 'n_min=5'],
                         tmp_path)
    assert cfg.kernel == 'tree' and cfg.n_min == 5 and cfg.weighting == 'tau'


def test_any_learner_setting_can_be_set_even_if_the_task_file_does_not_list_it(tmp_path):
    cfg = learner_config(['swingup1', '--set', 'warm_start=false', '--set', 'n_opt=1000',
                          '--set', 'eta=2'], tmp_path)
    assert cfg.warm_start is False and cfg.n_opt == 1000 and cfg.eta == 2.0
