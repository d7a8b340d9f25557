"""The paper's tasks (mt_executor.tasks): registry, parameters, templates and ordering rules."""
import numpy as np
import pytest

from mt_executor.tasks import (TASK_NAMES, make_task, parameter_table, task_parameters)
from mt_executor.tasks.swingup import M0, M1, M2, M3, M4, M5


def allowed(task, prev, count=1, elapsed=1.0):
    mask = task.allowed_after(np.array([prev]), np.array([count]), np.array([elapsed]))[0]
    return {task.templates[i].name for i in np.flatnonzero(mask)}


def test_registry_builds_every_task_and_its_flat_variant():
    for name in TASK_NAMES:
        task = make_task(name)
        assert task.name == name and not task.flat
        flat = make_task(name, flat=True)
        assert flat.flat and flat.template_names == ['u']
        assert make_task(name + '_flat').flat
    with pytest.raises(ValueError, match='unknown task'):
        make_task('swingup3')


def test_overrides_are_validated():
    assert make_task('swingup1', c2=0.075).c2 == 0.075
    assert make_task('swingup1', c2=0.005).parameters()['c2'] == 0.005
    with pytest.raises(ValueError, match="unknown task parameter.*'c3'"):
        make_task('swingup1', c3=1.0)
    with pytest.raises(ValueError, match='c2.*>= 0'):
        make_task('swingup1', c2=-0.1)
    with pytest.raises(ValueError, match='robot.*fixed'):
        make_task('swingup1', robot='pendulum2')
    with pytest.raises(ValueError, match='torque_limit.*2 values'):
        make_task('swingup2', torque_limit=[1.0, 2.0, 3.0])
    assert make_task('swingup2', torque_limit=4.0).torque_limit.tolist() == [4.0, 4.0]
    with pytest.raises(ValueError, match='integer'):
        make_task('swingup1', episodes=2.5)
    with pytest.raises(ValueError, match='multiple of control_period'):
        make_task('swingup1_flat', flat_dt=0.055)
    with pytest.raises(ValueError, match='true or false'):
        make_task('balance2', flat='yes')


def test_parameters_round_trip_and_cover_the_table():
    for name in TASK_NAMES:
        params = make_task(name).parameters()
        assert set(params) == {p.name for p in parameter_table(name)}
        assert params['task'] == name
        again = make_task(name, **task_parameters(name)).parameters()
        assert again == params
        assert 'task' not in task_parameters(name)
        for value in params.values():
            assert isinstance(value, (bool, int, float, str, list))


def test_swingup1_templates_and_paper_values():
    task = make_task('swingup1')
    assert task.template_names == ['m0', 'm1', 'm2', 'm3', 'm4', 'm5']
    assert [t.num_params for t in task.templates] == [3, 3, 2, 3, 2, 2]
    assert [t.extended for t in task.templates] == [False, False, True, False, True, False]
    assert task.templates[M5].terminal and task.templates[M5].fixed_duration == 20.0
    assert task.beta == 0.2 and task.c2 == 0.025 and task.episodes == 50
    # paper: D = diag(30, 3) and diag(30, 3, 1)  ->  scales 1 / sqrt(D)
    np.testing.assert_allclose(task.templates[M1].state_scale, 1 / np.sqrt([30, 3]))
    np.testing.assert_allclose(task.templates[M2].state_scale, 1 / np.sqrt([30, 3, 1]))
    start = task.conditions['start']
    assert start.position == (np.pi,) and start.velocity == (0.0,) and start.push == 0.0
    assert task.templates[M3].sign == -1 and task.templates[M1].sign == 1


def test_swingup_ordering_rules():
    task = make_task('swingup1')
    assert {task.templates[i].name for i in np.flatnonzero(task.start_mask)} == {'m0'}
    assert allowed(task, M0, 1) == {'m3', 'm5'}
    assert allowed(task, M3, 2) == {'m4'}
    assert allowed(task, M4, 3) == {'m1', 'm5'}
    assert allowed(task, M1, 4) == {'m2'}
    assert allowed(task, M2, 5) == {'m3', 'm5'}
    assert allowed(task, M5, 6) == set()


def test_swingup_caps_the_number_of_peaks():
    task = make_task('swingup1', max_peaks=2)  # m0 + 2 peaks = 5 peak templates at most
    assert allowed(task, M4, 3) == {'m1', 'm5'}
    assert allowed(task, M2, 5) == {'m5'}
    assert make_task('swingup1', max_peaks=0).allowed_after(
        np.array([M0]), np.array([1]), np.array([0.5]))[0].tolist() == [0, 0, 0, 0, 0, 1]


def test_swingup2_parameter_counts_follow_the_paper():
    task = make_task('swingup2')
    # 5 parameters for m0, m1, m3; 3 for m2, m4; two 2x2 gain matrices for m5
    assert [t.num_params for t in task.templates] == [5, 5, 3, 5, 3, 8]
    assert task.templates[M2].state_dim == 6 and task.templates[M1].state_dim == 4
    assert task.conditions['start'].position == (np.pi, 0.0)
    np.testing.assert_allclose(task.templates[M5].state_scale,
                               1 / np.sqrt([6.36, 2.38, 3.18, 1.06]))


@pytest.mark.parametrize('name', ['swingup1', 'swingup2', 'swingup1_random', 'swingup2_random'])
@pytest.mark.parametrize('limit', [0.5, 1.0, 1.7])
def test_initial_distributions_follow_the_bounds_and_the_physics_only(name, limit):
    """Every peak template starts at the middle of its bounds with a quarter of their width as
    standard deviation, the shoulder's height at its limit; nothing moves with anything but
    the bounds (here: the torque limit scaled)."""
    from mt_executor.tasks.task import bounds_prior
    base = make_task(name).torque_limit
    task = make_task(name, torque_limit=[limit * u for u in base])
    U = task.torque_limit
    for t in task.templates[:M5]:
        mean, std = bounds_prior(t.lower, t.upper)
        if t.param_names[0].startswith('a'):  # m0, m1, m3: the shoulder's height first
            assert t.init_mean[0] == pytest.approx(U[0]) and t.upper[0] == pytest.approx(U[0])
            mean[0] = U[0]
        np.testing.assert_allclose(t.init_mean, mean, err_msg=t.name)
        np.testing.assert_allclose(t.init_std, std, err_msg=t.name)
    lqr = task.templates[M5].init_mean  # the balancer: LQR gains, physics of the robot
    assert lqr[0] > 10.0 and np.all(task.templates[M5].lower <= lqr)


def test_swingups_cap_peaks_only_to_bound_the_episode():
    task = make_task('swingup2')
    assert task.max_peaks == 5 and make_task('swingup1').max_peaks == 5
    assert allowed(task, M0, 1) == {'m3', 'm5'}
    assert allowed(task, M4, 3) == {'m1', 'm5'}  # m5 after any finished peak
    assert allowed(task, M2, 8) == {'m3', 'm5'}  # four peaks done: a fifth may follow
    assert allowed(task, M4, 10) == {'m5'}  # m0 and five peaks: 11 templates
    assert allowed(make_task('swingup2', max_peaks=1), M4, 3) == {'m5'}


def test_balance2_templates_rules_and_conditions():
    task = make_task('balance2')
    assert [t.num_params for t in task.templates] == [8, 11]
    assert task.templates[0].terminal and not task.templates[1].terminal
    assert {task.templates[i].name for i in np.flatnonzero(task.start_mask)} == {'m0', 'm1'}
    assert allowed(task, 1) == {'m0'}
    assert allowed(task, 0) == set()
    assert list(task.conditions) == ['F10', 'F15', 'F20', 'F25']
    assert task.conditions['F20'].push == 20.0
    assert task.fall_penalty == -10000.0
    assert task.torque_limit.tolist() == [70.0, 500.0]  # ankle, hip
    assert task.rollout_file_name('F15') == 'greedy_rollout_F15.csv'
    assert make_task('swingup1').rollout_file_name('start') == 'greedy_rollout.csv'


def test_batches_are_L_exploration_plus_one_greedy_per_condition():
    swing = make_task('swingup2')
    specs = swing.episode_specs()
    assert swing.batch_size() == len(specs) == 51
    assert [s.greedy for s in specs].count(True) == 1
    bal = make_task('balance2')
    specs = bal.episode_specs()
    assert len(specs) == 84 == bal.batch_size()
    for cond in bal.conditions:
        mine = [s for s in specs if s.condition == cond]
        assert len(mine) == 21 and sum(s.greedy for s in mine) == 1
    assert make_task('balance2', episodes=3).batch_size() == 16
    assert swing.batch_size(0) == 1  # replay: greedy only


def test_flat_variant_stops_at_a_time_limit_that_is_not_absorbing():
    task = make_task('balance2_flat', flat_horizon=1.0, eval_horizon=3.0)
    assert task.templates[0].fixed_duration == 0.05 and task.templates[0].num_params == 2
    np.testing.assert_allclose(task.templates[0].upper, [70.0, 500.0])
    mask = task.allowed_after(np.zeros(3, int), np.array([1, 19, 20]), np.array([0.05, 0.95, 1.0]))
    assert mask[:, 0].tolist() == [True, True, True], 'u may always follow: no absorbing end'
    assert task.time_limit(np.array([False, True])).tolist() == [1.0, 3.0]
    assert np.isinf(make_task('balance2').time_limit(np.array([False, True]))).all()
    assert task.fall_penalty == -10000.0
    assert list(task.conditions) == ['F10', 'F15', 'F20', 'F25']


def test_initial_means_lie_inside_bounds_and_template_specs_match():
    for name in TASK_NAMES:
        for flat in (False, True):
            task = make_task(name, flat=flat)
            for t in task.templates:
                assert np.all(t.lower <= t.init_mean) and np.all(t.init_mean <= t.upper)
                assert t.state_scale.shape == (t.state_dim,)
    import mt_learner.data  # noqa: F401
    specs = make_task('swingup1').template_specs()
    assert [s.name for s in specs] == ['m0', 'm1', 'm2', 'm3', 'm4', 'm5']
    assert specs[M2].state_dim == 3
    np.testing.assert_allclose(specs[M0].init_mean, make_task('swingup1').templates[0].init_mean)


def _balance_greedy(task, push, first_m1):
    """Max |hip angle| and fall of the initial means (m1 then m0, or m0 alone) after a push."""
    from mt_sim import dynamics
    model = dynamics.make_robot(task.robot, torque_limit=tuple(task.torque_limit))
    m0, m1 = task.templates
    x = dynamics.apply_push(model, np.zeros((1, 4)), np.array([push]))
    u_start = np.zeros((1, 2))
    plan = ([(m1, m1.init_mean, m1.init_mean[-1])] if first_m1 else []) + \
        [(m0, m0.init_mean, m0.fixed_duration)]
    hip = 0.0
    for tmpl, theta, duration in plan:
        for k in range(int(round(duration / task.control_period))):
            u = tmpl.torque(x[:, :2], x[:, 2:], np.array([k * task.control_period]),
                            theta[None], u_start)
            x, _ = dynamics.step(model, x, task.clip_torque(u), task.control_period)
            hip = max(hip, abs(x[0, 1]))
            if dynamics.fallen(model, x)[0]:
                return hip, True
    return hip, False


def test_balance2_initial_distributions_are_reasonable_not_solutions():
    """m0's LQR mean holds the small pushes with the ankle (hip < 0.1 rad) but not 20 N s;
    m1's mean (bend, then m0) catches 20 N s but not 25 N s: learning has work to do."""
    task = make_task('balance2')
    m0, m1 = task.templates
    for push in (10.0, 15.0):
        hip, fell = _balance_greedy(task, push, first_m1=False)
        assert not fell and hip < 0.1
    assert _balance_greedy(task, 20.0, first_m1=False)[1]
    assert not _balance_greedy(task, 20.0, first_m1=True)[1]
    assert _balance_greedy(task, 25.0, first_m1=True)[1]
    # gains: +-2 |LQR| around the initial mean, 15 % std; set-points inside the joint ranges
    for tmpl in (m0, m1):
        k = tmpl.init_mean[:8]
        np.testing.assert_allclose(tmpl.lower[:8], k - 2 * np.abs(k))
        np.testing.assert_allclose(tmpl.upper[:8], k + 2 * np.abs(k))
        np.testing.assert_allclose(tmpl.init_std[:8], 0.15 * np.abs(k))
    np.testing.assert_allclose(m1.lower[8:], [-0.8, -0.1, 0.05])
    np.testing.assert_allclose(m1.upper[8:], [0.4, 1.5, 2.0])
    assert m1.init_mean[9] > 0.5  # m1 starts as a bend forward at the hip
