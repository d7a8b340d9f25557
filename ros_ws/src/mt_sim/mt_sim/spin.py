"""How every node of the graph runs: one kind of rclpy executor, one spin loop, one exit.

The ``main`` of the simulator, executor and learner nodes is `run_node`. (An "rclpy
executor" schedules callbacks; it is not the template-executor node.)
"""
from __future__ import annotations

import os
import sys

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor


def make_ros_executor(context=None, events: bool = True):
    """EventsExecutor (about 5x faster round trips) when this rclpy has it, else single-threaded.

    The environment variable ``MT_EXECUTOR=single`` forces the SingleThreadedExecutor.
    """
    if events and os.environ.get('MT_EXECUTOR', 'events') != 'single':
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor(context=context)
        except (ImportError, AttributeError, RuntimeError):
            pass
    return SingleThreadedExecutor(context=context)


def spin(executor, context=None, finished=None) -> None:
    """``executor.spin()`` as a ``spin_once`` loop until the context shuts down (or the
    future ``finished`` is done).

    The EventsExecutor of the Jazzy wheels (rclpy 7.1) fires no timers in ``spin()`` and
    burns a core; its ``spin_once`` works and sleeps while idle. A SIGINT/SIGTERM shuts the
    context down (rclpy's signal handler), which wakes the executor and ends the loop.
    """
    context = context or rclpy.get_default_context()
    while context.ok() and not (finished is not None and finished.done()):
        executor.spin_once(timeout_sec=0.25)


def run_node(make_node, name: str, args=None) -> int:
    """Create the node, spin it until Ctrl-C, shutdown or its ``finished`` future (if it has
    one) is done, and clean up. Exit status: 0; 2 when the node refuses its parameters (a
    one-line error, no traceback) or its ``finished`` result is an error message."""
    return run_nodes([(name, make_node)], args)


def run_nodes(makers, args=None) -> int:
    """`run_node` for several nodes in one process, on one rclpy executor: ``makers`` is a
    list of (name, make_node); the last node with a ``finished`` future ends the spin."""
    rclpy.init(args=args)
    nodes = []
    code = 0
    try:
        for name, make_node in makers:
            try:
                nodes.append(make_node())
            except (ValueError, InvalidParameterValueException, InvalidParameterTypeException,
                    SystemExit) as error:
                print(f'[{name}] error: {error}', file=sys.stderr)
                return 2
        executor = make_ros_executor()
        for node in nodes:
            executor.add_node(node)
        finished = next((n.finished for n in reversed(nodes) if hasattr(n, 'finished')), None)
        try:
            spin(executor, finished=finished)
        finally:
            executor.shutdown()
        if finished is not None and finished.done() and finished.result() != 0:
            code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in reversed(nodes):
            node.destroy_node()
        try:
            rclpy.try_shutdown()
        except RuntimeError:  # a SIGINT's handler shut the context down meanwhile
            pass
    return code
