"""Simulator throughput: `python scripts/bench_sim.py` prints environment-steps per second.

For each batch size (default B = 1 and B = 51) it measures, in one run:

1. core      `mt_sim.dynamics.step` alone in a loop (PD torque computed in numpy);
2. ros 1-proc the full lockstep loop through ROS 2: the simulator node and a minimal
             effort-replying node (same PD) on one executor in this process;
3. ros 2-proc the same with the simulator node in a child process (`python -m mt_sim.sim_node`);

and the ratio ROS/core; then the launcher's own loop (simulator and executor nodes running
the task's template batches in one process) against the same cores called directly, with
the lockstep topics handed over within the process (the default, `mt_ros.local_topics`)
and over DDS, all three measured in turns, and the microseconds a control tick of the batch
costs in the cores and in ROS on top. The ROS cost of a tick is about fixed (two messages),
so the ratios fall as the cores get faster. The default run
takes well under a minute; `--seconds` sets the time per measurement. A benchmark prints
figures; no test asserts wall-clock times. The measurements are `mt_run.throughput`.
"""
from __future__ import annotations

import argparse
import os
import sys

import _env

_env.ensure()

import numpy as np  # noqa: E402

from mt_run.throughput import (ROUNDS, WINDOW, bench_core, bench_ros_one_process,  # noqa: E402
                               bench_ros_two_processes, bench_template_core,
                               bench_template_graph)
from mt_sim import dynamics as dyn  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--robot', default='pendulum2', choices=dyn.ROBOT_NAMES)
    parser.add_argument('--batch', type=int, nargs='+', default=[1, 51], help='batch sizes B')
    parser.add_argument('--seconds', type=float, default=3.0, help='[s] per measurement')
    parser.add_argument('--substeps', type=int, default=dyn.DEFAULT_SUBSTEPS)
    parser.add_argument('--task', default='swingup2',
                        help='task whose template batches the launcher\'s loop runs ('' : skip)')
    parser.add_argument('--executor', choices=('events', 'single'), default='events',
                        help='rclpy executor of the ROS loops (events falls back to single)')
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    events = args.executor == 'events'
    model = dyn.make_robot(args.robot)
    print(f'{args.robot}, control period {dyn.CONTROL_PERIOD * 1e3:g} ms, {args.substeps} RK4 substeps, '
          f'{args.executor} executor, {args.seconds:g} s per figure, ROS_DOMAIN_ID {os.environ["ROS_DOMAIN_ID"]}')
    print(f'env-steps/s, best {WINDOW:g} s window (median in brackets; the machine may be shared)')
    print(f'{"B":>4} {"core":>18} {"ros 1-proc":>18} {"ros 2-proc":>18} {"1-proc/core":>12} '
          f'{"2-proc/core":>12}')
    for batch in args.batch:
        core = bench_core(model, batch, args.seconds, args.substeps)
        one = bench_ros_one_process(args.robot, batch, args.seconds, args.substeps, events)
        two = bench_ros_two_processes(args.robot, batch, args.seconds, args.substeps, events)
        best = [max(r) for r in (core, one, two)]
        med = [float(np.median(r)) for r in (core, one, two)]
        cells = ' '.join(f'{b:>9,.0f} [{m:>6,.0f}]' for b, m in zip(best, med))
        print(f'{batch:>4} {cells} {best[1] / best[0]:>5.2f} [{med[1] / med[0]:.2f}] '
              f'{best[2] / best[0]:>5.2f} [{med[2] / med[0]:.2f}]   core {1e6 * batch / best[0]:.0f} us/step',
              flush=True)
    if args.task:
        print(f'\nthe launcher\'s default loop on {args.task} (B = batch of the task, initial '
              'policy): simulator + executor nodes in one process against the same cores '
              'called directly')
        # in turns, so that a change of the machine's speed (it may be shared) hits all three
        runs = {'core': [], True: [], False: []}
        for _ in range(ROUNDS):
            runs['core'] += bench_template_core(args.task, args.seconds / ROUNDS)
            for local in (True, False):
                runs[local] += bench_template_graph(args.task, args.seconds / ROUNDS, events, local)
        from mt_executor.tasks import make_task
        B = make_task(args.task).batch_size()
        print(f'{"":>4} {"cores":>18} {"graph":>18} {"graph/cores":>12}  us a tick: cores, ROS on top')
        core = runs['core']
        for local, label in ((True, 'the default: lockstep topics within the process'),
                             (False, 'the same over DDS (MT_LOCAL_TOPICS=off)')):
            graph = runs[local]
            best, med = (max(core), max(graph)), (float(np.median(core)), float(np.median(graph)))
            tick_us = [1e6 * B / r for r in best]  # [us] a control tick of the whole batch
            print(f'{"":>4} {best[0]:>9,.0f} [{med[0]:>6,.0f}] {best[1]:>9,.0f} [{med[1]:>6,.0f}] '
                  f'{best[1] / best[0]:>5.2f} [{med[1] / med[0]:.2f}]  {tick_us[0]:.0f} + '
                  f'{tick_us[1] - tick_us[0]:.0f}   {label}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
