"""The *_random task variants: exploration from a draw, held-out conditions in the final
evaluation only, and the peers that the generalisation benchmark compares (mt_run.cma_peer)."""
import json
import pathlib

import numpy as np
import pytest

from mt_executor.rollout import BatchRollout, InitialPolicy, batch_rng
from mt_executor.schedule import BatchSchedule
from mt_executor.tasks import make_task

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_exploration_starts_are_drawn_inside_the_box_and_greedy_ones_are_nominal():
    task = make_task('swingup1_random', start_angle_spread=[0.3], start_velocity_spread=[0.5])
    specs = task.episode_specs()
    request = BatchRollout(task, InitialPolicy(task), specs, batch_rng(7, 3)).reset_request()
    greedy = np.array([s.greedy for s in specs])
    assert np.all(request.position[greedy] == np.pi) and np.all(request.velocity[greedy] == 0)
    q, dq = request.position[~greedy, 0], request.velocity[~greedy, 0]
    assert np.all(np.abs(q - np.pi) <= 0.3) and np.all(np.abs(dq) <= 0.5)
    assert np.std(q) > 0.1 and np.std(dq) > 0.2, 'spread over the box, not one start'
    again = BatchRollout(task, InitialPolicy(task), specs, batch_rng(7, 3)).reset_request()
    other = BatchRollout(task, InitialPolicy(task), specs, batch_rng(7, 4)).reset_request()
    assert np.array_equal(request.position, again.position), 'a new draw from (seed, batch)'
    assert not np.array_equal(request.position, other.position)


def test_a_fixed_start_task_draws_nothing_from_the_stream():
    task = make_task('swingup1')
    rng = batch_rng(0, 0)
    before = rng.bit_generator.state
    BatchRollout(task, InitialPolicy(task), task.episode_specs(), rng)
    assert rng.bit_generator.state == before, 'runs of the fixed tasks keep their streams'


def test_held_out_conditions_are_fixed_apart_and_only_in_the_final_evaluation():
    task = make_task('swingup2_random')
    assert len(task.held_out) == 25 and not set(task.held_out) & set(task.conditions)
    again = make_task('swingup2_random', episodes=3)
    assert [c.position for c in again.held_out.values()] == \
        [c.position for c in task.held_out.values()], 'the same held-out set for every run'
    learning = BatchSchedule(0, 2).rollout(task, InitialPolicy(task), 0, seed=1)
    assert {s.condition for s in learning.specs} == {'start'}
    schedule = BatchSchedule(2, 2)
    schedule.next()
    final = schedule.rollout(task, InitialPolicy(task), 2, seed=1)
    assert [s.condition for s in final.specs] == ['start'] + list(task.held_out)
    assert all(s.greedy for s in final.specs)
    assert task.num_envs(episodes=3) == 26 and task.rollout_file_name('H01') is None


def test_balance2_random_holds_out_pushes_between_its_nominal_ones():
    task = make_task('balance2_random')
    pushes = [c.push for c in task.held_out.values()]
    assert pushes == pytest.approx(np.arange(5.5, 30.0, 1.0))
    specs = task.episode_specs()
    request = BatchRollout(task, InitialPolicy(task), specs, batch_rng(0, 0)).reset_request()
    drawn = request.push[[not s.greedy for s in specs]]
    assert drawn.min() >= 5.0 and drawn.max() <= 30.0 and np.ptp(drawn) > 15.0
    assert list(request.push[[s.greedy for s in specs]]) == [10.0, 15.0, 20.0, 25.0]
    with pytest.raises(ValueError, match='push_range'):
        make_task('balance2_random', push_range=[20.0, 10.0])
    # exploration may reach beyond the held-out pushes; those stay where they were
    wider = make_task('balance2_random', push_range=[5.0, 40.0])
    assert [c.push for c in wider.held_out.values()] == pytest.approx(pushes)
    wide = BatchRollout(wider, InitialPolicy(wider), specs, batch_rng(0, 0)).reset_request()
    assert wide.push[[not s.greedy for s in specs]].max() > 30.0
    with pytest.raises(ValueError, match='held_out_range'):
        make_task('balance2_random', held_out_range=[30.0, 30.0])
    with pytest.raises(ValueError, match='start_angle_spread.*>= 0'):
        make_task('swingup1_random', start_angle_spread=[-0.1])


def test_a_learning_run_evaluates_the_held_out_starts_it_never_learned_from(tmp_path):
    from mt_run import pure_loop
    from mt_run.parameters import run_parameters
    out = tmp_path / 'run'
    params = run_parameters(ROOT / 'config', 'swingup1_random', seed=3, iterations=2, episodes=3,
                            sets=['held_out=6'])
    pure_loop.run(params, out)
    evaluation = json.loads((out / 'evaluation.json').read_text())
    held = evaluation['held_out']
    assert list(evaluation['conditions']) == ['start'] and held['count'] == 6
    returns = [e['return'] for e in held['conditions'].values()]
    assert held['worst_return'] == min(returns) and held['mean_return'] == pytest.approx(
        np.mean(returns))
    assert held['success_rate'] == np.mean([e['success'] for e in held['conditions'].values()])
    task = make_task('swingup1_random', held_out=6)
    for name, entry in held['conditions'].items():
        assert entry['start']['q'] == list(task.held_out[name].position)
    # the learner's data: episodes of the start condition only, none of a held-out start
    logged = [json.loads(line) for line in (out / 'data' / 'episodes.jsonl').open()]
    assert len(logged) == 2 * 4 and {e['condition'] for e in logged} == {'start'}
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['held_out']['count'] == 6 and 'conditions' not in summary['held_out']
    from mt_run import run_folder
    assert out / 'held_out.png' in run_folder.write_plots(out)  # as the launcher draws it
    assert (out / 'held_out.png').stat().st_size > 5000
    assert not list(out.glob('greedy_rollout_H*.csv')), 'held-out episodes: evaluation.json only'


def test_held_out_optima_are_found_by_start_state(tmp_path):
    from mt_run import optima
    stored = json.loads((ROOT / 'results' / 'optimal' / 'swingup1-c2_0.025' / 'optimal.json')
                        .read_text())
    entry = {'task': 'swingup1', 'robot': 'pendulum1', 'settings': stored['settings'],
             'conditions': {'H01': {'x0': [3.0, 0.2], 'return': -7.5}}}
    (tmp_path / 'x').mkdir()
    (tmp_path / 'x' / 'held_out.json').write_text(json.dumps(entry))
    params = {**make_task('swingup1_random').parameters(), 'robot': 'pendulum1'}
    assert optima.held_out_optimum('swingup1_random', params, [3.0, 0.2], tmp_path) == -7.5
    assert optima.held_out_optimum('swingup1_random', params, [3.0, 0.3], tmp_path) is None
    changed = {**params, 'c2': 0.075}
    assert optima.held_out_optimum('swingup1_random', changed, [3.0, 0.2], tmp_path) is None


def test_the_per_condition_oracle_tunes_each_held_out_start_on_its_own(tmp_path):
    from mt_run.cma_peer import oracle_search
    from mt_run.parameters import run_parameters
    params = run_parameters(ROOT / 'config', 'swingup1_random', seed=0, sets=['held_out=3'])
    record = oracle_search(params, ['m0', 'm3', 'm4', 'm5'], tmp_path / 'o', episodes=24,
                           popsize=7)
    assert record['generations'] == 3 and record['episodes_per_condition'] == 24
    assert record['budget_multiple'] == pytest.approx(3 * 24 / (30 * 51))
    held = record['held_out']
    assert held['count'] == 3 and set(held['conditions']) == {'H01', 'H02', 'H03'}
    sequences = {tuple(e['template_sequence']) for e in held['conditions'].values()}
    assert sequences == {(0, 3, 4, 5)}
    again = oracle_search(params, ['m0', 'm3', 'm4', 'm5'], tmp_path / 'p', episodes=24,
                          popsize=7)
    assert again['held_out']['mean_return'] == held['mean_return'], 'deterministic for a seed'


def test_a_random_swingup_may_start_with_a_peak_of_either_sign():
    from mt_executor.tasks.swingup import M0, M3
    assert np.flatnonzero(make_task('swingup1').start_mask).tolist() == [M0]
    assert np.flatnonzero(make_task('swingup1_random', negative_start=True).start_mask).tolist() \
        == [M0, M3]
    assert np.flatnonzero(make_task('swingup1_random').start_mask).tolist() == [M0]
