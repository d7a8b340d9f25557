"""Learner hyper-parameters (mt_learner.config): validation, presets, bandwidths."""
import numpy as np
import pytest

from mt_learner.config import LearnerConfig


@pytest.mark.parametrize('kwargs, message', [
    (dict(kernel='rbf'), 'kernel'), (dict(weighting='greedy'), 'weighting'),
    (dict(beta=0.0), 'beta'), (dict(n_min=1), 'n_min'), (dict(m_opt=0), 'm_opt'),
    (dict(n_opt=1.5), 'n_opt'), (dict(gauss_cutoff=1.0), 'gauss_cutoff'),
    (dict(gauss_bandwidth=[[30.0, -3.0]]), 'gauss_bandwidth'), (dict(lam=-1.0), 'lam'),
    (dict(tree_target='leaf'), 'tree_target'), (dict(ridge=np.nan), 'ridge'),
    (dict(interpolate=1), 'interpolate'), (dict(cov_floor=2.0), 'cov_floor'),
    (dict(independent_starts=0), 'independent_starts'), (dict(start_batches=1), 'start_batches'),
])
def test_bad_config_raises(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LearnerConfig(**kwargs)


def test_config_presets_and_bandwidth():
    flat = LearnerConfig.flat()
    assert (flat.kernel, flat.weighting, flat.tau) == ('gauss', 'tau', 4.0)
    c = LearnerConfig(kernel='gauss', gauss_bandwidth=[[30.0, 3.0], None])
    np.testing.assert_allclose(c.bandwidth_scale(0, [9.0, 9.0]), 1 / np.sqrt([30.0, 3.0]))
    np.testing.assert_allclose(c.bandwidth_scale(1, [0.5, 0.5]), [0.5, 0.5])
    assert LearnerConfig().replace(n_opt=5).n_opt == 5
    assert isinstance(LearnerConfig().to_dict()['kernel'], str)

