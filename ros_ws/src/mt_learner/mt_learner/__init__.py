"""Optimized LAWER with Gaussian and adaptive Extra-Trees kernels (pure) and the learner node."""
