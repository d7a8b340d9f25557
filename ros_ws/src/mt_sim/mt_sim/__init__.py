"""Vectorised pendulum dynamics (pure) and the lockstep simulator node."""
