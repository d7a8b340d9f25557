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
