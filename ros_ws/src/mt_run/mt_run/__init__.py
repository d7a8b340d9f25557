"""The run machinery the command lines under scripts/ share; a script is argparse over these.

- parameters: a task file plus a run's choices -> the nodes' parameters, checked
- launcher: the run folder, the node processes (`Graph`), the ROS domain locks
- pure_loop: the graph's cores in one process (the same data as the graph)
- run_folder: the learning curve, summary.json and the plots of a run folder
- optima, animation, bag, recorder: known optima, GIFs, recording a run into a bag
- optimal_reference: the trajectory-optimisation reference that computes the optima
- project: where the repository's results/ live
- benchmarks: many pure-loop runs in worker processes, graph runs through the launcher
- cma_peer: CMA-ES over template sequences (the peer method)
- robot_variants: one task file on many robots, MT-Tree and the peer against the optimum
- generalise: the held-out comparison of MT-Tree, CMA-ES and the per-condition oracle
- report: the paper reproduced in one report (REPORT.md, figures, claims)
- sweep: a grid of graph runs, in parallel here or on a Ray cluster
- throughput: env-steps per second of the simulator, ROS and the launcher's loop
"""
