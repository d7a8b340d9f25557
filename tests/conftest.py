"""Shared test set-up: import the pure cores straight from the source tree, isolate ROS, and
the helpers several test files use (`from conftest import spin_until`: pytest puts tests/ on
sys.path).

The tests need the environment `python scripts/run_tests.py` makes (the venv or a system ROS,
the built workspace's overlay); plain `python -m pytest` is refused at once (see
`pytest_configure`).
"""
import os
import pathlib
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
for package_dir in sorted((ROOT / 'ros_ws' / 'src').iterdir()):
    if (package_dir / 'setup.py').exists() and str(package_dir) not in sys.path:
        sys.path.insert(0, str(package_dir))

# Keep DDS traffic on loopback and away from other runs on this machine.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))

#: set by scripts/_env.py once the environment is complete (its value: the repository root);
#: without it, importing a script re-executes this process and pytest's output is lost
ENV_READY = 'MT_ENV_READY'
REFUSAL = 'run the tests with `python scripts/run_tests.py [pytest arguments]`: it sets up ' \
          'the ROS 2 environment that plain pytest lacks'
TIMEOUT = 60.0  #: [s] cap of every wait for a ROS condition


def pytest_configure(config):
    if os.environ.get(ENV_READY) != str(ROOT):
        raise pytest.UsageError(REFUSAL)


@pytest.fixture
def context():
    """A ROS context of the test's own (node tests): initialised, shut down afterwards."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def spin_until(executor, predicate, timeout=TIMEOUT, period=0.01):
    """Spin ``executor`` until ``predicate()`` holds or ``timeout`` seconds passed (each
    spin_once waits at most ``period``); returns whether it holds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=period)
    return bool(predicate())


def task_sim_node(context, task, **params):
    """The simulator node a graph of ``task`` runs: its robot, batch size and torque limits
    (``params``: further node parameters)."""
    from rclpy.parameter import Parameter
    from mt_sim.sim_node import SimNode
    values = {'robot': task.robot, 'num_envs': task.batch_size(),
              'torque_limit': [float(v) for v in task.torque_limit], **params}
    return SimNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in values.items()])
