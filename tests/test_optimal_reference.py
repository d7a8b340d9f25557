"""The optimal swing-up reference (mt_run.optimal_reference) against known answers.

- The casadi equations of motion and discrete map against `mt_sim.dynamics` at random states.
- Known optima: with gravity off the 1-link pendulum is a double integrator, and the discounted
  LQ problem of the ZOH-discretised system (exact for it, RK4 included) has the optimum
  -x0' P x0 with P from the discrete Riccati equation of (sqrt(g) A, sqrt(g) B),
  g = exp(-beta dt), weights w c1, w c2 (w the tick weight). The 2-link pendulum near upright
  approaches the LQ optimum of its linearisation (taken from `mt_sim.dynamics.step` by finite
  differences) with an error shrinking like |x0|^2 (its nonlinearities are cubic).
- The reported return is the project's reward of the forward-simulated torques, the returned
  states are `mt_sim.dynamics.step` of them, and the evaluator reproduces `BatchRollout`.
"""
import json
import math
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg

casadi = pytest.importorskip('casadi', reason='casadi is pinned in requirements.lock; '
                                              'pip install casadi for a system ROS')

from mt_executor.rollout import (BatchRollout, GreedyTrajectory, InitialPolicy,  # noqa: E402
                                 write_rollout_csv)
from mt_executor.tasks import make_task  # noqa: E402
from mt_executor.tasks.task import EpisodeSpec  # noqa: E402
from mt_executor.templates import wrap_angle  # noqa: E402
from mt_run.optimal_reference import (make_problem, optimal_return, read_rollout_csv,  # noqa: E402
                                      rollout_report)
from mt_run.optimal_reference.equations import (casadi_bias_forces,  # noqa: E402
                                                casadi_mass_matrix, casadi_step)
from mt_run.optimal_reference.feedback import upright_gain  # noqa: E402
from mt_run.optimal_reference.guesses import (first_push, interp_guess,  # noqa: E402
                                              mirror_guess, pump_guess, random_guess,
                                              template_guesses, upright_target,
                                              warm_start_guess)
from mt_run.optimal_reference.local_optimum import optimise_start  # noqa: E402
from mt_run.optimal_reference.problem import project_return, simulate  # noqa: E402
from mt_run.optimal_reference.transcription import Transcription  # noqa: E402
from mt_sim import dynamics  # noqa: E402
from mt_sim.robots import ROBOT_NAMES, make_robot, robot_from_parameters  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]

DT, BETA, C1 = 0.01, 0.2, 1.0


def discounted_lq_value(A, B, c1_weights, c2, x0):
    """-x0' P x0: the optimum of sum_k g^k w (x_k' Q x_k + c2 |u_k|^2) for x+ = A x + B u."""
    g = math.exp(-BETA * DT)
    w = -math.expm1(-BETA * DT) / BETA
    P = scipy.linalg.solve_discrete_are(math.sqrt(g) * A, math.sqrt(g) * B,
                                        w * np.diag(c1_weights), w * c2 * np.eye(B.shape[1]))
    return -float(x0 @ P @ x0)


def test_importing_the_reference_needs_no_rclpy():
    packages = sorted((ROOT / 'ros_ws' / 'src').iterdir())
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(map(str, packages)))
    code = ('import sys, mt_run.optimal_reference; '
            'assert "rclpy" not in sys.modules, "importing the reference pulled in rclpy"')
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60, env=env)


def test_robot_parameters_build_the_simulators_robot_and_name_its_body():
    problem = make_problem('swingup1', {'c2': 0.075, 'link_mass': [1.5]}, horizon=0.5)
    assert problem.model == robot_from_parameters('pendulum1', {'link_mass': [1.5],
                                                                'torque_limit': [3.0]})
    assert problem.c2 == 0.075 and problem.overrides['link_mass'] == [1.5]
    with pytest.raises(ValueError, match='link_length must have 1 entries'):
        make_problem('swingup1', {'link_length': [1.0, 1.0]})


@pytest.mark.parametrize('name', ROBOT_NAMES)
def test_symbolic_equations_and_map_match_mt_sim(name):
    model = make_robot(name)
    n = model.num_joints
    q, dq = casadi.SX.sym('q', n), casadi.SX.sym('dq', n)
    mass = casadi.Function('M', [q], [casadi_mass_matrix(model, q)])
    bias = casadi.Function('b', [q, dq], [casadi_bias_forces(model, q, dq)])
    F = casadi_step(model, DT, dynamics.DEFAULT_SUBSTEPS)
    rng = np.random.default_rng(3)
    x = np.hstack([rng.uniform(-4.0, 4.0, (40, n)), rng.uniform(-10.0, 10.0, (40, n))])
    u = rng.uniform(-1.0, 1.0, (40, n)) * np.minimum(model.torque_limit_array, 50.0)
    M_ref = dynamics.mass_matrix(model, x[:, :n])
    b_ref = dynamics.bias_forces(model, x[:, :n], x[:, n:])
    x_next, _ = dynamics.step(model, x, u, DT)
    for i in range(len(x)):
        np.testing.assert_allclose(np.array(mass(x[i, :n])), M_ref[i], rtol=1e-13, atol=1e-12,
                                   err_msg=f'{name} M at state {i}')
        np.testing.assert_allclose(np.array(bias(x[i, :n], x[i, n:])).ravel(), b_ref[i],
                                   rtol=1e-12, atol=1e-10, err_msg=f'{name} bias at state {i}')
        np.testing.assert_allclose(np.array(F(x[i], u[i])).ravel(), x_next[i], rtol=1e-13,
                                   atol=1e-13, err_msg=f'{name} step at state {i}')


@pytest.mark.parametrize('c2', [0.005, 0.075])
def test_gravity_free_pendulum_reaches_the_discounted_lq_optimum(c2):
    inertia = 1.0 / 3.0  # [kg m^2] uniform 1 m, 1 kg rod about its end: ddq = u / inertia
    A = np.array([[1.0, DT], [0.0, 1.0]])
    B = np.array([[DT ** 2 / (2.0 * inertia)], [DT / inertia]])
    x0 = np.array([0.5, -1.0])
    expected = discounted_lq_value(A, B, [C1, 0.0], c2, x0)
    # 5 s: the terminal constraint x_N = 0 then costs < 1e-10 of the value (the LQ closed
    # loop has decayed by then)
    result = optimal_return('swingup1', {'c2': c2, 'torque_limit': [1000.0]}, horizon=5.0,
                            starts=1, x0=x0, tail=0.0, robot_overrides={'gravity': 0.0},
                            jit=False)
    assert result.return_ == pytest.approx(expected, rel=1e-8)
    assert result.objective_return == pytest.approx(expected, rel=1e-8)
    assert np.abs(result.torques).max() < 100.0  # the limit never bound: a true LQ problem


def test_a_binding_torque_limit_costs_return():
    x0 = np.array([0.5, -1.0])
    free = optimal_return('swingup1', {'torque_limit': [1000.0]}, horizon=4.0, starts=1,
                          x0=x0, tail=0.0, robot_overrides={'gravity': 0.0}, jit=False)
    tight = optimal_return('swingup1', {'torque_limit': [0.25]}, horizon=4.0, starts=1,
                           x0=x0, tail=0.0, robot_overrides={'gravity': 0.0}, jit=False)
    assert np.abs(free.torques).max() > 1.0
    assert np.abs(tight.torques).max() <= 0.25
    assert np.abs(tight.torques).max() > 0.25 - 1e-6  # saturated
    assert tight.return_ < free.return_ - 1e-3


def test_single_push_bounds_the_shoulder_torque_on_one_side():
    x0 = np.array([0.5, -1.0])  # moving towards upright too fast: the free optimum brakes
    kwargs = dict(horizon=4.0, starts=1, x0=x0, tail=0.0, robot_overrides={'gravity': 0.0},
                  jit=False)
    free = optimal_return('swingup1', {'torque_limit': [2.0]}, **kwargs)
    results = {s: optimal_return('swingup1', {'torque_limit': [2.0]}, shoulder_sign=s,
                                     **kwargs) for s in (+1, -1)}
    assert results[+1].torques[:, 0].min() >= -0.2 - 1e-9
    assert results[-1].torques[:, 0].max() <= 0.2 + 1e-9
    for s, result in results.items():
        assert result.reversals == 0 and result.summary()['settings']['single_push_sign'] == s
        assert result.return_ <= free.return_ + 1e-10
    assert free.reversals >= 1  # brake, then stop the return swing
    assert min(r.return_ for r in results.values()) < free.return_ - 1e-3


def test_two_link_near_upright_approaches_its_linearised_lq_optimum():
    model = make_problem('swingup2').model
    eps = 1e-6

    def step(x, u):
        return dynamics.step(model, x[None, :], u[None, :], DT)[0][0]

    A = np.column_stack([(step(eps * e, np.zeros(2)) - step(-eps * e, np.zeros(2))) / (2 * eps)
                         for e in np.eye(4)])
    B = np.column_stack([(step(np.zeros(4), eps * e) - step(np.zeros(4), -eps * e)) / (2 * eps)
                         for e in np.eye(2)])
    direction = np.array([1.0, -0.5, 0.5, 1.0])
    gaps = []
    for scale in (0.02, 0.01):
        x0 = scale * direction
        expected = discounted_lq_value(A, B, [C1, C1, 0.0, 0.0], 0.025, x0)
        result = optimal_return('swingup2', {}, horizon=4.0, starts=1, x0=x0, tail=0.0,
                                jit=False)
        gaps.append((result.return_ - expected) / abs(expected))
    assert abs(gaps[1]) < 1e-4, gaps
    assert 3.0 < gaps[0] / gaps[1] < 5.0, f'relative gap should shrink like |x0|^2: {gaps}'


def test_the_reported_return_is_the_forward_simulated_project_reward():
    result = optimal_return('swingup1', {}, horizon=5.0, starts=2, tail=1.0, jit=False)
    p = result.problem
    n = p.n
    states, torques = result.states, result.torques
    assert len(torques) == p.ticks + 100 and len(states) == len(torques) + 1
    np.testing.assert_array_equal(states[0], [math.pi, 0.0])
    replay, applied = dynamics.step(p.model, states[:-1], torques, DT)
    np.testing.assert_allclose(replay, states[1:], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(applied, torques)  # within the limits, nothing clipped
    k = np.arange(len(torques))
    angle = np.mod(states[:-1, :n] + math.pi, 2 * math.pi) - math.pi
    rates = -C1 * np.sum(angle ** 2, axis=1) - p.c2 * np.sum(torques ** 2, axis=1)
    by_hand = float(np.sum(np.exp(-BETA * k * DT) * (1 - math.exp(-BETA * DT)) / BETA * rates))
    assert result.return_ == pytest.approx(by_hand, rel=1e-13)
    assert result.return_ == pytest.approx(result.objective_return, abs=1e-8)
    assert result.horizon_return + result.tail_return == pytest.approx(result.return_, rel=1e-13)
    assert result.swingup_time is not None and result.swingup_time < 3.0
    assert np.all(np.abs(wrap_angle(states[-1, :n])) < 1e-6)
    # Every template policy is a torque sequence: the optimum must beat the best template
    # parameters a search found (about -7.9) and the 3 N m pendulum must pump.
    assert result.return_ > -7.9
    assert result.reversals_below_horizontal >= 1


def test_mirrored_starts_reach_the_same_optimum():
    problem = make_problem('swingup1', {}, horizon=5.0)
    tr = Transcription(problem, jit=False)
    values = []
    for direction in (+1, -1):
        gain = upright_gain(tr, upright_target(problem, direction=direction))
        guess = pump_guess(problem, gain, direction, 20.0)
        X, U, sol, target, entry = optimise_start(tr, guess)
        assert entry['converged'], entry
        values.append(-sol['objective'])
        assert np.all(np.sign(U[:5, 0]) == direction)  # it really went the other way
    assert values[0] == pytest.approx(values[1], abs=1e-9)


def test_mirrored_guess_is_the_mirror_trajectory_of_the_simulator():
    problem = make_problem('swingup2', {}, horizon=2.0)
    rng = np.random.default_rng(2)
    guess = random_guess(problem, rng, +1, 0)
    mirrored = mirror_guess(problem, guess)
    np.testing.assert_array_equal(mirrored.X[0], problem.x0)
    states, _ = simulate(problem, mirrored.U)
    np.testing.assert_allclose(states, mirrored.X, atol=1e-9)
    assert project_return(problem, states[:-1, :2], mirrored.U) == pytest.approx(
        project_return(problem, guess.X[:-1, :2], guess.U), rel=1e-12)
    assert first_push(problem, mirrored.U) == -first_push(problem, guess.U) != 0
    np.testing.assert_allclose(mirrored.target, [2 * math.pi - guess.target[0], 0, 0, 0],
                               atol=1e-12)


def test_evaluator_reproduces_batch_rollout_returns(tmp_path):
    task = make_task('swingup1', balance_duration=1.0, max_peaks=2)
    problem = make_problem('swingup1', {'balance_duration': 1.0, 'max_peaks': 2})
    specs = [EpisodeSpec('start', True)] * 4
    rollout = BatchRollout(task, InitialPolicy(task), specs, np.random.default_rng(5))
    x = np.tile(problem.x0, (len(specs), 1))
    applied = np.zeros((len(specs), 1))
    while not rollout.done:
        u = rollout.act(x[:, :1], x[:, 1:], None, applied)
        x, applied = dynamics.step(problem.model, x, u, DT)
    episodes = {e.env_index: e for e in rollout.pop_episodes()}
    trajectories = rollout.pop_trajectories()
    assert len(trajectories) == len(specs)
    for traj in trajectories:
        expected = episodes[traj.env_index].episode_return
        assert project_return(problem, traj.q, traj.u) == pytest.approx(expected, rel=1e-12)
        path = write_rollout_csv(tmp_path / f'greedy_rollout_{traj.env_index}.csv', traj)
        report = rollout_report(problem, read_rollout_csv(path))
        assert report['return'] == pytest.approx(expected, rel=1e-8)
        assert report['ticks'] == len(traj.t)
        assert report['max_step_defect'] < 1e-6


def test_warm_start_refines_a_template_rollout(tmp_path):
    problem = make_problem('swingup1', {}, horizon=5.0)
    guess = template_guesses(problem, 1, seed=1, episodes=50)[0]
    N = problem.ticks
    traj = GreedyTrajectory(env_index=0, episode_id=0, condition='start',
                            t=np.arange(N) * DT, template=np.zeros(N, dtype=int),
                            q=guess.X[:N, :1], dq=guess.X[:N, 1:], u=guess.U)
    (tmp_path / 'run').mkdir()
    write_rollout_csv(tmp_path / 'run' / 'greedy_rollout.csv', traj)
    learned = rollout_report(problem, read_rollout_csv(tmp_path / 'run'))
    result = optimal_return('swingup1', {}, horizon=5.0, starts=0, tail=0.0,
                            warm_start=tmp_path / 'run', jit=False)
    assert [s['label'] for s in result.starts] == ['warm-start']
    assert result.return_ > learned['return']


def test_warm_starts_from_plans_and_a_neighbouring_robot(tmp_path):
    """Several warm starts, one of them a stored optimum of a stronger robot (its torques
    clipped to this limit): each is a start of its own, and the optimum is at least as good
    as each start's own return."""
    problem = make_problem('swingup1', {}, horizon=5.0)
    guesses = template_guesses(problem, 2, seed=1, episodes=50)
    N = problem.ticks
    for k, guess in enumerate(guesses):
        traj = GreedyTrajectory(env_index=0, episode_id=0, condition='start',
                                t=np.arange(N) * DT, template=np.zeros(N, dtype=int),
                                q=guess.X[:N, :1], dq=guess.X[:N, 1:], u=guess.U * 1.5)
        (tmp_path / f'run{k}').mkdir()
        write_rollout_csv(tmp_path / f'run{k}' / 'greedy_rollout.csv', traj)
    clipped = warm_start_guess(problem, read_rollout_csv(tmp_path / 'run0'))
    assert np.abs(clipped.U).max() <= problem.torque_limit[0]
    result = optimal_return('swingup1', {}, horizon=5.0, starts=0, tail=0.0, jit=False,
                            warm_start=[tmp_path / 'run0', tmp_path / 'run1'])
    assert [s['label'] for s in result.starts] == ['warm-start 1', 'warm-start 2']
    assert result.label in ('warm-start 1', 'warm-start 2')
    assert result.return_ == max(s['return'] for s in result.starts if s['return'] is not None)


@pytest.mark.skipif(shutil.which('gcc') is None and shutil.which('cc') is None,
                    reason='no C compiler for the JIT')
def test_compiled_and_interpreted_derivatives_agree():
    problem = make_problem('swingup1', {}, horizon=1.0, x0=[0.3, 0.2])
    guess = interp_guess(problem, 0)
    objectives = []
    for jit in (False, True):
        tr = Transcription(problem, jit=jit)
        assert tr.jit is jit
        X, U, sol, target, entry = optimise_start(tr, guess)
        assert entry['converged'], entry
        objectives.append(sol['objective'])
    assert objectives[0] == pytest.approx(objectives[1], rel=1e-9)


def test_command_writes_csv_json_and_plot(tmp_path):
    out = tmp_path / 'ref'
    env = dict(os.environ)
    cmd = [sys.executable, str(ROOT / 'scripts' / 'optimal_reference.py'), 'swingup1',
           '--set', 'c2=0.075', '--horizon', '4', '--starts', '1', '--tail', '0.5',
           '--no-jit', '--out', str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((out / 'optimal.json').read_text())
    assert summary['overrides'] == {'c2': 0.075} and summary['settings']['c2'] == 0.075
    assert (out / 'optimal.png').stat().st_size > 10_000
    data = np.genfromtxt(out / 'optimal_torques.csv', delimiter=',', names=True)
    assert data.dtype.names == ('t', 'q1', 'dq1', 'u1')
    assert len(data) == 450
    problem = make_problem('swingup1', {'c2': 0.075}, horizon=4.0)
    again = project_return(problem, data['q1'][:, None], data['u1'][:, None])
    assert again == pytest.approx(summary['return'], rel=1e-12)
    assert f'{summary["return"]:.6f}' in done.stdout
    assert isinstance(summary['shoulder_torque_reversals'], int)

    bad = subprocess.run(cmd[:3] + ['--set', 'c2=-1', '--out', str(tmp_path / 'bad')],
                         capture_output=True, text=True, timeout=120, env=env)
    assert bad.returncode != 0 and 'bad task parameter' in bad.stderr
    heavy = subprocess.run(cmd[:3] + ['--set', 'link_mass=[-1]', '--out', str(tmp_path / 'bad')],
                           capture_output=True, text=True, timeout=120, env=env)
    assert heavy.returncode != 0 and 'link_mass must be > 0' in heavy.stderr
