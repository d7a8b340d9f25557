# One executed motion template: an SMDP transition (paper sections 2.1 and 3.1).

uint32 batch_id           # [-] index of the data-collection batch (0, 1, ...)
uint32 episode_id         # [-] run-unique episode index
uint32 env_index          # [-] environment of the batch that produced it
uint32 decision_index     # [-] k, the decision within the episode (0 = first template)
uint32 policy_version     # [-] version of the policy that chose the template (0 = initial distributions)
uint32 template_id        # [-] p, index of the motion template in the task
bool greedy               # [-] chosen without exploration
float64[] state           # [-] s: the template's state at the decision (its own state space, see the task)
float64[] params          # [-] theta_p: the template parameters as the policy drew them, in the template's units (the template ran them clipped to its bounds)
float64 reward            # [-] r = integral_0^d exp(-beta t) r(t) dt (discounted from the decision time)
float64 duration          # [s] d, how long the template ran
float64 start_time        # [s] sigma_k, time of the decision since the episode started
float64[] next_position   # [rad] joint angles when the template ended (0 = upright)
float64[] next_velocity   # [rad/s] joint velocities when the template ended
float64[] next_last_effort  # [N m] torque applied in the last tick of the template (u_t)
uint32[] next_allowed     # [-] A(sigma_{k+1}): templates allowed next; empty when terminal
float64[] next_states     # [-] s': the end state in the state space of each next_allowed template, concatenated in that order
bool terminal             # [-] the episode ended with this template (absorbing)
bool truncated            # [-] the episode was stopped here by a time limit; not absorbing (next_allowed holds)
bool fallen               # [-] a joint limit was left (reward includes the fall penalty)
bool diverged             # [-] the state left the finite range; do not learn from it
