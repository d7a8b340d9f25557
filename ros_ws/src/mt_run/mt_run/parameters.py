"""The parameters of a run: a task file with the run's choices applied, as the nodes read them.

A task file (``config/TASK.yaml``, a ROS 2 parameter file: ``/**`` for every node, then a
section per node) plus the choices of `run_graph.py` (--seed, --episodes, --kernel,
--iterations, --flat, --overlap, --set NAME=VALUE, --policy FILE, --force) give the parameter
dicts of the graph; `run_robot.py`'s choices give those of the robot node. Everything is
checked here, before any node starts: a bad choice exits (SystemExit) with one line that
names it, and the refusals name the choices as the command lines spell them. ``config`` is the folder of the
task files, passed by the scripts (the repository's config/).
"""
from __future__ import annotations

import json
import math
import pathlib
import sys

import yaml

from mt_executor.executor_parameters import EXECUTOR_PARAMETERS
from mt_executor.policy_check import origin_differences, policy_from_file, policy_origin
from mt_executor.tasks import make_task, task_parameters
from mt_learner.config import PARAMETER_FIELDS, LearnerConfig, config_from_parameters
from mt_learner.starts import RUN_PROCEDURE, Starts
from mt_sim.robots import ROBOT_PARAMETERS, robot_from_parameters
from mt_sim.sim_parameters import SIM_PARAMETERS

#: params.yaml's section of the launcher's own choices (no node has this name): --resume
#: reads the run's namespace there
LAUNCHER = 'run_graph'
NODE_NAMES = ('mt_sim', 'mt_executor', 'mt_learner')
#: the methods the benchmarks compare, as choices of `build_parameters` (run_graph.py's
#: --kernel gauss and --flat)
METHODS = {'mt-tree': {}, 'mt-gauss': {'kernel': 'gauss'}, 'flat': {'flat': True}}
#: simulator parameters --set may give although the task files leave them out
SIM_VIEW = {'joint_state_env', 'marker_rate'}
#: executor parameters --set may give although the task files leave them out
EXECUTOR_VIEW = {'policy_lag'}
#: the robot's parameters a task file may leave out (or list only as a comment): unset, the
#: simulator derives them (mt_sim.robots.robot_from_parameters), so they are added when --set
SIM_ROBOT = sorted(set(ROBOT_PARAMETERS) - {'torque_limit'})
#: the node parameters checked here as the nodes declare them (type and range), by section:
#: the simulator's and the executor's own; the task's, the robot's and the learner's
#: settings are checked by make_task, robot_from_parameters and config_from_parameters
DECLARED = {'mt_sim': SIM_PARAMETERS, 'mt_executor': EXECUTOR_PARAMETERS}


def task_names(config: pathlib.Path) -> list[str]:
    """The tasks: one parameter file each in ``config``."""
    return sorted(p.stem for p in config.glob('*.yaml'))


def method_arguments(method: str) -> list[str]:
    """A method of `METHODS` as run_graph.py options ('flat' -> ['--flat'])."""
    return [x for name, value in METHODS[method].items()
            for x in ([f'--{name}'] if value is True else [f'--{name}', str(value)])]


def check_choices(iterations: int | None = None, episodes: int | None = None,
                  seed: int | None = None) -> None:
    """Raise ValueError, naming the option, unless the counts and the seed are in range."""
    for name, value in (('--iterations', iterations), ('--episodes', episodes)):
        if value is not None and value < (0 if name == '--iterations' else 1):
            raise ValueError(f'{name} must be positive, got {value}')
    _, _, low, high = EXECUTOR_PARAMETERS['seed']
    if seed is not None and not low <= seed <= high:
        raise ValueError(f'--seed must be in {low} .. {high}, got {seed}')


def parse_value(text: str):
    """A --set value as YAML would read it (numbers, booleans, lists)."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def _set_items(params: dict, sets) -> None:
    for item in sets:
        name, sep, text = item.partition('=')
        if not sep or not name:
            raise SystemExit(f'--set expects NAME=VALUE, got {item!r}')
        set_parameter(params, name.strip(), parse_value(text.strip()))


def read_task_file(config: pathlib.Path, task: str) -> dict:
    if task not in task_names(config):
        raise SystemExit(f'unknown task {task!r}; known: {", ".join(task_names(config))}')
    return yaml.safe_load((config / f'{task}.yaml').read_text())


def build_parameters(config: pathlib.Path, task: str, *, seed: int | None = None,
                     episodes: int | None = None, kernel: str | None = None,
                     iterations: int | None = None, flat: bool = False, overlap: bool = False,
                     sets=(), policy: pathlib.Path | None = None, force: bool = False) -> dict:
    """The task file ``config/TASK.yaml`` with the choices of run_graph.py's options of the
    same names applied (``iterations``: max_batches; ``sets``: the NAME=VALUE items of --set;
    ``policy``: the file --policy replays, ``force``: even if learned for another robot),
    checked. ``policy_origin`` (in ``/**``) is what the run's policies are learned for."""
    params = read_task_file(config, task)
    common = params['/**']['ros__parameters']
    nodes = {name: params[name]['ros__parameters'] for name in NODE_NAMES}
    if flat:  # the task file's learner section is for templates; flat LAWER has its own
        flat_config = LearnerConfig.flat()   # but the same run procedure: its independent starts
        for name in (n for n in PARAMETER_FIELDS if n not in RUN_PROCEDURE):
            if name in nodes['mt_learner']:
                nodes['mt_learner'][name] = getattr(flat_config, name)
    explicit = {'seed': seed, 'episodes': episodes, 'kernel': kernel,
                'max_batches': iterations, 'flat': True if flat else None,
                'policy_lag': 1 if overlap else None}
    for name, value in explicit.items():
        if value is not None:
            set_parameter(params, name, value)
    _set_items(params, sets)
    check_declared(params)
    # Validate the task parameters now (a clear error before any node starts) and size the
    # simulator's batch: L exploration + 1 greedy episode per start condition.
    task_values = {k: v for k, v in common.items() if k in task_parameters(task)}
    try:
        made = make_task(task, **task_values)
    except ValueError as error:
        raise SystemExit(f'bad task parameter: {error}') from None
    sim = nodes['mt_sim']
    try:  # the robot exactly as the simulator will build it
        model = robot_from_parameters(made.robot, {**common, **sim,
                                                   'torque_limit': made.torque_limit})
    except ValueError as error:
        raise SystemExit(f'bad robot parameter: {error}') from None
    for name in ROBOT_PARAMETERS.keys() & sim.keys():  # as the node declares them: floats, one a joint
        sim[name] = list(getattr(model, name))
    learner = {**common, **nodes['mt_learner']}
    try:
        learner_config = config_from_parameters(learner, bool(common.get('flat', False)),
                                                common['beta'])
    except (ValueError, TypeError) as error:
        raise SystemExit(f'bad learner parameter: {error}') from None
    starts = Starts.of(learner_config)
    executor = nodes['mt_executor']
    short = short_for_starts(executor['max_batches'], starts)  # '' if not
    overlapping = bool(executor.get('policy_lag', 0))
    if starts.choosing_batches and (short or overlapping):
        if short:
            refusal = short + ', or --set independent_starts=1 for a run of one start'
            why = (f'need {starts.choosing_batches} iterations; this run of '
                   f'{executor["max_batches"]}')
        else:
            refusal = ('independent_starts > 1 needs each batch to run with the policy learned '
                       'just before it: drop --overlap (policy_lag)')
            why = 'need a run without --overlap; this one'
        if {item.partition('=')[0].strip() for item in sets} & set(RUN_PROCEDURE):
            raise SystemExit(refusal)  # starts asked for on the command line: say why not
        # the task file's starts do not fit this run (a quick look, a test, --overlap)
        print(f'note: {task}\'s {starts.count} independent starts of {starts.batches} '
              f'batches {why} has one start', file=sys.stderr)
        nodes['mt_learner']['independent_starts'] = 1
    nodes['mt_sim']['num_envs'] = made.num_envs()
    share_max_batches(params)
    # /joint_states and /mt/markers show the greedy episode of the first start condition
    shown = nodes['mt_sim'].setdefault('joint_state_env', made.episodes)
    if not 0 <= shown < made.num_envs():
        raise SystemExit(f'joint_state_env must be an environment, 0 .. {made.num_envs() - 1}, '
                         f'got {shown}')
    # relative to the run folder, where the nodes run: a copied or moved folder stays whole
    nodes['mt_learner']['run_dir'] = '.'
    nodes['mt_executor']['rollout_dir'] = '.'
    common['policy_origin'] = json.dumps(policy_origin(made, model))
    if policy:
        check_replay(made, model, policy, force)
        nodes['mt_executor']['policy_file'] = str(policy)
        nodes['mt_executor']['max_batches'] = 0
        nodes['mt_executor']['wait_for_policy'] = False
    return params


def share_max_batches(params: dict) -> None:
    """Give the learner the executor's max_batches: after the last batch it hands over its
    best evaluated policy (`mt_learner.batch_step`)."""
    params['mt_learner']['ros__parameters']['max_batches'] = \
        params['mt_executor']['ros__parameters']['max_batches']


def check_declared(params: dict) -> None:
    """Exit with one line unless every value of `DECLARED` in ``params`` is one its node
    takes (ROS parameters are typed: a node refuses a string for an integer, at its start)."""
    common = params['/**']['ros__parameters']
    for node, table in DECLARED.items():
        values = {**common, **params[node]['ros__parameters']}
        for name in sorted(table.keys() & values.keys()):
            default, _, lower, upper = table[name]
            problem = declared_problem(name, values[name], default, lower, upper)
            if problem:
                raise SystemExit(f'bad {node} parameter: {problem}')


def declared_problem(name: str, value, default, lower=None, upper=None) -> str | None:
    """Why a node that declares ``name`` with ``default`` and the inclusive range [lower,
    upper] (None: open) refuses ``value``, or None. A default of None is a list of numbers
    that may stay unset (the robot's, checked with the robot)."""
    if default is None:
        return None
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        ok, kind = isinstance(value, bool), 'true or false'
    elif isinstance(default, int):
        ok, kind = number and isinstance(value, int), 'an integer'
    elif isinstance(default, float):
        ok, kind = number and math.isfinite(value), 'a finite number'
    else:
        ok, kind = isinstance(value, str), 'a string'
    if not ok:
        return f'{name} must be {kind}, got {value!r}'
    if (lower is not None and value < lower) or (upper is not None and value > upper):
        allowed = f'>= {lower}' if upper is None else f'in {lower} .. {upper}'
        return f'{name} must be {allowed}, got {value!r}'
    return None


def check_replay(task, robot, policy: pathlib.Path, force: bool = False) -> None:
    """Exit with one line unless policy file ``policy`` can replay ``task`` on ``robot`` (as
    the simulator builds it): a readable file for this task and method (flat or templates),
    learned for this robot and task setting, or ``force`` (then a warning). A file that does
    not record them (older files) is replayed with a note that they cannot be checked."""
    try:
        policy_from_file(task, policy)
        differences = origin_differences(policy, policy_origin(task, robot))
    except ValueError as error:
        raise SystemExit(f'--policy: {error}') from None
    if differences is None:
        print(f'note: {policy} does not record the robot and task it was learned for (written '
              'before policy files did): the robot cannot be checked', file=sys.stderr)
    elif differences and not force:
        raise SystemExit(f'--policy {policy} was learned for another robot or task setting: '
                         f'{", ".join(differences)}; replay it where it was learned, or give '
                         '--force to replay it here anyway')
    elif differences:
        print(f'warning: replaying {policy}, learned for another robot or task setting '
              f'(--force): {", ".join(differences)}', file=sys.stderr)


def short_for_starts(max_batches: int, starts: Starts) -> str:
    """Why a run of ``max_batches`` is too short for its independent ``starts`` ('' if it is
    not): a run must not end before it chooses among them."""
    if not 0 <= max_batches < starts.choosing_batches:
        return ''
    return (f'max_batches {max_batches} ends the run before it chooses among its '
            f'{starts.count} independent starts of {starts.batches} batches: give '
            f'--iterations (max_batches) >= {starts.choosing_batches}')


def check_resumed_total(params: dict) -> None:
    """Exit with one line unless a resumed run's parameters (its params.yaml with a new
    --iterations) still reach the choice among its starts, as a new run must."""
    flat = flat_parameters(params)
    try:
        config = config_from_parameters(flat, bool(flat.get('flat', False)), flat['beta'])
    except (ValueError, TypeError) as error:
        raise SystemExit(f'bad learner parameter in params.yaml: {error}') from None
    refusal = short_for_starts(int(flat['max_batches']), Starts.of(config))
    if refusal:
        raise SystemExit(refusal)


def set_parameter(params: dict, name: str, value) -> None:
    """Set `name` wherever the task file declares it; refuse names no node knows."""
    if name == 'task':  # the task file is chosen by its name: another name would mix two
        raise SystemExit(f'--set task={value}: the task is the command line\'s first argument, '
                         f'not a parameter; give {value} there instead')
    found = False
    for section in params.values():
        values = section['ros__parameters']
        if name in values:
            old = values[name]
            if isinstance(old, float) and isinstance(value, int):
                value = float(value)  # ROS parameters are typed: 1 would not set a double
            if isinstance(old, list) and isinstance(value, list) \
                    and any(isinstance(v, float) for v in old):  # a double array stays one
                try:
                    value = [float(v) for v in value]
                except (TypeError, ValueError):
                    pass  # refused with a clear line by the task's or the robot's validation
            values[name] = value
            found = True
    if not found and name in SIM_VIEW:  # what the simulator shows; not in the task files
        if isinstance(SIM_PARAMETERS[name][0], float) and isinstance(value, int) \
                and not isinstance(value, bool):
            value = float(value)  # a double parameter; anything else is refused (check_declared)
        params['mt_sim']['ros__parameters'][name] = value
        found = True
    if not found and name in EXECUTOR_VIEW:  # checked with the others (check_declared)
        params['mt_executor']['ros__parameters'][name] = value
        found = True
    if not found and name in SIM_ROBOT:  # validated with the whole robot in build_parameters
        params['mt_sim']['ros__parameters'][name] = value
        found = True
    if not found and name in PARAMETER_FIELDS:  # a learner setting the file leaves at default
        default = getattr(LearnerConfig(), name)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        params['mt_learner']['ros__parameters'][name] = value
        found = True
    if not found:
        known = sorted({k for s in params.values() for k in s['ros__parameters']}
                       | set(PARAMETER_FIELDS) | set(SIM_VIEW) | set(EXECUTOR_VIEW)
                       | set(SIM_ROBOT))
        raise SystemExit(f'unknown parameter {name!r} for this task; known: {", ".join(known)}')


def flat_parameters(params: dict) -> dict:
    """All sections merged into one dict, as the nodes see them (the pure loop reads this)."""
    flat = {}
    for key, section in params.items():
        if key != LAUNCHER:  # the launcher's choices, not the nodes' parameters
            flat.update(section['ros__parameters'])
    return flat


def run_parameters(config: pathlib.Path, task: str, **choices) -> dict:
    """The merged parameters a run of ``task`` with ``choices`` (`build_parameters`) gives
    its nodes: what the pure loop and the peer method run with."""
    return flat_parameters(build_parameters(config, task, **choices))


def nodes_parameter_file(run_dir: pathlib.Path, params: dict, namespace: str) -> pathlib.Path:
    """The parameter file the nodes read: params.yaml itself without a namespace; in one, a
    copy with the node sections named /NS/NODE (a section 'mt_sim' matches /mt_sim only)."""
    if not namespace:
        return run_dir / 'params.yaml'
    named = {('/**' if key == '/**' else f'{namespace}/{key}'): section
             for key, section in params.items() if key != LAUNCHER}
    path = run_dir / 'logs' / 'params-in-namespace.yaml'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(named, sort_keys=False))
    return path


def robot_parameters(config: pathlib.Path, task: str, *, sets=(), condition: str | None = None,
                     policy: pathlib.Path | None = None, controller: str = 'effort_controller',
                     joint_names: str | None = None, no_sim: bool = False,
                     state_timeout_ticks: int = 5, force: bool = False,
                     first_state_timeout: float | None = None) -> dict:
    """run_robot.py's parameter file (its options of the same names; ``force``: replay a
    policy learned for another robot): the task file's common parameters with the --set
    changes, and the sections of mt_sim (free running, one pendulum) and mt_robot, checked."""
    # the robot node's modules import rclpy: only the robot's command line needs them
    from mt_executor.robot_node import command_topic
    from mt_ros import topics
    params = read_task_file(config, task)
    for item in sets:
        name, sep, text = item.partition('=')
        if not sep or not name:
            raise SystemExit(f'--set expects NAME=VALUE, got {item!r}')
        known = [*params['/**']['ros__parameters'], *ROBOT_PARAMETERS]
        if name.strip() not in known:
            raise SystemExit(f'unknown task or robot parameter {name.strip()!r}; known: '
                             f'{", ".join(known)}')
        set_parameter(params, name.strip(), parse_value(text.strip()))
    check_declared(params)
    common = params['/**']['ros__parameters']
    try:
        made = make_task(task, **{k: v for k, v in common.items() if k in task_parameters(task)})
    except ValueError as error:
        raise SystemExit(f'bad task parameter: {error}') from None
    try:  # the robot exactly as the simulator will build it
        model = robot_from_parameters(made.robot, {**common, **params['mt_sim']['ros__parameters'],
                                                   'torque_limit': made.torque_limit})
    except ValueError as error:
        raise SystemExit(f'bad robot parameter: {error}') from None
    if condition and condition not in made.conditions:
        raise SystemExit(f'--condition {condition!r}: {task} has {", ".join(made.conditions)}')
    if policy:
        check_replay(made, model, policy, force)
    sim = dict(params['mt_sim']['ros__parameters'], mode='free_running', num_envs=1,
               joint_state_env=0, command_topic=command_topic(controller))
    if joint_names:
        names = [n.strip() for n in joint_names.split(',')]
        if len(names) != made.num_joints or not all(names):
            raise SystemExit(f'--joint-names needs {made.num_joints} name(s) for {task}, '
                             f'got {joint_names!r}')
        if not no_sim:
            raise SystemExit('--joint-names is for --no-sim: mt_sim names its joints itself')
    robot = {'policy_file': str(policy or ''), 'controller': controller,
             'condition': condition or '', 'rollout_dir': '.',
             'state_timeout_ticks': state_timeout_ticks,
             'reset_service': '' if no_sim else topics.RESET_ENVS}
    if joint_names:
        robot['joint_names'] = names
    if first_state_timeout is not None:
        robot['first_state_timeout'] = float(first_state_timeout)
    if model.has_limits:  # a fall is leaving them (no simulator reports it to mt_robot)
        robot['joint_lower'], robot['joint_upper'] = list(model.joint_lower), list(model.joint_upper)
    return {'/**': params['/**'], 'mt_sim': {'ros__parameters': sim},
            'mt_robot': {'ros__parameters': robot}}
