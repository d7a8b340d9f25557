"""Optimal swing-up reference: trajectory optimisation on the project's exact dynamics and reward.

    python scripts/optimal_reference.py swingup1                       # the default task
    python scripts/optimal_reference.py swingup1 --set c2=0.075        # a paper variant
    python scripts/optimal_reference.py swingup2 --set torque_limit=[6.0,3.0]
    python scripts/optimal_reference.py swingup2 --warm-start runs/swingup2-...  # refine a run
    python scripts/optimal_reference.py swingup2 --set torque_limit=[5.0,2.5] \
        --warm-start results/optimal/swingup2-u6_3 --warm-start runs/cma-swingup2-...  # and more
    python scripts/optimal_reference.py swingup2 --single-push   # no shoulder torque reversal
    python scripts/optimal_reference.py swingup1_random --held-out    # its held-out starts

Prints the best discounted return of an open-loop torque sequence from the task's start
state (hanging at rest), the value the learner's motion templates are measured against, by
multi-start direct multiple shooting (casadi + IPOPT) on the simulator's discrete map and
the project's reward (the method: `mt_run.optimal_reference`). ``--set`` takes task and
robot parameters (e.g. ``--set link_mass=[1.5]``); ``--horizon`` seconds are optimised,
ending upright at rest, then ``--tail`` seconds of upright LQR hold are simulated;
``--warm-start`` (repeatable) adds a run folder's greedy rollout (MT's or the CMA-ES
peer's) or a stored optimum's ``optimal_torques.csv`` (its torques clipped to this setting's
limits) as one more start each: the best template plans known, and continuation from a
neighbouring robot, so the optimum is at least as good as each. optimal.json names the start
that won (``best_start``) and each warm start's own return (``warm_starts``).

Output (``--out DIR``, default ``runs/optimal-<task>-<time>/``): ``optimal_torques.csv``
(``t,q1[,q2],dq1[,dq2],u1[,u2]`` per tick), ``optimal.png`` (torques and angles vs time),
``optimal.json`` (return, settings, every start's result, swing-up time, the number of sign
reversals of the shoulder torque before balancing); with ``--held-out`` ``held_out.json``
(what `mt_run.optima` reads).
"""
from __future__ import annotations

if __name__ == '__main__':  # as a command: set up the environment first (scripts/_env.py)
    import _env

    _env.ensure()

import argparse  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from mt_executor.evaluation import BALANCED_ANGLE, BALANCED_SPEED  # noqa: E402
from mt_run.optimal_reference import (DEFAULT_HORIZON, DEFAULT_STARTS, DEFAULT_TAIL,  # noqa: E402
                                      REVERSAL_FRACTION, describe_overrides, held_out_optima,
                                      make_problem, optimal_return, read_rollout_csv,
                                      rollout_report, write_csv, write_plot)

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _parse_value(text: str):
    """A --set value as YAML reads it (numbers, lists), like run_graph.py's --set."""
    import yaml
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description='Optimal swing-up reference: trajectory optimisation (casadi + IPOPT) on '
                    'the project\'s exact dynamics and reward; prints the best discounted return.')
    parser.add_argument('task', choices=('swingup1', 'swingup2', 'swingup1_random',
                                         'swingup2_random'))
    parser.add_argument('--held-out', action='store_true',
                        help='a *_random task: the optimum from each of its held-out start '
                             'states, into OUT/held_out.json (what mt_run/optima.py reads)')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='a task or robot parameter, e.g. --set c2=0.075, '
                             '--set torque_limit=[6.0,3.0] or --set link_mass=[1.5] '
                             '(repeatable)')
    parser.add_argument('--horizon', type=float, default=DEFAULT_HORIZON,
                        help=f'[s] optimised horizon, ending upright at rest '
                             f'(default {DEFAULT_HORIZON:g})')
    parser.add_argument('--starts', type=int, default=None,
                        help=f'initial guesses of the multi-start (default {DEFAULT_STARTS}; '
                             f'0 with --warm-start)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the random guesses')
    parser.add_argument('--tail', type=float, default=DEFAULT_TAIL,
                        help=f'[s] upright LQR hold simulated after the horizon '
                             f'(default {DEFAULT_TAIL:g})')
    parser.add_argument('--warm-start', type=pathlib.Path, metavar='DIR', action='append',
                        default=[],
                        help='a run folder (its greedy_rollout.csv) or a stored optimum (its '
                             'optimal_torques.csv), or the CSV itself: one more start; '
                             'repeatable')
    parser.add_argument('--out', type=pathlib.Path, metavar='DIR',
                        help='output folder (default runs/optimal-TASK-<time>)')
    parser.add_argument('--single-push', action='store_true',
                        help='only single pushes: u1 >= -10%% of its limit throughout, so the '
                             'shoulder torque cannot reverse (is one push enough?)')
    parser.add_argument('--no-jit', action='store_true',
                        help='do not compile the derivatives to C (slower, no compiler needed)')
    args = parser.parse_args(argv)
    if args.horizon <= 0 or args.tail < 0:
        parser.error('--horizon must be > 0 and --tail >= 0')
    if args.held_out != args.task.endswith('_random') or (args.held_out and args.warm_start):
        parser.error('--held-out takes a *_random task (its held-out start states) and no '
                     '--warm-start; from the hanging start a *_random task is its base task '
                     '(swingup1 or swingup2)')
    if args.starts is None:
        args.starts = 0 if args.warm_start else DEFAULT_STARTS
    if args.starts < 0 or (args.starts == 0 and not args.warm_start):
        parser.error('--starts must be positive (or 0 with --warm-start)')
    overrides = {}
    for item in args.set:
        name, sep, text = item.partition('=')
        if not sep or not name.strip():
            parser.error(f'--set expects NAME=VALUE, got {item!r}')
        overrides[name.strip()] = _parse_value(text.strip())
    args.overrides = overrides
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        make_problem(args.task, args.overrides, horizon=args.horizon)
    except ValueError as error:
        raise SystemExit(f'bad task parameter: {error}') from None
    if args.held_out:
        return held_out_main(args)
    rollouts = []
    for path in args.warm_start:
        try:
            rollouts.append(read_rollout_csv(path))
        except (OSError, ValueError) as error:
            raise SystemExit(f'--warm-start {path}: no greedy_rollout.csv or '
                             f'optimal_torques.csv to read ({error})') from None
    out = args.out or ROOT / 'runs' / f'optimal-{args.task}-{time.strftime("%Y%m%d-%H%M%S")}'
    out.mkdir(parents=True, exist_ok=True)
    print(f'{args.task} ({describe_overrides(args.overrides)})'
          f'{" single push (u1 >= -10 % of its limit)" if args.single_push else ""}: '
          f'horizon {args.horizon:g} s, '
          f'{args.starts} start(s) + {len(rollouts)} warm start(s), '
          f'seed {args.seed}', flush=True)
    result = optimal_return(args.task, args.overrides, horizon=args.horizon, starts=args.starts,
                            seed=args.seed, warm_start=rollouts, tail=args.tail,
                            jit=False if args.no_jit else None,
                            shoulder_sign=1 if args.single_push else 0,
                            log=lambda line: print(line, flush=True))
    summary = result.summary()
    summary['command'] = ' '.join(['python', 'scripts/optimal_reference.py', *sys.argv[1:]])
    p = result.problem
    print(f'optimal discounted return {result.return_:.6f} (start {result.label}; '
          f'{p.ticks * p.dt:g} s horizon {result.horizon_return:.6f}, '
          f'tail {result.tail_return:.2e}; optimiser objective {result.objective_return:.6f})')
    pushes = ', '.join(f'{"+" if s["sign"] > 0 else "-"}{s["peak_Nm"]:.2f} N m '
                       f'{s["start_s"]:.2f}-{s["end_s"]:.2f} s' for s in result.segments)
    swing = 'never' if result.swingup_time is None else f'{result.swingup_time:.2f} s'
    print(f'balanced (|q| < {BALANCED_ANGLE} rad, |dq| < {BALANCED_SPEED} rad/s) from {swing}; '
          f'shoulder torque reversals before that: {result.reversals} '
          f'(pushes above {REVERSAL_FRACTION:.0%} of the limit: {pushes or "none"}); '
          f'{result.reversals_below_horizontal} of them before link 1 first rises above the '
          f'horizontal' + ('' if result.horizontal_time is None
                           else f' at {result.horizontal_time:.2f} s'))
    summary['warm_starts'] = []
    for path, rollout in zip(args.warm_start, rollouts):
        learned = rollout_report(p, rollout)
        summary['warm_starts'].append({'path': str(path), **learned})
        print(f'warm start {path}: its own return {learned["return"]:.6f} over '
              f'{learned["duration_s"]:.2f} s (largest one-tick defect against mt_sim '
              f'{learned["max_step_defect"]:.1e}); optimum - it = '
              f'{result.return_ - learned["return"]:+.6f}')
        if learned['max_step_defect'] > 1e-6:
            print('  (its rows do not follow this setting\'s dynamics: another robot or '
                  'torque limit, a continuation start; its own return here means little)')
    write_csv(out / 'optimal_torques.csv', result)
    write_plot(out / 'optimal.png', result)
    (out / 'optimal.json').write_text(json.dumps(summary, indent=2) + '\n')
    print(f'wrote {out}/optimal_torques.csv, optimal.png, optimal.json '
          f'({result.wall_s:.1f} s)')
    return 0


def held_out_main(args) -> int:
    """--held-out: the optimum from every held-out start of a *_random task, one line each,
    into OUT/held_out.json (`held_out_optima`, plus the command and the wall time)."""
    out = args.out or ROOT / 'runs' / (f'optimal-{args.task}-held-out-'
                                       f'{time.strftime("%Y%m%d-%H%M%S")}')
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    entry = held_out_optima(args.task, args.overrides, horizon=args.horizon, starts=args.starts,
                            seed=args.seed, tail=args.tail, jit=False if args.no_jit else None,
                            log=lambda line: print(line, flush=True))
    entry.update(command=' '.join(['python', 'scripts/optimal_reference.py', *sys.argv[1:]]),
                 wall_s=round(time.perf_counter() - started, 1))
    (out / 'held_out.json').write_text(json.dumps(entry, indent=2) + '\n')
    print(f'wrote {out}/held_out.json ({entry["wall_s"]:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
