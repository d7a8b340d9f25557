"""Fixed-step integrators for batched ODEs ``dx/dt = f(x)``; no knowledge of any system."""
from __future__ import annotations

from typing import Callable

import numpy as np


def rk4(f: Callable[[np.ndarray], np.ndarray], state: np.ndarray, dt: float) -> np.ndarray:
    """One classical Runge-Kutta 4 step of length ``dt`` for an autonomous ODE.

    ``f`` maps a state array to its time derivative (same shape); time-varying inputs are
    bound into ``f`` by the caller (the simulator holds the torque constant over a step).
    Works on any array shape, e.g. (B, 2n) batches. Returns the whole new state.
    """
    half = 0.5 * dt
    k1 = f(state)
    k2 = f(state + half * k1)
    k3 = f(state + half * k2)
    k4 = f(state + dt * k3)
    k2 += k3
    k2 *= 2.0
    k2 += k1
    k2 += k4
    k2 *= dt / 6.0
    return state + k2
