"""Where the project's own results live: the repository that holds results/.

The command lines set MT_ROOT (scripts/_env.py); without it, a symlink-installed package (the
colcon build of ros_ws) finds the repository from its own source file.
"""
from __future__ import annotations

import os
import pathlib

ROOT = pathlib.Path(os.environ.get('MT_ROOT') or pathlib.Path(__file__).resolve().parents[4])
RESULTS = ROOT / 'results'  #: the report, its figures and the stored optima
