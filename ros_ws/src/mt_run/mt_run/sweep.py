"""A grid of full graph runs (tasks x methods x seeds x parameter values), run in parallel.

Every grid point is one run of the launcher (``launcher``: scripts/run_graph.py, three node
processes) in a ROS domain of its own, so runs never answer each other's messages: `run_sweep`
runs ``jobs`` at a time on this machine, or each as one Ray task on an existing Ray cluster,
which runs the graph on a worker and sends the run folder back. The results land in one
folder: a run folder per grid point (TASK-METHOD-NAMEVALUE...-sSEED) and sweep.csv, one row
per run. `scripts/sweep.py` is the command line.
"""
from __future__ import annotations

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

from mt_run import parameters, run_folder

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


def parse_grid(task_specs: list[str], items: list[str]) -> tuple[list[str], dict]:
    """(task names, {name: values}) of the --tasks specs and the --grid NAME=V1,V2,... items:
    a task spec's fixed settings are grid values with a single value. Raises ValueError."""
    grid = {}
    for item in items:
        name, sep, values = item.partition('=')
        if not sep or not name.strip():
            raise ValueError(f'--grid expects NAME=V1,V2,..., got {item!r}')
        try:
            grid[name.strip()] = split_values(values)
        except ValueError as error:
            raise ValueError(f'--grid {item!r}: {error}') from None
    tasks = []
    for spec in task_specs:
        task, sets = run_folder.parse_task_spec(spec)
        tasks.append(task)
        for s in sets:
            name, _, value = s.partition('=')
            grid.setdefault(name, [value])
    if len(set(tasks)) != len(tasks):
        raise ValueError('give each task once; vary its parameters with --grid')
    return tasks, grid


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


def check_grid(config: pathlib.Path, tasks, methods, seeds, grid: dict) -> None:
    """Every grid point's parameters are valid: refuse the sweep before any run starts."""
    for point in grid_points(tasks, methods, seeds[:1], grid):
        try:
            parameters.build_parameters(config, point['task'], sets=point['settings'],
                                        **parameters.METHODS[point['method']])
        except SystemExit as error:
            raise SystemExit(f'grid point {folder_name(point)}: {error}') from None


def command(launcher: pathlib.Path, point: dict, out: pathlib.Path, domain: int,
            extra: list[str]) -> list[str]:
    return [sys.executable, str(launcher), point['task'],
            '--seed', str(point['seed']), '--out', str(out), '--domain-id', str(domain),
            *parameters.method_arguments(point['method']),
            *[x for s in point['settings'] for x in ('--set', s)], *extra]


def run_point(launcher: pathlib.Path, point: dict, out: pathlib.Path, first_domain: int,
              extra: list[str]) -> dict:
    """One grid point through the real launcher; its sweep.csv row. It takes the first free
    ROS domain from ``first_domain`` on: run_graph.py refuses a domain another graph holds
    (before it writes anything), and then the next one is tried."""
    started = time.monotonic()
    for k in range(len(DOMAINS)):
        domain = DOMAINS[(first_domain + k) % len(DOMAINS)]
        result = subprocess.run(command(launcher, point, out, domain, extra),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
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
                 worst_of_last_10=summary[f'worst_of_last_{run_folder.LAST}'],
                 optimal_return=summary['optimal_return'],
                 fraction_of_optimum=summary['final_fraction_of_optimum'],
                 success=summary['final_evaluation'].get('success'),
                 iterations=summary['iterations'])
    return entry


# --- Ray ----------------------------------------------------------------------------------

def _ray_task(launcher: pathlib.Path, point: dict, name: str,
              extra: list[str]) -> tuple[dict, bytes]:
    """On a Ray worker: run the graph in a scratch folder, return the row and the folder
    as a tar archive (workers need not share a file system with the driver)."""
    import tempfile
    with tempfile.TemporaryDirectory() as scratch:
        out = pathlib.Path(scratch) / name
        entry = run_point(launcher, point, out, os.getpid(), extra)  # a free domain of this node
        archive = io.BytesIO()
        with tarfile.open(fileobj=archive, mode='w:gz') as tar:
            if out.exists():
                tar.add(out, arcname=name)
        return entry, archive.getvalue()


def run_on_ray(launcher: pathlib.Path, points, folder: pathlib.Path, extra: list[str],
               address: str, done) -> None:
    try:
        import ray
    except ImportError:
        raise SystemExit('--ray needs Ray: python scripts/_env.py --with-ray installs the '
                         'pinned version into .venv (docs/comparisons.md, "Many runs at once: '
                         'sweeps")') from None
    ray.init(address=address, log_to_driver=False)
    # each task runs a graph of three processes: give it the cores of one
    task = ray.remote(num_cpus=1)(_ray_task)
    pending = {task.remote(launcher, p, folder_name(p), extra): p for p in points}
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


def run_sweep(launcher: pathlib.Path, points: list[dict], folder: pathlib.Path,
              extra: list[str], jobs: int = 1, ray: str | None = None) -> int:
    """Run ``points`` into ``folder`` (``ray``: a Ray cluster's address, else ``jobs`` at a
    time here), ``extra`` for every launcher; progress on stderr, then one JSON line. Exit
    status: 0, 1 if a run failed, 130 when stopped by Ctrl-C (finished rows are kept)."""
    folder.mkdir(parents=True, exist_ok=True)
    where = f'Ray at {ray}' if ray else f'{jobs} at a time'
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
        if ray:
            run_on_ray(launcher, points, folder, extra, ray, done)
        else:
            with cf.ThreadPoolExecutor(max_workers=jobs) as pool:
                futures = [pool.submit(run_point, launcher, p, folder / folder_name(p),
                                       i, extra)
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
