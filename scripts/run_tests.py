"""Run the test suite: `python scripts/run_tests.py [pytest arguments]`.

Sets up everything on first use (see scripts/_env.py), then runs pytest on tests/ inside the
ROS 2 environment, isolated from other ROS traffic on this machine: DDS discovery stays on
loopback and the run gets its own ROS_DOMAIN_ID.
"""
import os
import sys

import _env

_env.ensure()

import pytest  # noqa: E402  (only importable once the environment is set up)

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# Domain ids 1..100 are safe on Linux; derive one from the pid so parallel runs do not meet.
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
os.chdir(_env.ROOT)
args = sys.argv[1:] or ['tests', '-q']
sys.exit(pytest.main(args))
