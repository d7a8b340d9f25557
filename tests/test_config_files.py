"""The task parameter files in config/: every name is one a node declares, every value valid."""
import pathlib

import pytest
import yaml

from mt_executor.tasks import make_task, task_parameters
from mt_learner.config import LearnerConfig
from mt_learner.config import PARAMETER_FIELDS as LEARNER_PARAMETERS
from mt_learner.starts import Starts
from mt_sim.robots import robot_from_parameters

CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'config'
FILES = sorted(CONFIG.glob('*.yaml'))
SIM = {'num_envs', 'mode', 'substeps', 'joint_state_env', 'republish_period', 'link_length',
       'link_mass', 'link_com', 'link_inertia', 'joint_lower', 'joint_upper'}
EXECUTOR = {'max_batches', 'first_batch', 'wait_for_policy', 'policy_timeout', 'policy_file',
            'rollout_dir'}


def test_every_task_has_a_file():
    assert [p.stem for p in FILES] == ['balance2', 'balance2_random', 'swingup1', 'swingup1_random',
                                      'swingup2', 'swingup2_random']


@pytest.mark.parametrize('path', FILES, ids=lambda p: p.stem)
def test_names_are_declared_and_values_valid(path):
    params = yaml.safe_load(path.read_text())
    common = params['/**']['ros__parameters']
    assert common['task'] == path.stem
    task_names = set(task_parameters(path.stem))
    assert set(common) - {'task', 'seed'} <= task_names, 'unknown shared parameter'
    make_task(path.stem, **{k: v for k, v in common.items() if k in task_names})
    sim = params['mt_sim']['ros__parameters']
    assert set(sim) <= SIM
    robot_from_parameters(common['robot'], {**common, **sim})
    assert set(params['mt_executor']['ros__parameters']) <= EXECUTOR
    learner = params['mt_learner']['ros__parameters']
    assert set(learner) <= set(LEARNER_PARAMETERS) | {'keep_policy_every'}
    config = LearnerConfig(**{k: v for k, v in learner.items() if k in LEARNER_PARAMETERS})
    assert Starts.of(config).choosing_batches <= \
        params['mt_executor']['ros__parameters']['max_batches'], \
        'the run must reach the choice among its independent starts'


@pytest.mark.parametrize('path', FILES, ids=lambda p: p.stem)
def test_lines_fit_100_characters_and_every_value_says_what_it_is(path):
    for number, line in enumerate(path.read_text().splitlines(), 1):
        assert len(line) <= 100, f'{path.name}:{number} has {len(line)} characters'
        if ':' in line and not line.lstrip().startswith('#') and \
                not line.rstrip().endswith(':') and 'task:' not in line:
            assert '#' in line, f'{path.name}:{number}: a value without its meaning'


#: learner settings a file keeps at their default: the summary names the kernel, and
#: scripts/reproduce.py names swingup1's runs by the file's lam and n_min
KEPT_AT_DEFAULT = {'kernel'}
KEPT_IN = {'swingup1': {'lam', 'n_min'}}


@pytest.mark.parametrize('path', FILES, ids=lambda p: p.stem)
def test_learner_settings_are_only_those_that_differ_from_the_defaults(path):
    learner = yaml.safe_load(path.read_text())['mt_learner']['ros__parameters']
    defaults = LearnerConfig()
    kept = KEPT_AT_DEFAULT | KEPT_IN.get(path.stem, set())
    same = [name for name, value in learner.items() if name in LEARNER_PARAMETERS
            and name not in kept and LearnerConfig(**{name: value}) == defaults]
    assert same == [], f'{path.name} repeats the defaults of {same}'
