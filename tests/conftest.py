"""Shared test set-up: import the pure cores straight from the source tree and isolate ROS.

The pure cores (dynamics, templates, LAWER) import without a build; node tests need the
built workspace, which `python scripts/run_tests.py` provides.
"""
import os
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
for package_dir in sorted((ROOT / 'ros_ws' / 'src').iterdir()):
    if (package_dir / 'setup.py').exists() and str(package_dir) not in sys.path:
        sys.path.insert(0, str(package_dir))

# Keep DDS traffic on loopback and away from other runs on this machine.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))


@pytest.fixture
def context():
    """A ROS context of the test's own (node tests): initialised, shut down afterwards."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)
