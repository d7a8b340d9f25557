# swingup2: swing up the 2-link pendulum and balance it (paper section 5.1.2).
# A ROS 2 parameter file for every node; change a value per run with --set NAME=VALUE.
# The task section lists every task parameter, at its default in mt_executor/tasks, for --set.

/**:
  ros__parameters:
    task: swingup2
    seed: 0                      # [-] seed of the whole run
    robot: pendulum2             # robot model the simulator runs (mt_sim/robots.py)
    flat: false                  # true: the flat baseline, one constant torque every flat_dt
    control_period: 0.01         # [s] control tick: one state and one torque command
    beta: 0.2                    # [1/s] continuous-time discount rate
    c1: 1.0                      # [1/(rad^2 s)] reward rate weight of |q - q_G|^2
    c2: 0.025                    # [1/((N m)^2 s)] reward rate weight of |u|^2
    torque_limit: [6.0, 3.0]     # [N m] symmetric torque limit per joint: no single push is enough
    episodes: 50                 # [-] L: exploration episodes per start condition and batch
    flat_dt: 0.05                # [s] decision interval of the flat baseline
    flat_horizon: 10.0           # [s] length of the flat baseline's exploration episodes
    eval_horizon: 20.0           # [s] H: a return is the discounted reward of the first H s
    divergence_velocity: 100.0   # [rad/s] a joint faster than this ends the episode (diverged)
    balance_duration: 20.0       # [s] how long the balancer m5 runs before the episode ends
    max_peaks: 5                 # [-] torque peaks allowed after m0; then only m5
    angle_features: wrap         # joint angles for the learner: wrap (to [-pi, pi)) or sincos

mt_sim:
  ros__parameters:
    num_envs: 51                 # [-] (L + 1) x start conditions; the launcher sets it
    mode: lockstep               # lockstep (a step per command) or free_running (real time)
    substeps: 4                  # [-] RK4 substeps per control period
    # uniform rods, one value per joint; link_com and link_inertia follow unless set
    link_length: [1.0, 1.0]      # [m] joint-to-joint length of each link
    link_mass: [1.0, 1.0]        # [kg] mass of each link

mt_executor:
  ros__parameters:
    max_batches: 130             # [-] batches (learner updates): 4 starts of 20, then 50 more

mt_learner:
  ros__parameters:
    kernel: tree                 # state similarity: tree (Extra-Trees, Eq. 5) or gauss
    eta_exp: 25.0                # [-] target summed activation of the exploration weights
    n_min: 8                     # [-] fewest samples to split a tree node (paper, 2-link tasks)
    eta: 3.0                     # [-] target summed activation of Eq. 8 for u (paper: 1)
    tree_target: target          # fit the Extra-Trees to the FQI targets, not to V
    double_estimator: true       # the max of Eq. 4 by a double estimator (not in the paper)
    interpolate: true            # clip every local estimate to its active neighbours' targets
    independent_starts: 4        # [-] starts of the run; the best start's policy goes on
    start_batches: 20            # [-] batches of each independent start
    keep_policy_every: 10        # [-] keep the first, the newest and every 10th policy (0: all)
