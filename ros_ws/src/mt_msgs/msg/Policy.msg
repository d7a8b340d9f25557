# A self-contained, versioned policy: everything an executor needs to act without a learner.

std_msgs/Header header    # stamp = time the policy was published
uint32 version            # [-] policy version; 1 for the first learned policy
string task               # [-] task name, e.g. "swingup2"; an executor refuses another task's policy
string meta_json          # [-] JSON with scalar settings (kernel, temperatures, template names, ...)
NamedArray[] arrays       # [-] the policy's arrays (see mt_learner.policy.Policy.to_arrays)
