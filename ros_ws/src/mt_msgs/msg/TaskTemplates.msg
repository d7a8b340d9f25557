# The task's motion templates, published once (latched) by the executor on /mt/templates.
# The learner learns from transitions; this tells it what the template ids mean.

string task               # [-] task name, e.g. "swingup2"
float64 beta              # [1/s] the discount rate the transition rewards were integrated with
TemplateSpec[] templates  # [-] one per template id, in id order
