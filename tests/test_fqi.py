"""SMDP fitted Q-iteration over templates (mt_learner.fqi, Eq. 4)."""
import numpy as np
import pytest

from mt_learner.config import LearnerConfig
from mt_learner.data import TemplateData, TemplateSpec, validate_datasets
from mt_learner.fqi import (NextStateQueries, dataset_targets, fitted_q_iteration,
                            smdp_targets)
from mt_learner.lawer import TemplateLAWER
from mt_learner.learning import learn

BETA = 0.2


def test_targets_discount_by_duration_and_mask_terminals():
    r = np.array([1.0, 1.0, 1.0])
    d = np.array([0.5, 2.0, 2.0])
    v = np.array([10.0, 10.0, 10.0])
    term = np.array([False, False, True])
    np.testing.assert_allclose(smdp_targets(r, d, term, v, BETA),
                               [1 + np.exp(-0.1) * 10, 1 + np.exp(-0.4) * 10, 1.0])


def _spec(name, ds, k=1):
    return TemplateSpec(name, ds, -np.ones(k), np.ones(k), np.zeros(k), 0.5 * np.ones(k),
                        0.2 * np.ones(ds))


def test_next_state_value_is_the_max_over_allowed_templates():
    n = 4
    allowed = np.array([[1, 1, 0], [1, 0, 0], [0, 0, 1], [0, 0, 0]], bool)
    data = [TemplateData(np.zeros((n, 1)), np.zeros((n, 1)), np.zeros(n), np.ones(n),
                         np.array([0, 0, 0, 1], bool), allowed,
                         {0: np.full((n, 1), 1.0), 1: np.full((n, 2), 2.0),
                          2: np.full((n, 1), 3.0)})]
    data += [TemplateData.empty(_spec('b', 2), 3), TemplateData.empty(_spec('c', 1), 3)]
    specs = [_spec('a', 1), _spec('b', 2), _spec('c', 1)]
    data = validate_datasets(data, specs)
    fns = [lambda q, s: s[:, 0] * 10, lambda q, s: s[:, 0] * 100, None]   # template 2: no data
    v = NextStateQueries(data).max_over_templates(fns, unexplored=-7.0)[0]
    np.testing.assert_allclose(v, [200.0, 10.0, -7.0, 0.0])


def test_two_iterations_propagate_value_with_the_duration_discount():
    # chain m0 -> m1 -> end with linear values, which local *linear* regression fits exactly:
    # V1(x) = -x (terminal), V0(x) = -1 + exp(-beta d0) V1(x)
    rng = np.random.default_rng(0)
    n, d0 = 200, 2.0
    x = rng.uniform(-1, 1, (n, 1))
    theta = np.zeros((n, 1))
    a0 = np.zeros((n, 2), bool)
    a0[:, 1] = True
    data = [TemplateData(x, theta, -np.ones(n), np.full(n, d0), np.zeros(n, bool), a0,
                         {1: x.copy()}),
            TemplateData(x, theta, -x[:, 0], np.ones(n), np.ones(n, bool),
                         np.zeros((n, 2), bool), {})]
    specs = [_spec('m0', 1), _spec('m1', 1)]
    data = validate_datasets(data, specs)
    models = [TemplateLAWER(kernel='gauss', ridge=0.0, n_opt=50, n_opt_exp=0)
              for _ in specs]
    _, targets = fitted_q_iteration(data, [s.state_scale for s in specs], models, BETA, 2)
    np.testing.assert_allclose(targets[1], -x[:, 0])
    np.testing.assert_allclose(targets[0], -1 + np.exp(-BETA * d0) * -x[:, 0], atol=1e-8)
    np.testing.assert_allclose(models[0].values_, targets[0], atol=1e-8)


def windup_strike(n_episodes, windup_duration, seed=0):
    """Three templates; the best sequence depends on the duration discount.

    m0 "wind-up" (state [x]): r = -0.5 - (theta - 0.2)^2, runs ``windup_duration`` s, then
        m1 or m2 may follow; m1 sees the flag 1 in its state [x, flag].
    m1 "strike" (state [x, flag]): r = 2 flag - 0.5 - (theta + 0.3)^2, terminal.
    m2 "stop" (state [x]): r = 0, terminal.
    At the start all three are allowed. m1 pays only when it follows m0, so the best
    sequence is m0 -> m1 (value -0.5 + 1.5 exp(-beta d)) when that is > 0, else m2.
    """
    rng = np.random.default_rng(seed)
    rows = {0: [], 1: [], 2: []}
    for _ in range(n_episodes):
        x = rng.uniform(0, 1)
        first = rng.integers(0, 3)
        if first == 0:
            th = rng.uniform(-1, 1)
            rows[0].append(([x], [th], -0.5 - (th - 0.2) ** 2, windup_duration, False,
                            [False, True, True], {1: [x, 1.0], 2: [x]}))
            second = rng.integers(1, 3)
        else:
            second = first
        flag = 1.0 if first == 0 else 0.0
        if second == 1:
            th = rng.uniform(-1, 1)
            rows[1].append(([x, flag], [th], 2 * flag - 0.5 - (th + 0.3) ** 2,
                            rng.uniform(0.5, 1.0), True, [False] * 3, {}))
        else:
            rows[2].append(([x], [rng.uniform(-1, 1)], 0.0, 0.5, True, [False] * 3, {}))
    specs = [TemplateSpec('windup', 1, [-1.], [1.], [0.], [0.5], [0.2]),
             TemplateSpec('strike', 2, [-1.], [1.], [0.], [0.5], [0.2, 0.2]),
             TemplateSpec('stop', 1, [-1.], [1.], [0.], [0.5], [0.2])]
    data = []
    for p in range(3):
        r = rows[p]
        nxt = {q: np.array([row[6].get(q, [0.0] * specs[q].state_dim) for row in r])
               for q in (1, 2) if any(q in row[6] for row in r)}
        data.append(TemplateData(np.array([row[0] for row in r]),
                                 np.array([row[1] for row in r]),
                                 np.array([row[2] for row in r]), np.array([row[3] for row in r]),
                                 np.array([row[4] for row in r]),
                                 np.array([row[5] for row in r]), nxt))
    return data, specs


@pytest.mark.parametrize('kernel', ['tree', 'gauss'])
def test_learner_finds_the_sequence_that_pays(kernel):
    data, specs = windup_strike(900, windup_duration=1.0)
    config = LearnerConfig(kernel=kernel, fqi_iterations=3, n_opt=200, n_trees=40)
    policy = learn(data, specs, config, seed=0)
    x = np.linspace(0.1, 0.9, 9)[:, None]
    start = {0: x, 1: np.column_stack([x, np.zeros_like(x)]), 2: x}
    t, _ = policy.select(start, np.ones((9, 3), bool), np.ones(9, bool),
                         np.random.default_rng(0))
    assert np.all(t == 0), 'greedy start must be the wind-up'
    after = {1: np.column_stack([x, np.ones_like(x)]), 2: x}
    allowed = np.zeros((9, 3), bool)
    allowed[:, 1:] = True
    t, params = policy.select(after, allowed, np.ones(9, bool), np.random.default_rng(0))
    assert np.all(t == 1), 'after the wind-up, strike'
    # theta* = -0.3; uniform random parameters would be off by 0.6 on average. The tree
    # kernel's neighbourhoods hold ~n_min/2 samples, so with eta = 1 mu averages the best
    # ~quarter of them: less precise than the Gaussian's on uniform (open-loop) data.
    err = np.abs(np.array(params)[:, 0] + 0.3)
    assert err.mean() < (0.2 if kernel == 'tree' else 0.1) and err.max() < 0.4, err
    expected = -0.5 + 1.5 * np.exp(-BETA * 1.0)           # = 0.728
    v0 = policy.values(0, x)
    # V approximates the max from the data: the tree kernel's ~10-neighbour sets hold few
    # near-optimal wind-ups, so it sits lower (as the best local sample does).
    tol = 0.3 if kernel == 'tree' else 0.1
    assert np.all(np.abs(v0 - expected) < tol) and np.mean(expected - v0) < tol / 2, v0
    assert np.all(v0 > 0.3), 'clearly better than stopping (0) or striking at once (-0.5)'


def test_a_long_wind_up_is_not_worth_it():
    # exp(-0.2 * 8) * 1.5 - 0.5 = -0.20 < 0: stopping at once is best
    data, specs = windup_strike(900, windup_duration=8.0)
    policy = learn(data, specs, LearnerConfig(kernel='gauss', fqi_iterations=3, n_opt=200),
                   seed=0)
    x = np.linspace(0.1, 0.9, 9)[:, None]
    start = {0: x, 1: np.column_stack([x, np.zeros_like(x)]), 2: x}
    t, _ = policy.select(start, np.ones((9, 3), bool), np.ones(9, bool),
                         np.random.default_rng(0))
    assert np.all(t == 2)
    expected = -0.5 + 1.5 * np.exp(-BETA * 8.0)
    assert np.all(np.abs(policy.values(0, x) - expected) < 0.15)


def test_double_estimator_picks_with_one_estimate_and_values_with_the_other():
    """Two estimates per template (``double_estimator``): row 0 allows both templates, so
    estimate A picks template 0 (10 > 2) and B gives it 1, B picks template 1 (20 > 1) and
    A gives it 2: V = 1.5, where a single estimate's max would be 10 or 20. Row 1 allows
    template 1 alone: (2 + 20) / 2."""
    allowed = np.array([[1, 1], [0, 1]], bool)
    data = [TemplateData(np.zeros((2, 1)), np.zeros((2, 1)), np.zeros(2), np.ones(2),
                         np.zeros(2, bool), allowed,
                         {0: np.zeros((2, 1)), 1: np.zeros((2, 1))}),
            TemplateData.empty(_spec('b', 1), 2)]
    data = validate_datasets(data, [_spec('a', 1), _spec('b', 1)])
    pairs = {0: (10.0, 1.0), 1: (2.0, 20.0)}
    fns = [lambda q, s: np.outer(pairs[q], np.ones(len(s)))] * 2
    v = NextStateQueries(data).max_over_templates(fns, unexplored=-7.0)[0]
    np.testing.assert_allclose(v, [1.5, 11.0])


def test_the_value_halves_are_each_half_of_the_rows_alone():
    """predict_values(halves=True): V from the even rows (targets 1) and from the odd rows
    (targets 3) alone; with both, V lies between."""
    x = np.linspace(-1, 1, 40)[:, None]
    q = np.where(np.arange(40) % 2 == 0, 1.0, 3.0)
    model = TemplateLAWER(kernel='gauss', n_opt=0, n_opt_exp=0).fit(x, q)
    zq = np.array([[-0.5], [0.0], [0.5]])
    halves = model.predict_values(zq, halves=True)
    np.testing.assert_allclose(halves, [[1.0] * 3, [3.0] * 3], atol=1e-9)
    both = model.predict_values(zq)
    assert np.all((both > 1.0) & (both < 3.0))


def test_dataset_targets_are_eq_4_for_every_data_set():
    allowed = np.ones((3, 2), bool)
    d0 = TemplateData(np.zeros((3, 1)), np.zeros((3, 1)), np.array([-1.0, -3.0, -0.5]),
                      np.array([1.0, 2.0, 0.5]), np.array([False, True, False]), allowed,
                      {0: np.zeros((3, 1)), 1: np.zeros((3, 1))})
    d1 = TemplateData(np.zeros((2, 1)), np.zeros((2, 1)), np.array([-2.0, -4.0]),
                      np.array([1.5, 1.0]), np.zeros(2, bool), np.ones((2, 2), bool),
                      {0: np.zeros((2, 1)), 1: np.zeros((2, 1))})
    data = validate_datasets([d0, d1], [_spec('m0', 1), _spec('m1', 1)])
    v = [np.array([-10.0, 0.0, -6.0]), np.array([-1.0, -20.0])]   # V(s') of every row
    g = lambda d: np.exp(-BETA * d)  # noqa: E731
    got = dataset_targets(data, v, BETA)
    np.testing.assert_allclose(got[0], [-1 + g(1) * -10, -3.0, -0.5 + g(0.5) * -6])
    np.testing.assert_allclose(got[1], [-2 + g(1.5) * -1.0, -4 + g(1.0) * -20.0])
