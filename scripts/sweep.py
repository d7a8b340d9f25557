"""Run a grid of full graph runs (tasks x methods x seeds x parameter values) in parallel.

    python scripts/sweep.py --tasks swingup1 --methods mt-tree flat --seeds 0 1 2 --jobs 2
    python scripts/sweep.py --tasks swingup1 --grid c2=0.005,0.025,0.075 --grid lam=0.01,0.05
    python scripts/sweep.py --tasks swingup2 --seeds 0 1 2 3 4 --ray auto -- --iterations 20 --set independent_starts=1

Every grid point is one `run_graph.py` run (three node processes) in a ROS domain of its
own, so runs never answer each other's messages. ``--jobs N`` runs N at a time on this
machine; ``--ray ADDRESS`` sends each run as one Ray task to an existing Ray cluster
(``ray start --head`` gives one; Ray is an optional extra, README "Sweeps"), which runs the
graph on a worker and sends the run folder back. Methods: ``mt-tree`` (the task file's
settings), ``mt-gauss`` (``--kernel gauss``), ``flat`` (``--flat``). Arguments after ``--``
go to every run_graph.py call.

The results land in one folder (``--out``, default runs/sweep-<time>/): one run folder per
grid point (TASK-METHOD-NAMEVALUE...-sSEED) and ``sweep.csv``, one row per run: the grid
values, final / best / worst-of-the-last-10 greedy returns, the optimum and the fraction of
it where one is known, success, wall time, and the error of a failed run. A failed run
does not stop the others. Ctrl-C stops the runs in flight; finished rows are kept.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import io
import itertools
import json
import os
import pathlib
import subprocess
import sys
import tarfile
import time

import _env

_env.ensure()

from mt_run import run_folder as _report  # noqa: E402

ROOT = _env.ROOT
METHODS = {'mt-tree': [], 'mt-gauss': ['--kernel', 'gauss'], 'flat': ['--flat']}
#: ROS domains of the runs: 60 .. 99, so that the default domain 0 stays the user's
DOMAINS = range(60, 100)
DOMAIN_BUSY = 'or --domain-id N.'  #: ends run_graph.py's refusals of a domain in use
COLUMNS = ['task', 'method', 'seed', 'settings', 'final_return', 'best_return',
           'worst_of_last_10', 'optimal_return', 'fraction_of_optimum', 'success',
           'iterations', 'wall_s', 'run_dir', 'error']


def split_values(text: str) -> list[str]:
    """'0.005,0.025' -> ['0.005', '0.025']; commas inside [...] belong to a list value."""
    values, depth, current = [], 0, ''
    for char in text:
        depth += (char == '[') - (char == ']')
        if char == ',' and depth == 0:
            values.append(current)
            current = ''
        else:
            current += char
    values.append(current)
    if depth != 0 or any(not v.strip() for v in values):
        raise ValueError(f'cannot read the values {text!r}: give VALUE,VALUE,... '
                         '(lists as [a,b])')
    return [v.strip() for v in values]


def grid_points(tasks, methods, seeds, grid: dict[str, list[str]]) -> list[dict]:
    """Every combination, in a stable order (tasks, then grid values, methods, seeds)."""
    names = list(grid)
    points = []
    for task, values, method, seed in itertools.product(
            tasks, itertools.product(*(grid[n] for n in names)), methods, seeds):
        points.append({'task': task, 'method': method, 'seed': seed,
                       'settings': [f'{n}={v}' for n, v in zip(names, values)]})
    return points


def folder_name(point: dict) -> str:
    parts = [point['task'], point['method']]
    parts += [s.replace('=', '').replace('[', '').replace(']', '').replace(',', '-')
              for s in point['settings']]
    return '-'.join(parts + [f's{point["seed"]}'])


def command(point: dict, out: pathlib.Path, domain: int, extra: list[str]) -> list[str]:
    return [sys.executable, str(ROOT / 'scripts' / 'run_graph.py'), point['task'],
            '--seed', str(point['seed']), '--out', str(out), '--domain-id', str(domain),
            *METHODS[point['method']], *[x for s in point['settings'] for x in ('--set', s)],
            *extra]


def run_point(point: dict, out: pathlib.Path, first_domain: int, extra: list[str]) -> dict:
    """One grid point through the real launcher; its sweep.csv row. It takes the first free
    ROS domain from ``first_domain`` on: run_graph.py refuses a domain another graph holds
    (before it writes anything), and then the next one is tried."""
    started = time.monotonic()
    for k in range(len(DOMAINS)):
        domain = DOMAINS[(first_domain + k) % len(DOMAINS)]
        result = subprocess.run(command(point, out, domain, extra), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        if not (result.returncode == 2 and DOMAIN_BUSY in result.stdout):
            break
    return row(point, out, result.returncode, result.stdout, time.monotonic() - started)


def row(point: dict, out: pathlib.Path, code: int, output: str, wall: float) -> dict:
    entry = {'task': point['task'], 'method': point['method'], 'seed': point['seed'],
             'settings': ' '.join(point['settings']), 'run_dir': out.name,
             'wall_s': round(wall, 1)}
    summary_file = out / 'summary.json'
    if code != 0 or not summary_file.exists():
        lines = [line for line in output.splitlines() if line.strip()]
        entry['error'] = f'exit {code}: ' + ' | '.join(lines[-3:])[-400:]
        return entry
    summary = json.loads(summary_file.read_text())
    entry.update(final_return=summary['final_greedy_return'],
                 best_return=summary['best_greedy_return'],
                 worst_of_last_10=summary[f'worst_of_last_{_report.LAST}'],
                 optimal_return=summary['optimal_return'],
                 fraction_of_optimum=summary['final_fraction_of_optimum'],
                 success=summary['final_evaluation'].get('success'),
                 iterations=summary['iterations'])
    return entry


# --- Ray ----------------------------------------------------------------------------------

def _ray_task(point: dict, name: str, extra: list[str]) -> tuple[dict, bytes]:
    """On a Ray worker: run the graph in a scratch folder, return the row and the folder
    as a tar archive (workers need not share a file system with the driver)."""
    import tempfile
    with tempfile.TemporaryDirectory() as scratch:
        out = pathlib.Path(scratch) / name
        entry = run_point(point, out, os.getpid(), extra)  # a free domain of this node
        archive = io.BytesIO()
        with tarfile.open(fileobj=archive, mode='w:gz') as tar:
            if out.exists():
                tar.add(out, arcname=name)
        return entry, archive.getvalue()


def run_on_ray(points, folder: pathlib.Path, extra: list[str], address: str, done) -> None:
    try:
        import ray
    except ImportError:
        raise SystemExit('--ray needs Ray: python scripts/_env.py --with-ray installs the '
                         'pinned version into .venv (README, "Sweeps")') from None
    ray.init(address=address, log_to_driver=False)
    # each task runs a graph of three processes: give it the cores of one
    task = ray.remote(num_cpus=1)(_ray_task)
    pending = {task.remote(p, folder_name(p), extra): p for p in points}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            point = pending.pop(ready[0])
            try:
                entry, archive = ray.get(ready[0])
            except Exception as error:  # noqa: BLE001 -- a lost worker fails one row
                entry = {**point, 'settings': ' '.join(point['settings']),
                         'error': f'Ray task failed: {error}'[:400]}
            else:
                with tarfile.open(fileobj=io.BytesIO(archive), mode='r:gz') as tar:
                    tar.extractall(folder, filter='data')
            done(entry)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        ray.shutdown()


# --- the sweep ----------------------------------------------------------------------------

def write_csv(path: pathlib.Path, rows: list[dict]) -> None:
    with open(path, 'w', newline='') as f:
        writer = csv.DictWriter(f, COLUMNS)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r.get(k, '') for k in COLUMNS})


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--tasks', nargs='+', default=['swingup1'],
                        help='tasks, NAME[:PARAM=VALUE,...] as for bench_tasks.py')
    parser.add_argument('--methods', nargs='+', default=['mt-tree'], choices=list(METHODS))
    parser.add_argument('--seeds', nargs='+', type=int, default=[0])
    parser.add_argument('--grid', action='append', default=[], metavar='NAME=V1,V2,...',
                        help='a parameter and its values (repeatable: the grid is the product)')
    parser.add_argument('--jobs', type=int, default=1, help='runs at a time on this machine')
    parser.add_argument('--ray', metavar='ADDRESS',
                        help='run on an existing Ray cluster (e.g. auto, or ray://host:10001)')
    parser.add_argument('--out', type=pathlib.Path, help='folder (default runs/sweep-<time>)')
    parser.add_argument('extra', nargs='*', help='after --: passed to every run_graph.py')
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f'--jobs must be >= 1, got {args.jobs}')
    grid = {}
    for item in args.grid:
        name, sep, values = item.partition('=')
        if not sep or not name.strip():
            parser.error(f'--grid expects NAME=V1,V2,..., got {item!r}')
        try:
            grid[name.strip()] = split_values(values)
        except ValueError as error:
            parser.error(f'--grid {item!r}: {error}')
    args.grid_values = grid
    tasks = []
    for spec in args.tasks:
        task, sets = _report.parse_task_spec(spec)
        tasks.append(task)
        if sets:  # a task spec's fixed settings are grid values with a single value
            for s in sets:
                name, _, value = s.partition('=')
                grid.setdefault(name, [value])
    if len(set(tasks)) != len(tasks):
        parser.error('give each task once; vary its parameters with --grid')
    args.task_names = tasks
    return args


def check_grid(args: argparse.Namespace) -> None:
    """Every grid point's parameters are valid: refuse the sweep before any run starts."""
    from mt_run import parameters
    for point in grid_points(args.task_names, args.methods, args.seeds[:1], args.grid_values):
        try:
            parameters.build_parameters(ROOT / 'config', point['task'], sets=point['settings'],
                                        **parameters.METHODS[point['method']])
        except SystemExit as error:
            raise SystemExit(f'grid point {folder_name(point)}: {error}') from None


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        check_grid(args)
    except SystemExit as error:
        print(f'sweep.py: error: {error}', file=sys.stderr)
        return 2
    points = grid_points(args.task_names, args.methods, args.seeds, args.grid_values)
    folder = (args.out or ROOT / 'runs' / f'sweep-{time.strftime("%Y%m%d-%H%M%S")}').resolve()
    folder.mkdir(parents=True, exist_ok=True)
    where = f'Ray at {args.ray}' if args.ray else f'{args.jobs} at a time'
    print(f'{len(points)} runs ({where}) into {folder}', file=sys.stderr, flush=True)
    rows: list[dict] = []
    started = time.monotonic()

    def done(entry: dict) -> None:
        rows.append(entry)
        write_csv(folder / 'sweep.csv', rows)  # after every run: a stopped sweep keeps its rows
        status = entry.get('error') or f'final {entry["final_return"]:.3f}'
        print(f'[{len(rows)}/{len(points)}] {entry["run_dir"] if "run_dir" in entry else ""} '
              f'{entry.get("wall_s", 0):.0f} s: {status}', file=sys.stderr, flush=True)

    try:
        if args.ray:
            run_on_ray(points, folder, args.extra, args.ray, done)
        else:
            with cf.ThreadPoolExecutor(max_workers=args.jobs) as pool:
                futures = [pool.submit(run_point, p, folder / folder_name(p),
                                       i, args.extra)
                           for i, p in enumerate(points)]
                for future in cf.as_completed(futures):
                    done(future.result())
    except KeyboardInterrupt:
        print(f'\ninterrupted: {len(rows)} of {len(points)} runs in {folder / "sweep.csv"}',
              file=sys.stderr)
        return 130
    order = {folder_name(p): i for i, p in enumerate(points)}
    rows.sort(key=lambda r: order.get(r.get('run_dir', ''), len(order)))
    write_csv(folder / 'sweep.csv', rows)
    wall = time.monotonic() - started
    failed = sum(1 for r in rows if r.get('error'))
    print(json.dumps({'runs': len(rows), 'failed': failed, 'wall_s': round(wall, 1),
                      'sweep_csv': str(folder / 'sweep.csv')}), flush=True)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
