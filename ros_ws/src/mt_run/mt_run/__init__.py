"""The run machinery the command lines share: the pure loop, the run folder and its summary,
the optima and the optimal reference that computes them (`optimal_reference`), plots and
animations, and recording a run into a bag."""
