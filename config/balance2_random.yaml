# balance2_random: balance2 with a push drawn from push_range for every exploration episode,
# evaluated on held-out pushes; the greedy episodes of a batch get the pushes of `pushes`.
# A ROS 2 parameter file for every node; change a value per run with --set NAME=VALUE.
# The task section lists every task parameter, at its default in mt_executor/tasks, for --set.

/**:
  ros__parameters:
    task: balance2_random
    seed: 0                      # [-] seed of the whole run
    push_range: [5.0, 30.0]      # [N s] exploration episodes get a push drawn uniformly here
    held_out: 25                 # [-] held-out pushes, the midpoints of equal bins, never learned
    held_out_range: [5.0, 30.0]  # [N s] the range of the held-out pushes
    robot: balancer2             # robot model the simulator runs (mt_sim/robots.py)
    flat: false                  # true: the flat baseline, one constant torque every flat_dt
    control_period: 0.01         # [s] control tick: one state and one torque command
    beta: 0.2                    # [1/s] continuous-time discount rate
    c1: 1.0                      # [1/(rad^2 s)] reward rate weight of |q - q_G|^2
    c2: 1.0e-05                  # [1/((N m)^2 s)] reward rate weight of |u|^2
    torque_limit: [70.0, 500.0]  # [N m] symmetric torque limit per joint (ankle, hip)
    episodes: 20                 # [-] L: exploration episodes per start condition and batch
    flat_dt: 0.05                # [s] decision interval of the flat baseline
    flat_horizon: 5.0            # [s] length of the flat baseline's exploration episodes
    eval_horizon: 7.0            # [s] H: a return is the discounted reward of the first H s
    divergence_velocity: 100.0   # [rad/s] a joint faster than this ends the episode (diverged)
    balance_duration: 5.0        # [s] how long m0 runs before the episode ends
    fall_penalty: -10000.0       # [-] reward when a joint limit is left (the episode ends)
    pushes: [10.0, 15.0, 20.0, 25.0, 30.0]  # [N s] the pushes of each batch's greedy episodes

mt_sim:
  ros__parameters:
    num_envs: 105                # [-] (L + 1) x start conditions; the launcher sets it
    mode: lockstep               # lockstep (a step per command) or free_running (real time)
    substeps: 4                  # [-] RK4 substeps per control period
    # uniform rods, one value per joint; link_com and link_inertia follow unless set
    link_length: [1.0, 1.0]      # [m] joint-to-joint length of each link
    link_mass: [35.0, 35.0]      # [kg] mass of each link
    joint_lower: [-0.8, -0.1]    # [rad] (ankle, hip) lower joint limits: leaving them is a fall
    joint_upper: [0.4, 1.5]      # [rad] (ankle, hip) upper joint limits

mt_executor:
  ros__parameters:
    max_batches: 50              # [-] batches (learner updates)

mt_learner:
  ros__parameters:
    kernel: tree                 # state similarity: tree (Extra-Trees, Eq. 5) or gauss
    eta: 5.0                     # [-] target summed activation of Eq. 8 for u (paper: 1)
    eta_exp: 25.0                # [-] target summed activation of the exploration weights
    n_min: 6                     # [-] fewest samples to split a tree node (paper: 8)
    template_n_min: [0, 100]     # [-] n_min per template: m1's states differ by the push alone
    ridge: 10.0                  # [-] ridge on the local slopes: V extrapolates less past falls
    softmax_temperature: 1.0e-4  # [x mean |Q|] template choice; mean |Q| is ~1e3 with falls
    keep_policy_every: 10        # [-] keep the first, the newest and every 10th policy (0: all)
