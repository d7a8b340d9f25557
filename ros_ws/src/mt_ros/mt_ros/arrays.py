"""How float64[] message fields are filled and read: whole buffers, never element by element
(numpy only, no rclpy)."""
from __future__ import annotations

import array

import numpy as np


def doubles(values) -> array.array:
    """A float64[] field value: the array.array('d') rclpy stores, made from the numpy bytes,
    so no element is converted or checked on its own (a list of a policy's 3.5 million
    floats took 0.5 s)."""
    return array.array('d', np.asarray(values, dtype=np.float64).tobytes())  # C order


def as_array(values) -> np.ndarray:
    """A float64[] field value as a numpy array (a view of an array.array's buffer)."""
    if isinstance(values, array.array):
        return np.frombuffer(values, dtype=np.float64)
    return np.asarray(values, dtype=np.float64)
