"""The task abstraction: robot, template set, ordering rules, start conditions, reward.

A `Task` ties together (docs/tasks.md):

- the robot it drives (a name the simulator understands, e.g. ``'pendulum2'``) and its
  torque limits;
- its motion templates (`mt_executor.templates`), which of them may start an episode and
  the allowed set A(sigma_{k+1}) after each template (`allowed_after`);
- its start conditions (initial joint angles, velocities and push), e.g. ``'start'`` for a
  swing-up or ``'F15'`` for balance2's push of 15 N s;
- the reward r = -c1 |wrap(q)|^2 - c2 |u|^2, the discount rate beta and, for a robot with
  joint limits, the fall penalty (`mt_executor.smdp`);
- its parameters as a plain ``{name: value}`` dict (`parameters`) for the ROS parameter
  file ``config/<task>.yaml`` that every node reads.

Tasks are built by `mt_executor.tasks.make_task`. Adding a task: write a module next to
``swingup.py`` with a parameter table (a list of `TaskParameter`) and a builder
``build(config) -> Task`` (subclass `Task` and implement `allowed_after`), and register it
in ``mt_executor/tasks/__init__.py``.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from mt_executor import smdp
from mt_executor.templates import MotionTemplate
from mt_learner.data import TemplateSpec


@dataclasses.dataclass(frozen=True)
class TaskParameter:
    """One task parameter: name, default, meaning (with unit) and allowed range.

    The type is the default's: bool, int, float, str or a list of floats. ``lower`` and
    ``upper`` bound numbers (each element of a list); ``length`` fixes a list's length
    (None: any non-empty length); ``read_only`` marks structural parameters that cannot
    be overridden (the task name, the robot).
    """

    name: str
    default: Any
    description: str
    lower: float | None = None
    upper: float | None = None
    length: int | None = None
    read_only: bool = False
    choices: tuple | None = None

    def validate(self, value) -> Any:
        """The value converted to the parameter's type; ValueError saying why if invalid."""
        default = self.default
        where = f'task parameter {self.name!r}'
        if self.read_only:
            if value != default:
                raise ValueError(f'{where} is fixed to {default!r} for this task, got {value!r}')
            return default
        if isinstance(default, bool):
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f'{where} must be true or false, got {value!r}')
            return bool(value)
        if isinstance(default, str):
            if not isinstance(value, str):
                raise ValueError(f'{where} must be a string, got {value!r}')
            if self.choices is not None and value not in self.choices:
                raise ValueError(f'{where} must be one of {", ".join(self.choices)}, got '
                                 f'{value!r}')
            return value
        if isinstance(default, int):
            if isinstance(value, (bool, np.bool_)) or not float(value).is_integer():
                raise ValueError(f'{where} must be an integer, got {value!r}')
            value = int(value)
            self._check_range(value, where)
            return value
        if isinstance(default, float):
            if isinstance(value, (bool, np.bool_)):
                raise ValueError(f'{where} must be a number, got {value!r}')
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f'{where} must be a number, got {value!r}') from None
            self._check_range(value, where)
            return value
        if isinstance(default, (list, tuple)):
            if isinstance(value, (str, bytes)) or np.isscalar(value):
                value = [value] * (self.length or 1)  # a scalar applies to every entry
            try:
                values = [float(v) for v in value]
            except (TypeError, ValueError):
                raise ValueError(f'{where} must be a list of numbers, got {value!r}') from None
            if self.length is not None and len(values) != self.length:
                raise ValueError(f'{where} needs {self.length} values, got {len(values)}')
            if not values:
                raise ValueError(f'{where} must not be empty')
            for v in values:
                self._check_range(v, where)
            return values
        raise TypeError(f'{where}: unsupported default {default!r}')  # a bug in a task table

    def _check_range(self, value: float, where: str) -> None:
        if not math.isfinite(value):
            raise ValueError(f'{where} must be finite, got {value}')
        if self.lower is not None and value < self.lower:
            raise ValueError(f'{where} must be >= {self.lower}, got {value}')
        if self.upper is not None and value > self.upper:
            raise ValueError(f'{where} must be <= {self.upper}, got {value}')


#: The initial distribution of a template's parameter follows from its bounds alone, never
#: from an optimum or a learned run (the paper's were "by no means optimal"): the mean at
#: the middle of [lower, upper], the standard deviation a quarter of its width, so mean
#: +- 2 std spans the range. A task states any physics prior it adds on top.
PRIOR_MEAN_AT = 0.5
PRIOR_STD_FRACTION = 0.25


def bounds_prior(lower, upper) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) of a parameter box's initial Gaussian by the rule above."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    return lower + PRIOR_MEAN_AT * (upper - lower), PRIOR_STD_FRACTION * (upper - lower)


def common_parameters(name: str, robot: str, num_joints: int, *, control_period: float,
                      c1: float, c2: float, torque_limit: Sequence[float], episodes: int,
                      flat_horizon: float, eval_horizon: float,
                      divergence_velocity: float) -> list[TaskParameter]:
    """The parameters every task has (task-specific ones are appended by each task)."""
    return [
        TaskParameter('task', name, 'task name', read_only=True),
        TaskParameter('robot', robot, 'robot model the simulator runs (mt_sim.robots)',
                      read_only=True),
        TaskParameter('flat', False, 'flat RL baseline: one constant-torque template of '
                      'flat_dt instead of the motion templates'),
        TaskParameter('control_period', control_period, '[s] control tick: one state and '
                      'one torque command per period', 1e-4, 1.0),
        TaskParameter('beta', smdp.BETA, '[1/s] continuous-time discount rate', 0.0, 100.0),
        TaskParameter('c1', c1, '[1/rad^2/s] weight of |q - q_G|^2 in the reward rate',
                      0.0, 1e6),
        TaskParameter('c2', c2, '[1/(N m)^2/s] weight of |u|^2 in the reward rate', 0.0, 1e6),
        TaskParameter('torque_limit', [float(v) for v in torque_limit],
                      '[N m] symmetric torque limit per joint (executor and simulator)',
                      1e-6, 1e6, length=num_joints),
        TaskParameter('episodes', episodes, '[-] L, exploration episodes per start '
                      'condition and batch (plus one greedy episode each)', 1, 100000),
        TaskParameter('flat_dt', 0.05, '[s] decision interval of the flat baseline '
                      '(paper: 50 ms); a multiple of control_period', 1e-4, 10.0),
        TaskParameter('flat_horizon', flat_horizon, '[s] length of the flat baseline\'s '
                      'exploration episodes; a time limit, not an absorbing end (the learner '
                      'bootstraps from the state reached)', 1e-3, 1e4),
        TaskParameter('eval_horizon', eval_horizon, '[s] H: an episode\'s return is the '
                      'discounted reward of its first H seconds, for templates and flat alike '
                      '(the flat baseline\'s greedy episodes run H seconds)', 1e-3, 1e4),
        TaskParameter('divergence_velocity', divergence_velocity, '[rad/s] a joint faster '
                      'than this (or a non-finite state) marks the episode as diverged',
                      1.0, 1e9),
    ]


@dataclasses.dataclass(frozen=True)
class StartCondition:
    """How an episode starts: joint angles [rad], velocities [rad/s], then a push [N s]."""

    name: str
    position: tuple
    velocity: tuple
    push: float = 0.0


#: the random stream of every task's held-out start conditions: fixed, so that the held-out
#: set is the same for every run and seed, and apart from the runs' streams (seed, batch)
HELD_OUT_KEY = (20261215, 0xE1A1)


@dataclasses.dataclass(frozen=True)
class StartSpread:
    """Where the exploration episodes of a ``*_random`` task start: around their nominal
    condition, uniform within +-``angle`` [rad] and +-``velocity`` [rad/s] per joint, and
    with a push uniform in ``push_range`` [N s] (None: the nominal push)."""

    angle: tuple
    velocity: tuple
    push_range: tuple | None = None

    def draw(self, conds: Sequence[StartCondition], rng: np.random.Generator):
        """(position (b, n), velocity (b, n), push (b,)) of one draw per condition."""
        b = len(conds)
        q = np.array([c.position for c in conds], dtype=float).reshape(b, -1)
        dq = np.array([c.velocity for c in conds], dtype=float).reshape(b, -1)
        q = q + rng.uniform(-1.0, 1.0, q.shape) * np.asarray(self.angle, dtype=float)
        dq = dq + rng.uniform(-1.0, 1.0, dq.shape) * np.asarray(self.velocity, dtype=float)
        push = np.array([c.push for c in conds], dtype=float)
        if self.push_range is not None:
            push = rng.uniform(self.push_range[0], self.push_range[1], b)
        return q, dq, push

    def held_out(self, nominal: StartCondition, count: int) -> list[StartCondition]:
        """``count`` conditions H01, H02, ... drawn around ``nominal`` from `HELD_OUT_KEY`."""
        q, dq, push = self.draw([nominal] * count, np.random.default_rng(HELD_OUT_KEY))
        return [StartCondition(f'H{k + 1:02d}', tuple(q[k].tolist()), tuple(dq[k].tolist()),
                               float(push[k])) for k in range(count)]


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One episode of a batch: its start condition and whether it is the greedy one."""

    condition: str
    greedy: bool


class Task:
    """A task (see the module docstring). Subclasses implement `allowed_after`.

    Parameters
    ----------
    config : dict
        Validated task parameters (`parameters` returns them); must hold at least the
        entries of `common_parameters`.
    table : list of TaskParameter
        The parameter declarations `config` was validated against.
    templates : sequence of MotionTemplate
        The template set; template ids are positions in this sequence.
    start_templates : sequence of int
        A(sigma_0), the templates an episode may start with.
    conditions : sequence of StartCondition
        The start conditions, in batch order.
    fall_penalty : float or None
        Reward added when a joint limit is left (None: the robot has no limits).
    spread : StartSpread or None
        A ``*_random`` task: the exploration episodes start from a new draw around their
        condition (`start_states`); the greedy episodes of a batch start from the condition
        itself, so the learning curve stays comparable from batch to batch.
    held_out : sequence of StartCondition
        Conditions never learned from: the final evaluation adds one greedy episode of
        each (`evaluation_specs`), and they are not drawn from.
    """

    def __init__(self, config: dict, table: Sequence[TaskParameter],
                 templates: Sequence[MotionTemplate], start_templates: Sequence[int],
                 conditions: Sequence[StartCondition], *, fall_penalty: float | None = None,
                 description: str = '', spread: StartSpread | None = None,
                 held_out: Sequence[StartCondition] = ()):
        self.config = dict(config)
        self.table = tuple(table)
        self.name = str(config['task'])
        self.robot = str(config['robot'])
        self.flat = bool(config['flat'])
        self.templates = tuple(templates)
        self.num_joints = int(len(config['torque_limit']))
        for tmpl in self.templates:
            if tmpl.num_joints != self.num_joints:
                raise ValueError(f'{self.name}: template {tmpl.name} has {tmpl.num_joints} '
                                 f'joints, the task {self.num_joints}')
        names = [t.name for t in self.templates]
        if len(set(names)) != len(names):
            raise ValueError(f'{self.name}: template names must be distinct, got {names}')
        self.start_mask = np.zeros(len(self.templates), dtype=bool)
        self.start_mask[list(start_templates)] = True
        self.conditions = {c.name: c for c in conditions}
        if len(self.conditions) != len(conditions) or not conditions:
            raise ValueError(f'{self.name}: need distinct, non-empty start conditions')
        self.spread = spread
        self.held_out = {c.name: c for c in held_out}
        if len(self.held_out) != len(held_out) or set(self.held_out) & set(self.conditions):
            raise ValueError(f'{self.name}: held-out conditions need names of their own')
        self.fall_penalty = None if fall_penalty is None else float(fall_penalty)
        self.description = description
        self.control_period = float(config['control_period'])
        self.beta = float(config['beta'])
        self.c1 = float(config['c1'])
        self.c2 = float(config['c2'])
        self.torque_limit = np.asarray(config['torque_limit'], dtype=float)
        self.episodes = int(config['episodes'])
        self.eval_horizon = float(config['eval_horizon'])
        self.divergence_velocity = float(config['divergence_velocity'])

    # -- sizes ----------------------------------------------------------------------------
    @property
    def num_templates(self) -> int:
        return len(self.templates)

    @property
    def template_names(self) -> list[str]:
        return [t.name for t in self.templates]

    @property
    def max_params(self) -> int:
        return max(t.num_params for t in self.templates)

    @property
    def max_state_dim(self) -> int:
        return max(t.state_dim for t in self.templates)

    # -- the ordering rules ---------------------------------------------------------------
    def start_allowed(self, size: int) -> np.ndarray:
        """(size, P) bool: A(sigma_0) for size episodes."""
        return np.broadcast_to(self.start_mask, (size, self.num_templates)).copy()

    def allowed_after(self, prev: np.ndarray, count: np.ndarray,
                      elapsed: np.ndarray) -> np.ndarray:
        """(b, P) bool: A(sigma_{k+1}) after template ``prev`` (b,) ended.

        ``count`` (b,) is the number of templates the episode has executed so far
        (including ``prev``), ``elapsed`` (b,) the episode time at the decision [s]. An
        all-false row means the episode ends (terminal).
        """
        raise NotImplementedError

    def time_limit(self, greedy: np.ndarray) -> np.ndarray:
        """(b,) [s] episode time after which an episode is stopped although its templates
        would go on (a time limit: the last transition stays non-terminal). Motion-template
        episodes end by their own rules: no limit (inf)."""
        return np.full(np.shape(greedy), np.inf)

    # -- states, reward, torque ----------------------------------------------------------
    def template_states(self, q: np.ndarray, dq: np.ndarray,
                        u_last: np.ndarray) -> dict[int, np.ndarray]:
        """{template id: (b, state_dim_p) state} for joint states (b, n) and last torques."""
        return {p: tmpl.state(q, dq, u_last) for p, tmpl in enumerate(self.templates)}

    def clip_torque(self, u: np.ndarray) -> np.ndarray:
        """Torques (b, n) clipped to the torque limits [N m]."""
        return np.clip(u, -self.torque_limit, self.torque_limit)

    # -- batches --------------------------------------------------------------------------
    def episode_specs(self, episodes: int | None = None) -> list[EpisodeSpec]:
        """A batch: per start condition, L exploration episodes then 1 greedy episode.

        L = ``episodes`` or the task's ``episodes`` parameter (paper: 50 for the swing-ups,
        20 per push for balance2). The list index is the environment index.
        """
        count = self.episodes if episodes is None else int(episodes)
        if count < 0:
            raise ValueError(f'episodes must be >= 0, got {count}')
        specs = []
        for name in self.conditions:
            specs += [EpisodeSpec(name, False)] * count + [EpisodeSpec(name, True)]
        return specs

    def batch_size(self, episodes: int | None = None) -> int:
        """B, environments of one batch: (L + 1) times the number of start conditions."""
        return len(self.episode_specs(episodes))

    def evaluation_specs(self) -> list[EpisodeSpec]:
        """The final evaluation: a greedy episode per start condition, then per held-out one."""
        return self.episode_specs(0) + [EpisodeSpec(name, True) for name in self.held_out]

    def num_envs(self, episodes: int | None = None) -> int:
        """Environments the simulator needs: a learning batch or the evaluation, the larger."""
        return max(self.batch_size(episodes), len(self.evaluation_specs()))

    def condition(self, name: str) -> StartCondition:
        """A start condition or a held-out one by name; ValueError naming the known ones."""
        found = self.conditions.get(name) or self.held_out.get(name)
        if found is None:
            raise ValueError(f'unknown start condition {name!r}; {self.name} has '
                             f'{list(self.conditions) + list(self.held_out)}')
        return found

    def start_states(self, specs: Sequence[EpisodeSpec], rng: np.random.Generator):
        """(position (B, n), velocity (B, n), push (B,)) of a batch. Without a spread every
        episode starts from its condition and ``rng`` is not used; with one, the exploration
        episodes of the start conditions start from a draw of ``rng``."""
        conds = [self.condition(s.condition) for s in specs]
        b = len(conds)
        q = np.array([c.position for c in conds], dtype=float).reshape(b, -1)
        dq = np.array([c.velocity for c in conds], dtype=float).reshape(b, -1)
        push = np.array([c.push for c in conds], dtype=float)
        drawn = [i for i, s in enumerate(specs) if not s.greedy and s.condition in self.conditions]
        if self.spread is not None and drawn:
            q[drawn], dq[drawn], push[drawn] = self.spread.draw([conds[i] for i in drawn], rng)
        return q, dq, push

    def rollout_file_name(self, condition: str) -> str | None:
        """``greedy_rollout.csv``, or ``greedy_rollout_<condition>.csv`` with several; None
        for a held-out condition (its episode is summed up in evaluation.json only)."""
        if condition in self.held_out:
            return None
        if len(self.conditions) == 1:
            return 'greedy_rollout.csv'
        return f'greedy_rollout_{condition}.csv'

    # -- for the learner and the parameter file -----------------------------------------
    def template_specs(self) -> list:
        """The learner's `mt_learner.TemplateSpec` of each template, in template order."""
        return [TemplateSpec(name=t.name, state_dim=t.state_dim,
                             param_lower=t.lower.copy(), param_upper=t.upper.copy(),
                             init_mean=t.init_mean.copy(), init_std=t.init_std.copy(),
                             state_scale=t.state_scale.copy())
                for t in self.templates]

    def parameters(self) -> dict:
        """The task's parameters as plain ``{name: value}`` (for config/<task>.yaml)."""
        return {p.name: (list(self.config[p.name]) if isinstance(self.config[p.name], list)
                         else self.config[p.name]) for p in self.table}

    def describe(self) -> str:
        """A few lines: the templates, their parameters and the rules."""
        lines = [f'{self.name}{" (flat)" if self.flat else ""}: {self.description}']
        for p, t in enumerate(self.templates):
            lines.append(f'  {p} {t.name}: {", ".join(t.param_names)}'
                         f'{"; state + u_t" if t.extended else ""}'
                         f'{"; terminal" if t.terminal else ""}')
        return '\n'.join(lines)

    def __repr__(self) -> str:
        return f'<Task {self.name}{" flat" if self.flat else ""}: {self.template_names}>'
