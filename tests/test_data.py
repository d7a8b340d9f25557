"""The learner's input contract (mt_learner.data): TemplateData, TemplateSpec, validation."""
import numpy as np
import pytest

from mt_learner.data import TemplateData, TemplateSpec, validate_datasets


def _spec(ds=2, k=1, name='m'):
    return TemplateSpec(name, ds, -np.ones(k), np.ones(k), np.zeros(k), np.ones(k),
                        np.ones(ds))


def _data(n=4):
    allowed = np.zeros((n, 2), bool)
    allowed[:2, 1] = True
    return TemplateData(np.zeros((n, 2)), np.zeros((n, 1)), np.zeros(n), np.ones(n),
                        ~allowed.any(axis=1), allowed, {1: np.zeros((n, 3))})


def test_valid_data_passes_and_is_copied_clean():
    specs = [_spec(), _spec(3, 2, 'b')]
    d = _data()
    d.next_states[1][2:] = np.nan            # rows that do not allow template 1: never read
    out = validate_datasets([d, TemplateData.empty(specs[1], 2)], specs)
    assert np.all(np.isfinite(out[0].next_states[1]))
    assert len(out[1]) == 0
    assert len(out[0].tail(3)) == 3 and len(out[0].tail(10)) == 4


@pytest.mark.parametrize('change, message', [
    (lambda d: setattr(d, 'states', np.zeros((4, 3))), 'states has shape'),
    (lambda d: d.rewards.__setitem__(0, np.nan), 'non-finite'),
    (lambda d: setattr(d, 'durations', -np.ones(4)), 'durations'),
    (lambda d: setattr(d, 'terminal', np.zeros(4)), 'bool array'),
    (lambda d: setattr(d, 'terminal', np.zeros(4, bool)), 'not terminal but allow no'),
    (lambda d: d.next_states.pop(1), 'no entry 1'),
    (lambda d: d.next_states[1].__setitem__((0, 0), np.inf), 'non-finite in rows'),
    (lambda d: d.next_states.__setitem__(1, np.zeros((4, 2))), r'\(4, 3\)'),
])
def test_malformed_data_raises(change, message):
    d = _data()
    change(d)
    with pytest.raises(ValueError, match=message):
        validate_datasets([d, TemplateData.empty(_spec(3, 2), 2)], [_spec(), _spec(3, 2)])


def test_wrong_number_of_datasets_raises():
    with pytest.raises(ValueError, match='one TemplateData per template'):
        validate_datasets([_data()], [_spec(), _spec(3, 2)])


@pytest.mark.parametrize('kwargs, message', [
    (dict(param_upper=[-2.0]), 'swap'),
    (dict(init_mean=[0.0, 0.0]), 'init_mean'),
    (dict(state_scale=[1.0]), 'state_scale'),
    (dict(state_scale=[1.0, 0.0]), 'state_scale'),
    (dict(init_std=[-1.0]), 'init_std'),
    (dict(state_dim=0), 'state_dim'),
])
def test_malformed_spec_raises(kwargs, message):
    base = dict(name='m', state_dim=2, param_lower=[-1.0], param_upper=[1.0], init_mean=[0.0],
                init_std=[1.0], state_scale=[1.0, 1.0])
    base.update(kwargs)
    with pytest.raises(ValueError, match=message):
        TemplateSpec(**base)
