"""CMA-ES over template sequences: the peer method of the comparisons.

Episodic black-box search, what a user might pick instead of a value-based learner: CMA-ES
(the ``cma`` package) on the concatenated parameters of fixed sequences of the task's own
templates (`mt_executor.open_loop`), one CMA-ES per sequence sharing one budget by
successive halving, with the same bounds and the same simulator and rollout cores as a
learning run. One generation is one batch of a learning run's size: L candidate
plans plus one episode of the distribution's mean (the "greedy" episode, as in a run), per
start condition; a candidate's fitness is its return averaged over the conditions. The
search runs in the unit cube of the bounds, starting at the templates' initial means with
the initial standard deviations as CMA's per-coordinate step sizes: where the learner's
exploration starts. ``params`` are a run's merged parameters (`parameters.run_parameters`);
the output folder is a run folder. `scripts/cma_peer.py` is the command line.
"""
from __future__ import annotations

import json
import pathlib
import time

import numpy as np

from mt_run import pure_loop, run_folder
from mt_executor.open_loop import PlanSpace, SequencePolicy, swapped_plans
from mt_executor.rollout import BatchRollout, batch_rng
from mt_executor.tasks.task import EpisodeSpec
from mt_learner.curve import append_row, start_curve
from mt_sim.batch import BatchSim
from mt_sim.robots import robot_from_parameters


class PlanEvaluator:
    """Returns of plans: one batch of ``popsize + 1`` episodes per start condition (the
    task's, or ``conditions``, e.g. held-out ones), the last of each the mean plan's.
    A ``*_random`` task draws the candidates' starts from the batch's stream (seed, batch),
    as in a learning run."""

    def __init__(self, params: dict, sequence, popsize: int, conditions=None):
        self.task = pure_loop.task_from_parameters(params)
        self.space = PlanSpace(self.task, sequence)
        self.conditions = list(conditions or self.task.conditions)
        self.popsize = int(popsize)
        self.seed = int(params['seed'])
        model = robot_from_parameters(self.task.robot,
                                      {**params, 'torque_limit': self.task.torque_limit})
        self.batch = (self.popsize + 1) * len(self.conditions)
        self.sim = BatchSim(model, max(self.batch, len(self.task.evaluation_specs())),
                            self.task.control_period, int(params.get('substeps', 4)))

    def _collect(self, specs, plans: np.ndarray, batch_id: int, record: bool) -> BatchRollout:
        rollout = BatchRollout(self.task, SequencePolicy(self.space, plans), specs,
                               batch_rng(self.seed, batch_id), batch_id=batch_id,
                               first_episode_id=batch_id * self.batch, record_greedy=record)
        pure_loop.collect(self.sim, rollout)
        if rollout.policy_errors:
            raise RuntimeError(f'{rollout.policy_errors} decisions broke the sequence '
                               f'{" ".join(self.space.names)}')
        return rollout

    def run_each(self, plans: np.ndarray, means: np.ndarray, batch_id: int):
        """Per condition c its own candidates ``plans[c]`` (popsize, dim) and mean
        ``means[c]``: (returns (C, popsize), the means' returns (C,))."""
        specs = [EpisodeSpec(c, greedy=(i == self.popsize)) for c in self.conditions
                 for i in range(self.popsize + 1)]
        per_env = np.concatenate([np.vstack([p, m[None]]) for p, m in zip(plans, means)])
        rollout = self._collect(specs, per_env, batch_id, record=False)
        episodes = sorted(rollout.pop_episodes(), key=lambda e: e.episode_id)
        returns = np.array([e.episode_return for e in episodes]).reshape(
            len(self.conditions), self.popsize + 1)
        return returns[:, :-1], returns[:, -1]

    def run(self, plans: np.ndarray, mean: np.ndarray, batch_id: int):
        """One plan set for every condition: (candidate returns (popsize,) and the mean's
        return, each averaged over the conditions)."""
        C = len(self.conditions)
        returns, mean_returns = self.run_each(np.broadcast_to(plans, (C,) + plans.shape),
                                              np.broadcast_to(mean, (C,) + mean.shape), batch_id)
        return returns.mean(axis=0), float(mean_returns.mean())

    def evaluate(self, plan: np.ndarray, out: pathlib.Path, specs=None) -> dict:
        """The final evaluation of one plan (dim,), or one per episode (E, dim), as a
        learning run's (``specs`` default `Task.evaluation_specs`: each start condition, then
        each held-out one): greedy_rollout*.csv and evaluation.json in ``out``; returns the
        evaluation."""
        specs = self.task.evaluation_specs() if specs is None else specs
        rollout = self._collect(specs, np.broadcast_to(plan, (len(specs), plan.shape[-1])), 0,
                                record=True)
        return pure_loop.write_final_evaluation(self.task, rollout, 0, out)


def halving_schedule(arms: int, generations: int) -> list[tuple[int, int]]:
    """Successive halving of ``generations`` over ``arms`` sequences: (sequences alive,
    generations each) per round. ceil(log2 arms) + 1 rounds share the budget equally, the
    better half goes on after each round, and the last round's one survivor takes what is
    left, so the rounds spend exactly ``generations``."""
    alive = [arms]
    while alive[-1] > 1:
        alive.append((alive[-1] + 1) // 2)
    if generations < arms * len(alive):
        raise ValueError(f'a budget of {generations} generations cannot try {arms} sequences '
                         f'in {len(alive)} rounds: give at least {arms * len(alive)}')
    per_round = generations // len(alive)
    rounds = [(n, per_round // n) for n in alive[:-1]]
    return rounds + [(1, generations - sum(n * each for n, each in rounds))]


class _Arm:
    """CMA-ES on the plan of one sequence, and the best plan it has evaluated."""

    def __init__(self, params, sequence, popsize, start=None, step=1.0):
        import cma
        self.ev = PlanEvaluator(params, sequence, popsize)
        self.space = space = self.ev.space
        self.width = space.upper - space.lower
        x0 = np.concatenate(space.split(start)) if start is not None else space.init_mean
        options = {'popsize': popsize, 'seed': int(params['seed']) + 1,  # 0: from the clock
                   'bounds': [0.0, 1.0], 'CMA_stds': space.init_std / self.width,
                   'verbose': -9}
        self.es = cma.CMAEvolutionStrategy((x0 - space.lower) / self.width, float(step),
                                           options)
        self.best = (-np.inf, None)
        self.generations = 0

    def plan(self, x):
        return self.space.lower + np.clip(x, 0.0, 1.0) * self.width

    def generation(self, batch_id: int):
        """One batch: (the candidates' returns, the mean plan's return)."""
        xs = np.array(self.es.ask())
        theta, mean = self.plan(xs), self.plan(self.es.mean)
        returns, mean_return = self.ev.run(theta, mean, batch_id)
        self.es.tell(list(xs), list(-returns))  # cma minimises
        i = int(np.argmax(returns))
        for value, plan in ((returns[i], theta[i]), (mean_return, mean)):
            if value > self.best[0]:
                self.best = (float(value), plan)
        self.generations += 1
        return returns, mean_return


def search(params: dict, sequences, out: pathlib.Path, episodes: int | None = None,
           popsize: int | None = None, progress=None, start=None, step: float = 1.0,
           attribute: bool = False) -> dict:
    """CMA-ES on the plans of ``sequences`` (a list of sequences, or one sequence), sharing
    one budget by `halving_schedule`; writes the run folder ``out``; returns its summary.

    The final plan is the one the search hands the user: on a task with fixed starts the
    best plan it evaluated (its return is exact there, as a learning run's kept policy is),
    on a ``*_random`` task the final mean of the best sequence (a candidate's return there
    is one random start's). ``start``: the plan to start from (one sequence only; default:
    the templates' initial means); ``step``: the initial step sizes as a multiple of the
    templates' initial standard deviations; ``attribute`` (with ``start``): also
    :func:`attribution` of the start plan against the best plan found, in the summary's
    ``attribution``."""
    if not sequences or not isinstance(sequences[0], (list, tuple)):
        sequences = [sequences]
    if attribute and start is None:
        raise ValueError('attribute=True compares the start plan with the best one: give start')
    if start is not None and len(sequences) > 1:
        raise ValueError('a start plan belongs to one sequence; give that one')
    popsize = int(popsize or params['episodes'])
    arms = [_Arm(params, sequence, popsize, start, step) for sequence in sequences]
    batch = arms[0].ev.batch
    budget = int(episodes or int(params['max_batches']) * batch)
    generations = max(1, budget // batch)
    try:
        schedule = halving_schedule(len(arms), generations)
    except ValueError as error:
        raise ValueError(f'{budget} episodes, generations of {batch}: {error}') from None
    out.mkdir(parents=True, exist_ok=True)
    start_curve(out)
    started = time.monotonic()
    alive, g = list(range(len(arms))), 0
    for _, per_arm in schedule:
        for i in alive:
            for _ in range(per_arm):
                returns, mean_return = arms[i].generation(g)
                g += 1
                row = {'iteration': g, 'episodes': g * batch, 'greedy_return': mean_return,
                       'mean_return': float(returns.mean()),
                       'best_return': max(a.best[0] for a in arms),
                       'sequence': arms[i].space.names}
                append_row(out, g, row['episodes'], mean_return, row['mean_return'],
                           time.monotonic() - started)
                if progress is not None:
                    progress(row, generations)
        alive = sorted(alive, key=lambda i: -arms[i].best[0])[:(len(alive) + 1) // 2]
    winner = max(arms, key=lambda a: a.best[0])
    mean = winner.plan(winner.es.mean)
    handed = mean if winner.ev.task.spread is not None else winner.best[1]
    final = winner.ev.evaluate(handed, out)['mean_return']

    space = winner.space
    names = np.split(np.array([n.split('.', 1)[1] for n in space.param_names]),
                     np.cumsum(space.sizes)[:-1])

    def per_template(plan):
        return [{'template': template, **dict(zip(keys, np.round(theta, 6).tolist()))}
                for template, keys, theta in zip(space.names, names, space.split(plan))]
    (out / 'plan.json').write_text(json.dumps({
        'sequence': space.names, 'generations': generations, 'popsize': popsize,
        'episodes': generations * batch, 'final_return': final,
        'final': 'mean plan' if handed is mean else 'best plan', 'mean_plan':
        per_template(mean), 'best_return': winner.best[0],
        'best_plan': per_template(winner.best[1]),
        'sequences': [{'sequence': a.space.names, 'generations': a.generations,
                       'best_return': a.best[0]} for a in arms]}, indent=2))
    summary = run_folder.write_summary(out, winner.ev.task.name,
                                       {**params, 'method': 'cma-es', 'sequence': space.names,
                                        'popsize': popsize, 'step': float(step)},
                                       time.monotonic() - started)
    run_folder.write_plots(out)
    if attribute:
        summary['attribution'] = attribution(params, sequences[0], start, winner.best[1], out,
                                             summary.get('optimal_return'))
    return summary


def attribution(params: dict, sequence, start, best, out: pathlib.Path, optimum=None) -> list:
    """Which templates' parameters make ``start`` worse than ``best`` (two plans of
    ``sequence``): the returns of `open_loop.swapped_plans`, all in one batch, written to
    ``out/attribution.json``; rows of label, return, gain over ``start`` and, with
    ``optimum``, the fraction of it."""
    ev = PlanEvaluator(params, sequence, 2 * len(sequence) + 2)   # swapped_plans' count
    space = ev.space
    labelled = swapped_plans(space, start, best)
    plans = np.array([plan for _, plan in labelled])
    returns, _ = ev.run(plans, plans[0], 0)
    rows = [{'plan': label, 'return': float(r), 'gain': float(r - returns[0]),
             'fraction_of_optimum': None if optimum is None else float(optimum / r)}
            for (label, _), r in zip(labelled, returns)]
    (out / 'attribution.json').write_text(json.dumps({'sequence': space.names, 'rows': rows},
                                                     indent=2))
    return rows


def oracle_search(params: dict, sequence, out: pathlib.Path, episodes: int | None = None,
                  popsize: int | None = None, progress=None) -> dict:
    """The per-condition oracle of a ``*_random`` task: CMA-ES on the plan of ``sequence``,
    once per held-out condition, each with ``episodes`` of its own (default: a whole
    learning run's budget, so the oracle spends that many times more in all, one per
    held-out condition). All conditions step together in one batch. Writes
    ``out/oracle.json`` and the evaluation of each condition's best plan (evaluation.json
    ``held_out``); returns the oracle's record."""
    import cma
    seed = int(params['seed'])
    task = pure_loop.task_from_parameters(params)
    if not task.held_out:
        raise SystemExit(f'--oracle: {task.name} has no held-out conditions; take a *_random '
                         'task')
    popsize = int(popsize or params['episodes'])
    ev = PlanEvaluator(params, sequence, popsize, conditions=list(task.held_out))
    space, C = ev.space, len(ev.conditions)
    run_budget = int(params['max_batches']) * task.batch_size()
    budget = int(episodes or run_budget)
    generations = max(1, budget // (popsize + 1))
    width = space.upper - space.lower
    options = {'popsize': popsize, 'bounds': [0.0, 1.0], 'CMA_stds': space.init_std / width,
               'verbose': -9}
    strategies = [cma.CMAEvolutionStrategy((space.init_mean - space.lower) / width, 1.0,
                                           {**options, 'seed': seed * 1000 + c + 1})
                  for c in range(C)]
    best = np.full(C, -np.inf)
    best_plan = np.tile(space.init_mean, (C, 1))
    started = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    for g in range(generations):
        xs = np.array([es.ask() for es in strategies])
        theta = space.lower + np.clip(xs, 0.0, 1.0) * width
        means = space.lower + np.clip(np.array([es.mean for es in strategies]), 0.0, 1.0) * width
        returns, mean_returns = ev.run_each(theta, means, g)
        for c, es in enumerate(strategies):
            es.tell(list(xs[c]), list(-returns[c]))
            for value, plan in ((returns[c].max(), theta[c, returns[c].argmax()]),
                                (mean_returns[c], means[c])):
                if value > best[c]:
                    best[c], best_plan[c] = value, plan
        if progress is not None:
            progress({'iteration': g + 1, 'mean_best': float(best.mean())}, generations)
    specs = [EpisodeSpec(c, greedy=True) for c in ev.conditions]
    evaluation = ev.evaluate(best_plan, out, specs)
    record = {'task': task.name, 'sequence': space.names, 'seed': seed, 'popsize': popsize,
              'generations': generations, 'episodes_per_condition': generations * (popsize + 1),
              'learning_run_episodes': run_budget, 'conditions': C,
              'budget_multiple': generations * (popsize + 1) * C / run_budget,
              'held_out': evaluation['held_out'], 'wall_s': round(time.monotonic() - started, 1)}
    (out / 'oracle.json').write_text(json.dumps(record, indent=2))
    return record


def start_plan(run_dir: pathlib.Path, task: str):
    """(template ids, concatenated parameters) of a run folder's final greedy episode."""
    from mt_executor.evaluation import read_evaluation
    evaluation = read_evaluation(run_dir)
    if evaluation.get('task') != task or len(evaluation.get('conditions', {})) != 1:
        raise SystemExit(f'--start: {run_dir} has no final evaluation of {task} with one '
                         f'start condition (evaluation.json)')
    episode = next(iter(evaluation['conditions'].values()))
    return episode['template_sequence'], np.concatenate(episode['params'])
