"""The simulator node's parameters: their defaults, descriptions and ranges, and the batch
they ask for (no rclpy).

Read-only unless noted; from a task's parameter file: ``robot`` (pendulum1 | pendulum2 |
balancer2), ``num_envs``, ``control_period`` [s], ``substeps``, ``mode``
(`mt_sim.stepping`), the robot's ``torque_limit`` [N m], ``link_length`` [m], ``link_mass``
[kg], ``link_com`` [m], ``link_inertia`` [kg m^2], ``joint_lower``/``joint_upper`` [rad] (one
value per joint each, unset/empty = robot default; an unset COM and inertia follow a changed
length and mass as a uniform rod's: `mt_sim.robots.robot_from_parameters`),
``initial_position`` [rad] (n or B*n values; unset/empty = upright), ``republish_period`` [s]
(0 = never), ``joint_state_env`` (may be changed at run time), ``marker_rate`` [Hz],
``command_topic`` (free-running ``Float64MultiArray`` torques, see `mt_sim.stepping`). No
seed: the simulator has no randomness.
"""
from __future__ import annotations

from mt_sim import dynamics as dyn
from mt_sim.batch import BatchSim
from mt_sim.robots import ROBOT_NAMES, ROBOT_PARAMETERS, robot_from_parameters
from mt_sim.stepping import MODES

__all__ = ['MAX_ENVS', 'SIM_PARAMETERS', 'sim_from_parameters']

MAX_ENVS = 100000  #: [-] upper end of the num_envs range

#: name -> (default, description, lower, upper), in the order the node declares them; a
#: default of None is a list of numbers that may stay unset. ``joint_state_env``'s upper
#: end is the last environment, num_envs - 1.
SIM_PARAMETERS = {
    'robot': ('pendulum2', f'robot model: one of {", ".join(ROBOT_NAMES)}', None, None),
    'num_envs': (1, '[-] B, environments simulated together', 1, MAX_ENVS),
    'control_period': (dyn.CONTROL_PERIOD, '[s] simulated time between two states (one '
                       'command per period)', 1e-4, 1.0),
    'substeps': (dyn.DEFAULT_SUBSTEPS, '[-] RK4 steps per control period', 1, 1000),
    'mode': ('lockstep', f'stepping: {" | ".join(MODES)}', None, None),
    # the robot: one value per joint each (mt_sim.robots.robot_from_parameters)
    **{name: (None, text if 'unset' in text else f'{text}; unset or empty = the robot default',
              None, None) for name, text in ROBOT_PARAMETERS.items()},
    'initial_position': (None, '[rad] start angles: n (every env) or B*n values; unset or '
                         'empty = upright', None, None),
    'republish_period': (0.5, '[s] lockstep: publish the current state again after this long '
                         'without a command (0 = never)', 0.0, 60.0),
    'joint_state_env': (0, '[-] environment shown on /joint_states and /mt/markers '
                        '(run_graph.py: the first greedy one)', 0, None),
    'marker_rate': (20.0, '[Hz] how often /mt/markers shows the links (only while someone '
                    'subscribes; 0 = never)', 0.0, 1000.0),
    'command_topic': ('', 'free_running, one env: also take std_msgs/Float64MultiArray '
                      'torques on this topic (a ros2_control forward effort controller\'s '
                      '<controller>/commands); empty: none', None, None),
}


def sim_from_parameters(values: dict) -> BatchSim:
    """The batch the parameter ``values`` ask for; ValueError saying which one is wrong."""
    robot, mode, num_envs = values['robot'], values['mode'], values['num_envs']
    if robot not in ROBOT_NAMES:
        raise ValueError(f"parameter 'robot' is {robot!r}; allowed: {', '.join(ROBOT_NAMES)}")
    if mode not in MODES:
        raise ValueError(f"parameter 'mode' is {mode!r}; allowed: {', '.join(MODES)}")
    try:
        model = robot_from_parameters(robot, values)
    except ValueError as error:
        raise ValueError(f'robot parameter refused: {error}') from None
    try:
        sim = BatchSim(model, num_envs, values['control_period'], values['substeps'],
                       initial_position=values['initial_position'])
    except ValueError as error:
        raise ValueError(f"parameter refused: {error}") from None
    if values['command_topic'] and (mode != 'free_running' or num_envs != 1):
        raise ValueError(f"parameter 'command_topic' needs mode free_running and num_envs 1 "
                         f"(one robot in real time), got {mode} and {num_envs}")
    return sim
