"""The paper reproduced in one report: its runs, its figures, its claims table (REPORT.md).

`plan` lists the runs of each experiment at a `Scale` (paper figure -> runs, see
scripts/reproduce.py), `execute` runs one into its folder (a pure-loop learning run, or the
CMA-ES peer) unless it is there already, and `Report` draws the figures and the claims from
the run folders alone. ``config`` is the folder of the task files.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
import pathlib
import platform
import subprocess

import numpy as np

from mt_run import benchmarks, generalise, parameters, run_folder
from mt_run.animation import link_lengths
from mt_sim.robots import joint_positions

C2S = (0.005, 0.025, 0.075)
PEER_SEQUENCE = 'm0,m3,m4,m5'
PAPER_RATIO = {'swingup1:c2=0.075': (0.79, '-38.5 / -48.6, Fig. 2b'),
               'swingup2': (0.54, '-15.6 / -28.7, Fig. 5a')}
PEAK_S = 0.1  #: [s] shortest torque run that counts as a peak
PAPER_BOUNDARY = 17.5  #: [N s] ankle -> ankle-hip (paper, after Atkeson & Stephens 2007)
METHOD_STYLE = {'mt-tree': 'tab:blue', 'mt-gauss': 'tab:orange', 'flat': 'tab:green',
                'cma-es': 'tab:red'}


@dataclasses.dataclass(frozen=True)
class Scale:
    """How big the report's runs are."""
    name: str
    seeds: tuple
    iterations: dict  #: task -> learner updates (None: the task file's)
    episodes: dict    #: task -> L (None: the task file's)
    lams: tuple
    n_mins: tuple
    sweep_pushes: tuple
    #: the generalisation jobs (`mt_run.generalise`): (seeds, oracle seeds, --set items for
    #: every job)
    generalise: tuple


FULL = Scale('full', (0, 1, 2), {}, {}, (0.005, 0.025, 0.1, 0.4), (3, 5, 7, 12, 20),
             (10.0, 12.5, 15.0, 17.5, 20.0, 22.5, 25.0), ((0, 1, 2), (0,), ()))
QUICK = Scale('quick', (0, 1), {'swingup1': 12, 'swingup2': 15, 'balance2': 10},
              {'swingup1': 20, 'swingup2': 20, 'balance2': 10}, (0.005, 0.025, 0.1),
              (3, 7, 20), (10.0, 15.0, 17.5, 20.0, 25.0),
              ((0,), (0,), ('max_batches=10', 'episodes=10', 'held_out=10')))
#: for the test: every figure and row from the smallest runs that make them
TINY = Scale('tiny', (0,), {'swingup1': 2, 'swingup2': 2, 'balance2': 2},
             {'swingup1': 3, 'swingup2': 3, 'balance2': 2}, (0.025, 0.1), (5, 7),
             (10.0, 20.0), ((0,), (0,), ('max_batches=1', 'episodes=3', 'held_out=3')))


@dataclasses.dataclass(frozen=True)
class Run:
    task: str
    sets: tuple      #: NAME=VALUE, as --set
    method: str      #: mt-tree, mt-gauss, flat or cma-es
    seed: int

    @property
    def spec(self) -> str:
        return self.task + (':' + ','.join(self.sets) if self.sets else '')

    def folder(self, config: pathlib.Path) -> str:
        """The run's folder name; learner settings at their task-file value (in ``config``)
        are left out, so a sweep's point at the defaults shares the folder (and the run) of
        Figure 2's."""
        defaults = _learner_defaults(config, self.task)
        sets = '-'.join(s.replace('=', '_').replace('[', '').replace(']', '').replace(',', '_')
                        for s in self.sets if s.split('=', 1)[0] not in defaults
                        or defaults[s.split('=', 1)[0]] != float(s.split('=', 1)[1]))
        return '-'.join(x for x in (self.task, sets, self.method, f's{self.seed}') if x)


@functools.lru_cache(maxsize=None)  # every folder name asks: read each task file once
def _learner_defaults(config: pathlib.Path, task: str) -> dict:
    """{learner setting: value} of the task file's numeric learner settings."""
    import yaml
    section = yaml.safe_load((config / f'{task}.yaml').read_text())['mt_learner']
    return {k: float(v) for k, v in section['ros__parameters'].items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)}


def plan(scale: Scale) -> dict[str, list[Run]]:
    """Experiment name -> its runs."""
    seeds = scale.seeds
    groups = {}
    for c2 in C2S:
        methods = ('mt-tree', 'flat') + (('mt-gauss',) if c2 != 0.005 else ())
        groups[f'swingup1:c2={c2}'] = [Run('swingup1', (f'c2={c2}',), m, s)
                                       for m in methods for s in seeds]
    groups['lambda'] = [Run('swingup1', ('c2=0.025', f'lam={lam}') + (('n_min=5',) if
                            m == 'mt-tree' else ()), m, s)
                        for lam in scale.lams for m in ('mt-tree', 'mt-gauss') for s in seeds]
    # lambda = 0.025 spelled out, so that n_min = 5 is the lambda sweep's run (run once)
    groups['n_min'] = [Run('swingup1', ('c2=0.025', 'lam=0.025', f'n_min={n}'), 'mt-tree', s)
                       for n in scale.n_mins for s in seeds]
    groups['swingup2'] = [Run('swingup2', (), m, s) for m in ('mt-tree', 'flat') for s in seeds]
    groups['balance2'] = [Run('balance2', (), 'mt-tree', s) for s in seeds]
    pushes = '[' + ','.join(f'{p:g}' for p in scale.sweep_pushes) + ']'
    groups['boundary'] = [Run('balance2', (f'pushes={pushes}',), 'mt-tree', s) for s in seeds]
    groups['peer'] = [Run(t, sets, 'cma-es', s) for t, sets in
                      (('swingup1', ('c2=0.025',)), ('swingup2', ())) for s in seeds]
    return groups


#: tasks whose report runs are one start of this many iterations at every scale: the
#: paper's learning curves and sweeps are single runs (swingup1's task file begins each run
#: three times, for the default run's last percent: docs/learner.md, "Independent starts")
ONE_START = {'swingup1': 30}


def size_sets(run: Run, scale: Scale) -> list[str]:
    """The scale's sizes as --set items (iterations are max_batches)."""
    out = []
    iterations = scale.iterations.get(run.task, ONE_START.get(run.task))
    if iterations is not None:  # a shortened run has no room for independent starts
        out += [f'max_batches={iterations}', 'independent_starts=1']
    if run.task in scale.episodes:
        out.append(f'episodes={scale.episodes[run.task]}')
    return out


def execute(config: pathlib.Path, run: Run, folder: pathlib.Path, scale: Scale) -> str:
    """Run ``run`` into ``folder`` unless it is already there; returns what was done."""
    if (folder / 'summary.json').exists():
        return 'reused'
    sets = list(run.sets) + size_sets(run, scale)
    if run.method == 'cma-es':
        from mt_run import cma_peer
        cma_peer.search(parameters.run_parameters(config, run.task, seed=run.seed, sets=sets),
                        PEER_SEQUENCE.split(','), folder)
    else:
        benchmarks.one_run(config, run.spec, run.method, run.seed, str(folder), None,
                           size_sets(run, scale))
    return 'ran'


# -- reading the folders -----------------------------------------------------------------
def load(folder: pathlib.Path) -> dict:
    summary = json.loads((folder / 'summary.json').read_text())
    curve = [{k: float(v) for k, v in row.items()} for row in run_folder.read_curve(folder)]
    return {'summary': summary, 'curve': curve, 'rollouts': run_folder.read_rollouts(folder),
            'evaluation': summary['final_evaluation'], 'folder': folder}


def policy_returns(r: dict) -> list[float]:
    return run_folder.policy_returns([row['greedy_return'] for row in r['curve']],
                                  r['summary']['final_greedy_return'])


def stats(values) -> str:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return '--'
    return f'{v.mean():.2f} ± {v.std():.2f}' if v.size > 1 else f'{v[0]:.2f}'


def torque_peaks(rollout: dict, limit: float, templates: bool) -> int:
    """Shoulder torque peaks before the balancer takes over (templates: template 5 of the
    swing-ups; flat: until the pendulum is first balanced): runs of one sign above 10 % of
    the limit, as optimal_reference.py counts its pushes, of at least PEAK_S (flat LAWER's
    50 ms decisions chatter between the limits)."""
    t = np.asarray(rollout['t'])
    u = np.asarray(rollout['u1'])
    q = np.column_stack([rollout[k] for k in rollout if k[0] == 'q' and k[1:].isdigit()])
    dq = np.column_stack([rollout[k] for k in rollout if k[:2] == 'dq'])
    if templates:
        end = np.flatnonzero(np.asarray(rollout['template']) == 5)
    else:
        wrapped = (q + np.pi) % (2 * np.pi) - np.pi
        ok = np.all(np.abs(wrapped) < 0.1, axis=1) & np.all(np.abs(dq) < 0.5, axis=1)
        end = np.flatnonzero(ok)
    stop = int(end[0]) if end.size else t.size
    dt = float(t[1] - t[0]) if t.size > 1 else 0.01
    return len(run_folder.push_segments(u[:stop], dt, 0.1 * limit, PEAK_S))


# -- figures --------------------------------------------------------------------------------
def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _footer(fig, command: str, seeds) -> None:
    fig.text(0.01, 0.005, f'{command}   (seeds {", ".join(map(str, seeds))})', fontsize=7,
             alpha=0.7)


def _torques(ax, r: dict, channels=('u1',), condition='', names=None, until=None):
    data = r['rollouts'][condition]
    t = np.asarray(data['t'])
    spans = run_folder.template_spans(list(t), data['template'])
    end = until or run_folder.interesting_end(spans)
    for k in channels:
        ax.plot(t, data[k], label=k)
    if names is not None:
        colours = _plt().get_cmap('tab10')
        for i, (a, b, p) in enumerate(spans):
            ax.axvspan(a, b, color=colours(p % 10), alpha=0.12)
            if a < end:
                ax.text((a + min(b, end)) / 2, 0.98 - 0.07 * (i % 2), names[p], fontsize=7,
                        ha='center', va='top', transform=ax.get_xaxis_transform())
    ax.set_xlim(0, end)
    ax.set_xlabel('time [s]')
    ax.set_ylabel('torque [N m]')
    ax.grid(alpha=0.3)


def _posture_strip(ax, r: dict, condition='') -> None:
    """The links at every template switch (and at the start and 1 s into the last
    template), side by side."""
    data = r['rollouts'][condition]
    t = np.asarray(data['t'])
    spans = run_folder.template_spans(list(t), data['template'])
    times = [a for a, _, _ in spans] + [min(spans[-1][0] + 1.0, t[-1])]
    joints = sorted(k for k in data if k[0] == 'q' and k[1:].isdigit())
    lengths = link_lengths(r['folder'], len(joints))
    gap = 2.2 * sum(lengths) / len(joints) + 0.3
    drawn = []
    for i, when in enumerate(times):
        k = min(int(np.searchsorted(t, when)), t.size - 1)
        xs, ys = joint_positions([data[j][k] for j in joints], lengths)
        ax.plot(np.asarray(xs) + i * gap, ys, 'o-', lw=2.5, markersize=3, color='tab:blue')
        drawn.append((i * gap, t[k], min(ys)))
    low = min(y for _, _, y in drawn) - 0.15
    for x, when, _ in drawn:
        ax.text(x, low, f'{when:.2f} s', fontsize=7, ha='center', va='top')
    ax.set_aspect('equal')
    ax.axis('off')


def _curve_axes(ax, runs: list[dict], title: str) -> None:
    optimum = runs[0]['summary'].get('optimal_return')
    if optimum is not None:
        ax.axhline(optimum, color='k', ls=':', lw=1, label=f'optimum {optimum:.2f}')
    horizon = runs[0]['summary']['parameters'].get('eval_horizon')
    ax.set_xlabel('episodes')
    ax.set_ylabel(f'greedy return (discounted, first {horizon:g} s)')
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def _min_max_bars(ax, xs, values, colour: str, label: str) -> list[float]:
    """The mean of each group of ``values`` at ``xs``, with bars from its min to its max."""
    means = [float(np.mean(v)) for v in values]
    ax.errorbar(xs, means, yerr=[[m - min(v) for m, v in zip(means, values)],
                                 [max(v) - m for m, v in zip(means, values)]],
                marker='o', capsize=3, color=colour, label=label)
    return means


class Report:
    """The report's figures, claims and sections, drawn from ``results`` (experiment ->
    [(Run, `load`ed folder)]) into ``out``."""

    def __init__(self, config: pathlib.Path, out: pathlib.Path, scale: Scale, results: dict,
                 command: str):
        self.config = config
        self.out, self.scale, self.results, self.command = out, scale, results, command
        self.figures: list[tuple[str, str, str]] = []  # (file, title, caption)
        self.claims: list[dict] = []
        self.sections: list[str] = []  # markdown between the claims and the figures

    def runs(self, group: str, method: str | None = None, **match) -> list[dict]:
        picked = []
        for run, r in self.results[group]:
            if method is not None and run.method != method:
                continue
            if all(f'{k}={v}' in run.sets for k, v in match.items()):
                picked.append(r)
        return picked

    def save(self, fig, name: str, title: str, caption: str) -> None:
        _footer(fig, self.command, self.scale.seeds)
        fig.tight_layout(rect=(0, 0.025, 1, 1))
        fig.savefig(self.out / name, dpi=100)
        _plt().close(fig)
        self.figures.append((name, title, caption))

    def claim(self, claim: str, paper: str, measured: str, verdict: str, why: str) -> None:
        self.claims.append({'claim': claim, 'paper': paper, 'measured': measured,
                            'reproduced': verdict, 'why': why})

    # Figure 1: torques of the learned swingup1 policies for the three c2
    def figure1(self) -> None:
        plt = _plt()
        fig, axes = plt.subplots(2, 3, figsize=(12, 6), squeeze=False)
        peaks = {}
        for col, c2 in enumerate(C2S):
            for row, method in enumerate(('mt-tree', 'flat')):
                runs = self.runs(f'swingup1:c2={c2}', method)
                r = runs[0]
                limit = r['summary']['parameters']['torque_limit'][0]
                peaks[(method, c2)] = [torque_peaks(x['rollouts'][''], limit, method != 'flat')
                                       for x in runs]
                ax = axes[row, col]
                names = r['evaluation'].get('template_names') if method != 'flat' else None
                _torques(ax, r, names=names, until=4.0)
                ax.set_title(f'({"ab"[row]}) {"motion templates" if row == 0 else "flat LAWER"}'
                             f', c2 = {c2}: {peaks[(method, c2)][0]} peaks, return '
                             f'{r["summary"]["final_greedy_return"]:.2f}', fontsize=8)
        self.save(fig, 'fig1_swingup1_torques.png', 'Figure 1: learned swingup1 torques',
                  'Final greedy torques of the first seed (shaded: the motion templates).')
        mt = {c2: peaks[('mt-tree', c2)] for c2 in C2S}
        varies = len({p for c2 in C2S for p in mt[c2]}) > 1
        self.claim('The number of torque peaks depends on c2 (Fig. 1a)',
                   'the learned number of peaks depends on c2 (Fig. 1a)',
                   'MT peaks per seed: ' + '; '.join(f'c2 = {c2}: {mt[c2]}' for c2 in C2S) +
                   '; flat: ' + '; '.join(f'{peaks[("flat", c2)]}' for c2 in C2S),
                   'yes' if varies else 'no',
                   'peaks: runs of one sign above 10 % of the limit before m5')

    # Figure 2: learning curves, Tree, Gauss and flat
    def figure2(self) -> None:
        plt = _plt()
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
        to90 = {}
        for ax, c2 in zip(axes, (0.025, 0.075)):
            for method in ('mt-tree', 'mt-gauss', 'flat'):
                runs = self.runs(f'swingup1:c2={c2}', method)
                benchmarks.plot_curves(ax, runs, method, METHOD_STYLE[method])
                to90[(method, c2)] = [benchmarks.episodes_to_90(
                    r['curve'], r['summary']['final_greedy_return']) for r in runs]
            _curve_axes(ax, runs, f'swingup1, c2 = {c2} (band: min-max over seeds)')
        self.save(fig, 'fig2_swingup1_curves.png', 'Figure 2: swingup1 learning curves',
                  'Greedy return of each batch against episodes.')
        for c2 in (0.025, 0.075):
            tree, gauss = (np.mean([x for x in to90[(m, c2)] if x is not None] or [np.nan])
                           for m in ('mt-tree', 'mt-gauss'))
            self.claim(f'Tree needs fewer episodes than Gauss (c2 = {c2})',
                       'the tree kernel is much more sample efficient (Fig. 2)',
                       f'episodes to 90 % of the final return: Tree {to90[("mt-tree", c2)]}, '
                       f'Gauss {to90[("mt-gauss", c2)]}',
                       'yes' if tree < gauss else 'no', 'mean over seeds')
        for c2 in (0.025, 0.075):
            self.ratio_claim(f'swingup1:c2={c2}')

    def ratio_claim(self, group: str) -> None:
        best = {m: [max(policy_returns(r)) for r in self.runs(group, m)]
                for m in ('mt-tree', 'flat')}
        ratio = np.mean(best['mt-tree']) / np.mean(best['flat'])
        paper = PAPER_RATIO.get(group)
        self.claim(f'MT beats flat LAWER: MT/flat ratio of best greedy returns, {group}',
                   f'{paper[0]} ({paper[1]})' if paper else 'MT better (Fig. 2)',
                   f'{ratio:.2f} (MT {stats(best["mt-tree"])}, flat {stats(best["flat"])})',
                   'yes' if ratio < 1 else 'no',
                   'below 1: templates better; our returns count the first 20 s, the '
                   "paper's returns their own horizon, so the ratios differ in scale")

    # Figure 3: sensitivity to lambda and n_min
    def figure3(self) -> None:
        plt = _plt()
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
        finals = {}
        for method in ('mt-tree', 'mt-gauss'):
            vals = [[r['summary']['final_greedy_return'] for r in self.runs('lambda', method,
                                                                           lam=lam)]
                    for lam in self.scale.lams]
            finals[method] = vals
            _min_max_bars(axes[0], self.scale.lams, vals, METHOD_STYLE[method],
                          method + (' (n_min = 5)' if method == 'mt-tree' else ''))
        axes[0].set_xscale('log')
        axes[0].set_xlabel('lambda of Eq. 8 [-]')
        vals = [[r['summary']['final_greedy_return'] for r in self.runs('n_min', n_min=n)]
                for n in self.scale.n_mins]
        m = _min_max_bars(axes[1], self.scale.n_mins, vals, METHOD_STYLE['mt-tree'],
                          'mt-tree (lambda = 0.025)')
        axes[1].set_xlabel('n_min of the Extra-Trees [samples]')
        optimum = self.runs('n_min')[0]['summary'].get('optimal_return')
        for ax in axes:
            if optimum is not None:
                ax.axhline(optimum, color='k', ls=':', lw=1, label=f'optimum {optimum:.2f}')
            ax.set_ylabel('final greedy return (discounted, first 20 s)')
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        axes[0].set_title('(a) lambda, swingup1, c2 = 0.025 (bars: min-max)', fontsize=9)
        axes[1].set_title('(b) n_min, swingup1, c2 = 0.025', fontsize=9)
        self.save(fig, 'fig3_sensitivity.png', 'Figure 3: sensitivity to lambda and n_min',
                  'Final greedy return against the parameter.')
        spread = max(np.ptp([np.mean(v) for v in finals['mt-tree']]), np.ptp(m))
        self.claim('Robust over a wide range of lambda and n_min (Fig. 3)',
                   'works robustly for a wide range of parameters',
                   f'Tree final over lambda {list(self.scale.lams)}: '
                   + ', '.join(stats(v) for v in finals['mt-tree'])
                   + '; Gauss: ' + ', '.join(stats(v) for v in finals['mt-gauss'])
                   + f'; Tree over n_min {list(self.scale.n_mins)}: '
                   + ', '.join(stats(v) for v in vals),
                   'yes' if spread < 0.1 * abs(optimum or 10.0) else 'partly',
                   'yes if the Tree means stay within 10 % of the optimum of each other')

    # Figure 4: the 2-link swing-up
    def figure4(self) -> None:
        plt = _plt()
        r = self.runs('swingup2', 'mt-tree')[0]
        fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), gridspec_kw={'height_ratios': [3, 2]})
        _torques(axes[0], r, ('u1', 'u2'), names=r['evaluation'].get('template_names'))
        axes[0].legend(fontsize=7)
        axes[0].set_title(f'swingup2, MT-Tree, final greedy policy: return '
                          f'{r["summary"]["final_greedy_return"]:.2f}', fontsize=9)
        _posture_strip(axes[1], r)
        axes[1].set_title('postures at the template switching times', fontsize=8)
        self.save(fig, 'fig4_swingup2.png', 'Figure 4: the learned 2-link swing-up',
                  'Torques with their templates (first seed), and the postures at the switches.')

    # Figure 5: swingup2 (MT against flat) and balance2 learning curves
    def figure5(self) -> None:
        plt = _plt()
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
        for method in ('mt-tree', 'flat'):
            runs = self.runs('swingup2', method)
            benchmarks.plot_curves(axes[0], runs, method, METHOD_STYLE[method])
        _curve_axes(axes[0], runs, '(a) swingup2')
        runs = self.runs('balance2', 'mt-tree')
        benchmarks.plot_curves(axes[1], runs, 'mt-tree', METHOD_STYLE['mt-tree'])
        _curve_axes(axes[1], runs, '(b) balance2 (mean over the 4 pushes)')
        self.save(fig, 'fig5_curves_2link.png', 'Figure 5: 2-link learning curves',
                  'Greedy return of each batch against episodes.')
        self.ratio_claim('swingup2')

    # Figure 6: balance2 strategies, and the boundary sweep
    def figure6(self) -> None:
        plt = _plt()
        r = self.runs('balance2', 'mt-tree')[0]
        conditions = list(r['rollouts'])
        fig, axes = plt.subplots(2, len(conditions), figsize=(3.2 * len(conditions), 6),
                                 squeeze=False, gridspec_kw={'height_ratios': [3, 2]})
        limit = r['summary']['parameters']['torque_limit']
        names = r['evaluation'].get('template_names')
        found = {}
        for col, c in enumerate(conditions):
            found[c] = benchmarks.strategy(r['rollouts'][c], limit)['strategy']
            _torques(axes[0, col], r, ('u1', 'u2'), condition=c, names=names, until=2.0)
            axes[0, col].set_title(f'{c}: {found[c]} strategy', fontsize=9)
            axes[0, col].legend(['ankle u1', 'hip u2'], fontsize=7)
            _posture_strip(axes[1, col], r, c)
        self.save(fig, 'fig6_balance2.png', 'Figure 6: balance2 strategies',
                  'Torques per push with templates (first seed), postures at the switches; '
                  '"ankle" while the hip stays within 0.1 rad.')
        expected = {c: 'ankle' if float(c[1:]) < PAPER_BOUNDARY else 'ankle-hip'
                    for c in conditions}
        self.claim('Ankle strategy for small pushes, ankle-hip for large (Fig. 6)',
                   'ankle for 10 and 15 N s, ankle-hip for 20 and 25 N s',
                   ', '.join(f'{c}: {s}' for c, s in found.items()),
                   'yes' if found == expected else 'no', 'first seed')

        fig, ax = plt.subplots(figsize=(7, 4))
        boundaries = []
        for r in self.runs('boundary'):
            pushes, hips, kinds = [], [], []
            for c, data in r['rollouts'].items():
                s = benchmarks.strategy(data, r['summary']['parameters']['torque_limit'])
                pushes.append(float(c[1:]))
                hips.append(s['max_hip_rad'])
                kinds.append(s['strategy'])
            order = np.argsort(pushes)
            ax.plot(np.asarray(pushes)[order], np.asarray(hips)[order], 'o-',
                    label=f'seed {r["summary"]["seed"]}')
            switch = run_folder.strategy_switch(pushes, kinds)
            if switch is not None:
                boundaries.append(switch)
        ax.axvline(PAPER_BOUNDARY, color='k', ls=':', lw=1, label='paper: 17.5 N s')
        ax.axhline(run_folder.ANKLE_HIP_RAD, color='0.5', ls='--', lw=1,
                   label=f'ankle / ankle-hip ({run_folder.ANKLE_HIP_RAD:g} rad)')
        ax.set_xlabel('push F [N s]')
        ax.set_ylabel('largest hip angle of the greedy episode [rad]')
        ax.set_title('balance2: the strategy against the push', fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        self.save(fig, 'fig6b_boundary.png', 'The strategy boundary',
                  'balance2 learned on all these pushes at once; one line per seed.')
        self.claim('The ankle-hip strategy starts at about 17.5 N s',
                   '17.5 N s (Atkeson & Stephens 2007)',
                   (f'{stats(boundaries)} N s' if boundaries else 'no single switch')
                   + f' (pushes {list(self.scale.sweep_pushes)})',
                   'yes' if boundaries and abs(np.mean(boundaries) - PAPER_BOUNDARY) <= 2.5
                   else 'no', 'midpoint between the last ankle and the first ankle-hip push')

    def peer(self) -> None:
        plt = _plt()
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
        for ax, (group, task) in zip(axes, (('swingup1:c2=0.025', 'swingup1'),
                                            ('swingup2', 'swingup2'))):
            mt = self.runs(group, 'mt-tree')
            peer = [r for run, r in self.results['peer'] if run.task == task]
            benchmarks.plot_curves(ax, mt, 'MT-Tree (LAWER)', METHOD_STYLE['mt-tree'])
            benchmarks.plot_curves(ax, peer, f'CMA-ES over {PEER_SEQUENCE}', METHOD_STYLE['cma-es'])
            _curve_axes(ax, mt, f'{group}: the peer (CMA-ES: its mean plan per generation)')
            f_mt = [r['summary']['final_greedy_return'] for r in mt]
            f_peer = [r['summary']['final_greedy_return'] for r in peer]
            winner = 'MT-LAWER' if np.mean(f_mt) > np.mean(f_peer) else 'CMA-ES'
            self.claim(f'(beyond the paper) MT-LAWER against CMA-ES, {group}',
                       '--', f'final MT {stats(f_mt)}, CMA-ES {stats(f_peer)} '
                       f'(same episodes)', f'{winner} wins by '
                       f'{abs(np.mean(f_mt) - np.mean(f_peer)):.2f}',
                       'CMA-ES starts at the templates\' initial means, as the learner')
        self.save(fig, 'fig7_peer.png', 'The peer: CMA-ES over a fixed template sequence',
                  'Same episodes; CMA-ES curve: the return of its mean plan.')

    def optimum_claims(self) -> None:
        for group in [f'swingup1:c2={c2}' for c2 in C2S] + ['swingup2']:
            runs = self.runs(group, 'mt-tree')
            fractions = [r['summary']['final_fraction_of_optimum'] for r in runs]
            if None in fractions:
                continue
            self.claim(f'Final return as a fraction of the optimum, {group}', '--',
                       f'{stats(fractions)} (optimum {runs[0]["summary"]["optimal_return"]:.2f})',
                       'yes' if min(fractions) >= 0.9 else 'partly' if max(fractions) >= 0.9
                       else 'no', 'trajectory optimisation, scripts/optimal_reference.py; '
                       'yes: every seed within 10 %')

    def generalise(self) -> None:
        """The generalisation jobs at this scale: their figure and table in the report."""
        seeds, oracle_seeds, sets = self.scale.generalise
        jobs = generalise.plan(generalise.TASKS, seeds, oracle_seeds, sets)
        summary = generalise.report(self.config, jobs, self.out, self.command)
        self.figures.append(('fig8_generalise.png', 'One policy for many situations (beyond the '
                             'paper)', 'Held-out pushes and start states, never learned from '
                             f'(seeds {list(seeds)}; oracle seeds {list(oracle_seeds)}).'))
        self.sections.append('\n'.join([
            '## One policy for many situations (beyond the paper)', '',
            'The `*_random` tasks draw a new push or start state for every exploration episode; '
            'each final policy is then evaluated on held-out conditions that no method learned '
            'from (`scripts/bench_generalise.py`; docs/comparisons.md, "One policy for many '
            'situations"). '
            'CMA-ES searches one plan of a fixed sequence on the same draws with the same '
            'episodes; the oracle tunes CMA-ES on each held-out condition alone, with a whole '
            'run\'s budget each.', '', summary['markdown'], '', 'Targets (MT-Tree):', '',
            *[f'- {line}' for line in summary['targets']], '']))

    def write(self, header: str) -> pathlib.Path:
        lines = [header, '', '## Claims', '',
                 '| claim | paper | this project (seeds ' + ', '.join(map(str, self.scale.seeds))
                 + ') | reproduced | why / how measured |', '|---|---|---|---|---|']
        lines += [f'| {c["claim"]} | {c["paper"]} | {c["measured"]} | {c["reproduced"]} | '
                  f'{c["why"]} |' for c in self.claims]
        lines += [''] + self.sections + ['## Figures', '']
        for name, title, caption in self.figures:
            lines += [f'### {title}', '', f'![{title}]({name})', '', caption, '']
        path = self.out / 'REPORT.md'
        path.write_text('\n'.join(lines) + '\n')
        (self.out / 'claims.json').write_text(json.dumps(self.claims, indent=2))
        return path


def header(root: pathlib.Path, scale: Scale, command: str, seconds: float,
           run_seconds: float) -> str:
    """The report's first paragraph: how it was made (``root``: the repository, for the
    commit)."""
    try:
        commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=root, text=True,
                                capture_output=True).stdout.strip() or 'unknown'
    except OSError:
        commit = 'unknown'
    return (f'# Reproducing "Learning Complex Motions by Sequencing Simpler Motion Templates"'
            f'\n\nMade by `{command}` ({scale.name} scale: seeds {list(scale.seeds)}) at commit '
            f'{commit}, on {platform.machine()} Linux with {os.cpu_count()} cores, Python '
            f'{platform.python_version()}: the figures\' runs took {run_seconds / 60:.0f} '
            f'minutes in all, this call {seconds / 60:.0f} (finished runs are reused). Runs: '
            f'`runs/` next to this file (not committed); docs/comparisons.md ("Reproducing the '
            f'paper: one report") says how the runs relate to the graph.')
