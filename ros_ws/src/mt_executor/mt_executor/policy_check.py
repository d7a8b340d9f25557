"""Is a learned policy usable by this task? The checks the executor runs before it acts.

A policy arrives as (meta, arrays) from a message (`mt_learner.policy_msg`) or a file
(`mt_learner.policy.read_policy_file`). It is
refused, with a reason, when it is for another task, has other templates, or cannot answer a
trial selection at every start condition (greedy and exploring) with allowed templates and
finite parameters of the right size. The caller keeps its previous policy then.

A policy file also records what it was learned for (`policy_origin`: the robot and the task's
reward, discount, control period and method), in its info as ``origin``; `origin_differences`
says how that differs from a replay's, so a launcher can refuse to replay a policy on another
robot and a node can warn. Files written before they carried it have no ``origin``.
"""
from __future__ import annotations

import json

import numpy as np

from mt_learner.policy import Policy, read_policy_file

from mt_executor.tasks.task import Task


def checked_policy(task: Task, meta: dict, arrays: dict, task_name: str) -> Policy:
    """The Policy of (meta, arrays) for ``task``; ValueError saying what is wrong."""
    if task_name != task.name:
        raise ValueError(f'it is for task {task_name!r}, not {task.name!r}')
    policy = Policy.from_arrays(meta, arrays)
    if policy.n_templates != task.num_templates:
        raise ValueError(f'it has {policy.n_templates} templates '
                         f'({", ".join(spec.name for spec in policy.specs)}), {task.name} '
                         f'{"(flat) " if task.flat else ""}has '
                         f'{task.num_templates} ({", ".join(task.template_names)})')
    for p, (spec, tmpl) in enumerate(zip(policy.specs, task.templates)):
        if (spec.name, spec.state_dim, len(spec.param_lower)) != \
                (tmpl.name, tmpl.state_dim, tmpl.num_params):
            raise ValueError(f'template {p} is {spec.name} (state {spec.state_dim}, '
                             f'{len(spec.param_lower)} parameters), the task has '
                             f'{tmpl.name} (state {tmpl.state_dim}, {tmpl.num_params})')
    trial_selection(task, policy)
    return policy


def policy_from_file(task: Task, path) -> tuple[Policy, int]:
    """(policy, version) of a saved policy file, checked for ``task``; ValueError if not."""
    meta, arrays, info = read_policy_file(path)
    info = info if isinstance(info, dict) else {}
    policy = checked_policy(task, meta, arrays, info.get('task', task.name))
    return policy, int(info.get('version', 0))


#: the robot's fields a policy file records: its links, torque limits and gravity
ORIGIN_ROBOT = ('link_length', 'link_mass', 'link_com', 'link_inertia', 'torque_limit',
                'gravity')
#: the task's settings it records: the reward, the discount, the control tick, the method
ORIGIN_TASK = ('c1', 'c2', 'beta', 'control_period', 'flat')


def policy_origin(task: Task, robot) -> dict:
    """What a policy learned on ``task`` with ``robot`` (an `mt_sim.robots.RobotModel`, as
    the simulator builds it) is learned for, as JSON-able values."""
    def plain(value):
        return [float(v) for v in value] if isinstance(value, (tuple, list, np.ndarray)) \
            else value
    return {'robot': {'name': robot.name, **{k: plain(getattr(robot, k)) for k in ORIGIN_ROBOT}},
            'task': {'name': task.name, **{k: getattr(task, k) for k in ORIGIN_TASK}}}


def origin_differences(path, current: dict | None) -> list[str] | None:
    """How the robot and task policy file ``path`` was learned for differ from ``current``
    (`policy_origin`): one 'NAME POLICY'S VALUE (here VALUE)' per setting, [] if none; None if
    either is unknown (a file written before policy files recorded it). ValueError if the
    file cannot be read."""
    _, _, info = read_policy_file(path, arrays=False)
    learned = info.get('origin')
    if not isinstance(learned, dict) or not current:
        return None
    out = []
    for part in ('robot', 'task'):
        mine = learned.get(part) if isinstance(learned.get(part), dict) else {}
        for name, value in current[part].items():  # both as policy_origin makes them
            if mine.get(name) != value:
                label = f'{part} name' if name == 'name' else name
                out.append(f'{label} {json.dumps(mine.get(name))} (here {json.dumps(value)})')
    return out


def replay_warning(path, current: str) -> str | None:
    """The replaying node's line on policy file ``path`` for the run's ``current`` origin
    (the JSON of `policy_origin`; '' when no launcher set it); None if it was learned for
    this one. ValueError if the file cannot be read."""
    try:
        current = json.loads(current) if current else None
    except ValueError:
        current = None
    if current is None:
        return (f'this run does not say which robot and task it is (no policy_origin): the '
                f'robot {path} was learned for cannot be checked')
    differences = origin_differences(path, current)
    if differences is None:
        return (f'{path} does not record the robot and task it was learned for (written '
                'before policy files did): the robot cannot be checked')
    if differences:
        return (f'replaying {path}, learned for another robot or task setting: '
                f'{", ".join(differences)}')
    return None


def trial_selection(task: Task, policy) -> None:
    """Ask the policy once for every start condition, greedy and not; check the answers."""
    conds = list(task.conditions.values())
    b = 2 * len(conds)
    q = np.array([c.position for c in conds] * 2, dtype=float).reshape(b, -1)
    dq = np.array([c.velocity for c in conds] * 2, dtype=float).reshape(b, -1)
    states = task.template_states(q, dq, np.zeros_like(q))
    allowed = task.start_allowed(b)
    greedy = np.r_[np.ones(len(conds), bool), np.zeros(len(conds), bool)]
    try:
        templates, params = policy.select(states, allowed, greedy, np.random.default_rng(0))
    except Exception as error:  # noqa: BLE001 -- any failure means: unusable policy
        raise ValueError(f'a trial selection failed ({type(error).__name__}: {error})') \
            from None
    templates = np.asarray(templates)
    if templates.shape != (b,) or len(params) != b:
        raise ValueError('a trial selection returned the wrong number of choices')
    for i, p in enumerate(templates):
        if not (0 <= p < task.num_templates and allowed[i, p]):
            raise ValueError(f'a trial selection chose template {p}, not allowed at the start')
        theta = np.asarray(params[i], dtype=float)
        if theta.shape != (task.templates[p].num_params,) or not np.isfinite(theta).all():
            raise ValueError(f'a trial selection gave parameters {theta} for '
                             f'{task.templates[p].name}')
