"""How every node of the graph runs: one kind of rclpy executor, one spin loop, one exit.

The ``main`` of the simulator, executor and learner nodes is `run_node`. (An "rclpy
executor" schedules callbacks; it is not the template-executor node.)
"""
from __future__ import annotations

import gc
import os
import signal
import sys

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from mt_ros.local_topics import connect, raise_failure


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


def spin(executor, context=None, finished=None, links=()) -> None:
    """``executor.spin()`` as a ``spin_once`` loop until the context shuts down, a signal
    asks to stop (`run_nodes`) or the future ``finished`` is done. An exception of a
    callback that ``links`` (`mt_ros.local_topics`) ran is raised here.

    The EventsExecutor of the Jazzy wheels (rclpy 7.1) fires no timers in ``spin()`` and
    burns a core; its ``spin_once`` works and sleeps while idle.
    """
    context = context or rclpy.get_default_context()
    while context.ok() and not _STOP and not (finished is not None and finished.done()):
        executor.spin_once(timeout_sec=0.25)
        raise_failure(links)


_STOP = []  #: the SIGINT / SIGTERM received: the spin loop ends after the current callback


def _stop_on_signal(signum, frame):
    """The first SIGINT or SIGTERM ends the spin after the running callback; a second one
    (the launcher's escalation when a long callback, e.g. a learner update, does not end in
    time) interrupts that callback, and later ones are ignored."""
    _STOP.append(signum)
    if len(_STOP) > 1:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        raise KeyboardInterrupt


def run_node(make_node, name: str, args=None) -> int:
    """Create the node, spin it until Ctrl-C, shutdown or its ``finished`` future (if it has
    one) is done, and clean up. Exit status: 0; 2 when the node refuses its parameters (a
    one-line error, no traceback) or its ``finished`` result is an error message."""
    return run_nodes([(name, make_node)], args)


def run_nodes(makers, args=None, local_topics=()) -> int:
    """`run_node` for several nodes in one process, on one rclpy executor: ``makers`` is a
    list of (name, make_node); the last node with a ``finished`` future ends the spin.
    ``local_topics`` are delivered within the process (`mt_ros.local_topics`) unless the
    environment variable ``MT_LOCAL_TOPICS=off`` says otherwise.

    SIGINT and SIGTERM end the spin loop between callbacks (`_stop_on_signal`; rclpy's own
    handler is off). rclpy's handler shuts the context down from the signal and raises
    KeyboardInterrupt inside whatever callback runs; the EventsExecutor then crashed the
    process at its teardown in 3 of 100 SIGINT stops (a segfault, or "Destroying callback
    manager with callbacks remaining"); stopping between callbacks: 0 of 300."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    _STOP.clear()
    previous = {sig: signal.signal(sig, _stop_on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    nodes = []
    executor = None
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
        links = (connect(executor, nodes, local_topics)
                 if os.environ.get('MT_LOCAL_TOPICS', 'on') != 'off' else [])
        finished = next((n.finished for n in reversed(nodes) if hasattr(n, 'finished')), None)
        spin(executor, finished=finished, links=links)
        if finished is not None and finished.done() and finished.result() != 0:
            code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for sig in previous:  # no KeyboardInterrupt in the middle of the teardown
            signal.signal(sig, signal.SIG_IGN)
        # Teardown in order: the executor lets go of the nodes' callbacks, the nodes go, the
        # executor's native side goes, and only then the context (the EventsExecutor aborts
        # when it is freed holding callbacks, or after its context).
        if executor is not None:
            for node in nodes:
                try:
                    executor.remove_node(node)
                except Exception:  # noqa: BLE001 -- a context already shut down: let go anyway
                    pass
            executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        executor = None
        nodes.clear()
        gc.collect()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code
