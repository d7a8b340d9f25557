# The outcome of one episode of a batch.

uint32 batch_id           # [-] data-collection batch this episode belongs to
uint32 episodes_in_batch  # [-] how many episodes the batch has in all (exploration + greedy)
uint32 episode_id         # [-] run-unique episode index
uint32 env_index          # [-] environment of the batch that ran it
uint32 policy_version     # [-] version of the policy used (0 = initial distributions)
bool greedy               # [-] the greedy episode of the batch (no exploration)
string condition          # [-] start condition, e.g. "start" or "F15" (push of 15 N s)
float64 episode_return    # [-] integral_0^H exp(-beta t) r(t) dt over the first H = eval_horizon seconds (fall penalty included)
float64 duration          # [s] simulated length of the episode
uint32[] template_sequence  # [-] template ids in execution order
float64[] params          # [-] parameters of all templates, concatenated in execution order
uint32[] params_offsets   # [-] start index in params of each template of the sequence
uint32 num_transitions    # [-] transitions published for this episode
bool fallen               # [-] the episode ended by leaving a joint limit
bool diverged             # [-] the state left the finite range
