"""CMA-ES over template sequences: the peer method of the comparisons.

    python scripts/cma_peer.py swingup2 --seed 100      # every sequence the task allows
    python scripts/cma_peer.py swingup2 --sequence m0,m3,m4,m5 --seed 0
    python scripts/cma_peer.py swingup1 --set c2=0.075 --sequence m0,m3,m4,m5 --episodes 1530
    python scripts/cma_peer.py balance2_random --sequence m1,m0 --oracle   # per held-out push
    python scripts/cma_peer.py swingup1 --start RUN_DIR --step 0.3 --attribute  # where a run loses

Episodic black-box search, what a user might pick instead of a value-based learner: CMA-ES
(the ``cma`` package) on the concatenated parameters of a fixed sequence of the task's own
templates (`mt_executor.open_loop`), with the same bounds and the same simulator and rollout
cores as a learning run. Without ``--sequence`` it takes no hint of which sequence: one
CMA-ES for each sequence of at most ``--max-templates`` templates that the task allows (8:
up to three peaks on the swing-ups), sharing the one budget by successive halving (the
better half of the sequences goes on after each round; `mt_run.cma_peer.halving_schedule`). One generation is one batch of a learning run's size: L candidate
plans plus one episode of the distribution's mean (the "greedy" episode, as in a run), per
start condition; a candidate's fitness is its return averaged over the conditions. So a
budget of N episodes is N episodes of either method (default: a default run's,
``max_batches`` x B).

The search runs in the unit cube of the bounds, starting at the templates' initial means
with the initial standard deviations as CMA's per-coordinate step sizes: where the learner's
exploration starts. The output folder is a run folder (learning_curve.csv, the final plan's
greedy_rollout.csv, evaluation.json, summary.json with the optimum's fraction, the plots),
plus plan.json: the sequences tried, the final mean plan and the best plan seen, per
template. The final plan is what the search hands the user: the best plan it evaluated (a
``*_random`` task: the best sequence's mean plan, since a candidate there met one random
start).
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

import _env

_env.ensure()

from mt_run import parameters, pure_loop  # noqa: E402
from mt_run.cma_peer import oracle_search, search, start_plan  # noqa: E402
from mt_executor.open_loop import PlanSpace, allowed_sequences  # noqa: E402

CONFIG = _env.ROOT / 'config'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('task', choices=parameters.task_names(CONFIG))
    ap.add_argument('--sequence', metavar='m0,m3,m4,m5',
                    help='one fixed template sequence (names or ids), ending the episode '
                         '(default: every sequence the task allows, see --max-templates)')
    ap.add_argument('--max-templates', type=int, default=8, metavar='N',
                    help='without --sequence: the longest sequences tried (default 8)')
    ap.add_argument('--start', type=pathlib.Path, metavar='RUN_DIR',
                    help='start from the final greedy plan of a run folder (its '
                         'evaluation.json; its sequence unless --sequence is given)')
    ap.add_argument('--step', type=float, default=1.0,
                    help='initial step sizes, in initial standard deviations (default 1)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--episodes', type=int, help='budget (default: a default run\'s, '
                                                 'max_batches x (L + 1) per condition)')
    ap.add_argument('--popsize', type=int, help='candidates per generation (default: L)')
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE')
    ap.add_argument('--oracle', action='store_true',
                    help='a *_random task: CMA-ES on each held-out condition alone, each with '
                         '--episodes (default a whole run\'s), into OUT/oracle.json')
    ap.add_argument('--attribute', action='store_true',
                    help='with --start: afterwards, the start plan with each template\'s '
                         'parameters from the best plan found (and the best plan with each '
                         'from the start plan), into OUT/attribution.json')
    ap.add_argument('--out', type=pathlib.Path)
    args = ap.parse_args(argv)
    if args.attribute and (args.start is None or args.oracle):
        raise SystemExit('--attribute compares the plan of --start RUN_DIR with the best plan '
                         'found; give --start (and not --oracle)')
    out = args.out or _env.ROOT / 'runs' / f'cma-{args.task}-{time.strftime("%Y%m%d-%H%M%S")}'
    try:  # run_graph.py's range of seeds
        parameters.check_choices(seed=args.seed)
    except ValueError as error:
        ap.error(str(error))
    params = parameters.run_parameters(CONFIG, args.task, seed=args.seed, sets=args.set)
    task = pure_loop.task_from_parameters(params)
    start = None
    if args.start is not None:
        sequence, start = start_plan(args.start, params['task'])
    if args.sequence:
        sequence = [s.strip() for s in args.sequence.split(',')]
    if args.sequence or args.start is not None:
        try:
            space = PlanSpace(task, sequence)
            if start is not None:
                space.split(start)
        except ValueError as error:
            raise SystemExit(f'--sequence: {error}') from None
        sequences = [space.sequence]
    elif args.oracle:
        raise SystemExit('--oracle needs one sequence: give --sequence')
    else:
        sequences = allowed_sequences(task, args.max_templates)
        if not sequences:
            raise SystemExit(f'--max-templates {args.max_templates}: no sequence of '
                             f'{task.name} ends that soon; give more')

    if args.oracle:
        record = oracle_search(params, sequence, out, args.episodes, args.popsize,
                               lambda row, total: print(
                                   f'\r[cma] generation {row["iteration"]}/{total}: mean of the '
                                   f'best per condition {row["mean_best"]:.3f}', end='',
                                   file=sys.stderr, flush=True))
        held = record['held_out']
        print(f'\noracle: {held["success_rate"]:.0%} of {held["count"]} held-out conditions '
              f'succeed, mean {held["mean_return"]:.4f}, worst {held["worst_return"]:.4f} '
              f'({record["budget_multiple"]:.3g} x a learning run\'s episodes); {out}')
        return 0

    def progress(row, total):
        print(f'\r[cma] generation {row["iteration"]}/{total} ({" ".join(row["sequence"])}): '
              f'mean plan {row["greedy_return"]:.3f}, best {row["best_return"]:.3f}\033[K',
              end='', file=sys.stderr, flush=True)
    try:
        summary = search(params, sequences, out, args.episodes, args.popsize, progress, start,
                         args.step, args.attribute)
    except ValueError as error:  # a budget too small for the sequences
        raise SystemExit(f'--episodes: {error}') from None
    print(file=sys.stderr)
    for row in summary.get('attribution', []):
        fraction = row['fraction_of_optimum']
        print(f'{row["plan"]:>12}  {row["return"]:9.4f}  gain {row["gain"]:+.4f}'
              + (f'  {fraction:.3f} of the optimum' if fraction is not None else ''))
    fraction = summary['final_fraction_of_optimum']
    print(f'final {summary["final_greedy_return"]:.4f}, best {summary["best_greedy_return"]:.4f}'
          + (f', {fraction:.3f} of the optimum {summary["optimal_return"]:.4f}'
             if fraction is not None else '')
          + f' ({" ".join(summary["parameters"]["sequence"])}, {summary["episodes"]} episodes);'
          f' {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
