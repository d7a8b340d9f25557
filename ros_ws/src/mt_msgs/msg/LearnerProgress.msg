# Learning progress, published after every learner update.

std_msgs/Header header    # stamp = time the update finished
uint32 iteration          # [-] learner updates done so far (= policy version published)
uint32 episodes           # [-] episodes received so far (cumulative)
uint32[] dataset_sizes    # [-] transitions kept per template, in template order
float64 greedy_return     # [-] return of the greedy episode of the batch just learned from
float64 mean_return       # [-] mean return of the batch's exploration episodes
float64 update_seconds    # [s] wall time of the update (fitted Q-iteration plus optimisation)
