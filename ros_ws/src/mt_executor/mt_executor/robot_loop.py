"""One greedy episode on a robot that runs in real time: the pure core of ``robot_node``.

No rclpy. A ros2_control robot (or ``mt_sim`` in free-running mode, which offers the same
contract) publishes its joint states at the control rate; every new state is one control
tick of a `BatchRollout` of one greedy episode, and the torque it returns goes out to a
forward effort controller. Three things differ from the simulator's lockstep batches, and
they live here:

- `JointMap`: a joint_state_broadcaster publishes every joint of the robot, in its own
  order; the task's joints are picked out by name.
- `StateWatchdog`: the robot does not wait for the learner. A state missing for more
  than ``max_missed`` control periods is a fault: the episode stops, torques go to zero.
- `RobotEpisode`: a fall is seen from the robot's joint limits (there is no simulator to
  report it), and a fault ends the episode without a transition (nothing to learn from):
  so does a state that is not finite, or one that diverges (a broken robot or driver).
- `RobotRun`: the node's sequence around them: wait for the first state (a fault after
  ``first_state_timeout``), reset the robot to the start condition if it can be (and skip
  the one state that may predate the reset), act on every newer state, end on the
  episode's end or a fault with zero torque, and write ``robot_result.json`` and
  ``greedy_rollout*.csv``. A state stamped ahead of the node's clock is refused: a fault
  it causes says that the clocks disagree, not merely that no state came.

Time inside the episode counts ticks (one per state), as in the simulator; the torque
really applied (``JointState.effort``, when the robot reports it) enters the reward, so a
command that came too late is paid for as what the robot did.
"""
from __future__ import annotations

import json
import math
import pathlib
import time
from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np

from mt_executor.policy_check import policy_from_file
from mt_executor.rollout import (BatchRollout, GreedyTrajectory, InitialPolicy, batch_rng,
                                 write_rollout_csv)
from mt_executor.tasks.task import EpisodeSpec, Task

#: [s] a joint state stamped further ahead of the node's clock is refused (clocks disagree)
CLOCK_SLACK = 1.0
CLOCK_ADVICE = ('synchronise the robot\'s clock with this computer\'s (chrony, NTP), or give '
                'the robot and mt_robot the same use_sim_time')


class JointMap:
    """Picks the task's joints, in the task's order, out of a JointState's name list."""

    def __init__(self, joint_names: Sequence[str]):
        self.joint_names = tuple(joint_names)
        self._names: Optional[tuple] = None
        self._index: Optional[np.ndarray] = None

    def index(self, names: Sequence[str]) -> np.ndarray:
        """Indices of the task's joints in ``names``; raises ValueError naming what is missing."""
        names = tuple(names)
        if names != self._names:  # a broadcaster's list rarely changes: look it up once
            missing = [j for j in self.joint_names if j not in names]
            if missing:
                raise ValueError(f'the joint state lacks joint(s) {missing} (it has '
                                 f'{list(names)}); set joint_names to the robot\'s names')
            self._index = np.array([names.index(j) for j in self.joint_names])
            self._names = names
        return self._index

    def pick(self, names, position, velocity, effort):
        """(q, dq, applied or None) of the task's joints from one JointState's fields.

        Raises ValueError for a message that cannot be a state of this robot: too few
        positions or velocities, or non-numbers. An effort list of the wrong length (many
        broadcasters send none) or with non-finite values (joint_state_broadcaster's NaN for
        a joint without an effort interface) gives ``None``: the commanded torque is used.
        """
        index = self.index(names)
        n = len(names)
        if len(position) != n or len(velocity) != n:
            raise ValueError(f'the joint state has {len(position)} positions and '
                             f'{len(velocity)} velocities for {n} names; both are needed')
        q = np.asarray(position, dtype=float)[index]
        dq = np.asarray(velocity, dtype=float)[index]
        applied = np.asarray(effort, dtype=float)[index] if len(effort) == n else None
        if applied is not None and not np.isfinite(applied).all():
            applied = None
        return q, dq, applied


class StateWatchdog:
    """Counts control periods without a joint state; more than ``max_missed`` is a fault."""

    def __init__(self, control_period: float, max_missed: int):
        if not control_period > 0 or max_missed < 1:
            raise ValueError(f'need control_period > 0 and max_missed >= 1, got '
                             f'{control_period} and {max_missed}')
        self.control_period, self.max_missed = float(control_period), int(max_missed)
        self.last: Optional[float] = None

    def seen(self, now: float) -> None:
        self.last = now

    def missed(self, now: float) -> int:
        """Whole control periods since the last state (0 before the first)."""
        if self.last is None:
            return 0
        return int(math.floor((now - self.last) / self.control_period + 1e-9))

    def expired(self, now: float) -> bool:
        return self.missed(now) > self.max_missed


class RobotEpisode:
    """One greedy episode of ``task`` under ``policy`` from the state the robot is in.

    ``joint_lower``/``joint_upper`` [rad]: leaving them is a fall (None: no limits).
    Call `act` with every new state until `done`; `fault` stops it early.
    """

    def __init__(self, task: Task, policy, condition: str | None = None, *,
                 joint_lower=None, joint_upper=None, control_period: float | None = None,
                 seed: int = 0):
        condition = condition or next(iter(task.conditions))
        self.task, self.condition = task, condition
        self.rollout = BatchRollout(task, policy, [EpisodeSpec(condition, greedy=True)],
                                    batch_rng(seed, 0, evaluation=True),
                                    control_period=control_period)
        self.lower = None if joint_lower is None else np.asarray(joint_lower, dtype=float)
        self.upper = None if joint_upper is None else np.asarray(joint_upper, dtype=float)
        self.fault_reason: str | None = None
        self.episode = None
        self.trajectory: GreedyTrajectory | None = None
        self.last_state: tuple | None = None

    @property
    def done(self) -> bool:
        return self.fault_reason is not None or self.rollout.done

    def start_state(self):
        """(position, velocity, push) of the start condition, for a robot that can be reset."""
        request = self.rollout.reset_request()
        return request.position[0], request.velocity[0], float(request.push[0])

    def act(self, q, dq, applied=None) -> np.ndarray:
        """The torque (n,) [N m] for the state (q, dq); zeros once the episode is over."""
        n = self.task.num_joints
        if self.done:
            return np.zeros(n)
        q, dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            # the policy never sees it (`BatchRollout`), and a robot that reports it is broken
            self.fault(f'a joint state that is not finite: q {q.tolist()}, dq {dq.tolist()}')
            return np.zeros(n)
        fallen = False
        if self.lower is not None:
            fallen = bool(np.any(q < self.lower) or np.any(q > self.upper))
        self.last_state = (q.tolist(), dq.tolist())
        u = self.rollout.act(q[None], dq[None], np.array([fallen]),
                             None if applied is None else np.asarray(applied, float)[None])
        self.rollout.pop_transitions()  # nothing is learned on the robot
        episodes = self.rollout.pop_episodes()
        if episodes:
            self.episode = episodes[0]
            trajectories = self.rollout.pop_trajectories()
            self.trajectory = trajectories[0] if trajectories else None
            if self.episode.diverged:  # finite states: a joint too fast
                self.fault_reason = ('the episode diverged: a joint faster than '
                                     f'divergence_velocity = {self.task.divergence_velocity:g} '
                                     'rad/s')
        return np.zeros(n) if self.rollout.done else u[0]

    def fault(self, reason: str) -> None:
        """End the episode now (zero torque from here on); it has no return."""
        if not self.done:
            self.fault_reason = reason

    def result(self) -> dict:
        """What ``robot_result.json`` holds."""
        out = {'task': self.task.name, 'condition': self.condition,
               'ticks': int(self.rollout.ticks), 'fault': self.fault_reason,
               'template_names': self.task.template_names}
        if self.episode is not None:
            e = self.episode
            out.update({'return': e.episode_return, 'duration': e.duration,
                        'template_sequence': e.template_sequence,
                        'params': [p.tolist() for p in e.params],
                        'fallen': e.fallen, 'diverged': e.diverged})
        if self.last_state is not None:
            out['last_q'], out['last_dq'] = self.last_state
        return out


def robot_episode(task: Task, policy_file: str, joint_names, condition: str, joint_lower,
                  joint_upper, model) -> tuple[RobotEpisode, int]:
    """(the episode, its policy's version) the robot node's parameters ask for: the saved
    policy (empty: the initial distributions), the start condition (empty: the task's
    first), the joint limits (empty: those of the robot ``model``); ValueError naming the
    parameter that is wrong."""
    if len(joint_names) != task.num_joints:
        raise ValueError(f"parameter 'joint_names' has {len(joint_names)} names; "
                         f'{task.name} drives {task.num_joints} joint(s)')
    if condition and condition not in task.conditions:
        raise ValueError(f"parameter 'condition' is {condition!r}; {task.name} has "
                         f'{", ".join(task.conditions)}')
    if policy_file:
        try:
            policy, version = policy_from_file(task, policy_file)
        except ValueError as error:
            raise ValueError(f"parameter 'policy_file': {error}") from None
    else:
        policy, version = InitialPolicy(task), 0
    if bool(joint_lower) != bool(joint_upper) or (
            joint_lower and not len(joint_lower) == len(joint_upper) == task.num_joints):
        raise ValueError(f"parameters 'joint_lower' and 'joint_upper' need "
                         f'{task.num_joints} value(s) each, or neither')
    return RobotEpisode(task, policy, condition or None,
                        joint_lower=joint_lower or model.joint_lower,
                        joint_upper=joint_upper or model.joint_upper), version


@dataclass
class RobotPorts:
    """What a `RobotRun` asks of the node."""

    reset: Optional[Callable]   #: (position, velocity, push) -> None; None: no reset service
    reset_ready: Callable[[], bool]
    command: Callable           #: (torques (n,) [N m]) -> None
    stop: Callable              #: (0 or the reason) -> None, once


class RobotRun:
    """One greedy episode on the robot, from the first joint state to zero torque
    (module docstring). ``log``: the node's logger; ``first_state_timeout`` [s]: how long it
    waits for the first state on ``state_topic`` (and the reset) before it is a fault."""

    def __init__(self, episode: RobotEpisode, joints: JointMap, watchdog: StateWatchdog,
                 policy_version: int, rollout_dir: str, log, counts, ports: RobotPorts,
                 reset_service: str = '', first_state_timeout: float = 30.0,
                 state_topic: str = 'joint_states'):
        self.episode, self.joints, self.watchdog = episode, joints, watchdog
        self.task = episode.task
        self.policy_version, self.rollout_dir = policy_version, rollout_dir
        self.log, self.counts, self.ports = log, counts, ports
        self.reset_service = reset_service
        self.first_state_timeout, self.state_topic = first_state_timeout, state_topic
        self.phase = 'waiting'  # waiting | resetting | running | done
        self._since = time.monotonic()  # the wait for the first state began
        self._newest_stamp = -1  # [ns] states not newer than this are repeats or stale
        self._skip_states = 0    # after a reset: one state published before it may still come
        # [s] since the last state taken: the most a refused state was ahead of the clock,
        # and the most one came stamped before the newest (what a fault then blames)
        self._ahead = self._behind = 0.0

    def on_state(self, stamp_ns: int, names, position, velocity, effort,
                 now_ns: int) -> None:
        """A JointState's header stamp [ns] and fields; ``now_ns``: the node's clock."""
        if stamp_ns > now_ns + CLOCK_SLACK * 1e9:
            self.counts['future_state'] += 1
            self._ahead = max(self._ahead, (stamp_ns - now_ns) / 1e9)
            self.log.error(f'ignored a joint state stamped {(stamp_ns - now_ns) / 1e9:.3f} s '
                           f'ahead of this node\'s clock: {CLOCK_ADVICE}',
                           throttle_duration_sec=1.0)
            return
        if stamp_ns <= self._newest_stamp:
            self._behind = max(self._behind, (self._newest_stamp - stamp_ns) / 1e9)
            return  # a repeat, or a reordered old state
        self._newest_stamp = stamp_ns
        self._ahead = self._behind = 0.0
        try:
            q, dq, applied = self.joints.pick(names, position, velocity, effort)
        except (ValueError, TypeError) as error:
            self.counts['malformed_state'] += 1
            self.log.error(f'ignored joint state: {error}', throttle_duration_sec=1.0)
            return
        self.watchdog.seen(time.monotonic())
        if self.phase == 'waiting':
            self._begin()
        if self.phase != 'running':
            return
        if self._skip_states:
            self._skip_states -= 1
            return
        u = self.episode.act(q, dq, applied)
        self.counts['state'] += 1
        self.ports.command(u)
        if self.episode.done:
            self._end()

    def _begin(self) -> None:
        if self.ports.reset is None:
            self.phase = 'running'
            return
        if not self.ports.reset_ready():
            self.log.info(f'waiting for {self.reset_service}', throttle_duration_sec=5.0)
            return
        self.phase = 'resetting'
        self.ports.reset(*self.episode.start_state())

    def on_reset_result(self, success: bool, message: str) -> None:
        """The reset service's answer (``success`` False: refused or no response)."""
        if not success:
            self.stop(f'reset refused: {message}')
            return
        # A reset takes no simulated time, so the state it publishes has the stamp of the
        # one before it: the first newer state may be either. The one after it is not.
        self._skip_states = 1
        self.phase = 'running'
        self.watchdog.seen(time.monotonic())

    def on_watchdog(self) -> None:
        """Every control period: a fault once states stopped coming while running, or when
        the episode has not begun ``first_state_timeout`` after the start."""
        now = time.monotonic()
        if self.phase in ('waiting', 'resetting') and now > self._since + self.first_state_timeout:
            waited = f'within first_state_timeout = {self.first_state_timeout:g} s'
            self.episode.fault(self._no_state(
                f'no joint state on {self.state_topic} {waited} (is the robot up, its '
                'joint_state_broadcaster active, and in this ROS domain?)'
                if self._newest_stamp < 0 else f'no reset by {self.reset_service} {waited}'))
            self._end()
        elif self.phase == 'running' and self.watchdog.expired(now):
            missed = self.watchdog.missed(now)
            self.episode.fault(self._no_state(
                f'no joint state for {missed} control periods (more than state_timeout_ticks '
                f'= {self.watchdog.max_missed})'))
            self._end()

    def _no_state(self, fault: str) -> str:
        """``fault`` and, if states came but were not taken, why."""
        if self._ahead:
            return (f'{fault}: the states that came were stamped up to {self._ahead:.1f} s '
                    f'ahead of this node\'s clock; {CLOCK_ADVICE}')
        if self._behind > CLOCK_SLACK:  # not just a reordered state or two
            return (f'{fault}: the states that came were stamped up to {self._behind:.1f} s '
                    'before one taken earlier, which was stamped ahead of the others (a clock '
                    'that jumped back, or another publisher on the topic); restart the robot\'s '
                    f'driver, or {CLOCK_ADVICE}')
        if self.counts['malformed_state']:
            return f'{fault}: {self.counts["malformed_state"]} malformed state(s), see the log'
        return fault

    def _end(self) -> None:
        self.ports.command(np.zeros(self.task.num_joints))  # safe: the controller holds zeros
        result = self.episode.result()
        result['policy_version'] = self.policy_version
        if self.rollout_dir:
            folder = pathlib.Path(self.rollout_dir)
            folder.mkdir(parents=True, exist_ok=True)
            (folder / 'robot_result.json').write_text(json.dumps(result, indent=1))
            if self.episode.trajectory is not None:
                write_rollout_csv(folder / self.task.rollout_file_name(self.episode.condition),
                                  self.episode.trajectory)
        if result['fault']:
            self.stop(f'fault: {result["fault"]}; zero torque commanded')
            return
        names = ' '.join(self.task.template_names[p] for p in result['template_sequence'])
        self.log.info(f'episode done: return {result["return"]:.3f} in {result["ticks"]} '
                      f'ticks, templates {names}{", fell" if result["fallen"] else ""}; zero '
                      'torque commanded')
        self.phase = 'done'
        self.ports.stop(0)

    def stop(self, why: str) -> None:
        self.phase = 'done'
        self.log.error(why)
        self.ports.stop(why)
