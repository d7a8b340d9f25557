"""Redraw the plots of a run folder: `python scripts/plot_run.py runs/swingup2-...`."""
import pathlib
import sys

import _env

_env.ensure()

import _report  # noqa: E402

if __name__ == '__main__':
    if len(sys.argv) != 2 or not pathlib.Path(sys.argv[1]).is_dir():
        sys.exit('usage: python scripts/plot_run.py RUN_DIR  (a folder made by run_graph.py)')
    for path in _report.write_plots(pathlib.Path(sys.argv[1])):
        print(path)
