#!/usr/bin/env python3
"""Time and peak memory of one learner update (FQI iterations + Eq. 8 optimisation).

Usage:
    python scripts/bench_learner.py              # N = 1000, 5000, 20000, 50000 (a few min)
    python scripts/bench_learner.py --quick      # N = 1000, 5000 (under a minute)
    python scripts/bench_learner.py --sizes 1000 2000 --kernel gauss
    python scripts/bench_learner.py --swingup2   # also a 6-template, swingup2-sized update,
                                                 # on 1 thread and on template_threads

Each measurement runs in a fresh subprocess so that its peak resident memory (ru_maxrss,
minus the resident size just before the update) belongs to that update alone; with
``--tracemalloc`` the peak of Python/numpy allocations is reported as well (sklearn's tree
building allocates in C and is only in the RSS figure).

The data are a synthetic SMDP shaped like the paper's tasks: two templates with N
transitions each (template 0: 4-d state, 5 parameters, continues into 0 or 1; template 1:
4-d state, 4 parameters, terminal), smooth rewards and durations of 0.2-1 s; the next state
in the successor actually taken is the state of one of that successor's decisions, as in a
rollout. "cold" is an
update without a previous policy (kernel fitted from scratch, u initialised), "warm" the
update after it with 5% more data and the previous policy, as in a learning run. The ratio
columns compare the CPU time of the cold update, t(N)/t(N0), with N/N0: near-linear growth
means they stay close.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import _env

_env.ensure()  # the project's virtual environment (scikit-learn), as every script


def synthetic(sizes, rng, dims, params, successors):
    """Synthetic template data: sizes[p] rows for template p."""
    import numpy as np
    from mt_learner.data import TemplateData, TemplateSpec

    n_t = len(sizes)
    box = np.array([np.pi, np.pi, 8.0, 8.0, 5.0, 5.0])
    specs, data = [], []
    for p, n in enumerate(sizes):
        d, k = dims[p], params[p]
        specs.append(TemplateSpec(f'm{p}', d, -np.ones(k), np.ones(k), np.zeros(k),
                                  0.3 * np.ones(k), np.concatenate([[0.2, 0.2, 0.6, 0.6],
                                                                    np.ones(max(d - 4, 0))])[:d]))
    all_states = []
    for p, n in enumerate(sizes):
        d, k = dims[p], params[p]
        # states concentrated along a few trajectories, as rollouts are
        t = rng.uniform(0, 1, n)
        lane = rng.integers(0, 8, n)
        base = np.stack([np.sin(2 * np.pi * t + lane) * np.pi * 0.8,
                         np.cos(3 * t + 0.5 * lane) * 2.0,
                         np.cos(2 * np.pi * t + lane) * 6.0,
                         np.sin(5 * t - lane) * 4.0, rng.uniform(-5, 5, n),
                         rng.uniform(-5, 5, n)], axis=1)[:, :d]
        all_states.append(base + 0.05 * rng.standard_normal((n, d)) * box[:d])
    for p, n in enumerate(sizes):
        d, k = dims[p], params[p]
        states = all_states[p]
        theta = rng.uniform(-1, 1, (n, k))
        durations = rng.uniform(0.2, 1.0, n)
        rewards = -(np.sum((states[:, :2]) ** 2, axis=1) + 0.1 * np.sum(states[:, 2:4] ** 2, 1)
                    + np.sum((theta - 0.3 * np.sin(states[:, :1])) ** 2, 1)) * durations
        allowed = np.zeros((n, n_t), bool)
        for q in successors[p]:
            allowed[:, q] = True
        terminal = ~allowed.any(axis=1)
        nxt = {}
        # the successor actually taken: its next state is the state of one of its decisions
        taken = rng.integers(0, max(len(successors[p]), 1), n)
        for j, q in enumerate(successors[p]):
            dq = dims[q]
            mix = np.tanh(states[:, :4] + 0.5 * theta[:, :1])
            ext = np.repeat(theta[:, :1] * 5, max(dq - 4, 0), axis=1)
            nxt[q] = np.concatenate([mix * box[:4], ext], axis=1)[:, :dq]
            rows = taken == j
            nxt[q][rows] = all_states[q][rng.integers(0, sizes[q], rows.sum())]
        data.append(TemplateData(states, theta, rewards, durations, terminal, allowed, nxt))
    return data, specs


def scenario(name, n):
    if name == 'pair':
        return [n, n], [4, 4], [5, 4], [[0, 1], []]
    # swingup2-like: m0 start, peaks m1..m4 (m2/m4 extended by u_t), m5 balancer (terminal)
    sizes = [2500, 5000, 5000, 5000, 5000, 2500] if n is None else [n] * 6
    return sizes, [4, 4, 6, 4, 6, 4], [5, 5, 3, 5, 3, 8], \
        [[3, 5], [2, 5], [3, 5], [4, 5], [1, 5], []]


def measure(args) -> dict:
    """One cold and one warm update in this process (the child side)."""
    import numpy as np
    from mt_learner.config import LearnerConfig
    from mt_learner.data import TemplateData
    from mt_learner.learning import learn

    sizes, dims, params, succ = scenario(args.scenario, args.n)
    rng = np.random.default_rng(0)
    grown = [int(s * 1.05) for s in sizes]
    data, specs = synthetic(grown, rng, dims, params, succ)
    first = [TemplateData(d.states[:s], d.params[:s], d.rewards[:s], d.durations[:s],
                          d.terminal[:s], d.next_allowed[:s],
                          {q: v[:s] for q, v in d.next_states.items()})
             for d, s in zip(data, sizes)]
    config = LearnerConfig(kernel=args.kernel,
                           template_threads=args.template_threads)
    import sklearn.ensemble  # noqa: F401  (import cost is not part of an update)
    if args.tracemalloc:
        import tracemalloc
        tracemalloc.start()
    rss0 = _rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    pol = learn(first, specs, config, seed=1)
    cold, cold_cpu = time.perf_counter() - t0, time.process_time() - c0
    rss1 = _peak_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    pol2 = learn(data, specs, config, seed=2, previous=pol)
    warm, warm_cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {'n': sizes, 'cold_s': cold, 'warm_s': warm, 'cold_cpu': cold_cpu,
           'warm_cpu': warm_cpu, 'peak_rss_mb': rss1 - rss0,
           'peak_rss_warm_mb': _peak_mb() - rss0,
           'kernel_fits': pol2.info['kernel_fits'], 'fqi': config.fqi_iterations,
           'n_opt': config.n_opt, 'm_opt': config.m_opt}
    if args.tracemalloc:
        out['tracemalloc_peak_mb'] = tracemalloc.get_traced_memory()[1] / 2 ** 20
    meta, arrays = pol2.to_arrays()
    out['policy_mb'] = sum(a.size for a in arrays.values()) * 8 / 2 ** 20
    b = 51
    states = {q: data[q].states[:b] for q in range(len(specs))}
    allowed = np.zeros((b, len(specs)), bool)
    allowed[:, succ[0]] = True
    sel_rng = np.random.default_rng(0)
    pol2.select(states, allowed, np.zeros(b, bool), sel_rng)
    t0 = time.perf_counter()
    for _ in range(20):
        pol2.select(states, allowed, np.zeros(b, bool), sel_rng)
    out['select_ms'] = (time.perf_counter() - t0) / 20 * 1e3
    return out


def _rss_mb() -> float:
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2 ** 20


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='N = 1000 and 5000 only')
    parser.add_argument('--sizes', type=int, nargs='+', help='transitions per template')
    parser.add_argument('--kernel', choices=('tree', 'gauss'), default='tree')
    parser.add_argument('--swingup2', action='store_true',
                        help='also time a 6-template update sized like the end of swingup2')
    parser.add_argument('--tracemalloc', action='store_true')
    parser.add_argument('--child', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child = argparse.Namespace(**json.loads(args.child))
        print(json.dumps(measure(child)))
        return 0
    sizes = args.sizes or ([1000, 5000] if args.quick else [1000, 5000, 20000, 50000])
    from mt_learner.config import LearnerConfig
    threads = LearnerConfig().template_threads
    runs = [('pair', n, threads) for n in sizes]
    if args.swingup2:  # the same update with the templates one after the other, and side by side
        runs += [('swingup2', None, 1), ('swingup2', None, threads)]
    print(f'one learner update, kernel={args.kernel}; data: synthetic, 2 templates x N '
          'transitions ("pair") unless stated')
    print('times: wall [s] and, in parentheses, CPU [s] of the update (CPU time does not '
          'grow when other processes share the cores)')
    print(f'{"scenario":>12} {"N/template":>11} {"cold [s]":>13} {"warm [s]":>13} '
          f'{"t/t0":>6} {"N/N0":>6} {"peak RSS [MB]":>14} {"policy [MB]":>11} '
          f'{"select b=51 [ms]":>16}' + ('  tracemalloc [MB]' if args.tracemalloc else ''))
    base = None
    swingup2_warm = {}
    for name, n, t in runs:
        spec = {'scenario': name, 'n': n, 'kernel': args.kernel,
                'tracemalloc': args.tracemalloc, 'template_threads': t}
        proc = subprocess.run([sys.executable, __file__, '--child', json.dumps(spec)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return 1
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        label = str(n) if n is not None else '/'.join(str(s) for s in r['n'])
        if name == 'swingup2':
            swingup2_warm[t] = r['warm_s']
            name = f'{name} t={t}'
        ratio = nratio = ''
        if name == 'pair':
            if base is None:
                base = (r['cold_cpu'], n)
            ratio = f'{r["cold_cpu"] / base[0]:.1f}'
            nratio = f'{n / base[1]:.0f}'
        cold = f'{r["cold_s"]:.2f} ({r["cold_cpu"]:.2f})'
        warm = f'{r["warm_s"]:.2f} ({r["warm_cpu"]:.2f})'
        print(f'{name:>12} {label:>11} {cold:>13} {warm:>13} {ratio:>6} '
              f'{nratio:>6} {max(r["peak_rss_mb"], r["peak_rss_warm_mb"]):14.0f} '
              f'{r["policy_mb"]:11.1f} {r["select_ms"]:16.2f}'
              + (f'  {r["tracemalloc_peak_mb"]:.0f}' if args.tracemalloc else ''),
              flush=True)
    if len(swingup2_warm) == 2:
        print(f'swingup2, warm update: templates side by side on {threads} threads / one after '
              f'the other = {swingup2_warm[threads] / swingup2_warm[1]:.2f} (t = template_threads)')
    print(f'settings: fqi_iterations={r["fqi"]}, n_opt={r["n_opt"]}, m_opt={r["m_opt"]}; '
          f'kernel fits in the warm update per template: {r["kernel_fits"]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
