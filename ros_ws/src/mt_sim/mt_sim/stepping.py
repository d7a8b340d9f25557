"""How the simulator node advances its batch: in lockstep with a consumer, or free running.

No rclpy: ``sim_node`` passes the messages' arrays in and publishes what comes out.

- ``lockstep`` (default): a state with step k is published; the EffortBatch with step k
  advances one control period and the state k+1 is published. Commands for another step
  (stale) or with wrong sizes / NaN / inf (malformed) are rejected with the reason, counted,
  and never applied. A successful reset publishes a new state (step + 1), so a command in
  flight for the old step is stale. Start-up: the initial state (step 0) is published at
  construction and again whenever a new subscriber of /mt/state_batch matches (messages
  sent before discovery are lost). If no command advanced the simulation for
  ``republish_period`` s, the current state is published again (same step), so an executor
  that started late or lost a message is never stuck. A consumer must therefore answer each
  step once and ignore repeats; a repeated answer is rejected as stale and changes nothing.
- ``free_running``: a wall-clock timer at ``control_period`` advances the batch with the
  last valid command held (zero-order hold; zeros until the first); the command's step is
  not checked. With ``command_topic`` set (one environment), the simulator also takes
  std_msgs/Float64MultiArray torques there, in the order of the robot's joint names: the
  contract of a ros2_control forward effort controller (``<controller>/commands``), next
  to a joint_state_broadcaster's ``joint_states``.
"""
from __future__ import annotations

import time

import numpy as np

from mt_sim.batch import BatchSim

MODES = ('lockstep', 'free_running')


class Stepping:
    """The batch ``sim`` advanced in ``mode`` (module docstring); ``counts``/``seconds``
    are the node's diagnostics (applied, stale, malformed, resets, resets_refused,
    republished; physics [s])."""

    def __init__(self, sim: BatchSim, mode: str, counts, seconds,
                 republish_period: float = 0.0):
        self.sim, self.mode, self.counts, self.seconds = sim, mode, counts, seconds
        self.republish_period = republish_period
        self.held = np.zeros((sim.num_envs, sim.num_joints))  # the free-running command
        self.last_publish = time.monotonic()
        self.subscribers = 0  # of the states

    @property
    def lockstep(self) -> bool:
        return self.mode == 'lockstep'

    def effort(self, effort, num_envs: int, num_joints: int, step: int) -> str:
        """An EffortBatch: '' if applied (lockstep: advanced, publish the new state; free
        running: held), else why it was rejected (counted), the node's log line."""
        torque, error = self.sim.check_effort(effort, num_envs, num_joints,
                                              step if self.lockstep else None)
        if error is not None:
            kind, why = error
            self.counts[kind] += 1
            return (f'rejected {kind} EffortBatch (step {step}): {why} [stale '
                    f'{self.counts["stale"]}, malformed {self.counts["malformed"]} so far]')
        self.counts['applied'] += 1
        if self.lockstep:
            self.advance(torque)
        else:
            self.held = torque.copy()
        return ''

    def command(self, torques, topic: str) -> str:
        """A forward effort controller's command on ``topic``: n torques [N m], held until
        the next. '' if taken, else why it was rejected (counted), the node's log line."""
        torque, error = self.sim.check_effort(np.asarray(torques, dtype=float), 1,
                                              self.sim.num_joints, None)
        if error is not None:
            kind, why = error
            self.counts[kind] += 1
            return f'rejected {kind} command on {topic}: {why}'
        self.counts['applied'] += 1
        self.held = torque.copy()
        return ''

    def advance(self, torque) -> None:
        started = time.perf_counter()
        self.sim.advance(torque)
        self.seconds['physics'] += time.perf_counter() - started

    def tick(self) -> None:
        """One free-running control period with the held command."""
        self.advance(self.held)

    def reset(self, env_ids, position, velocity, push) -> tuple[bool, str]:
        """(success, the reset service's message), counted."""
        why = self.sim.reset(env_ids, position, velocity, push)
        if why is not None:
            self.counts['resets_refused'] += 1
            return False, why
        self.counts['resets'] += 1
        ids = len(env_ids) or self.sim.num_envs
        return True, f'reset {ids} env(s){", pushed" if len(push) else ""}; step {self.sim.step}'

    # ------------------------------------------------------------------ when to publish
    def published(self) -> None:
        """The current state went out."""
        self.last_publish = time.monotonic()

    def republish_due(self) -> bool:
        """Whether the state is to go out again: nothing advanced for ``republish_period``
        (counted as republished)."""
        due = time.monotonic() - self.last_publish >= self.republish_period
        if due:
            self.counts['republished'] += 1
        return due

    def more_subscribers(self, count: int) -> bool:
        """The states have ``count`` subscribers now: more than before (a new one missed
        what was published before it matched)?"""
        more, self.subscribers = count > self.subscribers, count
        return more

    def describe(self) -> str:
        """The node's start-up log line: the robot, the batch and the stepping."""
        sim, model = self.sim, self.sim.model
        limits = ', '.join(f'{n} +-{t:g} N m' for n, t in zip(model.joint_names,
                                                               model.torque_limit))
        body = ', '.join(f'{l:g} m {m:g} kg' for l, m in zip(model.link_length, model.link_mass))
        return (f'{model.name} x {sim.num_envs} envs, {self.mode}, control period '
                f'{sim.control_period * 1e3:g} ms, {sim.substeps} RK4 substeps, links {body}, '
                f'torque limits {limits}')

    def counts_text(self) -> str:
        c = self.counts
        return (f'step {self.sim.step}: applied {c["applied"]}, stale {c["stale"]}, malformed '
                f'{c["malformed"]}, resets {c["resets"]} (refused {c["resets_refused"]}), '
                f'republished {c["republished"]}')
