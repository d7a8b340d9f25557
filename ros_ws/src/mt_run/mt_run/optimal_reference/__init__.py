"""Optimal swing-up reference: trajectory optimisation on the project's exact dynamics and reward.

What it computes: the best discounted return of an open-loop torque sequence from the task's
start state (hanging at rest, q = (pi[, 0]), dq = 0), i.e. the value the learner's motion
templates are measured against. The optimisation (direct multiple shooting, casadi + IPOPT)
uses *the same discrete map as the simulator*:

- the equations of motion ``M(q) ddq + bias(q, dq) = u`` of `mt_sim.dynamics`: its own
  closed form (`coefficients` of the task's `mt_sim.robots.RobotModel`,
  `mass_matrix_rows`, `bias_terms`) evaluated on casadi symbols (`equations`; the tests
  check the discrete map against `mt_sim.dynamics.step`);
- the torque held over each control tick (zero-order hold, ``control_period``, 10 ms) and
  the same classical RK4 with ``DEFAULT_SUBSTEPS`` (4) substeps per tick as
  `mt_sim.dynamics.step`;
- the reward of `mt_executor.rollout` / `mt_executor.smdp`: tick k (state x_k at the tick
  start, torque u_k applied during it) has the rate r_k = -c1 |wrap(q_k)|^2 - c2 |u_k|^2,
  weighted by exp(-beta k dt) (1 - exp(-beta dt)) / beta; the return is the sum over ticks;
- torques bounded by the task's ``torque_limit``; the robot built from the task's robot
  parameters as the simulator builds it (`mt_sim.robots.robot_from_parameters`, e.g.
  ``{'link_mass': [1.5]}``).

Horizon: T = ``horizon`` seconds (default 8 s) with the final state constrained upright at
rest (q_j = 0 mod 2 pi, dq = 0). From there zero torque keeps the exact equilibrium, so the
remaining infinite-horizon reward is exactly 0 and the optimum over this horizon is the
infinite-horizon optimum up to how much better a trajectory could do by arriving later than
T (exponentially little once T is well past the swing-up; check by a longer horizon).

The angle cost wrap(q)^2 is non-smooth where a joint passes the bottom (q = pi mod 2 pi).
Each start is first solved with a smoothed cost (a soft minimum of the distances to the two
uprights around q, widths ``local_optimum.SMOOTHING``), then with the exact cost of fixed
branches, c1 |q_k - 2 pi m_k|^2 (an upper bound of the true cost, equal to it when m_k is
the nearest multiple), re-reading the branches from the solution until they no longer change
(a majorise-minimise loop: the true cost never increases). If the optimum passes through
another upright at rest before the target, it is solved again for that upright. Which way
the pendulum turns (and how often it pumps) is left to multi-start: the best episodes of the
task's own motion templates with their initial parameter distributions, energy-pumping
controllers of either direction and gain, linear interpolations to either upright, and
seeded random torque sequences; the best local optimum is kept. It is a local method:
different seeds can find different optima (for swingup2 at (8, 4) N m seed 0 found a pumping
-12.50, seed 1 a single push -10.70). A warm start also takes an ``optimal_torques.csv``, so
an optimum can be carried to a neighbouring setting (continuation in the torque limit, c2,
...).

The reported number is never the optimiser's objective: the optimal torques are run through
`mt_sim.dynamics.step` (numpy) from the start state, and the project's reward
(`mt_executor.smdp.reward_rate`, `discounted_integral`) is summed over the simulated ticks.
Because the upright is unstable, a 1e-10 defect would grow by e^(lambda t) over seconds of
open-loop simulation, so the simulation applies the optimal torques plus a time-varying LQR
correction towards the optimised states (corrections below 1e-10 N m, reported as
``max_feedback_correction``) and, after the horizon, a ``tail`` of seconds of upright LQR
hold (its reward, about 0, is included and reported). The CSV holds exactly the simulated
states and the applied torques whose reward is the reported return.

Modules, in the order they build on each other: `problem` (the task as an optimal-control
problem, the exact return, the simulation), `equations` (the symbolic equations of motion
and discrete map), `transcription` (the nonlinear program and its IPOPT solves),
`feedback` (LQR: the upright hold, the stabilised evaluation), `guesses` (the initial
guesses), `local_optimum` (the optimum from one guess: smoothing, branches, retargets),
`rollouts` (a run's greedy_rollout.csv as a warm start), `multistart` (`optimal_return`:
the best start, evaluated), `output` (CSV and plot), `held_out` (the optima from a
*_random task's held-out starts). The command line is ``scripts/optimal_reference.py``;
from Python (no rclpy needed)::

    from mt_run.optimal_reference import optimal_return
    result = optimal_return('swingup1', {'c2': 0.075}, horizon=8.0)
    result.return_, result.torques, result.states
"""
from mt_run.optimal_reference.held_out import held_out_optima
from mt_run.optimal_reference.multistart import (DEFAULT_STARTS, DEFAULT_TAIL, Result,
                                                 optimal_return)
from mt_run.optimal_reference.output import describe_overrides, write_csv, write_plot
from mt_run.optimal_reference.problem import (DEFAULT_HORIZON, REVERSAL_FRACTION, Problem,
                                              make_problem, task_overrides)
from mt_run.optimal_reference.rollouts import read_rollout_csv, rollout_report

__all__ = ['DEFAULT_HORIZON', 'DEFAULT_STARTS', 'DEFAULT_TAIL', 'REVERSAL_FRACTION', 'Problem',
           'Result', 'describe_overrides', 'held_out_optima', 'make_problem', 'optimal_return',
           'read_rollout_csv', 'rollout_report', 'task_overrides', 'write_csv', 'write_plot']
