# The state of every environment of a simulated batch after one control tick.
# Arrays are environment-major: element [e * num_joints + j] is joint j of environment e.
# Angles: 0 = upright, link 2 measured relative to link 1.

std_msgs/Header header    # stamp = simulated time of this state; frame_id unused
uint64 step               # [-] tick counter; an EffortBatch answering this state must echo it
uint32 num_envs           # [-] B, number of environments in the batch
uint32 num_joints         # [-] n, joints per environment
float64 control_period    # [s] simulated time between two consecutive states
float64[] position        # [rad] joint angles, B * n
float64[] velocity        # [rad/s] joint velocities, B * n
float64[] effort          # [N m] torque actually applied during the last period (after limits), B * n
bool[] fallen             # [-] per environment: a joint limit was left (balancer); always false without limits
