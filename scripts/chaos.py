"""Strike short graph runs with faults, resume them, and check that nothing was lost.

    python scripts/chaos.py --runs 10
    python scripts/chaos.py --runs 50 --seed 7 --jobs 2 --out /tmp/chaos

Each run is `run_graph.py TASK --iterations 4 --episodes 3` struck by one fault drawn from
``--seed``: kill -9 of the simulator+executor process, of the learner or of the launcher at
a random moment (the n-th transition, episode or curve row of the run's logs), or a stop and
one corrupted line of data/transitions.jsonl or data/episodes.jsonl (truncated, a value
made NaN or 1e308, a field dropped, a list one value too long or short, an id out of range);
then `--resume` runs it to its end. A kill holds when the learning curve (wall_s aside), the
final greedy return and the data equal an uninterrupted run's with the same settings (run
once per settings: with and without ``--overlap``, chosen per run unless ``--overlap
on|off``); a corruption holds when data/rejected.jsonl or the launcher's one-line refusal
names the line with a reason and the run still ends (finished, or refused with one line).

Prints one line per run (the fault, its moment, held or FAILED with what differed) and
"N of M held"; exits 0 only if all held. The same --seed draws the same faults. The run
folders go to a temporary folder that is removed at the end, or to ``--out`` (kept).
Concurrent runs share the ROS domain (``--domain-id``, default the shell's), each in a
namespace of its own.
"""
from __future__ import annotations

import argparse
import pathlib
import shutil
import sys
import tempfile

import _env

_env.ensure()

from mt_run import chaos, faults, launcher, parameters, pure_loop  # noqa: E402

ROOT = _env.ROOT
CONFIG = ROOT / 'config'


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=10, help='runs, one fault each')
    parser.add_argument('--seed', type=int, default=0, help='seed of the faults drawn')
    parser.add_argument('--jobs', type=int, default=1, help='runs at a time')
    parser.add_argument('--task', default='swingup1', choices=parameters.task_names(CONFIG))
    parser.add_argument('--iterations', type=int, default=4, help='batches of every run')
    parser.add_argument('--episodes', type=int, default=3, help='exploration episodes a batch')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='a node parameter of every run, as for run_graph.py')
    parser.add_argument('--overlap', choices=('random', 'on', 'off'), default='random',
                        help='run with --overlap: drawn per run (default), always or never')
    parser.add_argument('--out', type=pathlib.Path,
                        help='keep the run folders here (default: a temporary folder)')
    parser.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID of every run')
    parser.add_argument('--timeout', type=float, default=180.0,
                        help='[s] for one launcher to end before it counts as hung')
    args = parser.parse_args(argv)
    for name in ('runs', 'jobs', 'iterations', 'episodes'):
        if getattr(args, name) < 1:
            parser.error(f'--{name} must be >= 1, got {getattr(args, name)}')
    try:
        launcher.check_domain_id(args.domain_id)
    except ValueError as error:
        parser.error(str(error))
    if args.out is not None:
        args.out = args.out.resolve()
        if args.out.exists() and any(args.out.iterdir()):
            parser.error(f'--out {args.out} is not empty; give a new or empty folder')
    return args


def run(args: argparse.Namespace) -> int:
    launcher.interrupt_on_signals()
    # the settings are refused here, with run_graph.py's line, before any run starts
    params = parameters.build_parameters(CONFIG, args.task, iterations=args.iterations,
                                         episodes=args.episodes, sets=args.set)
    task = pure_loop.task_from_parameters(parameters.flat_parameters(params))
    settings = chaos.Settings(ROOT / 'scripts' / 'run_graph.py', args.task, args.iterations,
                              args.episodes, task.batch_size(), tuple(args.set),
                              args.domain_id, args.timeout)
    drawn = faults.draw_faults(args.seed, args.runs, args.overlap)
    root = args.out or pathlib.Path(tempfile.mkdtemp(prefix='mt-chaos-'))
    try:
        held = chaos.run_chaos(settings, drawn, root, args.jobs,
                               say=lambda line: print(line + '\n', end='', flush=True))
    except RuntimeError as error:  # the uninterrupted run failed: nothing to compare with
        print(f'chaos.py: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the launchers were stopped
        print('chaos.py: interrupted; the runs were stopped', file=sys.stderr)
        return 130
    finally:
        if args.out is None:
            shutil.rmtree(root, ignore_errors=True)
    print(f'{held} of {len(drawn)} held' + ('' if args.out is None else f' (runs in {root})'),
          flush=True)
    return 0 if held == len(drawn) else 1


def main() -> int:
    return launcher.refusing_main('chaos.py', run, parse_args)


if __name__ == '__main__':
    sys.exit(main())
