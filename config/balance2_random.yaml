# balance2_random: balance2 with a push drawn from push_range for every exploration episode,
# evaluated on held-out pushes (README, "One policy for many situations"). Each batch's greedy
# episodes get the pushes of `pushes`, as in balance2.
# Change values here or per run: python scripts/run_graph.py balance2_random --set NAME=VALUE

/**:
  ros__parameters:
    task: balance2_random
    seed: 0                      # [-] seed of the whole run
    push_range: [5.0, 30.0]      # [N s] exploration episodes get a push drawn uniformly from [low, high]
    held_out: 25                 # [-] held-out pushes 5.5, 6.5, ..., 29.5 N s (midpoints of equal bins), never learned from
    held_out_range: [5.0, 30.0]  # [N s] the range of the held-out pushes
    robot: balancer2               # robot model the simulator runs (mt_sim.robots)
    flat: false                    # flat RL baseline: one constant-torque template of flat_dt instead of the motion templates
    control_period: 0.01           # [s] control tick: one state and one torque command per period
    beta: 0.2                      # [1/s] continuous-time discount rate
    c1: 1.0                        # [1/rad^2/s] weight of |q - q_G|^2 in the reward rate
    c2: 1.0e-05                    # [1/(N m)^2/s] weight of |u|^2 in the reward rate
    torque_limit: [70.0, 500.0]    # [N m] symmetric torque limit per joint (executor and simulator)
    episodes: 20                   # [-] L, exploration episodes per start condition and batch (plus one greedy episode each)
    flat_dt: 0.05                  # [s] decision interval of the flat baseline (paper: 50 ms); a multiple of control_period
    flat_horizon: 5.0              # [s] length of the flat baseline's exploration episodes (a time limit: the learner bootstraps)
    eval_horizon: 7.0              # [s] H: returns are the discounted reward of an episode's first H seconds (templates and flat alike)
    divergence_velocity: 100.0     # [rad/s] a joint faster than this (or a non-finite state) marks the episode as diverged
    balance_duration: 5.0          # [s] how long m0 runs before the episode ends
    fall_penalty: -10000.0         # [-] reward when a joint limit is left (the episode ends)
    pushes: [10.0, 15.0, 20.0, 25.0, 30.0]  # [N s] the greedy episodes of each batch (one start condition F<value> per push); 30 N s too: the high pushes learned better (README)

mt_sim:
  ros__parameters:
    num_envs: 105                # [-] B = (L + 1) x start conditions = 21 x 5 (run_graph.py sets it from episodes and pushes)
    mode: lockstep               # lockstep (advance on each command) or free_running (real time)
    substeps: 4                  # [-] RK4 substeps per control period (mt_sim/dynamics.py says why 4)
    # The robot (mt_sim/robots.py): uniform rods, one value per joint (link 1 first), e.g.
    # --set link_mass=[35.0,50.0]; its torque_limit is above (the executor clips to it too).
    link_length: [1.0, 1.0]      # [m] joint-to-joint length of each link
    link_mass: [35.0, 35.0]      # [kg] mass of each link
    # link_com: [0.5, 0.5]       # [m] COM from the proximal joint; unset: half the link length (a uniform rod, also when link_length is set)
    # link_inertia: [2.92, 2.92]  # [kg m^2] about the COM; unset: m l^2 / 12 of link_mass and link_length (a uniform rod)
    joint_lower: [-0.8, -0.1]    # [rad] (ankle, hip) lower joint limits: leaving [joint_lower, joint_upper] is a fall
    joint_upper: [0.4, 1.5]      # [rad] (ankle, hip) upper joint limits

mt_executor:
  ros__parameters:
    max_batches: 50              # [-] learning iterations: batches of L exploration + 1 greedy episode

mt_learner:
  ros__parameters:
    kernel: tree                 # state similarity: tree (adaptive Extra-Trees, Eq. 5) or gauss
    lam: 0.025                   # [-] lambda of Eq. 8: greediness against the summed-activation error (paper)
    eta: 5.0                     # paper: 1; 5 (V and mu from the best ~5 neighbours) held more held-out pushes on tuning seeds 100-105 (README)
    eta_exp: 25.0                # [-] target summed activation of the exploration weights (paper, 2-link tasks)
    n_trees: 80                  # [-] M, Extra-Trees of the kernel (paper)
    k_splits: 20                 # [-] K, candidate splits per node (paper; mt_learner/config.py maps it onto sklearn)
    n_min: 6                     # paper: 8; balance2: 4; 6 held more held-out pushes on tuning seeds 100-103 (README, "One policy for many situations")
    template_n_min: [0, 100]     # m1 (id 1) with n_min 100: its states differ by the push alone, and leaves of 6 there were ~0.04 N s wide (README)
    ridge: 10.0                  # LWR slope ridge (default 1): curbs linear extrapolation of V across falls (tasks/balance.py)
    softmax_temperature: 1.0e-4  # x mean|Q| (default 0.05): mean|Q| is ~1e3 with falls, so the default is a uniform template choice
    keep_policy_every: 10        # keep the first, the newest and every 10th policy file (0 = all)
