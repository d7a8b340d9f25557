# swingup1: 1-link pendulum swing-up (paper section 5.1.1, Table 1).
# One ROS 2 parameter file read by every node (--ros-args --params-file).
# Change values here or per run: python scripts/run_graph.py swingup1 --set NAME=VALUE

/**:
  ros__parameters:
    task: swingup1
    seed: 0                      # [-] seed of the whole run
    robot: pendulum1               # robot model the simulator runs (mt_sim.robots)
    flat: false                    # flat RL baseline: one constant-torque template of flat_dt instead of the motion templates
    control_period: 0.01           # [s] control tick: one state and one torque command per period
    beta: 0.2                      # [1/s] continuous-time discount rate
    c1: 1.0                        # [1/rad^2/s] weight of |q - q_G|^2 in the reward rate
    c2: 0.025                      # [1/(N m)^2/s] weight of |u|^2 in the reward rate
    torque_limit: [3.0]            # [N m] symmetric torque limit per joint (executor and simulator)
    episodes: 50                   # [-] L, exploration episodes per start condition and batch (plus one greedy episode each)
    flat_dt: 0.05                  # [s] decision interval of the flat baseline (paper: 50 ms); a multiple of control_period
    flat_horizon: 10.0             # [s] length of the flat baseline's exploration episodes (a time limit: the learner bootstraps)
    eval_horizon: 20.0             # [s] H: returns are the discounted reward of an episode's first H seconds (templates and flat alike)
    divergence_velocity: 100.0     # [rad/s] a joint faster than this (or a non-finite state) marks the episode as diverged
    balance_duration: 20.0         # [s] how long the balancer m5 runs before the episode ends
    max_peaks: 5                   # [-] torque peaks allowed after m0; then only m5
    angle_features: wrap           # how joint angles enter the learner's state: wrap (to [-pi, pi)) or sincos (sine and cosine, continuous at the bottom)

mt_sim:
  ros__parameters:
    num_envs: 51                 # [-] B = (L + 1) x start conditions = 51 x 1 (run_graph.py sets it from episodes)
    mode: lockstep               # lockstep (advance on each command) or free_running (real time)
    substeps: 4                  # [-] RK4 substeps per control period (mt_sim/dynamics.py says why 4)
    # The robot (mt_sim/robots.py): uniform rods, one value per joint (link 1 first), e.g.
    # --set link_mass=[1.5]; its torque_limit is above (the executor clips to it too).
    link_length: [1.0]           # [m] joint-to-joint length of each link
    link_mass: [1.0]             # [kg] mass of each link
    # link_com: [0.5]            # [m] COM from the proximal joint; unset: half the link length (a uniform rod, also when link_length is set)
    # link_inertia: [0.0833]     # [kg m^2] about the COM; unset: m l^2 / 12 of link_mass and link_length (a uniform rod)
    # no joint_lower/joint_upper: the joints are continuous (joint limits are balancer2's)

mt_executor:
  ros__parameters:
    max_batches: 90              # [-] batches of L exploration + 1 greedy episode: 3 independent starts of 30, the run ends with the choice (README)

mt_learner:
  ros__parameters:
    kernel: tree                 # state similarity: tree (adaptive Extra-Trees, Eq. 5) or gauss
    lam: 0.025                   # [-] lambda of Eq. 8: greediness against the summed-activation error (paper)
    eta_exp: 20.0                # [-] target summed activation of the exploration weights (paper)
    n_trees: 80                  # [-] M, Extra-Trees of the kernel (paper)
    k_splits: 20                 # [-] K, candidate splits per node (paper; mt_learner/config.py maps it onto sklearn)
    n_min: 7                     # [-] fewest samples a tree node needs to be split (paper)
    tree_target: target          # fit the Extra-Trees to the FQI targets, not to V (README, "A learner that keeps its policy")
    keep_policy_every: 10        # keep the first, the newest and every 10th policy file (0 = all)
    interpolate: true            # cap local estimates to their neighbours' targets (mt_learner/config.py): 3/3 seeds here, worse on swingup2
    double_estimator: true       # the max of Eq. 4 by a double estimator (not in the paper; README, "A learner that keeps its policy")
    min_activation: 0.1          # below this u-weighted activation an estimate falls back to the kernel weights alone (default 0.01): fewer late drops (README, "Independent starts")
    independent_starts: 3        # [-] the run begins 3 times and hands over the best policy any start's greedy episodes ran (not in the paper; README, "Independent starts")
    start_batches: 30            # [-] batches of each independent start (a shorter run has one start)
