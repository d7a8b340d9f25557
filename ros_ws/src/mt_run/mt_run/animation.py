"""A GIF of each greedy rollout of a run folder: the links moving, the running motion
template named in every frame (`python scripts/plot_run.py DIR --animate`).

Reads only the run folder (greedy_rollout*.csv, evaluation.json for the template names,
summary.json for the robot's link lengths). Angles as everywhere here: 0 = upright, positive
tilts towards +x, q2 relative to link 1 (`mt_sim.robots.joint_positions` places the links).
The animation runs in real time at 10 frames/s and stops 3 s into a long final template (the
balancer), as the plots' time axes do.
"""
from __future__ import annotations

import pathlib

from mt_run import run_folder
from mt_sim.robots import joint_positions, robot_from_parameters

FRAME_S = 0.1  #: [s] between frames (real time)


def link_lengths(run_dir: pathlib.Path, joints: int) -> tuple:
    """[m] the run's link lengths, as its simulator built the robot (1 m each for a folder
    whose summary does not say)."""
    parameters = run_folder.read_summary(run_dir).get('parameters', {})
    try:
        lengths = robot_from_parameters(parameters['robot'], parameters).link_length
    except (KeyError, ValueError):
        lengths = ()
    return lengths if len(lengths) == joints else (1.0,) * joints


def write_animations(run_dir: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    run_dir = pathlib.Path(run_dir)
    names = run_folder.template_names(run_dir)
    written = []
    for condition, data in run_folder.read_rollouts(run_dir).items():
        t, template = data['t'], data['template']
        spans = run_folder.template_spans(t, template)
        end = run_folder.interesting_end(spans)
        dt = t[1] - t[0] if len(t) > 1 else FRAME_S
        step = max(1, round(FRAME_S / dt))
        frames = [i for i in range(0, len(t), step) if t[i] <= end]
        two_links = 'q2' in data
        lengths = link_lengths(run_dir, 2 if two_links else 1)

        fig, ax = plt.subplots(figsize=(4, 4))
        reach = sum(lengths) + 0.2
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        ax.set_aspect('equal')
        ax.axhline(0, color='0.85', lw=0.8)
        ax.set_xticks([])
        ax.set_yticks([])
        links, = ax.plot([], [], 'o-', lw=4, color='tab:blue', markersize=6)
        label = ax.text(0.02, 0.97, '', transform=ax.transAxes, va='top', fontsize=9)
        ax.set_title(f'{run_dir.name} {condition}'.strip(), fontsize=8)

        def draw(i):
            q = [data['q1'][i]] + ([data['q2'][i]] if two_links else [])
            links.set_data(*joint_positions(q, lengths))
            p = int(template[i])
            label.set_text(f't = {t[i]:4.1f} s   {names[p] if p < len(names) else f"m{p}"}')
            return links, label

        animation = FuncAnimation(fig, draw, frames=frames, blit=True)
        path = run_dir / (f'animation_{condition}.gif' if condition else 'animation.gif')
        animation.save(path, writer=PillowWriter(fps=round(1 / FRAME_S)), dpi=70)
        plt.close(fig)
        written.append(path)
    return written
