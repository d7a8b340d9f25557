"""The 2-link balancing task of the paper: ``balance2`` (section 5.2).

Robot ``balancer2`` (`mt_sim.robots`): joint 1 = ankle, joint 2 = hip; legs and upper body
uniform rods of 1 m and 35 kg; ankle within [-0.8, 0.4] rad and +-70 N m, hip within
[-0.1, 1.5] rad and +-500 N m (paper). The simulator reports a fall (a joint left its
range); the executor then ends the episode with the one-off reward ``fall_penalty``
(paper: -10000), discounted to the instant of the fall, and the transition is terminal.

Start conditions ``F10``, ``F15``, ``F20``, ``F25``: upright at rest, then a horizontal
push of F = 10, 15, 20, 25 N s (paper) at the upper body's COM (the simulator's choice,
see `mt_sim.robots.make_robot`), which makes the joint velocities jump (dq ~ 0.12 F/10 rad/s
on both joints).

Templates (linear controllers, `mt_executor.templates.LinearController`):

- ``m0`` (id 0): u = -K1 wrap(q) - K2 dq, 8 gains (K1, K2 row-major), holds upright. It
  is terminal and runs ``balance_duration`` = 5 s, which is the episode horizon after the
  last decision. The paper gives no horizon; 5 s is about 20 time constants of the
  recovered stance (closed-loop poles at 3-16 rad/s) and long enough that a controller
  that loses the robot does so inside the episode (an unstable stance tips over a joint
  limit in well under 2 s), while the discount exp(-0.2 * 5) = 0.37 has already shrunk
  the rest.
- ``m1`` (id 1): u = -K1 wrap(q - q_ref) - K2 dq with a set-point per joint and a
  duration: 11 parameters (8 gains, q_ref_1, q_ref_2, d) (paper).

Ordering: an episode starts with m0 or m1; after m1 only m0 may follow; m0 ends it.

Values the paper leaves open, chosen here:

- c1 = 1 [1/(rad^2 s)] on both joint angles; c2 = 1e-5 [1/(N^2 m^2 s)]: with hip torques
  of a few hundred N m the torque term (~1 per s at 300 N m) is comparable with the angle
  term of a strongly bent hip (~0.5 rad), so bending costs something and is used only
  where the ankle alone cannot hold the push, while a fall (-10000) is never worth it.
- Control period 10 ms (the simulator's default).
- Initial Gaussians: both templates start from the rounded LQR gain of the linearised
  upright balancer (Q = diag(1, 1, 0.1, 0.1), R = 1e-4 I):
  K1 = [[1400, 350], [300, 370]] N m/rad, K2 = [[510, 150], [130, 90]] N m s/rad,
  std 15 % of each entry (these alone recover F = 10 and 15 N s but never 20 or 25).
  m1's set-points: ankle -0.25 rad (std 0.15), hip 0.8 rad (std 0.3), a bend forward
  of about 45 degrees, for 0.7 s (std 0.25 s): "bend at the hip, then stand up again".
  With these, some initial exploration episodes already survive F = 20 N s (about a
  third) and a few F = 25 N s (about 2 %); and episodes that fall, fall later the better
  they are (the discounted penalty), so the learner has a slope to climb.
- Bounds: gains in +-5000 N m/rad and +-2000 N m s/rad, set-points inside the joint
  ranges, d in [0.05, 2] s.
- State scales for the learner: 0.05 rad and 0.05 rad/s; the four pushes then start
  about one scale apart in each velocity (the decisions at the episode start differ only
  in the push).
- L = 20 exploration episodes per push (paper), so B = 4 * 21 = 84.
"""
from __future__ import annotations

import numpy as np

from mt_executor.tasks.task import StartCondition, Task, TaskParameter, common_parameters
from mt_executor.templates import LinearController

M0, M1 = 0, 1
TORQUE_LIMIT = (70.0, 500.0)  #: [N m] (ankle, hip), paper
JOINT_LOWER = (-0.8, -0.1)  #: [rad] (ankle, hip), paper; the simulator checks them
JOINT_UPPER = (0.4, 1.5)  #: [rad]
PUSHES = (10.0, 15.0, 20.0, 25.0)  #: [N s] paper
FALL_PENALTY = -10000.0  #: [-] paper
BALANCE_DURATION = 5.0  #: [s] m0's run time (the horizon after the last decision)
C1 = 1.0  #: [1/(rad^2 s)]
C2 = 1e-5  #: [1/(N^2 m^2 s)]
LQR_K1 = ((1400.0, 350.0), (300.0, 370.0))  #: [N m/rad] rounded LQR gain, module doc
LQR_K2 = ((510.0, 150.0), (130.0, 90.0))  #: [N m s/rad]
M1_SETPOINT = (-0.25, 0.8)  #: [rad] (ankle, hip) initial mean of m1's set-points
M1_SETPOINT_STD = (0.15, 0.3)  #: [rad]
M1_DURATION, M1_DURATION_STD = 0.7, 0.25  #: [s]
STATE_SCALE = (0.05, 0.05, 0.05, 0.05)  #: (q1 [rad], q2 [rad], dq1 [rad/s], dq2 [rad/s])


def parameter_table(name: str = 'balance2') -> list[TaskParameter]:
    return common_parameters(
        name, 'balancer2', 2, control_period=0.01, c1=C1, c2=C2, torque_limit=TORQUE_LIMIT,
        episodes=20, flat_horizon=BALANCE_DURATION, divergence_velocity=100.0) + [
        TaskParameter('balance_duration', BALANCE_DURATION,
                      '[s] how long m0 runs before the episode ends', 0.01, 1e4),
        TaskParameter('fall_penalty', FALL_PENALTY,
                      '[-] reward when a joint limit is left (the episode ends)', -1e9, 0.0),
        TaskParameter('pushes', list(PUSHES),
                      '[N s] one start condition F<value> per push', -1e4, 1e4),
    ]


def push_name(push: float) -> str:
    """'F15' for 15 N s, 'F12.5' for 12.5 N s."""
    return f'F{push:g}'


class BalanceTask(Task):
    """balance2: m0 at once, or m1 then m0 (module docstring)."""

    def allowed_after(self, prev, count, elapsed):
        prev = np.asarray(prev, dtype=np.int64)
        mask = np.zeros((prev.size, 2), dtype=bool)
        mask[prev == M1, M0] = True
        return mask


def build(name: str, config: dict, table) -> BalanceTask:
    k_mean = np.r_[np.ravel(LQR_K1), np.ravel(LQR_K2)]
    k_std = 0.15 * np.abs(k_mean)
    k_low = np.r_[np.full(4, -5000.0), np.full(4, -2000.0)]
    k_up = -k_low
    scale = np.asarray(STATE_SCALE)
    m0 = LinearController('m0', 2, k_low, k_up, k_mean, k_std,
                          fixed_duration=float(config['balance_duration']), terminal=True,
                          state_scale=scale, description='hold upright (linear controller), '
                                                         'terminal')
    m1 = LinearController('m1', 2, np.r_[k_low, JOINT_LOWER, 0.05],
                          np.r_[k_up, JOINT_UPPER, 2.0],
                          np.r_[k_mean, M1_SETPOINT, M1_DURATION], np.r_[k_std, M1_SETPOINT_STD, M1_DURATION_STD],
                          setpoint=True, state_scale=scale,
                          description='linear controller to a set-point for a duration')
    pushes = [float(p) for p in config['pushes']]
    names = [push_name(p) for p in pushes]
    if len(set(names)) != len(names):
        raise ValueError(f'{name}: pushes must be distinct, got {pushes}')
    conditions = [StartCondition(nm, (0.0, 0.0), (0.0, 0.0), p) for nm, p in zip(names, pushes)]
    return BalanceTask(config, table, [m0, m1], [M0, M1], conditions,
                       fall_penalty=float(config['fall_penalty']),
                       description='keep balance after a push (ankle / ankle-hip strategy)')
