"""The paper's tasks and their registry: ``make_task(name, **overrides)``.

=============  ===================================================  ====================
name           what                                                 module
=============  ===================================================  ====================
``swingup1``   1-link pendulum swing-up, templates m0..m5 (5.1.1)   `swingup`
``swingup2``   2-link pendulum swing-up, templates m0..m5 (5.1.2)   `swingup`
``balance2``   2-link balancing after a push, m0/m1 (5.2)           `balance`
``*_random``   the same, exploration from a random start or push,   `swingup`, `balance`
               evaluated on held-out ones too (`Task.held_out`)
=============  ===================================================  ====================

Every task also runs as flat RL (``flat=True``, or the name with a ``_flat`` suffix):
`flat`. Overrides are task parameters (`Task.parameters` lists them with their values,
`parameter_table(name)` with descriptions and ranges) and are validated:
``make_task('swingup1', c2=0.075)``; an unknown name or a bad value raises ValueError.

Adding a task: a module with ``parameter_table(name)`` and ``build(name, config, table)``,
registered in ``_FAMILIES`` below.
"""
from __future__ import annotations

from mt_executor.tasks import balance, swingup
from mt_executor.tasks.flat import FlatTask, make_flat
from mt_executor.tasks.task import EpisodeSpec, StartCondition, Task, TaskParameter

__all__ = ['TASK_NAMES', 'EpisodeSpec', 'FlatTask', 'StartCondition', 'Task', 'TaskParameter',
           'make_flat', 'make_task', 'parameter_table', 'default_parameters', 'task_parameters']

# name -> (parameter table factory, builder)
_FAMILIES = {
    'swingup1': (lambda: swingup.parameter_table('swingup1', 1), swingup.build),
    'swingup2': (lambda: swingup.parameter_table('swingup2', 2), swingup.build),
    'balance2': (lambda: balance.parameter_table('balance2'), balance.build),
    'swingup1_random': (lambda: swingup.parameter_table('swingup1_random', 1, True),
                        swingup.build),
    'swingup2_random': (lambda: swingup.parameter_table('swingup2_random', 2, True),
                        swingup.build),
    'balance2_random': (lambda: balance.parameter_table('balance2_random', True), balance.build),
}
TASK_NAMES = tuple(_FAMILIES)


def _split_name(name: str) -> tuple[str, bool]:
    if not isinstance(name, str):
        raise ValueError(f'task name must be a string, got {name!r}')
    base = name[:-5] if name.endswith('_flat') else name
    if base not in _FAMILIES:
        raise ValueError(f'unknown task {name!r}; choose one of {", ".join(TASK_NAMES)} '
                         f'(or one of them with "_flat")')
    return base, base != name


def parameter_table(name: str) -> list[TaskParameter]:
    """The declarations (name, default, description, range) of a task's parameters."""
    base, _ = _split_name(name)
    return _FAMILIES[base][0]()


def default_parameters(name: str) -> dict:
    """``{parameter: default value}`` of a task (the content of config/<task>.yaml)."""
    return make_task(name).parameters()


def make_task(name: str, **overrides) -> Task:
    """Build a task by name with validated parameter overrides (see the module doc)."""
    base, flat = _split_name(name)
    table_fn, build = _FAMILIES[base]
    table = table_fn()
    by_name = {p.name: p for p in table}
    unknown = sorted(set(overrides) - set(by_name))
    if unknown:
        raise ValueError(f'{base}: unknown task parameter(s) {unknown}; '
                         f'valid: {", ".join(sorted(by_name))}')
    config = {p.name: p.validate(p.default) for p in table}
    for key, value in overrides.items():
        config[key] = by_name[key].validate(value)
    if flat:
        config['flat'] = True
    task = build(base, config, table)
    return make_flat(task) if config['flat'] else task


def task_parameters(name: str, **overrides) -> dict:
    """``{parameter: value}`` of a task *without* the ``task`` entry itself.

    What a node declares next to its own ``task`` parameter (the learner node and the
    executor node do: ``declare_parameter('task', ...)`` and then each of these).
    """
    params = make_task(name, **overrides).parameters()
    params.pop('task')
    return params
