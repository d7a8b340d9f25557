"""The executor node's own parameters: their defaults, descriptions and ranges (no rclpy).

The node declares these (read-only) and then every task parameter
(`mt_executor.tasks.parameter_table`); a launcher checks the values it passes against the
same table before any node starts (`mt_run.parameters`).
"""
from __future__ import annotations

__all__ = ['EXECUTOR_PARAMETERS']

#: name -> (default, description, lower, upper), in the order the node declares them
EXECUTOR_PARAMETERS = {
    'task': ('swingup2', 'task name: swingup1, swingup2, balance2 (see mt_executor.tasks)',
             None, None),
    'seed': (0, '[-] seed of the run; batch k draws from the stream (seed, k)', 0, 2**31 - 1),
    'max_batches': (-1, '[-] data-collection batches to run, then a greedy evaluation and '
                    'stop (< 0: never stop)', -1, 10**9),
    'first_batch': (0, '[-] id of the first batch (> 0 when resuming a run)', 0, 10**9),
    'wait_for_policy': (True, 'before batch k > 0 wait for policy version k (k - policy_lag)',
                        None, None),
    'policy_lag': (0, '[-] batch k runs with policy version k - policy_lag: 0 collects, then '
                   'learns (the paper); 1 collects batch k while the learner learns from batch '
                   'k - 1', 0, 1000),
    'policy_timeout': (300.0, '[s] longest wait for a new policy (or for the learner to '
                       'subscribe); then continue with the policy at hand', 0.0, 1e6),
    'policy_file': ('', 'replay this saved policy (.npz from the learner), greedy episodes '
                    'only', None, None),
    'first_policy_file': ('', 'a resumed run with a policy_lag: the older version its first '
                          'batch runs with', None, None),
    'policy_origin': ('', 'JSON: the robot and task settings of this run (the launcher sets '
                      'it); a replayed policy_file learned for others is warned about', None,
                      None),
    'rollout_dir': ('', 'folder for greedy_rollout*.csv and evaluation.json (empty: not '
                    'written)', None, None),
}
