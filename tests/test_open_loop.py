"""Open-loop template plans (`mt_executor.open_loop`) and the CMA-ES peer (mt_run/cma_peer.py,
scripts/cma_peer.py)."""
import csv
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from mt_executor.open_loop import PlanSpace, SequencePolicy, allowed_sequences, swapped_plans
from mt_executor.rollout import BatchRollout, InitialPolicy
from mt_executor.tasks import make_task
from mt_executor.tasks.task import EpisodeSpec
from mt_sim.batch import BatchSim
from mt_sim.robots import make_robot

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHORT = ['balance_duration=1.0', 'episodes=6']  #: swingup1, a small batch of short episodes


def peer_parameters(sets=SHORT):
    from mt_run.parameters import run_parameters
    return run_parameters(ROOT / 'config', 'swingup1', seed=0, sets=sets)


def refused(*argv):
    """scripts/cma_peer.py's exit status and last line of stderr for ``argv``."""
    result = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'cma_peer.py'), *argv],
                            capture_output=True, text=True, timeout=120)
    return result.returncode, result.stderr.strip().splitlines()[-1]


def play(task, policy, num_envs):
    from mt_run.pure_loop import collect
    sim = BatchSim(make_robot(task.robot, torque_limit=tuple(task.torque_limit)), num_envs,
                   task.control_period, 4)
    rollout = BatchRollout(task, policy, [EpisodeSpec('start', False)] * num_envs,
                           np.random.default_rng(3))
    collect(sim, rollout)
    return sorted(rollout.pop_episodes(), key=lambda e: e.env_index), rollout


def test_a_plan_replays_the_episode_it_was_taken_from():
    """The template sequence and parameters of episodes of the initial policy, played as
    open-loop plans, give the same returns to the last bit: the plan is the whole policy."""
    task = make_task('swingup1', balance_duration=1.0)
    episodes, _ = play(task, InitialPolicy(task), 6)
    for e in episodes:
        space = PlanSpace(task, e.template_sequence)
        again, rollout = play(task, SequencePolicy(space, [np.concatenate(e.params)]), 1)
        assert rollout.policy_errors == 0
        assert again[0].template_sequence == e.template_sequence
        assert again[0].episode_return == e.episode_return


def test_a_population_is_one_batch_each_environment_its_own_plan():
    task = make_task('swingup1', balance_duration=1.0)
    space = PlanSpace(task, ['m0', 'm3', 'm4', 'm5'])
    plans = space.init_mean + np.outer([0.0, -0.5, 0.5], space.init_std)
    together, _ = play(task, SequencePolicy(space, plans), 3)
    for plan, e in zip(plans, together):
        alone, _ = play(task, SequencePolicy(space, [plan]), 1)
        assert e.episode_return == alone[0].episode_return
        assert np.allclose(np.concatenate(e.params), np.concatenate(space.split(plan)))
    assert len({e.episode_return for e in together}) == 3


def test_plan_space_refuses_what_the_task_does_not_allow():
    task = make_task('swingup2')
    space = PlanSpace(task, ['m0', 'm3', 'm4', 'm5'])
    assert space.dimension == 5 + 5 + 3 + 8 and space.names == ['m0', 'm3', 'm4', 'm5']
    assert space.param_names[0] == 'm0.a_1' and space.param_names[-1] == 'm5.k2_22'
    with pytest.raises(ValueError, match='m1 may not be template 2.*allowed there: m3, m5'):
        PlanSpace(task, ['m0', 'm1', 'm2', 'm5'])
    with pytest.raises(ValueError, match='does not end an episode.*go on with m4'):
        PlanSpace(task, ['m0', 'm3'])
    with pytest.raises(ValueError, match="unknown template 'm9'"):
        PlanSpace(task, ['m0', 'm9'])
    with pytest.raises(ValueError, match='has 21 parameters, got 3'):
        space.split([1.0, 2.0, 3.0])
    capped = PlanSpace(make_task('swingup2', max_peaks=1), [0, 3, 4, 5])  # ids work too
    with pytest.raises(ValueError, match='m1 may not be template 4.*allowed there: m5'):
        PlanSpace(capped.task, [0, 3, 4, 1, 2, 5])


def test_cma_peer_writes_a_run_folder_and_is_deterministic(tmp_path):
    """A tiny CMA-ES search: one batch of a run's size per generation (candidates plus the
    mean), the curve, the mean plan's rollout, plan.json and the summary, the same twice."""
    from mt_run.cma_peer import search
    for name in ('a', 'b'):
        search(peer_parameters(), ['m0', 'm3', 'm4', 'm5'], tmp_path / name, episodes=21)
    a, b = tmp_path / 'a', tmp_path / 'b'
    with open(a / 'learning_curve.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    assert [int(r['episodes']) for r in rows] == [7, 14, 21], '3 generations of 6 + 1'
    strip = lambda p: [line.rsplit(',', 1)[0] for line in p.read_text().splitlines()]  # noqa: E731
    assert strip(a / 'learning_curve.csv') == strip(b / 'learning_curve.csv')
    plan = json.loads((a / 'plan.json').read_text())
    assert plan == json.loads((b / 'plan.json').read_text())
    # the search's episodes; the final evaluation is one greedy episode per condition, not
    # counted, as a learning run's is not
    assert plan['sequence'] == ['m0', 'm3', 'm4', 'm5'] and plan['episodes'] == 21
    assert plan['best_return'] >= max(float(r['mean_return']) for r in rows)
    assert [p['template'] for p in plan['mean_plan']] == plan['sequence']
    summary = json.loads((a / 'summary.json').read_text())
    assert summary['final_greedy_return'] == pytest.approx(plan['final_return'])
    evaluation = json.loads((a / 'evaluation.json').read_text())
    assert evaluation['conditions']['start']['template_sequence'] == [0, 3, 4, 5]
    assert summary['parameters']['method'] == 'cma-es'
    for name in ('greedy_rollout.csv', 'evaluation.json', 'learning_curve.png', 'torques.png'):
        assert (a / name).exists(), name
    code, line = refused('swingup1', '--sequence', 'm0,m1,m2,m5', '--out', str(tmp_path / 'c'))
    assert code == 1 and 'm1 may not be template 2' in line, line


def test_allowed_sequences_are_the_tasks_own_and_end_an_episode():
    task = make_task('swingup2', max_peaks=5)
    names = [' '.join(task.templates[i].name for i in seq) for seq in allowed_sequences(task, 8)]
    assert names == ['m0 m5', 'm0 m3 m4 m5', 'm0 m3 m4 m1 m2 m5', 'm0 m3 m4 m1 m2 m3 m4 m5']
    for seq in allowed_sequences(task, 8):
        PlanSpace(task, seq)  # each is a whole episode the ordering allows
    capped = allowed_sequences(make_task('swingup2', max_peaks=1), 8)
    assert [len(seq) for seq in capped] == [2, 4]
    assert allowed_sequences(make_task('balance2'), 8) == [[0], [1, 0]]


def test_successive_halving_spends_the_budget_exactly():
    from mt_run.cma_peer import halving_schedule
    assert halving_schedule(4, 130) == [(4, 10), (2, 21), (1, 48)]
    assert halving_schedule(1, 130) == [(1, 130)]
    for arms, generations in ((3, 20), (4, 12), (5, 61)):
        schedule = halving_schedule(arms, generations)
        assert sum(n * each for n, each in schedule) == generations
        assert all(each >= 1 for _, each in schedule) and schedule[-1][0] == 1
    with pytest.raises(ValueError, match='at least 12'):
        halving_schedule(4, 11)


def test_cma_peer_without_a_sequence_searches_every_allowed_one(tmp_path):
    """No hint of the sequence: all four of swingup1's up to three peaks share one budget;
    the final is the best plan evaluated, and the same seed gives the same search."""
    from mt_run.cma_peer import search
    task = make_task('swingup1')
    sequences = allowed_sequences(task, 8)
    for name in ('a', 'b'):
        search(peer_parameters(), sequences, tmp_path / name, episodes=84)
    plan = json.loads((tmp_path / 'a' / 'plan.json').read_text())
    assert plan == json.loads((tmp_path / 'b' / 'plan.json').read_text())
    tried = plan['sequences']
    assert [t['sequence'] for t in tried] == [[task.templates[i].name for i in seq]
                                              for seq in sequences]
    assert sorted(t['generations'] for t in tried) == [1, 1, 3, 7]  # rounds (4, 1), (2, 2), (1, 4)
    assert plan['final'] == 'best plan' and plan['episodes'] == 84
    assert plan['best_return'] == max(t['best_return'] for t in tried)
    winner = max(tried, key=lambda t: t['best_return'])
    assert plan['sequence'] == winner['sequence'] and winner['generations'] == 7
    assert plan['final_return'] == pytest.approx(plan['best_return'], abs=1e-9)
    code, line = refused('swingup1', '--episodes', '40', '--out', str(tmp_path / 'c'))
    assert code == 1 and 'cannot try 4 sequences' in line, line


def test_swapped_plans_take_one_template_at_a_time_from_the_other_plan():
    space = PlanSpace(make_task('swingup1'), ['m0', 'm3', 'm4', 'm5'])
    mine = space.init_mean
    theirs = np.clip(space.init_mean + space.init_std, space.lower, space.upper)
    plans = dict(swapped_plans(space, mine, theirs))
    assert list(plans) == ['start', 'only m0', 'all but m0', 'only m3', 'all but m3',
                           'only m4', 'all but m4', 'only m5', 'all but m5', 'all']
    assert np.array_equal(plans['start'], mine) and np.array_equal(plans['all'], theirs)
    m3 = slice(3, 6)   # m0 has 3 parameters, m3 the next 3
    only = plans['only m3']
    assert np.array_equal(only[m3], theirs[m3]) and np.array_equal(np.delete(only, m3),
                                                                     np.delete(mine, m3))
    but = plans['all but m3']
    assert np.array_equal(but[m3], mine[m3]) and np.array_equal(np.delete(but, m3),
                                                                np.delete(theirs, m3))


def test_cma_peer_attributes_a_start_plans_loss_to_its_templates(tmp_path):
    """--attribute replays the start plan exactly (its return is the run's final return),
    and the 'all' row is the best plan the search found."""
    from mt_run.cma_peer import search, start_plan
    search(peer_parameters(), ['m0', 'm3', 'm4', 'm5'], tmp_path / 'run', episodes=14)
    sequence, start = start_plan(tmp_path / 'run', 'swingup1')  # cma_peer.py --start RUN
    search(peer_parameters(), sequence, tmp_path / 'refined', episodes=14, start=start,
           attribute=True)
    rows = json.loads((tmp_path / 'refined' / 'attribution.json').read_text())['rows']
    by_plan = {r['plan']: r for r in rows}
    start = json.loads((tmp_path / 'run' / 'evaluation.json').read_text())
    assert by_plan['start']['return'] == start['conditions']['start']['return']
    best = json.loads((tmp_path / 'refined' / 'plan.json').read_text())['best_return']
    assert by_plan['all']['return'] == pytest.approx(best, abs=1e-12)
    assert len(rows) == 10 and by_plan['start']['gain'] == 0.0
    for r in rows:
        assert r['gain'] == pytest.approx(r['return'] - by_plan['start']['return'])
    code, line = refused('swingup1', '--sequence', 'm0,m3,m4,m5', '--attribute')
    assert code == 1 and 'give --start' in line, line
