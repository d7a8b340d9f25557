"""Swing-up tasks of the paper: ``swingup1`` (section 5.1.1) and ``swingup2`` (5.1.2).

Robots (`mt_sim.robots`): ``pendulum1``, one uniform rod of 1 m and 1 kg (COM at 0.5 m,
inertia about the pivot 1/3 kg m^2, largest gravity torque 4.9 N m); ``pendulum2``, two
such rods (largest gravity torques 14.7 N m at the shoulder, 4.9 N m at the elbow), both
joints actuated, no friction, no joint limits. An episode starts hanging at rest at the
bottom, q = (pi[, 0]), dq = 0 (start condition ``'start'``); the goal is upright, q = 0.

Templates (paper Table 1; forms in `mt_executor.templates`), ids 0..5:

====  ==================  ======================================  =================
id    template            torque                                  parameters
====  ==================  ======================================  =================
0 m0  start, descending   a tanh((o - t) / 2d)                    a, o, d
1 m1  positive, ascending a tanh(3 o t / d)                       a, o, d
2 m2  positive, descending u_t tanh((o - t)/2d) / tanh(o/2d)      o, d (+ u_t state)
3 m3  negative, ascending -a tanh(3 o t / d)                      a, o, d
4 m4  negative, descending as m2 (sign from u_t)                  o, d (+ u_t state)
5 m5  PD balancer         -k1 wrap(q) - k2 dq                     k1, k2
====  ==================  ======================================  =================

For the 2-link pendulum every peak template carries (a_j, o_j) per joint and one shared
duration d (m0, m1, m3: a_1, o_1, a_2, o_2, d; m2, m4: o_1, o_2, d; paper: 5 and 3), and m5
two 2x2 gain matrices (k1_11, k1_12, k1_21, k1_22, k2_11, ..., k2_22). The second channel's
peak height a_2 may take either sign (the elbow can pump with or against the shoulder);
the template's sign applies to both channels, so m1 and m3 mirror each other.

Ordering (A(sigma_k)): the episode starts with m0. After a *descending* template (m0, m2,
m4, i.e. a complete torque peak) the agent chooses between the next peak template of the
cycle m3, m4, m1, m2, m3, ... and the balancer m5. After an *ascending* template (m1, m3)
only its descending part may follow: the paper's peak "consists of 2 successive motion
templates", so the balancer only ever takes over from a finished peak, and an uninformed
(uniform) template choice meets half as many coin flips per peak, which keeps long
swing-ups reachable for the initial exploration. m5 is terminal: it runs
``balance_duration`` = 20 s (paper), then the episode ends. To bound episodes, after m0 and
``max_peaks`` further peaks only m5 is allowed: 5 on both swing-ups (at most 11 peak
templates), more than the optima of `scripts/bench_robots.py`'s robots need (up to 3
shoulder reversals), so the learner chooses the number of peaks itself. A cap of 1 (the
shape of the (6, 3) N m optimum) was an answer hint: on a weaker robot the learner could not
find the plan it needed.

Random starts (``swingup1_random``, ``swingup2_random``; beyond the paper): the exploration
episodes start uniformly within +-``start_angle_spread`` of hanging and
+-``start_velocity_spread`` of rest per joint (swingup1 0.3 rad and 0.5 rad/s, swingup2 0.2 rad
and 0.3 rad/s: starts a small disturbance could leave); each batch's greedy episode starts
hanging at rest, and ``held_out`` start states from the same box (`Task.held_out`) are only
evaluated. ``negative_start``: an episode may also begin with m3 (a negative peak, then the
cycle m4, m1, ...), since a start that already swings one way may best be pushed either way
first, where m0 only pushes positively (from rest the two are mirror images); on tuning seeds
100 and 101 it raised the held-out fraction of the per-start optimum from 0.886 and 0.891 to
0.921 and 0.913. The angle features are ``sincos`` in their task files: starts either side of
the bottom lie 2 pi apart in wrapped angles.

Values the paper leaves open, chosen here (all are task parameters or documented below):

- Torque limits (``torque_limit``): swingup1 3 N m, below the 4.9 N m gravity torque so
  the pendulum cannot be lifted directly and must be swung up (the paper's "number of
  swing-up motions" to learn); with 3 N m, m0 and one more peak can bring it up (found
  by search; random initial episodes mostly need two or more peaks), and the
  balancer can still hold it within |q| < asin(3 / 4.9) = 0.66 rad. swingup2 (6, 3) N m,
  the task as the paper's Figure 4 shows it, several torque peaks: there
  `scripts/optimal_reference.py` finds the optimum (-12.84) to push +6 N m for 0.5 s, then
  -6 N m for 1.6 s, and the best swing-up without a reversal costs 24 % more (-15.94), so
  pumping clearly pays ((6, 3) keeps the ratio of shoulder to elbow of the earlier default
  (10, 5) N m, where the best swing-up is a single shoulder push, -9.26).
- c1 = 1 [1/(rad^2 s)] (the paper does not give c1; x is the vector of wrapped joint
  angles), c2 = 0.025 default with the paper's variants 0.005, 0.025, 0.075
  (``make_task('swingup1', c2=0.075)``).
- Control period 10 ms (the simulator's default): the sigmoid templates last 0.1-2 s,
  i.e. 10-200 ticks, and 10 ms keeps the PD balancer's zero-order hold harmless.
- Bounds: heights a in [0, U] (U the joint's limit; beyond U the torque only saturates;
  the elbow's a_2 in [-U_2, U_2]) for every template with a height, m0 included (Table 1's
  a_i is the height of the peak); offsets o in [0.05, 3] (m1/m3, unitless shape factor:
  the rise reaches tanh(3 o) of a) and [0.05, 3] s (m0, m2, m4: the zero crossing);
  durations d in [0.05, 2] s; balancer gains k1 in [0, 60] N m/rad, k2 in [0, 20]
  N m s/rad (2-link: every gain in [-150, 150] resp. [-50, 50]). m0 is one-sided: its
  torque ends at the zero crossing (`SigmoidFall` ``one_sided``) instead of overshooting
  into a push of the other sign, which is the next template's job; earlier versions let
  m0 reach 3 U and overshoot, so m0 alone did the work of a peak.
- Initial Gaussians (the paper gives none; its own were "by no means optimal"): every peak
  template's parameters start from `task.bounds_prior`, the one rule for all tasks: mean
  at the middle of the bounds, standard deviation a quarter of their width (offsets
  1.53 +- 0.74, durations 1.03 +- 0.49 s, the elbow's a_2 0 +- U_2 / 2), nothing from an
  optimum or a learned run. Two physics priors, known before the task is solved:
  - the shoulder's peak heights a_1 start at the limit (mean U_1, std U_1 / 4): a
    swing-up's limit is below the largest gravity torque (4.9 N m, 14.7 N m at the 2-link
    shoulder), so the pendulum must be pumped, and pumping against gravity takes all the
    torque there is;
  - the gains of m5 are the rounded LQR gains of the linearised upright pendulum
    (Q = diag(1, 0.1), R = c2 = 0.025: k = (12.9, 3.5)), mean (13, 3.5), std (3, 1);
    2 links (Q = diag(1, 1, 0.1, 0.1), R = 0.025 I): K1 = [[40, 9], [8, 13]],
    K2 = [[15, 4], [4, 3.5]], std 15 % of each entry (at least 1).
  Their effect on the initial episodes (`scripts/initial_success.py TASK --batches 12`,
  600 episodes; the share that ends balanced, |q| < 0.1 rad, |dq| < 0.5 rad/s): swingup1
  21.7 % (heights from the bounds, mean U / 2: 4.3 %; m5 from its bounds, mean (30, 10):
  18.2 %), swingup2 1.2 % (0.17 %; m5 from its bounds, mean gain 0: none). On learning
  (docs/tuning/initial-heights.md, tuning seeds): with the heights from the bounds alone
  swingup2 ended at 0.81 of the optimum on average, worst 0.73; at the limit 0.89, worst
  0.81; swingup1 0.991 and 0.993.
- State scales for the learner's kernels: the paper's Gaussian bandwidth
  D = diag(30, 3) for (theta, theta') and diag(30, 3, 1) with u_t, i.e. scales
  1 / sqrt(D) = (0.183 rad, 0.577 rad/s, 1 N m). For the 2-link pendulum the paper gives
  D only for flat RL, diag(6.36, 2.38, 3.18, 1.06) on (q1, q2, dq1, dq2); its inverse
  square roots (0.397, 0.648, 0.561, 0.971) are used, and U_j / 3 N m for the u_t part
  (1 N m per 3 N m of limit, the 1-link ratio).
"""
from __future__ import annotations

import numpy as np

from mt_executor.tasks.task import (StartCondition, StartSpread, Task, TaskParameter,
                                     bounds_prior, common_parameters)
from mt_executor.templates import ANGLE_FEATURES, LinearController, SigmoidFall, SigmoidRise

M0, M1, M2, M3, M4, M5 = range(6)
#: The fixed cycle of peak templates: m0 -> m3 -> m4 -> m1 -> m2 -> m3 -> ...
NEXT_PEAK = {M0: M3, M3: M4, M4: M1, M1: M2, M2: M3}
DESCENDING = (M0, M2, M4)

TORQUE_LIMIT = {1: (3.0,), 2: (6.0, 3.0)}  #: [N m] per joint (see the module docstring)
ROBOT = {1: 'pendulum1', 2: 'pendulum2'}
C1 = 1.0  #: [1/(rad^2 s)] weight of the squared wrapped angles
C2 = 0.025  #: [1/(N^2 m^2 s)] the paper's middle variant
#: [-] peaks allowed after m0 (module docstring, "Ordering"): only a bound on an episode's
#: length, above what any optimum needs
MAX_PEAKS = {1: 5, 2: 5}
BALANCE_DURATION = 20.0  #: [s] m5 runs this long, then the episode ends (paper)
#: ``*_random`` (module docstring, "Random starts"): half-widths of the start box per joint
START_ANGLE_SPREAD = {1: 0.3, 2: 0.2}  #: [rad] around hanging
START_VELOCITY_SPREAD = {1: 0.5, 2: 0.3}  #: [rad/s] around rest
HELD_OUT = 25  #: [-] held-out start states
ANGLE_FEATURES_DEFAULT = 'wrap'  #: see the module docstring
#: [s] returns count the first 20 s (every template episode lasts longer: m5 alone is 20 s;
#: exp(-0.2 * 20) = 1.8 % of the discount is left beyond)
EVAL_HORIZON = 20.0
#: Paper Gaussian-kernel bandwidths D -> state scales 1/sqrt(D)
STATE_SCALE_1 = 1.0 / np.sqrt([30.0, 3.0])  #: (theta [rad], theta' [rad/s])
STATE_SCALE_2 = 1.0 / np.sqrt([6.36, 2.38, 3.18, 1.06])  #: (q1, q2, dq1, dq2)
#: Rounded LQR gains of the upright pendulum(s), see the module docstring
LQR_1 = (13.0, 3.5)
LQR_2_K1 = ((40.0, 9.0), (8.0, 13.0))
LQR_2_K2 = ((15.0, 4.0), (4.0, 3.5))
def random_parameters(num_joints: int) -> list[TaskParameter]:
    """The start distribution of ``swingup1_random`` / ``swingup2_random`` (module doc)."""
    n = num_joints
    return [
        TaskParameter('start_angle_spread', [START_ANGLE_SPREAD[n]] * n, '[rad] exploration '
                      'episodes start within +- this of hanging, per joint', 0.0, np.pi,
                      length=n),
        TaskParameter('start_velocity_spread', [START_VELOCITY_SPREAD[n]] * n, '[rad/s] and '
                      'within +- this of rest, per joint', 0.0, 100.0, length=n),
        TaskParameter('held_out', HELD_OUT, '[-] held-out start states H01.. (drawn from the '
                      'same box, never learned from) in the final evaluation', 0, 1000),
        TaskParameter('negative_start', False, 'an episode may also start with a negative '
                      'peak (m3, m4, ...) instead of m0'),
    ]


def parameter_table(name: str, num_joints: int, random: bool = False) -> list[TaskParameter]:
    """Task parameters of swingup1 (num_joints=1) or swingup2 (num_joints=2); ``random``: the
    ``*_random`` variant's start distribution too."""
    return (random_parameters(num_joints) if random else []) + common_parameters(
        name, ROBOT[num_joints], num_joints, control_period=0.01, c1=C1, c2=C2,
        torque_limit=TORQUE_LIMIT[num_joints], episodes=50, flat_horizon=10.0,
        eval_horizon=EVAL_HORIZON, divergence_velocity=100.0) + [
        TaskParameter('balance_duration', BALANCE_DURATION,
                      '[s] how long the balancer m5 runs before the episode ends', 0.01, 1e4),
        TaskParameter('max_peaks', MAX_PEAKS[num_joints],
                      '[-] torque peaks allowed after m0; then only m5',
                      0, 1000),
        TaskParameter('angle_features', ANGLE_FEATURES_DEFAULT, 'how joint angles enter the '
                      'learner\'s state: wrap (to [-pi, pi), the paper\'s bandwidths) or '
                      'sincos (sine and cosine, continuous at the bottom)',
                      choices=ANGLE_FEATURES),
    ]


class SwingupTask(Task):
    """swingup1 / swingup2; the ordering rules are in the module docstring."""

    def __init__(self, config: dict, table, templates, *, max_peaks: int):
        n = len(config['torque_limit'])
        start = StartCondition('start', position=(np.pi,) + (0.0,) * (n - 1),
                               velocity=(0.0,) * n)
        spread, held_out, first = None, [], [M0]
        if 'start_angle_spread' in config:
            spread = StartSpread(tuple(config['start_angle_spread']),
                                 tuple(config['start_velocity_spread']))
            held_out = spread.held_out(start, config['held_out'])
            if config['negative_start']:  # a start already swinging: either way first
                first = [M0, M3]
        super().__init__(config, table, templates, first, [start], spread=spread,
                         held_out=held_out,
                         description='swing the pendulum up from the bottom and balance it'
                                     + (', from a random start near it' if spread else ''))
        self.max_peaks = int(max_peaks)
        # table[prev] -> allowed mask; rows for m5 (terminal) are all False
        self._next = np.zeros((6, 6), dtype=bool)
        for prev, nxt in NEXT_PEAK.items():
            self._next[prev, nxt] = True
        self._next[list(DESCENDING), M5] = True

    def allowed_after(self, prev, count, elapsed):
        prev = np.asarray(prev, dtype=np.int64)
        count = np.asarray(count, dtype=np.int64)
        mask = self._next[prev].copy()
        # after m0 and max_peaks complete peaks only the balancer may follow
        capped = np.isin(prev, DESCENDING) & (count + 2 > 1 + 2 * self.max_peaks)
        mask[capped, :M5] = False
        return mask


def build(name: str, config: dict, table) -> SwingupTask:
    n = len(config['torque_limit'])
    U = np.asarray(config['torque_limit'], dtype=float)

    def per_channel(*columns):
        """Interleave per-joint columns: ((a_1, a_2), (o_1, o_2)) -> a_1, o_1, a_2, o_2."""
        return np.ravel(np.column_stack([np.broadcast_to(c, n) for c in columns]))

    angle_scale = STATE_SCALE_1 if n == 1 else STATE_SCALE_2
    scale = np.asarray(angle_scale, dtype=float)
    features = config['angle_features']
    if features == 'sincos':  # sine and cosine of an angle share its scale
        scale = np.r_[scale[:n], scale[:n], scale[n:]]
    scale_ext = np.concatenate([scale, U / 3.0])
    a2_low = np.zeros(n) if n == 1 else np.array([0.0, -1.0])  # channel 2 either sign
    peak_lower = np.r_[per_channel(a2_low * U, 0.05), 0.05]
    peak_upper = np.r_[per_channel(U, 3.0), 2.0]
    fall_lower, fall_upper = np.r_[np.full(n, 0.05), 0.05], np.r_[np.full(n, 3.0), 2.0]

    # `bounds_prior`, but the shoulder's height at its limit: the physics prior of "Initial
    # Gaussians" (module doc)
    peak_mean, peak_std = bounds_prior(peak_lower, peak_upper)
    peak_mean[0] = peak_upper[0]
    fall_mean, fall_std = bounds_prior(fall_lower, fall_upper)

    # m0: a_j, o_j per joint, then d
    m0 = SigmoidFall(
        'm0', n, amplitude_from_start=False, one_sided=True, lower=peak_lower,
        upper=peak_upper, init_mean=peak_mean, init_std=peak_std,
        angle_features=features, state_scale=scale,
        description='start: descending half of a positive peak')

    def rise(name, sign):
        return SigmoidRise(
            name, n, sign, lower=peak_lower, upper=peak_upper, init_mean=peak_mean,
            init_std=peak_std, angle_features=features, state_scale=scale,
            description=f'ascending half of a {"positive" if sign > 0 else "negative"} peak')

    def fall(name, sign):
        return SigmoidFall(
            name, n, amplitude_from_start=True, lower=fall_lower, upper=fall_upper,
            init_mean=fall_mean, init_std=fall_std,
            angle_features=features, state_scale=scale_ext,
            description=f'descending half of a {"positive" if sign > 0 else "negative"} peak '
                        f'from u_t')

    if n == 1:
        k_mean, k_std = np.array(LQR_1), np.array([3.0, 1.0])
        k_low, k_up = np.array([0.0, 0.0]), np.array([60.0, 20.0])
    else:
        k_mean = np.r_[np.ravel(LQR_2_K1), np.ravel(LQR_2_K2)]
        k_std = np.maximum(0.15 * np.abs(k_mean), 1.0)
        k_low = np.r_[np.full(4, -150.0), np.full(4, -50.0)]
        k_up = -k_low
    m5 = LinearController('m5', n, k_low, k_up, k_mean, k_std,
                          fixed_duration=float(config['balance_duration']), terminal=True,
                          angle_features=features, state_scale=scale,
                          description='PD balancer at the top, terminal')
    templates = [m0, rise('m1', +1), fall('m2', +1), rise('m3', -1), fall('m4', -1), m5]
    return SwingupTask(config, table, templates, max_peaks=config['max_peaks'])
