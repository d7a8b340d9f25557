"""Redraw the plots of a run folder: `python scripts/plot_run.py runs/swingup2-...`;
`--animate` also writes a GIF of each greedy rollout (animation*.gif)."""
import argparse
import pathlib
import sys

import _env

_env.ensure()

import _animate  # noqa: E402
import _report  # noqa: E402

if __name__ == '__main__':
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('run_dir', type=pathlib.Path, help='a folder made by run_graph.py')
    parser.add_argument('--animate', action='store_true',
                        help='also a GIF of each greedy rollout, the template named per frame')
    args = parser.parse_args()
    if not args.run_dir.is_dir():
        sys.exit(f'plot_run.py: {args.run_dir} is not a folder; give a run folder made by '
                 'run_graph.py')
    for path in _report.write_plots(args.run_dir):
        print(path)
    if args.animate:
        for path in _animate.write_animations(args.run_dir):
            print(path)
