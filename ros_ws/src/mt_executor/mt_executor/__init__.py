"""Motion templates, the paper's tasks, SMDP bookkeeping (pure) and the template-executor node."""
