"""The files of an optimum: its ticks as CSV and a plot of its torques and angles."""
from __future__ import annotations

import pathlib

import numpy as np

from mt_run.optimal_reference.multistart import Result
from mt_run.optimal_reference.problem import TWO_PI


def write_csv(path, result: Result) -> pathlib.Path:
    """``t,q1[,q2],dq1[,dq2],u1[,u2]``: per tick the state at its start and the torque."""
    path = pathlib.Path(path)
    n = result.problem.n
    header = ['t'] + [f'q{j + 1}' for j in range(n)] + [f'dq{j + 1}' for j in range(n)] + \
        [f'u{j + 1}' for j in range(n)]
    data = np.column_stack([result.t, result.states[:-1], result.torques])
    np.savetxt(path, data, delimiter=',', header=','.join(header), comments='',
               fmt=['%.4f'] + ['%.17g'] * (3 * n))
    return path


def describe_overrides(overrides: dict) -> str:
    return ', '.join(f'{k}={v}' for k, v in overrides.items()) or 'defaults'


def write_plot(path, result: Result) -> pathlib.Path:
    """Torques and joint angles against time, the swing-up time marked."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    p = result.problem
    n = p.n
    fig, (ax_u, ax_q) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for j in range(n):
        line, = ax_u.plot(result.t, result.torques[:, j], label=f'u{j + 1}')
        for sign in (-1, 1):
            ax_u.axhline(sign * p.torque_limit[j], color=line.get_color(), ls=':', lw=0.8)
        ax_q.plot(np.r_[result.t, result.t[-1] + p.dt], result.states[:, j], label=f'q{j + 1}')
    low, high = np.min(result.states[:, :n]), np.max(result.states[:, :n])
    for m in range(int(np.floor(low / TWO_PI)), int(np.ceil(high / TWO_PI)) + 1):
        ax_q.axhline(m * TWO_PI, color='grey', lw=0.5, ls='--')
    if result.swingup_time is not None:
        for ax in (ax_u, ax_q):
            ax.axvline(result.swingup_time, color='k', lw=0.8, ls='-.',
                       label='balanced from' if ax is ax_u else None)
    ax_u.axvline(p.ticks * p.dt, color='grey', lw=0.8, label='end of horizon')
    ax_u.set_ylabel('torque [N m]')
    ax_q.set_ylabel('joint angle [rad] (0, ±2π: upright)')
    ax_q.set_xlabel('time [s]')
    for ax in (ax_u, ax_q):
        ax.grid(alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
    fig.suptitle(f'{p.task} ({describe_overrides(p.overrides)}): optimal open-loop swing-up, '
                 f'discounted return {result.return_:.4f}', fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return pathlib.Path(path)
