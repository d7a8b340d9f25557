# What the learner must know about one motion template (mt_learner.data.TemplateSpec).

string name               # [-] e.g. "m3"
uint32 state_dim          # [-] ds_p, dimension of the template's state
float64[] param_lower     # [-] theta_p bounds, one per parameter (the template's units)
float64[] param_upper
float64[] init_mean       # [-] the task's initial Gaussian over theta_p
float64[] init_std
float64[] state_scale     # [-] per state dimension: kernels work on s / state_scale
