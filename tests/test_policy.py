"""The policy (mt_learner.policy): selection, fallbacks, serialisation, import isolation."""
import json
import subprocess
import sys

import numpy as np
import pytest

from mt_learner.config import LearnerConfig
from mt_learner.data import TemplateData, TemplateSpec
from mt_learner.learning import learn
from mt_learner.policy import SOURCE_NO_DATA, Policy, read_policy_file


def _task(seed=0, n=300):
    """Two templates with data (m0 -> m0 or m1) and one never used (m2)."""
    rng = np.random.default_rng(seed)
    specs = [TemplateSpec('m0', 2, [-1, -1], [1, 1], [0, 0], [0.5, 0.5], [0.3, 0.3]),
             TemplateSpec('m1', 3, [0.0], [2.0], [1.0], [0.2], [0.3, 0.3, 0.5]),
             TemplateSpec('m2', 2, [-1], [1], [0.25], [0.1], [0.3, 0.3])]
    s0 = rng.uniform(-1, 1, (n, 2))
    th0 = rng.uniform(-1, 1, (n, 2))
    allowed = np.zeros((n, 3), bool)
    allowed[:, :2] = True
    allowed[: n // 3] = False
    term = ~allowed.any(axis=1)
    nxt = {0: np.clip(s0 + 0.3 * th0, -1, 1),
           1: np.column_stack([s0 + 0.3 * th0, th0[:, :1]])}
    d0 = TemplateData(s0, th0, -np.sum((th0 - s0 * 0.5) ** 2, 1), rng.uniform(0.2, 1, n),
                      term, allowed, nxt)
    s1 = rng.uniform(-1, 1, (n, 3))
    th1 = rng.uniform(0, 2, (n, 1))
    d1 = TemplateData(s1, th1, -(th1[:, 0] - 1 - 0.5 * s1[:, 0]) ** 2 - 0.5, np.ones(n),
                      np.ones(n, bool), np.zeros((n, 3), bool), {})
    return [d0, d1, TemplateData.empty(specs[2], 3)], specs


@pytest.fixture(scope='module', params=['tree', 'gauss'])
def learned(request):
    data, specs = _task()
    config = LearnerConfig(kernel=request.param, n_trees=20, fqi_iterations=2, n_opt=60)
    return learn(data, specs, config, seed=3), data, specs


def _outputs(policy, rng_seed=0):
    rng = np.random.default_rng(42)
    out = []
    for p, spec in enumerate(policy.specs):
        s = rng.uniform(-1.5, 1.5, (20, spec.state_dim))
        s[0] = 40.0                                            # far from every sample
        ev = policy.evaluate(p, s)
        out += [ev['values'], ev['mean'], ev['cov'], ev['source']]
    b = 30
    states = {q: rng.uniform(-1, 1, (b, sp.state_dim)) for q, sp in enumerate(policy.specs)}
    allowed = rng.random((b, 3)) < 0.6
    allowed[:, 0] = True
    greedy = rng.random(b) < 0.3
    t, th = policy.select(states, allowed, greedy, np.random.default_rng(rng_seed))
    return out + [t] + th


def test_round_trip_gives_identical_outputs(learned):
    policy, _, _ = learned
    meta, arrays = policy.to_arrays()
    json.dumps(meta)
    assert all(a.dtype in (np.float64, np.int64) for a in arrays.values())
    as_msg = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}   # NamedArray
    for back in (Policy.from_arrays(json.loads(json.dumps(meta)), as_msg),
                 Policy.from_arrays(*policy.to_arrays(compact=True))):
        for a, b in zip(_outputs(policy), _outputs(back)):
            np.testing.assert_array_equal(a, b)


def test_save_and_load(tmp_path, learned):
    policy, _, _ = learned
    policy.save(tmp_path / 'p.npz')
    back = Policy.load(tmp_path / 'p.npz')
    for a, b in zip(_outputs(policy), _outputs(back)):
        np.testing.assert_array_equal(a, b)


def _corrupt(name, arrays, meta):
    a = {k: v.copy() for k, v in arrays.items()}
    m = json.loads(json.dumps(meta))
    if name == 'missing':
        del a['t0/q']
    elif name == 'shape':
        a['t0/u'] = a['t0/u'][:-1]
    elif name == 'nan':
        a['t1/support_states'][0, 0] = np.nan
    elif name == 'u_range':
        a['t0/u'][0] = 1.5
    elif name == 'format':
        m['format'] = 'something/9'
    elif name == 'kernel':
        m['kernel'] = 'rbf'
    elif name == 'sizes':
        m['templates'][0]['state_dim'] = 0
    elif name == 'infinite_size':  # JSON's Infinity
        m['templates'][0]['state_dim'] = float('inf')
    elif name == 'scale':
        a['t0/kernel_scale'][0] = -1.0
    elif name == 'temperature':
        m['temperature'] = 'hot'
    elif name == 'tree_cycle':
        if 't0/tree/children_left' not in a:
            pytest.skip('Gaussian policy has no trees')
        a['t0/tree/children_left'][0] = 0
    elif name == 'tree_leaf':
        if 't0/tree/support_leaves' not in a:
            pytest.skip('Gaussian policy has no trees')
        a['t0/tree/support_leaves'][0, 0] = 0          # the root is not a leaf
    elif name == 'non_integer':
        if 't0/tree/feature' not in a:
            pytest.skip('Gaussian policy has no trees')
        a['t0/tree/feature'] = a['t0/tree/feature'] + 0.5
    return m, a


@pytest.mark.parametrize('name', ['missing', 'shape', 'nan', 'u_range', 'format', 'kernel',
                                  'sizes', 'infinite_size', 'scale', 'temperature',
                                  'tree_cycle', 'tree_leaf', 'non_integer'])
def test_malformed_input_raises_value_error(learned, name):
    policy, _, _ = learned
    meta, arrays = policy.to_arrays()
    m, a = _corrupt(name, arrays, meta)
    with pytest.raises(ValueError):
        Policy.from_arrays(m, a)


def test_a_damaged_policy_file_is_refused_with_a_value_error_and_nothing_else(tmp_path,
                                                                             learned):
    """Not a zip, empty, truncated, any byte flipped (a bad CRC, a broken deflate stream, a
    header naming an unknown compression method), meta that is not a dict: reading raises
    ValueError (the launcher's one line), never BadZipFile, zlib.error, EOFError or
    TypeError; a flip that no check of the zip covers reads the very same policy (a time
    stamp) or one that the policy's own checks refuse (a count of entries)."""
    import zipfile
    policy, _, _ = learned
    path = tmp_path / 'p.npz'
    policy.save(path, version=3, task='swingup1')
    good = path.read_bytes()
    meta, arrays, info = read_policy_file(path)
    damaged = [b'', b'not a policy', good[:10], good[:len(good) // 2], good[:-1]]
    for i in range(0, len(good), max(1, len(good) // 600)):
        flipped = bytearray(good)
        flipped[i] ^= 0xFF
        damaged.append(bytes(flipped))
    refused = 0
    for k, content in enumerate(damaged):
        path.write_bytes(content)
        try:
            back = read_policy_file(path)
        except ValueError as error:
            assert 'is not a policy file written by the learner' in str(error), (k, error)
            refused += 1
            continue
        if back[1].keys() != arrays.keys():  # a flipped count of entries: arrays missing
            with pytest.raises(ValueError, match='is missing'):
                Policy.from_arrays(back[0], back[1])
            continue
        assert back[0] == meta and back[2] == info, k
        for name, value in arrays.items():
            np.testing.assert_array_equal(back[1][name], value, err_msg=f'{k} {name}')
    assert refused > len(damaged) // 2
    for text in ('[1, 2]', '7', '"meta"'):
        with zipfile.ZipFile(path, 'w') as z, z.open('__meta__.npy', 'w') as f:
            np.lib.format.write_array(f, np.array(text))
        with pytest.raises(ValueError, match='its meta is a .*, not a dict'):
            read_policy_file(path)


def test_greedy_selection_and_parameters(learned):
    policy, _, specs = learned
    rng = np.random.default_rng(1)
    b = 40
    states = {0: rng.uniform(-1, 1, (b, 2)), 1: rng.uniform(-1, 1, (b, 3))}
    allowed = np.zeros((b, 3), bool)
    allowed[:, :2] = True
    t, th = policy.select(states, allowed, np.ones(b, bool), rng)
    v = np.column_stack([policy.values(0, states[0]), policy.values(1, states[1])])
    np.testing.assert_array_equal(t, np.argmax(v, axis=1))
    for row, (p, theta) in enumerate(zip(t, th)):
        np.testing.assert_array_equal(theta, policy.mean(p, states[p][row:row + 1])[0])


def test_exploration_follows_the_softmax_and_respects_bounds(learned):
    policy, _, specs = learned
    b = 6000
    s0 = np.tile([[0.2, -0.1]], (b, 1))
    s1 = np.tile([[0.2, -0.1, 0.3]], (b, 1))
    allowed = np.zeros((b, 3), bool)
    allowed[:, :2] = True
    t, th = policy.select({0: s0, 1: s1}, allowed, np.zeros(b, bool), np.random.default_rng(2))
    v = np.array([policy.values(0, s0[:1])[0], policy.values(1, s1[:1])[0]])
    p = np.exp((v - v.max()) / policy.temperature)
    p /= p.sum()
    freq = np.bincount(t, minlength=2)[:2] / b
    np.testing.assert_allclose(freq, p, atol=0.025)
    for k in (0, 1):
        theta = np.array([x for x, tt in zip(th, t) if tt == k])
        if len(theta):
            assert np.all(theta >= specs[k].param_lower) and np.all(theta <= specs[k].param_upper)


def test_draws_are_clipped_to_the_bounds_and_an_old_policy_with_wider_draws_is_refused():
    """A mean at the upper bound: draws pile up there, none beyond. A policy file written with
    the since removed param_margin loads where it was 0 and is refused where it let draws pass
    the bounds; the other removed options only ever sat in its info, which is not read."""
    spec = TemplateSpec('m', 1, [0.0], [1.0], [1.0], [0.3], [1.0])
    b = 4000
    args = ({0: np.zeros((b, 1))}, np.ones((b, 1), bool), np.zeros(b, bool))
    policy = Policy.initial([spec])
    _, th = policy.select(*args, np.random.default_rng(0))
    th = np.concatenate(th)
    assert th.max() == 1.0 and np.mean(th == 1.0) == pytest.approx(0.5, abs=0.03)
    _, greedy = policy.select(*args[:2], np.ones(b, bool), np.random.default_rng(0))
    assert np.all(np.concatenate(greedy) == 1.0)
    meta, arrays = policy.to_arrays()
    assert 'param_margin' not in meta
    old = json.loads(json.dumps(meta))
    old['info']['config'] = {'u_trust': 0.05, 'mc_lambda': 1.0, 'warm_start': False}
    Policy.from_arrays({**old, 'param_margin': 0.0}, arrays)
    with pytest.raises(ValueError, match='param_margin'):
        Policy.from_arrays({**old, 'param_margin': 0.1}, arrays)



def test_a_template_without_data_uses_its_initial_gaussian(learned):
    policy, _, specs = learned
    s = np.zeros((4, 2))
    ev = policy.evaluate(2, s)
    assert np.all(ev['source'] == SOURCE_NO_DATA)
    np.testing.assert_array_equal(ev['mean'], np.tile(specs[2].init_mean, (4, 1)))
    floor = (policy.cov_floor * 2.0) ** 2
    np.testing.assert_allclose(ev['cov'][:, 0, 0], specs[2].init_std[0] ** 2 + floor)
    # explored like the best allowed template, never chosen greedily while another has data
    b = 4000
    states = {0: np.tile([[0.2, -0.1]], (b, 1)), 2: np.zeros((b, 2))}
    allowed = np.zeros((b, 3), bool)
    allowed[:, [0, 2]] = True
    t, _ = policy.select(states, allowed, np.zeros(b, bool), np.random.default_rng(3))
    assert abs(np.mean(t == 2) - 0.5) < 0.03
    t, _ = policy.select(states, allowed, np.ones(b, bool), np.random.default_rng(3))
    assert np.all(t == 0)


def test_initial_policy_is_uniform_and_uses_the_initial_distributions():
    _, specs = _task()
    policy = Policy.initial(specs)
    b = 3000
    states = {0: np.zeros((b, 2)), 1: np.zeros((b, 3)), 2: np.zeros((b, 2))}
    t, th = policy.select(states, np.ones((b, 3), bool), np.zeros(b, bool),
                          np.random.default_rng(0))
    np.testing.assert_allclose(np.bincount(t) / b, 1 / 3, atol=0.03)
    th1 = np.array([x for x, tt in zip(th, t) if tt == 1])[:, 0]
    assert abs(th1.mean() - 1.0) < 0.02 and abs(th1.std() - 0.2) < 0.03
    # greedy rows choose the same way (the executor's InitialPolicy rule), with the means
    t, th = policy.select(states, np.ones((b, 3), bool), np.ones(b, bool),
                          np.random.default_rng(0))
    np.testing.assert_allclose(np.bincount(t) / b, 1 / 3, atol=0.03)
    assert all(np.array_equal(x, specs[tt].init_mean) for x, tt in zip(th, t))


def test_select_rejects_bad_calls(learned):
    policy, _, _ = learned
    states = {0: np.zeros((2, 2)), 1: np.zeros((2, 3))}
    allowed = np.array([[True, True, False], [False, False, False]])
    with pytest.raises(ValueError, match='allow no template'):
        policy.select(states, allowed, np.zeros(2, bool), np.random.default_rng(0))
    allowed[1, 1] = True
    with pytest.raises(ValueError, match='no entry 1'):
        policy.select({0: states[0]}, allowed, np.zeros(2, bool), np.random.default_rng(0))
    with pytest.raises(ValueError, match='Generator'):
        policy.select(states, allowed, np.zeros(2, bool), 0)
    with pytest.raises(ValueError, match=r'\(b, 2\)'):
        policy.values(0, np.zeros((2, 5)))
    with pytest.raises(ValueError, match='template index'):
        policy.values(7, np.zeros((2, 2)))


def test_cores_import_without_rclpy_or_sklearn():
    code = ('import sys, mt_learner.policy, mt_learner.lawer, mt_learner.learning, '
            'mt_learner.fqi, mt_learner.kernels, mt_learner.lwr, mt_learner.weights, '
            'mt_learner.data, mt_learner.config\n'
            'assert "rclpy" not in sys.modules, "rclpy imported"\n'
            'assert "sklearn" not in sys.modules, "sklearn imported"\n')
    import pathlib
    src = pathlib.Path(__file__).resolve().parents[1] / 'ros_ws' / 'src' / 'mt_learner'
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env={'PYTHONPATH': str(src), 'PATH': '/usr/bin:/bin'})
    assert proc.returncode == 0, proc.stderr
