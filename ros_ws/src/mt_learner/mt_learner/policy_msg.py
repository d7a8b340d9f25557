"""Policy <-> mt_msgs/Policy, with validation (no rclpy). Policy files: `mt_learner.policy`.

A policy travels as (meta, arrays): a JSON-able dict of scalars and a dict of named numpy
arrays (`mt_learner.policy.Policy.to_arrays`). Integer arrays travel as float64 and come back
as int64 when the meta lists them under 'int_arrays' (exact below 2**53).
"""
from __future__ import annotations

import json

import numpy as np

from mt_msgs.msg import NamedArray, Policy as PolicyMsg
from mt_ros.arrays import doubles


def _int_names(arrays: dict[str, np.ndarray]) -> list[str]:
    return sorted(k for k, v in arrays.items() if np.issubdtype(np.asarray(v).dtype, np.integer))


def to_msg(meta: dict, arrays: dict[str, np.ndarray], version: int, task: str) -> PolicyMsg:
    msg = PolicyMsg(version=int(version), task=task)
    msg.meta_json = json.dumps({**meta, 'int_arrays': _int_names(arrays)})
    for name, value in arrays.items():
        value = np.asarray(value)
        msg.arrays.append(NamedArray(name=name, shape=[int(d) for d in value.shape],
                                     data=doubles(value)))
    return msg


def from_msg(msg: PolicyMsg) -> tuple[dict, dict[str, np.ndarray]]:
    """(meta, arrays) of a Policy message; ValueError saying what is wrong if malformed."""
    try:
        meta = json.loads(msg.meta_json)
    except json.JSONDecodeError as error:
        raise ValueError(f'meta_json is not valid JSON ({error})') from None
    if not isinstance(meta, dict):
        raise ValueError('meta_json must hold a JSON object')
    int_arrays = meta.pop('int_arrays', [])
    if not isinstance(int_arrays, list) or not all(isinstance(n, str) for n in int_arrays):
        raise ValueError("meta_json's int_arrays must list array names")
    int_arrays = set(int_arrays)
    arrays = {}
    for item in msg.arrays:
        if item.name in arrays:
            raise ValueError(f'array {item.name!r} appears twice')
        shape = tuple(int(d) for d in item.shape)
        data = np.asarray(item.data, dtype=np.float64)
        if data.size != int(np.prod(shape)):
            raise ValueError(f'array {item.name!r} has {data.size} values for shape {shape}')
        if not np.all(np.isfinite(data)):
            raise ValueError(f'array {item.name!r} holds NaN or infinite values')
        data = data.reshape(shape)
        arrays[item.name] = data.astype(np.int64) if item.name in int_arrays else data
    return meta, arrays
