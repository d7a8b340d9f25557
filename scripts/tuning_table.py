"""A tuning table from run folders: one row per setting, mean and spread over its seeds.

    python scripts/tuning_table.py runs/bench-*/swingup2-* --by initial_heights \
        --out docs/tuning/swingup2-initial_heights.md

Reads each folder's summary.json (run_graph.py, bench_tasks.py, the pure loop) and groups
the runs by the task and the parameters named by ``--by``. Per group it prints the seeds,
and mean ± standard deviation of the final greedy return, the best, the worst of the last
10 policies and the fraction of the optimum, plus the worst fraction: what a setting
gives the user. With ``--out`` it writes the table as Markdown with the command that wrote
it, so the docs hold generated tables only. Refuses runs on seeds outside 100-199, the
tuning seeds.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys

TUNING_SEEDS = range(100, 200)


def _stat(values) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return '--'
    spread = statistics.stdev(values) if len(values) > 1 else 0.0
    return f'{statistics.mean(values):.3f} ± {spread:.3f}'


def rows(folders, by) -> list[dict]:
    groups = {}
    for folder in folders:
        summary = json.loads((pathlib.Path(folder) / 'summary.json').read_text())
        if summary['seed'] not in TUNING_SEEDS:
            raise SystemExit(f'{folder}: seed {summary["seed"]} is not a tuning seed (100-199)')
        # a parameter the run did not set: the task file's or the learner's default
        key = (summary['task'],) + tuple(str(summary['parameters'].get(b, 'default'))
                                         for b in by)
        groups.setdefault(key, []).append(summary)
    out = []
    for key, runs in sorted(groups.items()):
        fractions = [r['final_fraction_of_optimum'] for r in runs]
        out.append({'key': key, 'seeds': sorted(r['seed'] for r in runs),
                    'final': _stat(r['final_greedy_return'] for r in runs),
                    'best': _stat(r['best_greedy_return'] for r in runs),
                    'worst10': _stat(r['worst_of_last_10'] for r in runs),
                    'fraction': _stat(fractions),
                    'worst_fraction': min((f for f in fractions if f is not None),
                                          default=None)})
    return out


def markdown(table: list[dict], by) -> str:
    head = ['task', *by, 'seeds', 'final', 'best', 'worst of last 10', 'fraction of optimum',
            'worst fraction']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for r in table:
        worst = '--' if r['worst_fraction'] is None else f'{r["worst_fraction"]:.3f}'
        lines.append('| ' + ' | '.join([*r['key'], ' '.join(map(str, r['seeds'])), r['final'],
                                        r['best'], r['worst10'], r['fraction'], worst]) + ' |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('folders', nargs='+', type=pathlib.Path)
    ap.add_argument('--by', nargs='*', default=[], metavar='PARAM',
                    help='parameters that tell the settings apart')
    ap.add_argument('--out', type=pathlib.Path, help='write the table as Markdown here')
    args = ap.parse_args(argv)
    missing = [str(f) for f in args.folders if not (f / 'summary.json').is_file()]
    if missing:
        ap.error(f'no summary.json in {", ".join(missing)} (an unfinished run?)')
    table = markdown(rows(args.folders, args.by), args.by)
    print(table, end='')
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        command = ' '.join(['python', 'scripts/tuning_table.py', *(argv or sys.argv[1:])])
        args.out.write_text(f'Written by `{command}`.\n\n{table}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
