# One named numeric array of a policy (row-major); integer arrays travel as float64 (exact below 2^53).

string name               # [-] key, e.g. "t3/support_states"
uint32[] shape            # [-] dimensions; empty = scalar
float64[] data            # [-] values, product(shape) of them
