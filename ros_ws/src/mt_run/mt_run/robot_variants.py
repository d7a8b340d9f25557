"""One task file, many robots: the jobs of the robot-variants benchmark and its table.

Per swing-up task, `VARIANTS` lists robots beside the task file's own: torque limits, link
masses and lengths, chosen so that the optima need from 0 to 3 shoulder reversals. Per
variant and seed three jobs run, each into its folder under OUT/runs/ (reused once
complete, so a stopped benchmark resumes):

- ``mt``: a learning run with the task file unchanged but for the robot (`pure_loop.run`);
- ``peer``: the CMA-ES peer over every sequence the task allows (`cma_peer.search`), with
  the MT run's episodes and the settings tuned for it (`PEER_SETTINGS`), its final the best
  plan it evaluated;
- ``optimum``: `optimal_reference.optimal_return`'s multi-start, warm-started from both
  plans above, the stored optimum of the same problem if any, and the optimum of the
  variant it continues from (``after``: torque limits stepped down from the task file's),
  so that it is at least as good as every plan known: a bound, not a local optimum.

`table_rows` reads the folders into rows; a row whose best template plan beats its optimum
is marked: that optimum is no bound (tests/test_robot_variants.py fails on a stored one).
`scripts/bench_robots.py` is the command line.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import time

from mt_run import benchmarks, optima, parameters, run_folder


@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    sets: tuple = ()  #: NAME=VALUE robot or task parameters; () is the task file's robot
    after: str = ''  #: the variant whose optimum is one of this one's warm starts


VARIANTS = {
    'swingup1': [Variant('default'), Variant('u5', ('torque_limit=[5.0]',)),
                 Variant('u4', ('torque_limit=[4.0]',)),
                 Variant('u2.5', ('torque_limit=[2.5]',), after='default'),
                 Variant('u2', ('torque_limit=[2.0]',), after='u2.5'),
                 Variant('m1.3', ('link_mass=[1.3]',), after='default'),
                 Variant('m0.8', ('link_mass=[0.8]',)),
                 Variant('l1.2', ('link_length=[1.2]',), after='default')],
    'swingup2': [Variant('default'), Variant('u10_5', ('torque_limit=[10.0,5.0]',)),
                 Variant('u8_4', ('torque_limit=[8.0,4.0]',)),
                 Variant('u5_2.5', ('torque_limit=[5.0,2.5]',), after='default'),
                 Variant('u4_2', ('torque_limit=[4.0,2.0]',), after='u5_2.5'),
                 Variant('m1.2', ('link_mass=[1.2,1.0]',), after='default'),
                 Variant('m0.8', ('link_mass=[0.8,0.8]',)),
                 Variant('l1.2', ('link_length=[1.2,1.0]',), after='default')],
}
KINDS = ('mt', 'peer', 'optimum')
#: [s] the optimum's horizon, ending upright at rest: the weakest variants pump for longer
#: than the 8 s that serve the task files' robots
HORIZON = 10.0
PEER_TEMPLATES = 8  #: the peer's longest sequences: up to three peaks on the swing-ups
#: the peer's settings per task where tuned (`cma_peer.search`; tuning seeds 100-101 on the
#: task file's robot and a weaker one: docs/tuning/swingup2-peer.md); else its defaults
PEER_SETTINGS = {'swingup2': {'popsize': 100}}


@dataclasses.dataclass(frozen=True)
class Job:
    kind: str  #: one of KINDS
    task: str
    variant: Variant
    seed: int
    sets: tuple = ()  #: NAME=VALUE items of every job (a smaller scale)

    def folder(self, runs: pathlib.Path, kind: str | None = None) -> pathlib.Path:
        return runs / f'{self.task}-{self.variant.name}-{kind or self.kind}-s{self.seed}'

    def params(self, config: pathlib.Path) -> dict:
        return parameters.run_parameters(config, self.task, seed=self.seed,
                                         sets=list(self.variant.sets) + list(self.sets))


def variant(task: str, name: str) -> Variant:
    """``task``'s variant ``name`` (an ``after`` of `VARIANTS`)."""
    return next(v for v in VARIANTS[task] if v.name == name)


def plan(tasks, seed: int, names=None, sets=()) -> list[Job]:
    """The jobs of ``tasks``' variants; ``names``: only those, NAME of whichever task has it
    or TASK:NAME of one task."""
    known = {v.name for task in tasks for v in VARIANTS[task]} | {
        f'{task}:{v.name}' for task in tasks for v in VARIANTS[task]}
    unknown = sorted(set(names or ()) - known)
    if unknown:
        raise ValueError(f'no variant {", ".join(unknown)} in {", ".join(tasks)}; they have '
                         f'{", ".join(sorted(k for k in known if ":" not in k))}')
    return [Job(kind, task, v, seed, tuple(sets)) for task in tasks for v in VARIANTS[task]
            if names is None or v.name in names or f'{task}:{v.name}' in names
            for kind in KINDS]


def done(job: Job, runs: pathlib.Path) -> bool:
    return (job.folder(runs) / ('optimal.json' if job.kind == 'optimum'
                                else 'summary.json')).exists()


def execute(config: pathlib.Path, job: Job, runs: pathlib.Path) -> str:
    """Run one job (in a worker process); 'reused' if its folder is complete."""
    if done(job, runs):
        return 'reused'
    from mt_run import pure_loop
    folder, params = job.folder(runs), job.params(config)
    if job.kind == 'mt':
        pure_loop.run(params, folder)
    elif job.kind == 'peer':
        from mt_executor.open_loop import allowed_sequences
        from mt_run import cma_peer
        task = pure_loop.task_from_parameters(params)
        episodes = run_folder.read_curve(job.folder(runs, 'mt'))[-1]['episodes']
        cma_peer.search(params, allowed_sequences(task, PEER_TEMPLATES), folder,
                        episodes=int(episodes), **PEER_SETTINGS.get(job.task, {}))
    else:
        _optimum(job, params, runs)
    return 'ran'


def _optimum(job: Job, params: dict, runs: pathlib.Path) -> None:
    """The multi-start optimum of the variant, warm-started from every plan known."""
    from mt_run.optimal_reference import optimal_return, write_csv, write_plot
    from mt_executor.tasks import task_parameters
    from mt_sim.robots import ROBOT_PARAMETERS
    problem = set(task_parameters(job.task)) | set(ROBOT_PARAMETERS)  # not the learner's
    overrides = {name: parameters.parse_value(value) for name, _, value in
                 (item.partition('=') for item in job.variant.sets + job.sets)
                 if name in problem}
    warm = [job.folder(runs, 'mt'), job.folder(runs, 'peer')]
    stored = optima.known_optimum(job.task, params)
    if stored is not None:
        warm.append(optima.ROOT / stored['folder'])
    if job.variant.after:  # its neighbour's optimum, where that was run (--variants)
        neighbour = dataclasses.replace(job, variant=variant(job.task, job.variant.after))
        if done(neighbour, runs):
            warm.append(neighbour.folder(runs))
    result = optimal_return(job.task, overrides, horizon=HORIZON, warm_start=warm)
    folder = job.folder(runs)
    folder.mkdir(parents=True, exist_ok=True)
    summary = result.summary()
    summary['warm_starts'] = [str(path) for path in warm]
    write_csv(folder / 'optimal_torques.csv', result)
    write_plot(folder / 'optimal.png', result)
    (folder / 'optimal.json').write_text(json.dumps(summary, indent=2) + '\n')


def run_jobs(config: pathlib.Path, jobs: list[Job], runs: pathlib.Path, workers: int,
             log=print) -> None:
    """The MT runs first, then the peers (they take the MT run's episodes), then the optima
    by the depth of their ``after`` chain (each needs its neighbour's)."""
    runs.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()

    def depth(job):
        v, d = job.variant, 0
        while v.after:
            v, d = variant(job.task, v.after), d + 1
        return d
    waves = [[j for j in jobs if j.kind == 'mt'], [j for j in jobs if j.kind == 'peer']]
    optimum_jobs = [j for j in jobs if j.kind == 'optimum']
    waves += [[j for j in optimum_jobs if depth(j) == d]
              for d in range(max(map(depth, optimum_jobs), default=-1) + 1)]
    k = 0
    for wave in waves:
        for job, future in benchmarks.in_pool([(j, (config, j, runs)) for j in wave], execute,
                                              workers):
            k += 1
            log(f'[robots] {k}/{len(jobs)} {future.result()} {job.folder(runs).name} '
                f'({time.monotonic() - started:.0f} s)')


def table_rows(jobs: list[Job], runs: pathlib.Path) -> list[dict]:
    """One row per (task, variant, seed) whose three jobs are complete."""
    rows = []
    for job in jobs:
        if job.kind != 'optimum' or not all(
                done(dataclasses.replace(job, kind=k), runs) for k in KINDS):
            continue
        optimum = json.loads((job.folder(runs) / 'optimal.json').read_text())
        mt = json.loads((job.folder(runs, 'mt') / 'summary.json').read_text())
        peer = json.loads((job.folder(runs, 'peer') / 'plan.json').read_text())
        best_plan = max(mt['best_greedy_return'], peer['best_return'])
        rows.append({
            'task': job.task, 'variant': job.variant.name, 'sets': list(job.variant.sets),
            'seed': job.seed, 'reversals': optimum['shoulder_torque_reversals'],
            'elbow_reversals': elbow_reversals(job.folder(runs), optimum),
            'optimum': optimum['return'], 'optimum_start': optimum['best_start'],
            'best_plan': best_plan, 'mt_final': mt['final_greedy_return'],
            'mt_worst_of_last_10': mt['worst_of_last_10'],
            'mt_fraction': optima.fraction_of_optimum(mt['final_greedy_return'],
                                                      optimum['return']),
            'mt_of_best_plan': optima.fraction_of_optimum(mt['final_greedy_return'],
                                                          best_plan),
            'peer_final': peer['final_return'], 'peer_sequence': ' '.join(peer['sequence']),
            'episodes': mt['episodes'], 'peer_episodes': peer['episodes'],
            'bound': optimum['return'] >= best_plan - 1e-9})
    return rows


def elbow_reversals(folder: pathlib.Path, optimum: dict) -> int | None:
    """Sign changes of the optimum's elbow torque u2 before it balances, counted as the
    shoulder's are (|u2| above the same fraction of its limit); None for one joint. The peak
    templates give both joints one timing, so a plan can follow few of them."""
    import numpy as np
    settings = optimum['settings']
    limits = settings['torque_limit_Nm']
    if len(limits) < 2:
        return None
    fraction = optimum['reversal_threshold_Nm'] / limits[0]
    ticks = np.loadtxt(folder / 'optimal_torques.csv', delimiter=',', skiprows=1)
    dt = settings['control_period_s']
    until = optimum['swingup_time_s']
    u2 = ticks[:len(ticks) if until is None else int(round(until / dt)), 6]
    return max(0, len(run_folder.push_segments(u2, dt, fraction * limits[1])) - 1)


def format_table(rows: list[dict]) -> str:
    """The rows as a Markdown table; an optimum beaten by a plan is marked NOT A BOUND."""
    lines = ['| task | variant | reversals (elbow) | optimum | best plan known | MT final | '
             'MT fraction | MT of the best plan | MT worst of last 10 | '
             'peer final (sequence) | episodes |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        elbow = '' if r['elbow_reversals'] is None else f' ({r["elbow_reversals"]})'
        lines.append(
            f'| {r["task"]} | {r["variant"]} {" ".join(r["sets"])} | {r["reversals"]}{elbow} | '
            f'{r["optimum"]:.3f}{"" if r["bound"] else " NOT A BOUND"} | '
            f'{r["best_plan"]:.3f} | {r["mt_final"]:.3f} | {r["mt_fraction"]:.3f} | '
            f'{r["mt_of_best_plan"]:.3f} | '
            f'{r["mt_worst_of_last_10"]:.3f} | {r["peer_final"]:.3f} ({r["peer_sequence"]}) | '
            f'{r["episodes"]} |')
    return '\n'.join(lines) + '\n'


README_BEGIN = '<!-- robots:begin -->'
README_END = '<!-- robots:end -->'


def readme_block(record: dict) -> str:
    """The README's short table of a `robots.json` record: per task the robots, the
    optimum's reversals, MT's fraction of the optimum and of the best template plan known
    (mean and worst) and on how many robots MT's final is within 1 % of the peer's or
    better."""
    lines = ['| task | robots | reversals of the optimum | optimum / MT final, mean (worst) '
             '| best template plan known / MT final, mean (worst) | MT final within 1 % of '
             'the peer\'s, or better |', '|---|---|---|---|---|---|']

    def mean_worst(values):
        return f'{sum(values) / len(values):.3f} ({min(values):.3f})'
    for task in sorted({r['task'] for r in record['rows']}):
        rows = [r for r in record['rows'] if r['task'] == task]
        matched = sum(r['mt_final'] >= 1.01 * r['peer_final'] for r in rows)
        reversals = sorted({r['reversals'] for r in rows})
        lines.append(f'| `{task}` | {len(rows)} | {", ".join(map(str, reversals))} | '
                     f'{mean_worst([r["mt_fraction"] for r in rows])} | '
                     f'{mean_worst([r["mt_of_best_plan"] for r in rows])} | '
                     f'{matched} of {len(rows)} |')
    seeds = sorted({r['seed'] for r in record['rows']})
    return '\n'.join(lines + ['', f'Generated by `python scripts/readme_table.py` from '
                                   f'`results/robots/robots.json` (`{record["command"]}`, '
                                   f'seed {", ".join(map(str, seeds))}).'])
