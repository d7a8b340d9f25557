"""TemplateSpec list <-> mt_msgs/TaskTemplates, with validation (no rclpy).

The executor publishes its task's specs once (latched) on /mt/templates; the learner reads
what a template id means from them, so it imports nothing of the executor's tasks.
"""
from __future__ import annotations

import numpy as np

from mt_msgs.msg import TaskTemplates, TemplateSpec as TemplateSpecMsg

from .data import TemplateSpec

_ARRAYS = ('param_lower', 'param_upper', 'init_mean', 'init_std', 'state_scale')


def to_msg(task: str, beta: float, specs: list[TemplateSpec]) -> TaskTemplates:
    return TaskTemplates(task=task, beta=float(beta), templates=[
        TemplateSpecMsg(name=s.name, state_dim=s.state_dim,
                        **{k: getattr(s, k).astype(float).tolist() for k in _ARRAYS})
        for s in specs])


def from_msg(msg: TaskTemplates) -> list[TemplateSpec]:
    """The specs of a TaskTemplates message; ValueError saying what is wrong if malformed."""
    if not msg.templates:
        raise ValueError('the message lists no templates')
    return [TemplateSpec(name=t.name, state_dim=int(t.state_dim),
                         **{k: np.asarray(getattr(t, k), dtype=float) for k in _ARRAYS})
            for t in msg.templates]
