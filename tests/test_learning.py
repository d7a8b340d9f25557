"""One learner update (mt_learner.learning.learn): known optima, determinism, warm start, flat."""
import numpy as np
import pytest

from mt_learner.config import LearnerConfig
from mt_learner.data import TemplateData, TemplateSpec
from mt_learner.learning import learn
from mt_learner.policy import Policy

SPEC = TemplateSpec('bandit', 1, [-1.0], [1.0], [0.0], [0.5], [0.2])
GRID = np.linspace(-0.9, 0.9, 37)[:, None]


def f(s):
    return 0.5 * np.sin(2 * s)


def bandit_data(s, a):
    """Continuous bandit: Q(s, a) = -(a - f(s))^2, so mu*(s) = f(s) and max_a Q = 0."""
    n = len(s)
    return TemplateData(s, a, -(a[:, 0] - f(s[:, 0])) ** 2, np.ones(n), np.ones(n, bool),
                        np.zeros((n, 1), bool), {})


def _errors(policy):
    mu = policy.mean(0, GRID)[:, 0]
    return np.sqrt(np.mean((mu - f(GRID[:, 0])) ** 2)), np.mean(np.abs(policy.values(0, GRID)))


def test_gaussian_bandit_mean_and_value_approach_the_optimum_as_data_grow():
    rng = np.random.default_rng(0)
    config = LearnerConfig(kernel='gauss', fqi_iterations=1, n_opt=1000, m_opt=100)
    results = []
    for n in (150, 600, 2400):
        s, a = rng.uniform(-1, 1, (n, 1)), rng.uniform(-1, 1, (n, 1))
        results.append(_errors(learn([bandit_data(s, a)], [SPEC], config, seed=0)))
    (e1, v1), (e2, v2), (e3, v3) = results
    assert e3 < e2 < e1 and e3 < 0.03, results
    assert v3 < v2 < v1 and v3 < 0.01, results       # max_a Q(s, a) = 0


def test_tree_bandit_improves_in_closed_loop():
    # With the tree kernel a neighbourhood holds ~n_min/2 samples, so on uniform data mu is
    # the mean of the best quarter of them; precision comes from data collected with the
    # learned policy, as in a real run.
    rng = np.random.default_rng(1)
    config = LearnerConfig(kernel='tree', n_trees=40, fqi_iterations=1, n_opt=200)
    policy = Policy.initial([SPEC], config)
    s_all, a_all, errors = np.zeros((0, 1)), np.zeros((0, 1)), []
    for it in range(6):
        s = rng.uniform(-1, 1, (150, 1))
        _, theta = policy.select({0: s}, np.ones((150, 1), bool), np.zeros(150, bool), rng)
        s_all, a_all = np.vstack([s_all, s]), np.vstack([a_all, np.array(theta)])
        policy = learn([bandit_data(s_all, a_all)], [SPEC], config, seed=it, previous=policy)
        errors.append(_errors(policy))
    assert errors[-1][0] < 0.75 * errors[0][0] and errors[-1][0] < 0.15, errors
    assert errors[-1][1] < 0.5 * errors[0][1] and errors[-1][1] < 0.05, errors


def test_same_seed_identical_policy_other_seed_other_trees():
    rng = np.random.default_rng(2)
    s, a = rng.uniform(-1, 1, (300, 1)), rng.uniform(-1, 1, (300, 1))
    config = LearnerConfig(n_trees=20, fqi_iterations=2, n_opt=50)
    runs = [learn([bandit_data(s, a)], [SPEC], config, seed=k).to_arrays() for k in (5, 5, 6)]
    (m1, a1), (m2, a2), (_, a3) = runs
    assert m1 == m2
    assert a1.keys() == a2.keys()
    for key in a1:
        assert np.array_equal(a1[key], a2[key]), f'array {key} differs for the same seed'
    assert any(a1[k].shape != a3[k].shape or not np.array_equal(a1[k], a3[k]) for k in a1)


def _chain(n=400, seed=0):
    """m0 (r = -1, 2 s) -> m1 (r = -(theta - 0.5)^2 + 1, terminal)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 1, (n, 1))
    th = rng.uniform(-1, 1, (n, 1))
    allowed = np.zeros((n, 2), bool)
    allowed[:, 1] = True
    d0 = TemplateData(x, th, -np.ones(n), np.full(n, 2.0), np.zeros(n, bool), allowed,
                      {1: x.copy()})
    d1 = TemplateData(x, th, 1 - (th[:, 0] - 0.5) ** 2, np.ones(n), np.ones(n, bool),
                      np.zeros((n, 2), bool), {})
    specs = [TemplateSpec(f'm{p}', 1, [-1.], [1.], [0.], [0.5], [0.2]) for p in range(2)]
    return [d0, d1], specs


def test_warm_start_continues_fitted_q_iteration_across_updates():
    data, specs = _chain()
    config = LearnerConfig(kernel='gauss', fqi_iterations=1, n_opt=300)
    first = learn(data, specs, config, seed=0)          # one iteration: V0 = r0 = -1
    second = learn(data, specs, config, seed=0, previous=first)
    x = np.array([[0.5]])
    v1 = second.values(1, x)[0]
    assert first.values(0, x)[0] == pytest.approx(-1.0, abs=1e-6)
    assert second.values(0, x)[0] == pytest.approx(-1 + np.exp(-0.4) * v1, abs=0.05)
    assert second.info['warm_start'] and not first.info['warm_start']


def test_templates_on_threads_give_the_same_policy():
    data, specs = _chain(300)
    config = LearnerConfig(n_trees=10, fqi_iterations=2, n_opt=40, m_opt=30, n_opt_exp=20)
    arrays = []
    for threads in (1, 3):
        c = config.replace(template_threads=threads)
        first = learn(data, specs, c, seed=4)
        arrays.append(learn(data, specs, c, seed=5, previous=first).to_arrays()[1])
    one, three = arrays
    assert one.keys() == three.keys()
    for key in one:
        assert np.array_equal(one[key], three[key]), f'array {key} differs with 3 threads'


def test_progress_and_info():
    data, specs = _chain(100)
    seen = []
    policy = learn(data, specs, LearnerConfig(kernel='gauss', fqi_iterations=2, n_opt=10),
                   seed=0, progress=seen.append)
    assert [s['stage'] for s in seen] == ['fqi', 'fqi', 'done']
    assert policy.info['n_support'] == [100, 100]
    assert policy.update_seconds > 0


def test_max_samples_keeps_the_most_recent_rows():
    data, specs = _chain(300)
    policy = learn(data, specs, LearnerConfig(kernel='gauss', fqi_iterations=1, n_opt=5,
                                              max_samples=120), seed=0)
    np.testing.assert_array_equal(policy.support(0)['states'], data[0].states[-120:])


def test_flat_lawer_scales_to_tens_of_thousands_of_transitions():
    # the flat baseline: one template, the torque held for 50 ms, tau weights, Gaussian
    # kernel; the states are clustered (as at the balance point) to stress sparsity.
    rng = np.random.default_rng(3)
    n = 20000
    s = np.concatenate([rng.normal(0, 0.01, (n // 2, 4)), rng.uniform(-3, 3, (n // 2, 4))])
    u = rng.uniform(-1, 1, (n, 2))
    nxt = s + 0.05 * rng.normal(size=s.shape)
    allowed = np.ones((n, 1), bool)
    data = TemplateData(s, u, -np.sum(s ** 2, 1) * 0.05, np.full(n, 0.05), np.zeros(n, bool),
                        allowed, {0: nxt})
    spec = TemplateSpec('flat', 4, [-1, -1], [1, 1], [0, 0], [0.5, 0.5],
                        1 / np.sqrt([6.36, 2.38, 3.18, 1.06]))
    config = LearnerConfig.flat(fqi_iterations=3)
    policy = learn([data], [spec], config, seed=0)
    W = policy._entries[0].kernel.gram()
    assert W.nnz <= n * config.max_neighbors                       # sparse: O(N k)
    v = policy.values(0, np.zeros((1, 4)))[0]
    assert v > policy.values(0, np.full((1, 4), 2.5))[0]           # upright is better


def test_bad_calls_raise():
    data, specs = _chain(50)
    with pytest.raises(ValueError, match='LearnerConfig'):
        learn(data, specs, {'kernel': 'tree'}, seed=0)
    with pytest.raises(ValueError, match='seed'):
        learn(data, specs, LearnerConfig(), seed=-1)
    with pytest.raises(ValueError, match='one TemplateData per template'):
        learn(data[:1], specs, LearnerConfig(), seed=0)
    other = Policy.initial([SPEC])
    with pytest.raises(ValueError, match='templates'):
        learn(data, specs, LearnerConfig(kernel='gauss'), seed=0, previous=other)
    with pytest.raises(ValueError, match='gauss_bandwidth'):
        learn(data, specs, LearnerConfig(kernel='gauss', gauss_bandwidth=[[30.0]]), seed=0)


@pytest.mark.parametrize('config', [
    LearnerConfig(kernel='gauss', fqi_iterations=1, n_opt=300),
    LearnerConfig.flat(fqi_iterations=1)], ids=['mt-gauss', 'flat-lawer'])
def test_gaussian_kernel_uses_every_row_of_a_single_start_state(config):
    """All rows share one state (a swing-up's m0); the good parameters are only in rows
    150-299. A neighbour cap that cut ties would see rows 0-99 only and stay below 0."""
    rng = np.random.default_rng(5)
    a = np.r_[rng.uniform(-1, 0, 150), rng.uniform(0.6, 1.0, 150)][:, None]
    s = np.zeros((300, 1))
    data = TemplateData(s, a, -(a[:, 0] - 0.8) ** 2, np.ones(300), np.ones(300, bool),
                        np.zeros((300, 1), bool), {})
    policy = learn([data], [SPEC], config, seed=0)
    assert policy.mean(0, np.zeros((1, 1)))[0, 0] > 0.6


def test_flat_lawer_bandit_mean_approaches_the_optimum_as_data_grow():
    """Original LAWER (tau = 4, the flat baseline's weights) on the continuous bandit."""
    rng = np.random.default_rng(6)
    config = LearnerConfig.flat(fqi_iterations=1)
    errors = []
    for n in (300, 1200, 4800):
        s, a = rng.uniform(-1, 1, (n, 1)), rng.uniform(-1, 1, (n, 1))
        errors.append(_errors(learn([bandit_data(s, a)], [SPEC], config, seed=0))[0])
    assert errors[2] < errors[0] and errors[2] < 0.06, errors


def _integrator_gains(absorbing_time_limit: bool):
    """Flat LAWER in closed loop on x' = x + u dt with reward -(x^2 + c u^2) dt per 50 ms
    step; episodes of 20 decisions from random x0, stopped by a time limit. Returns the
    discounted-LQR gain K and the learned gains -mu(x)/x at four probe states."""
    dt, c, beta = 0.05, 0.1, 0.2
    gamma = np.exp(-beta * dt)
    P = 1.0
    for _ in range(5000):  # discounted Riccati equation
        P = dt + gamma * P - (gamma * dt * P) ** 2 / (c * dt + gamma * dt ** 2 * P)
    K = gamma * dt * P / (c * dt + gamma * dt ** 2 * P)
    spec = TemplateSpec('u', 1, [-5.0], [5.0], [0.0], [2.0], [0.1])
    config = LearnerConfig.flat(fqi_iterations=10, beta=beta)
    rng = np.random.default_rng(7)
    policy = Policy.initial([spec], config)
    rows = []
    for it in range(8):
        x = rng.uniform(-1, 1, 40)
        for k in range(20):
            _, u = policy.select({0: x[:, None]}, np.ones((40, 1), bool), np.zeros(40, bool),
                                 rng)
            u = np.array(u)[:, 0]
            x_next = x + dt * u
            rows.append(np.column_stack([x, u, -(x ** 2 + c * u ** 2) * dt, x_next,
                                         np.full(40, float(k == 19))]))
            x = x_next
        data = np.concatenate(rows)
        n = len(data)
        end = data[:, 4] > 0 if absorbing_time_limit else np.zeros(n, bool)
        td = TemplateData(data[:, :1], data[:, 1:2], data[:, 2], np.full(n, dt), end,
                          ~end[:, None], {0: data[:, 3:4]})
        policy = learn([td], [spec], config, seed=it, previous=policy)
    probe = np.array([[-0.5], [-0.25], [0.25], [0.5]])
    return K, -policy.mean(0, probe)[:, 0] / probe[:, 0]


def test_flat_lawer_learns_the_lqr_gain_when_the_time_limit_bootstraps():
    """Known answer: the discounted LQR gain (about 2.8). With the time limit stored as an
    absorbing end (the old flat baseline) the last rows look like the best states there
    are, and the learned gain is far too small."""
    K, gains = _integrator_gains(absorbing_time_limit=False)
    assert K == pytest.approx(2.83, abs=0.01)
    np.testing.assert_allclose(gains, K, rtol=0.25)
    _, absorbing = _integrator_gains(absorbing_time_limit=True)
    assert np.all(absorbing < 0.6 * K), absorbing
