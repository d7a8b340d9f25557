"""The robot-variants benchmark (`mt_run.robot_variants`, scripts/bench_robots.py) and the
rule that a stored optimum is a bound: no stored template plan may beat it."""
import dataclasses
import json
import pathlib

import pytest

from mt_run import robot_variants
from mt_run.parameters import run_parameters
from mt_sim.robots import robot_from_parameters

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.parametrize('task', sorted(robot_variants.VARIANTS))
def test_every_variant_is_a_robot_the_task_file_runs(task):
    variants = robot_variants.VARIANTS[task]
    assert len(variants) >= 8 and variants[0].name == 'default' and not variants[0].sets
    names = [v.name for v in variants]
    assert len(set(names)) == len(names)
    for k, v in enumerate(variants):
        assert not v.after or v.after in names[:k], f'{v.name} continues from a later one'
        params = run_parameters(ROOT / 'config', task, seed=100, sets=list(v.sets))
        robot_from_parameters(params['robot'], params)  # a robot the simulator builds
    with pytest.raises(ValueError, match='no variant nope'):
        robot_variants.plan([task], 100, ['default', 'nope'])
    both = robot_variants.plan(sorted(robot_variants.VARIANTS), 100, ['u5_2.5'])
    assert {(j.task, j.variant.name) for j in both} == {('swingup2', 'u5_2.5')}
    one = robot_variants.plan(sorted(robot_variants.VARIANTS), 100, ['swingup2:default', 'u2'])
    assert {(j.task, j.variant.name) for j in one} == {('swingup2', 'default'), ('swingup1', 'u2')}


def _fake(runs, job, kind, content):
    folder = job.folder(runs, kind)
    folder.mkdir(parents=True)
    for name, record in content.items():
        (folder / name).write_text(json.dumps(record))


def test_a_plan_that_beats_the_optimum_is_marked(tmp_path):
    jobs = robot_variants.plan(['swingup1'], 100, ['default', 'u2'])
    for job, optimum in zip([j for j in jobs if j.kind == 'optimum'], (-8.0, -9.0)):
        _fake(tmp_path, job, 'mt', {'summary.json': {
            'best_greedy_return': -8.5, 'final_greedy_return': -8.6, 'worst_of_last_10': -9.5,
            'episodes': 6630}})
        _fake(tmp_path, job, 'peer', {'summary.json': {}, 'plan.json': {
            'best_return': -8.4, 'final_return': -8.4, 'sequence': ['m0', 'm3', 'm4', 'm5'],
            'episodes': 6630}})
        _fake(tmp_path, job, 'optimum', {'optimal.json': {
            'return': optimum, 'shoulder_torque_reversals': 2, 'best_start': 'warm-start 2',
            'settings': {'torque_limit_Nm': [3.0]}}})
    rows = robot_variants.table_rows(jobs, tmp_path)
    assert [(r['variant'], r['bound']) for r in rows] == [('default', True), ('u2', False)]
    assert rows[0]['best_plan'] == -8.4 and rows[0]['mt_fraction'] == pytest.approx(8 / 8.6)
    assert rows[0]['mt_of_best_plan'] == pytest.approx(8.4 / 8.6)
    assert rows[0]['elbow_reversals'] is None, 'one joint, no elbow'
    table = robot_variants.format_table(rows)
    assert 'NOT A BOUND' not in table.splitlines()[2] and 'NOT A BOUND' in table.splitlines()[3]
    incomplete = dataclasses.replace(jobs[0], variant=robot_variants.VARIANTS['swingup1'][1])
    assert robot_variants.table_rows([incomplete], tmp_path) == []


def test_the_elbow_reversals_are_counted_until_the_pendulum_balances(tmp_path):
    """u2 +2, -2 (a blip below 10 % of the limit between), +2, then after the swing-up
    time a -2 that does not count: 2 reversals."""
    u2 = [2.0] * 5 + [0.1] + [-2.0] * 5 + [2.0] * 5 + [-2.0] * 5
    rows = [f'{0.01 * k:.2f},0,0,0,0,0,{u}' for k, u in enumerate(u2)]
    (tmp_path / 'optimal_torques.csv').write_text('t,q1,q2,dq1,dq2,u1,u2\n' + '\n'.join(rows))
    optimum = {'swingup_time_s': 0.16, 'reversal_threshold_Nm': 0.6,
               'settings': {'torque_limit_Nm': [6.0, 3.0], 'control_period_s': 0.01}}
    assert robot_variants.elbow_reversals(tmp_path, optimum) == 2
    assert robot_variants.elbow_reversals(tmp_path, {**optimum, 'swingup_time_s': None}) == 3


def test_no_stored_template_plan_beats_its_stored_optimum():
    """results/robots: every row's optimum is at least its best template plan;
    results/optimal: every warm start of the same robot (it follows the dynamics) scores at
    most the optimum it started."""
    stored = ROOT / 'results' / 'robots' / 'robots.json'
    rows = json.loads(stored.read_text())['rows'] if stored.exists() else []
    for r in rows:
        assert r['optimum'] >= r['best_plan'] - 1e-9, (r['task'], r['variant'])
    checked = 0
    for path in sorted((ROOT / 'results' / 'optimal').glob('*/optimal.json')):
        entry = json.loads(path.read_text())
        for start in entry.get('warm_starts', []):
            if isinstance(start, dict) and start.get('max_step_defect', 1.0) < 1e-6:
                assert entry['return'] >= start['return'] - 1e-9, (path, start['path'])
                checked += 1
        for start in entry.get('starts', []):
            if start.get('return') is not None:
                assert entry['return'] >= start['return'] - 1e-9, (path, start['label'])
                checked += 1
    assert checked > 0, 'no stored optimum records its starts'


def test_the_readme_block_summarises_each_task():
    rows = [{'task': 'swingup1', 'seed': 1000, 'reversals': r, 'mt_fraction': f,
             'mt_of_best_plan': b, 'mt_final': m, 'peer_final': p}
            for r, f, b, m, p in ((0, 0.99, 1.0, -8.0, -8.05), (2, 0.90, 0.89, -9.0, -8.0),
                                  (3, 0.95, 1.0, -8.5, -8.5))]
    block = robot_variants.readme_block({'command': 'python scripts/bench_robots.py',
                                         'rows': rows})
    line = next(x for x in block.splitlines() if x.startswith('| `swingup1`'))
    assert line == '| `swingup1` | 3 | 0, 2, 3 | 0.947 (0.900) | 0.963 (0.890) | 2 of 3 |'
    assert 'seed 1000' in block
