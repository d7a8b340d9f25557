"""Run-folder reports: the learning curve, summary.json and the PNG plots.

Reads only files of the run folder (no ROS), so `python scripts/plot_run.py DIR` can redraw
the plots of any run, finished or not.
"""
from __future__ import annotations

import csv
import json
import math
import os
import pathlib
import re

from mt_executor.evaluation import read_evaluation, write_evaluation
from mt_learner.curve import read_curve  # noqa: F401 -- the reports' reader, re-exported
from mt_learner.policy_folder import PolicyFolder
from mt_learner.starts import Starts

from mt_run.optima import fraction_of_optimum, held_out_optima, known_optimum, optimum_from
from mt_run.project import ROOT

LAST = 10  #: summaries report the worst greedy return of the last LAST policies
#: [rad] balance2: a greedy episode whose hip stays within this uses the ankle strategy,
#: else the ankle-hip strategy
ANKLE_HIP_RAD = 0.1


def strategy_of(max_hip: float) -> str:
    """balance2's strategy of an episode from its largest |hip angle| [rad]."""
    return 'ankle' if max_hip < ANKLE_HIP_RAD else 'ankle-hip'


def strategy_switch(pushes, kinds) -> float | None:
    """[N s] The push where the strategy switches from ankle to ankle-hip: the midpoint of
    the last ankle push and the first ankle-hip one, if every push below is ankle and every
    one above ankle-hip (None: no single switch)."""
    order = sorted(range(len(pushes)), key=lambda i: pushes[i])
    pushes, kinds = [pushes[i] for i in order], [kinds[i] for i in order]
    first = next((i for i, k in enumerate(kinds) if k == 'ankle-hip'), None)
    if first is None or first == 0 or any(k != 'ankle-hip' for k in kinds[first:]):
        return None
    return (pushes[first - 1] + pushes[first]) / 2


def push_segments(u, dt: float, threshold: float, min_s: float = 0.0) -> list[dict]:
    """The pushes of a torque channel ``u`` (K,) [N m], one value per tick of ``dt`` [s]:
    runs of ticks of one sign above ``threshold``, runs shorter than ``min_s`` dropped (flat
    LAWER's 50 ms decisions chatter), successive runs of the same sign merged. Each segment:
    sign, start_s, end_s, peak_Nm. Shared by the optimum's push count
    (optimal_reference.py) and the report's peak count (reproduce.py)."""
    import numpy as np
    u = np.asarray(u, dtype=float)
    signs = np.sign(u) * (np.abs(u) > threshold)
    segments = []
    starts = np.r_[0, np.flatnonzero(np.diff(signs)) + 1] if signs.size else []
    for a, b in zip(starts, list(starts[1:]) + [signs.size]):
        sign = int(signs[a])
        if sign == 0 or (b - a) * dt < min_s:
            continue
        peak = float(np.abs(u[a:b]).max())
        if segments and segments[-1]['sign'] == sign:
            segments[-1].update(end_s=round(float(b * dt), 10),
                                peak_Nm=max(segments[-1]['peak_Nm'], peak))
        else:
            segments.append({'sign': sign, 'start_s': round(float(a * dt), 10),
                             'end_s': round(float(b * dt), 10), 'peak_Nm': peak})
    return segments


def parse_task_spec(spec: str) -> tuple[str, list[str]]:
    """'swingup2:c2=0.075,torque_limit=[6.0,3.0]' -> ('swingup2', ['c2=0.075',
    'torque_limit=[6.0,3.0]']): commas inside brackets belong to the value."""
    name, _, sets = spec.partition(':')
    return name, [s for s in re.split(r',(?![^\[]*\])', sets) if s]


def policy_returns(greedy: list[float], final: float | None) -> list[float]:
    """The greedy return of every policy of a run: policy k - 1 in curve row k (the greedy
    episode of batch k - 1), then the final policy's evaluation."""
    return list(greedy) + ([final] if final is not None else [])


def kept_line(greedy: list[float], starts: dict | None) -> list[float]:
    """The greedy returns of the policies the run went on with: with independent starts,
    the kept start's batches and every batch after the choice (the other starts are
    alternatives it dropped); without them, every batch."""
    if not starts:
        return list(greedy)
    layout = Starts(len(starts['scores']), int(starts['start_batches']))
    own = layout.batches_of(int(starts['chosen']))
    return [g for b, g in enumerate(greedy) if b in own or b >= layout.choosing_batches]


def read_rollouts(run_dir: pathlib.Path) -> dict[str, dict[str, list[float]]]:
    """{condition: {column: values}} of every greedy_rollout*.csv ('' = single condition)."""
    rollouts = {}
    for path in sorted(pathlib.Path(run_dir).glob('greedy_rollout*.csv')):
        condition = path.stem[len('greedy_rollout'):].lstrip('_')
        with open(path, newline='') as f:
            rows = list(csv.DictReader(f))
        if rows:
            rollouts[condition] = {k: [float(r[k]) for r in rows] for k in rows[0]}
    return rollouts


def write_summary(run_dir: pathlib.Path, task: str, parameters: dict, wall_s: float,
                  replay: str | None = None, namespace: str | None = None,
                  time_split: dict | None = None) -> dict:
    """summary.json of a run folder; ``namespace``: the ROS namespace the graph ran in ('/'
    for none; None: no graph, the in-process loop); ``time_split``: where the time went."""
    run_dir = pathlib.Path(run_dir)
    curve = read_curve(run_dir)
    greedy = [float(r['greedy_return']) for r in curve]
    evaluation = read_evaluation(run_dir)
    if 'held_out' in evaluation:
        evaluation['held_out'] = held_out_with_optima(evaluation['held_out'], task, parameters)
        write_evaluation(run_dir, evaluation)
    final = evaluation.get('mean_return', greedy[-1] if greedy else None)
    optimum = known_optimum(task, parameters)
    best_policy = starts = None
    if replay is None and (run_dir / 'policy').is_dir():
        policies = PolicyFolder(run_dir, task)
        if final is not None and 'policy_version' in evaluation:
            policies.record(int(evaluation['policy_version']), float(final))
        best_policy, starts = policies.best(), policies.starts()
    summary = {
        'task': task,
        'seed': parameters.get('seed'),
        'kernel': parameters.get('kernel'),
        'flat': bool(parameters.get('flat', False)),
        'replayed_policy': replay,
        'namespace': namespace,
        'iterations': len(curve),
        'episodes': int(curve[-1]['episodes']) if curve else 0,
        'final_greedy_return': final,
        'final_evaluation': {k: v for k, v in evaluation.items() if k != 'held_out'},
        'held_out': None if 'held_out' not in evaluation else
        {k: v for k, v in evaluation['held_out'].items() if k != 'conditions'},
        'best_greedy_return': max(policy_returns(greedy, final), default=None),
        f'worst_of_last_{LAST}': min(policy_returns(kept_line(greedy, starts), final)[-LAST:],
                                     default=None),
        'best_policy': best_policy,
        'independent_starts': starts,
        'optimal_return': None if optimum is None else optimum['return'],
        'optimum': None if optimum is None else optimum['folder'],
        'final_fraction_of_optimum': None if optimum is None or final is None
        else fraction_of_optimum(final, optimum['return']),
        'wall_s': round(wall_s, 2),
        'time_split': time_split,
        'parameters': parameters,
    }
    write_atomic(run_dir / 'summary.json', json.dumps(summary, indent=2, default=float))
    return summary


def write_atomic(path: pathlib.Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file: a failed write (a full disk)
    raises OSError naming ``path`` and leaves the old file as it was, never half a file."""
    tmp = path.with_name(path.name + '.tmp')
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as error:
        tmp.unlink(missing_ok=True)
        raise OSError(error.errno, error.strerror, str(path)) from error


def held_out_with_optima(held: dict, task: str, parameters: dict) -> dict:
    """evaluation.json's ``held_out`` block with each condition's stored optimum
    (``optimal_return``, ``fraction_of_optimum``) where one is known, and their mean
    (``mean_fraction_of_optimum``, over ``optima_known`` conditions)."""
    fractions = []
    optima = held_out_optima(task, parameters)  # read once, not per condition
    for entry in held['conditions'].values():
        start = entry.get('start', {})
        optimum = optimum_from(optima, list(start.get('q', [])) + list(start.get('dq', [])))
        entry['optimal_return'] = optimum
        entry['fraction_of_optimum'] = None if optimum is None else \
            fraction_of_optimum(entry['return'], optimum)
        if optimum is not None:
            fractions.append(entry['fraction_of_optimum'])
    return {**held, 'optima_known': len(fractions),
            'mean_fraction_of_optimum': sum(fractions) / len(fractions) if fractions else None}


def template_spans(t: list[float], template: list[float]):
    """(start, end, template id) of each run of equal template ids."""
    spans, start = [], 0
    for i in range(1, len(t) + 1):
        if i == len(t) or template[i] != template[start]:
            spans.append((t[start], t[i - 1], int(template[start])))
            start = i
    return spans


def write_plots(run_dir: pathlib.Path) -> list[pathlib.Path]:
    """learning_curve.png, torques.png (template segments marked) and angles.png."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    run_dir = pathlib.Path(run_dir)
    written = []
    curve = read_curve(run_dir)
    if curve:
        fig, ax = plt.subplots(figsize=(7, 4))
        episodes = [int(r['episodes']) for r in curve]
        ax.plot(episodes, [float(r['greedy_return']) for r in curve], 'o-', label='greedy')
        ax.plot(episodes, [float(r['mean_return']) for r in curve], '.--', alpha=0.7,
                label='exploration mean')
        summary = read_summary(run_dir)
        starts = summary.get('independent_starts')
        if starts:  # each start's first iteration, and which start the run went on with
            n, count = int(starts['start_batches']), len(starts['scores'])
            for k in range(count + 1):
                if k * n < len(episodes):
                    ax.axvline(episodes[k * n] - episodes[0] / 2, color='grey', lw=0.8,
                               ls='-' if k == count else '--')
                    ax.text(episodes[k * n], 0.98, f'start {k}' if k < count else
                            f'start {starts["chosen"]} goes on', fontsize=7, va='top',
                            rotation=90, transform=ax.get_xaxis_transform())
                elif k == count:  # the run ended with the choice
                    ax.text(episodes[-1], 0.98, f'start {starts["chosen"]} kept', fontsize=7,
                            va='top', ha='right', rotation=90,
                            transform=ax.get_xaxis_transform())
        optimal = summary.get('optimal_return')
        if optimal is not None:
            ax.axhline(optimal, color='k', lw=1, ls=':',
                       label=f'optimum {optimal:.2f} (trajectory optimisation)')
        final = summary.get('final_greedy_return')
        if final is not None and summary.get('replayed_policy') is None:
            # the policy the run hands over: the last update, or a kept start's best
            ax.plot(episodes[-1], final, '*', ms=12, color='C2', zorder=3,
                    label=f'final policy {final:.2f}')
        ax.set_xlabel('episodes')
        horizon = summary.get('parameters', {}).get('eval_horizon')
        ax.set_ylabel(f'discounted return (first {horizon:g} s)' if horizon else 'return')
        ax.set_title(f'learning curve ({run_dir.name})')
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        written.append(run_dir / 'learning_curve.png')
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)

    held = read_evaluation(run_dir).get('held_out')
    if held:
        written.append(_held_out_plot(run_dir, held, plt))
    rollouts = read_rollouts(run_dir)
    if not rollouts:
        return written
    names = template_names(run_dir)
    optimal = _optimal_trajectory(run_dir) if len(rollouts) == 1 else None
    if optimal is not None:
        optimal = _same_direction(optimal, next(iter(rollouts.values())))
    for kind, prefix, unit in (('torques', 'u', 'torque [N m]'),
                               ('angles', 'q', 'angle [rad] (0, ±2π: upright)')):
        fig, axes = plt.subplots(len(rollouts), 1, figsize=(8, 1.0 + 2.8 * len(rollouts)),
                                 squeeze=False, sharex=True)
        for ax, (condition, data) in zip(axes[:, 0], rollouts.items()):
            t = data['t']
            channels = sorted(k for k in data if k[0] == prefix and k[1:].isdigit())
            lines = {k: ax.plot(t, data[k], label=k)[0] for k in channels}
            if optimal is not None:  # the trajectory-optimisation optimum, same axes
                for k in channels:
                    if k in optimal:
                        ax.plot(optimal['t'], optimal[k], ls=':', lw=1.2,
                                color=lines[k].get_color(), label=f'{k} optimum')
            spans = template_spans(t, data['template'])
            shown_end = interesting_end(spans)
            colours = plt.get_cmap('tab10')
            for i, (start, end, p) in enumerate(spans):
                ax.axvspan(start, end, color=colours(p % 10), alpha=0.12)
                if kind == 'torques':
                    label = names[p] if p < len(names) else f'm{p}'
                    ax.text((start + min(end, shown_end)) / 2, 1.01 + 0.08 * (i % 2), label,
                            fontsize=8, transform=ax.get_xaxis_transform(), ha='center',
                            va='bottom')
            ax.set_xlim(0, shown_end)
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3)
            ax.legend(loc='upper right', fontsize=8)
            if condition:
                ax.set_title(condition, loc='left', fontsize=9)
        axes[-1, 0].set_xlabel('time [s]')
        what = 'torques and motion templates' if kind == 'torques' else 'joint angles'
        if optimal is not None:
            what += ', dotted: the optimum'
        fig.suptitle(f'greedy policy: {what} ({run_dir.name}; axis cut 3 s into a long '
                     f'final template)', fontsize=9)
        fig.tight_layout(rect=(0, 0, 1, 0.95))
        written.append(run_dir / f'{kind}.png')
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
    return written


def _held_out_plot(run_dir: pathlib.Path, held: dict, plt) -> pathlib.Path:
    """held_out.png: the final policy on every held-out condition. Pushes (balance2_random):
    return and hip angle against the push, the strategy marked; start states (swing-ups):
    the start box, each start coloured by its fraction of the optimum (or its return)."""
    entries = list(held['conditions'].values())
    failed = [not e['success'] for e in entries]
    rate = f'{held["success_rate"]:.0%} of {held["count"]} held-out conditions succeed'
    if any(e['start']['push'] for e in entries):
        push = [e['start']['push'] for e in entries]
        hip = [e.get('max_abs_q', [0.0, 0.0])[1] for e in entries]
        kinds = [strategy_of(h) for h in hip]
        fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
        for kind, marker in (('ankle', 'o'), ('ankle-hip', '^')):
            rows = [i for i, k in enumerate(kinds) if k == kind and not failed[i]]
            top.plot([push[i] for i in rows], [entries[i]['return'] for i in rows], marker,
                     ls='', label=f'{kind} strategy')
            bottom.plot([push[i] for i in rows], [hip[i] for i in rows], marker, ls='')
        lost = [i for i, f in enumerate(failed) if f]
        top.plot([push[i] for i in lost], [entries[i]['return'] for i in lost], 'x', color='r',
                 ms=9, ls='', label='fell')
        bottom.plot([push[i] for i in lost], [hip[i] for i in lost], 'x', color='r', ms=9, ls='')
        top.set_yscale('symlog', linthresh=10.0)
        top.set_ylabel('discounted return (symlog)')
        bottom.axhline(ANKLE_HIP_RAD, color='0.5', ls='--', lw=1)
        switch = strategy_switch(push, kinds)
        for ax in (top, bottom):
            if switch is not None:
                ax.axvline(switch, color='k', ls=':', lw=1)
            ax.grid(alpha=0.3)
        bottom.set_xlabel('push F [N s]')
        bottom.set_ylabel('largest hip angle [rad]')
        top.legend(fontsize=8)
        top.set_title(f'held-out pushes ({run_dir.name}): {rate}; switch to ankle-hip '
                      + ('none' if switch is None else f'at {switch:.1f} N s'), fontsize=9)
    else:
        dq = [e['start']['dq'][0] for e in entries]
        q = [e['start']['q'][0] % (2 * math.pi) - math.pi for e in entries]  # from hanging
        fractions = [e.get('fraction_of_optimum') for e in entries]
        known = all(f is not None for f in fractions)
        colour = fractions if known else [e['return'] for e in entries]
        fig, ax = plt.subplots(figsize=(6.5, 5))
        ok = [i for i, f in enumerate(failed) if not f]
        points = ax.scatter([q[i] for i in ok], [dq[i] for i in ok], c=[colour[i] for i in ok],
                            cmap='viridis', s=60)
        fig.colorbar(points, label='fraction of the optimum from that start' if known
                     else 'discounted return')
        lost = [i for i, f in enumerate(failed) if f]
        ax.plot([q[i] for i in lost], [dq[i] for i in lost], 'x', color='r', ms=10, ls='',
                label='not balanced')
        ax.plot([0], [0], '+', color='k', ms=12, label='hanging at rest (learning curve)')
        ax.set_xlabel('start angle of joint 1 from hanging [rad]')
        ax.set_ylabel('start velocity of joint 1 [rad/s]')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        mean = held.get('mean_fraction_of_optimum')
        ax.set_title(f'held-out starts ({run_dir.name}): {rate}'
                     + (f', mean {mean:.3f} of the optimum' if mean is not None else ''),
                     fontsize=9)
    fig.tight_layout()
    path = run_dir / 'held_out.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def interesting_end(spans) -> float:
    """Where the plot's time axis ends: a long final template (the 20 s balancer) is cut
    3 s after it starts so that the decisions stay readable; the CSV has every tick."""
    total = spans[-1][1]
    if len(spans) > 1 and spans[-1][1] - spans[-1][0] > 0.6 * total:
        return min(total, spans[-1][0] + 3.0)
    return total


def _optimal_trajectory(run_dir: pathlib.Path) -> dict | None:
    """{column: values} of the stored optimum of the run's problem (results/optimal)."""
    folder = read_summary(run_dir).get('optimum')
    path = ROOT / folder / 'optimal_torques.csv' if folder else None
    if path is None or not path.exists():
        return None
    with open(path, newline='') as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows] for k in rows[0]} if rows else None


def _same_direction(optimal: dict, rollout: dict) -> dict:
    """The optimum mirrored (q1 -> 2 pi - q1, q2 -> -q2, u -> -u) if the rollout ends at the
    other upright (q1 near 0 instead of 2 pi, or back): by symmetry both are optimal."""
    end, opt_end = rollout['q1'][-1], optimal['q1'][-1]
    if abs(opt_end - end) <= abs(2 * math.pi - opt_end - end):
        return optimal
    out = {'t': optimal['t']}
    for k, v in optimal.items():
        if k == 'q1':
            out[k] = [2 * math.pi - x for x in v]
        elif k != 't':
            out[k] = [-x for x in v]
    return out


def read_summary(run_dir: pathlib.Path) -> dict:
    path = pathlib.Path(run_dir) / 'summary.json'
    return json.loads(path.read_text()) if path.exists() else {}


def template_names(run_dir: pathlib.Path) -> list[str]:
    """From evaluation.json, or robot_result.json of a run_robot.py folder."""
    found = read_evaluation(run_dir)
    robot = pathlib.Path(run_dir) / 'robot_result.json'
    if not found and robot.exists():
        found = json.loads(robot.read_text())
    return list(found.get('template_names', []))
