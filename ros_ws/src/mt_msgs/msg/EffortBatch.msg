# Joint torques for every environment of the batch, answering one StateBatch.
# Environment-major like StateBatch: element [e * num_joints + j].

std_msgs/Header header    # stamp = that of the StateBatch it answers (simulated time); unused by the simulator
uint64 step               # [-] the StateBatch.step this command answers (stale steps are rejected)
uint32 num_envs           # [-] B, must match the simulator's batch
uint32 num_joints         # [-] n, must match the simulator's robot
float64[] effort          # [N m] commanded joint torques, B * n (the simulator clips them to its limits)
