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
- Initial Gaussians (reasonable guesses, not solutions: the means alone recover F = 10,
  15 and 20 N s but fall at 25 N s, see tests/test_tasks.py):

  * m0 starts from the rounded LQR gain of the linearised upright balancer with equal
    torque weights, like the task's own cost (Q = diag(1, 1, 0.1, 0.1), R = 1e-4 I):
    K1 = [[1400, 350], [300, 370]] N m/rad, K2 = [[510, 150], [130, 90]] N m s/rad.
    It holds F = 10 and 15 N s with the ankle saturated and the hip nearly still
    (|q2| < 0.03 rad: the ankle strategy), and never 20 or 25 N s.
  * m1 starts from the LQR gain with Bryson's rule, torques normalised by their limits and
    the state by 0.1 rad and 1 rad/s (Q = diag(100, 100, 1, 1), R = diag(1/70^2, 1/500^2)):
    K1 = [[1640, 460], [-1500, 4900]], K2 = [[560, 170], [-150, 500]]. Why a different
    design than m0: m1 has to move the body fast to a set-point far from upright, and
    Bryson's weights let the hip use its 7x larger torque budget (a stiff hip servo,
    ~20 rad/s), while m0's equal weights keep the hip still near upright. With m0's
    gains in m1 as well, practically no (q_ref, d) on a grid recovers F = 25 N s (0.3 %
    of the grid points, against 6-7 % with these), so the first batches hardly ever see a
    recovered 25 N s push and the learner has nothing to climb.
  * m1's set-points: ankle -0.4 rad (std 0.15), hip 1.0 rad (std 0.25), a bend forward
    of about 60 degrees with the legs leaning back, for 0.6 s (std 0.2 s): "bend at the
    hip, then stand up again". Picked from a coarse look at which postures the initial m0
    can catch, not optimised: the mean itself falls at 25 N s. Initially m1 then m0
    recovers about half of the 20 N s and 10 % of the 25 N s exploration episodes
    (before: about a third and 2 %).
  * Gains: std 15 % of each entry. Bounds: each gain within +-2 |its initial mean| of
    the mean (e.g. m0's K1_11 in [-1400, 4200]). Why so and not a wide box like
    +-5000: the learner adds (1 % of the box width)^2 to every exploration variance; with
    +-5000 N m/rad that floor (std 100 N m/rad, 40 N m s/rad) exceeded the initial std
    of most gains (K2_22 = 90 +- 13.5), and the exploration episodes of m0 then fell
    in 20-40 % of the 10 N s pushes instead of 1 %.
  * Set-points inside the joint ranges, d in [0.05, 2] s.
- State scales for the learner: 0.2 rad on the angles, 0.5 rad/s on the velocities (the
  four pushes start 0.06 rad/s apart, i.e. 0.12 scale units). The tree kernel does not
  depend on them, but the local linear regressions of V and mu do: their slope ridge
  (``ridge`` of the learner) acts in scaled units. With 0.05 everywhere the slopes were
  barely damped, and V, fitted across neighbours that fell (-10000) and ones that did
  not, was extrapolated to impossible positive values (up to +2900; every reward is
  <= 0) at some states, which made the learner prefer m1 at 10 N s and made its greedy
  choice flip from one update to the next.
- Learner settings in config/balance2.yaml (the learner's own defaults are set for the
  swing-ups): ``softmax_temperature`` 1e-4 instead of 0.05, because the template choice
  temperature is a fraction of the mean |Q| of the data, which the falls make ~1e3 here:
  0.05 made the choice between m0 and m1 uniform at every push (half the 10 N s
  exploration episodes bent the hip and fell); ``ridge`` 10 (see above: no positive V
  any more at the scales above; seed 1: greedy falls in the last 10 updates 3 -> 0); ``n_min`` 4 instead
  of the paper's 8: finer leaves for m0's values after the bend, where a fall and a
  recovery lie close together (on seed 0 the greedy 25 N s push fell in every update
  with 8 and in none of the last 10 with 4).
- Outcome (graph, scripts/bench_tasks.py, default 30 iterations): seeds 1 and 2 hold all
  four pushes, with the ankle for 10 and 15 N s (|q2| <= 0.023 rad, m0 alone) and a hip
  bend of ~1 and ~1.3 rad for 20 and 25 N s (m1 then m0); seed 0 still falls at 25 N s
  after 30 updates and holds it from update 37 on (a 50-iteration run passes).
- L = 20 exploration episodes per push (paper), so B = 4 * 21 = 84.

``balance2_random`` (beyond the paper): every exploration episode is pushed with F drawn
uniformly from ``push_range`` (5-30 N s), the greedy episodes of a batch with ``pushes``
(its task file adds 30 N s: on tuning seeds 100 and 101 the held-out success went from 0.80
and 0.68 to 0.88 and 0.80 with it, while 80 iterations or L = 40 did not help as much), and
``held_out`` pushes at the midpoints of equal bins of ``held_out_range`` (5.5, 6.5, ...,
29.5 N s) are only evaluated. Its task file sets ``n_min`` 6 (balance2: 4): on tuning seeds
100-103 the held-out success went from 80 / 80 / 72 / 88 % to 88 / 88 / 84 / 80 %; and
``template_n_min`` [0, 100], n_min 100 for m1 alone: m1's states differ by the push alone (a
line), where leaves of 6 samples were 0.04 N s wide and m1's mean copied the two or three
samples in them (88 / 92 / 84 / 88 %); and ``eta``
5 (paper: 1): V and mu from the best ~5 neighbours instead of the best one. With eta 1, V of
m0 just after the bend was that of the best neighbouring state, which at the edge of what can
be held is often one that recovers while the state itself falls (-0.9 to -5 where the
rollout fell), and m1 was drawn towards those states; over tuning seeds 100-105 the held-out
success went from 88.7 % (84-92) to 90.0 % (88-92).
"""
from __future__ import annotations

import numpy as np
from mt_sim.robots import BALANCER2_JOINT_LOWER, BALANCER2_JOINT_UPPER

from mt_executor.tasks.task import (StartCondition, StartSpread, Task, TaskParameter,
                                     common_parameters)
from mt_executor.templates import LinearController

M0, M1 = 0, 1
TORQUE_LIMIT = (70.0, 500.0)  #: [N m] (ankle, hip), paper
# m1's set-points stay within the robot's joint limits (the simulator checks them)
JOINT_LOWER, JOINT_UPPER = BALANCER2_JOINT_LOWER, BALANCER2_JOINT_UPPER  #: [rad] (ankle, hip)
PUSHES = (10.0, 15.0, 20.0, 25.0)  #: [N s] paper
PUSH_RANGE = (5.0, 30.0)  #: [N s] balance2_random's pushes (module docstring)
HELD_OUT = 25  #: [-] balance2_random's held-out pushes: 5.5, 6.5, ..., 29.5 N s
FALL_PENALTY = -10000.0  #: [-] paper
BALANCE_DURATION = 5.0  #: [s] m0's run time (the horizon after the last decision)
#: [s] returns count the first 7 s: the longest template episode (m1 at most 2 s, then m0),
#: so every fall of a template episode counts
EVAL_HORIZON = 7.0
C1 = 1.0  #: [1/(rad^2 s)]
C2 = 1e-5  #: [1/(N^2 m^2 s)]
LQR_K1 = ((1400.0, 350.0), (300.0, 370.0))  #: [N m/rad] rounded LQR gain, module doc
LQR_K2 = ((510.0, 150.0), (130.0, 90.0))  #: [N m s/rad]
M1_K1 = ((1640.0, 460.0), (-1500.0, 4900.0))  #: [N m/rad] m1's initial gain (Bryson's-rule LQR)
M1_K2 = ((560.0, 170.0), (-150.0, 500.0))  #: [N m s/rad]
M1_SETPOINT = (-0.4, 1.0)  #: [rad] (ankle, hip) initial mean of m1's set-points
M1_SETPOINT_STD = (0.15, 0.25)  #: [rad]
M1_DURATION, M1_DURATION_STD = 0.6, 0.2  #: [s]
GAIN_STD = 0.15  #: [-] initial std of each gain, relative to its mean
GAIN_BOX = 2.0  #: [-] each gain within +- GAIN_BOX x |its initial mean| of that mean
STATE_SCALE = (0.2, 0.2, 0.5, 0.5)  #: (q1 [rad], q2 [rad], dq1 [rad/s], dq2 [rad/s])


def parameter_table(name: str = 'balance2', random: bool = False) -> list[TaskParameter]:
    """balance2's parameters; ``random``: those of ``balance2_random`` (module docstring)."""
    spread = [
        TaskParameter('push_range', list(PUSH_RANGE), '[N s] exploration episodes get a push '
                      'drawn uniformly from [low, high]', -1e4, 1e4, length=2),
        TaskParameter('held_out', HELD_OUT, '[-] held-out pushes, evenly spread over '
                      'held_out_range (midpoints of equal bins), never learned from', 0, 1000),
        TaskParameter('held_out_range', list(PUSH_RANGE), '[N s] the range of the held-out '
                      'pushes, [low, high]', -1e4, 1e4, length=2),
    ]
    return (spread if random else []) + common_parameters(
        name, 'balancer2', 2, control_period=0.01, c1=C1, c2=C2, torque_limit=TORQUE_LIMIT,
        episodes=20, flat_horizon=BALANCE_DURATION,
        eval_horizon=EVAL_HORIZON, divergence_velocity=100.0) + [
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


def _gain_box(k1, k2):
    mean = np.r_[np.ravel(k1), np.ravel(k2)]
    return mean, GAIN_STD * np.abs(mean), mean - GAIN_BOX * np.abs(mean), \
        mean + GAIN_BOX * np.abs(mean)


def build(name: str, config: dict, table) -> BalanceTask:
    k_mean, k_std, k_low, k_up = _gain_box(LQR_K1, LQR_K2)
    m1_mean, m1_std, m1_low, m1_up = _gain_box(M1_K1, M1_K2)
    scale = np.asarray(STATE_SCALE)
    m0 = LinearController('m0', 2, k_low, k_up, k_mean, k_std,
                          fixed_duration=float(config['balance_duration']), terminal=True,
                          state_scale=scale, description='hold upright (linear controller), '
                                                         'terminal')
    m1 = LinearController('m1', 2, np.r_[m1_low, JOINT_LOWER, 0.05],
                          np.r_[m1_up, JOINT_UPPER, 2.0],
                          np.r_[m1_mean, M1_SETPOINT, M1_DURATION],
                          np.r_[m1_std, M1_SETPOINT_STD, M1_DURATION_STD],
                          setpoint=True, state_scale=scale,
                          description='linear controller to a set-point for a duration')
    pushes = [float(p) for p in config['pushes']]
    names = [push_name(p) for p in pushes]
    if len(set(names)) != len(names):
        raise ValueError(f'{name}: pushes must be distinct, got {pushes}')
    conditions = [StartCondition(nm, (0.0, 0.0), (0.0, 0.0), p) for nm, p in zip(names, pushes)]
    spread, held_out = None, []
    if 'push_range' in config:
        low, high = config['push_range']
        if not low < high:
            raise ValueError(f'{name}: push_range must be [low, high] with low < high, got '
                             f'{config["push_range"]}')
        spread = StartSpread((0.0, 0.0), (0.0, 0.0), (low, high))
        low, high = config['held_out_range']
        if not low < high:
            raise ValueError(f'{name}: held_out_range must be [low, high] with low < high, '
                             f'got {config["held_out_range"]}')
        count = config['held_out']
        held_out = [StartCondition(push_name(p), (0.0, 0.0), (0.0, 0.0), float(p))
                    for p in low + (np.arange(count) + 0.5) * (high - low) / count]
    return BalanceTask(config, table, [m0, m1], [M0, M1], conditions, spread=spread,
                       held_out=held_out, fall_penalty=float(config['fall_penalty']),
                       description='keep balance after a push (ankle / ankle-hip strategy)')
