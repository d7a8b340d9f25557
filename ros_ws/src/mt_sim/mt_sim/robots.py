"""Robot models of the paper: 1-link and 2-link swing-up pendulums, 2-link human-like balancer.

A robot is a planar serial chain of one or two rigid links on a fixed pivot, every joint
actuated. Geometry (shared by every module of ``mt_sim``):

- Joint angles in rad, 0 = upright (the goal). ``q1`` is the angle of link 1 from the
  upward vertical, ``q2`` the angle of link 2 *relative to link 1*. Positive angles tilt
  towards +x: a point at distance ``r`` along link 1 sits at ``x = r sin q1``,
  ``y = r cos q1`` (y up, pivot at the origin).
- Each link is a uniform rod: its centre of mass (COM) at the link centre and its inertia
  about the COM ``m l^2 / 12``. The paper puts each 2-link mass "at the center of the
  link"; a uniform rod has its COM there too and is the physical body closest to "a link
  of 1 m and 1 kg". The 1-link pendulum uses the same rod (COM at 0.5 m) so all three
  robots share one convention. Point masses are one override away: ``link_inertia=(0.0,)``
  (and ``link_com=(1.0,)`` for a mass at the tip).
- Pushes are horizontal impulses (+x) at a point on one link (``push_link``,
  ``push_offset`` from that link's proximal joint). See ``make_robot`` for the choices.

``RobotModel`` is frozen and validated on construction; ``make_robot(name, **overrides)``
builds the paper's robots and validates overrides, raising ``ValueError`` that says what is
allowed. ``robot_from_parameters(name, values)`` builds a robot from a task's (possibly
partial) parameters, ``ROBOT_PARAMETERS``: what the simulator node, the launcher, the
in-process loop and the optimal reference all use, so they simulate the same robot.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Mapping, Optional

import numpy as np

GRAVITY = 9.81  #: [m/s^2] gravitational acceleration

# 1-link swing-up pendulum (paper section 5.1.1).
PENDULUM1_LINK_LENGTH = 1.0  #: [m]
PENDULUM1_LINK_MASS = 1.0  #: [kg]
PENDULUM1_TORQUE_LIMIT = 10.0  #: [N m] generous default: 2x the largest gravity torque (4.9 N m)

# 2-link swing-up pendulum (paper section 5.1.2), both joints actuated.
PENDULUM2_LINK_LENGTH = 1.0  #: [m] each link
PENDULUM2_LINK_MASS = 1.0  #: [kg] each link
PENDULUM2_TORQUE_LIMIT = (40.0, 10.0)  #: [N m] generous: 2x the largest gravity torques (19.6, 4.9)

# 2-link human-like balancer (paper section 5.2): joint 1 = ankle, joint 2 = hip.
BALANCER2_LINK_LENGTH = 1.0  #: [m] each link (legs, upper body)
BALANCER2_LINK_MASS = 35.0  #: [kg] each link
BALANCER2_TORQUE_LIMIT = (70.0, 500.0)  #: [N m] (ankle, hip)
BALANCER2_JOINT_LOWER = (-0.8, -0.1)  #: [rad] (ankle, hip); leaving the range is a fall
BALANCER2_JOINT_UPPER = (0.4, 1.5)  #: [rad] (ankle, hip)
BALANCER2_PUSH_OFFSET = 0.5  #: [m] along the upper body from the hip: its COM, 1.5 m high upright

ROBOT_NAMES = ('pendulum1', 'pendulum2', 'balancer2')


@dataclass(frozen=True)
class RobotModel:
    """Parameters of a planar 1- or 2-link chain on a fixed pivot; all joints actuated.

    Sequences are tuples with one entry per link/joint (link 1 first). Units: m, kg,
    kg m^2, m/s^2, N m, rad. ``joint_lower``/``joint_upper`` of ``None`` mean no limits
    (continuous joints, never fallen); otherwise leaving ``[lower, upper]`` is a fall
    (the dynamics do not enforce the limits, ``dynamics.fallen`` reports them).
    """

    name: str
    joint_names: tuple  #: names for sensor_msgs/JointState, one per joint
    link_length: tuple  #: [m] joint-to-joint length of each link
    link_mass: tuple  #: [kg]
    link_com: tuple  #: [m] distance of each link's COM from its proximal joint
    link_inertia: tuple  #: [kg m^2] inertia of each link about its own COM
    torque_limit: tuple  #: [N m] symmetric limit |tau_j| <= torque_limit[j]
    gravity: float = GRAVITY  #: [m/s^2]
    joint_lower: Optional[tuple] = None  #: [rad] lower joint limits or None
    joint_upper: Optional[tuple] = None  #: [rad] upper joint limits or None
    push_link: int = -1  #: [-] index of the link a push acts on (-1 = last link)
    push_offset: float = 0.5  #: [m] where along push_link, from its proximal joint

    def __post_init__(self):
        n = len(self.link_length)
        if n not in (1, 2):
            raise ValueError(f'{self.name}: link_length must have 1 or 2 entries, got {n}')

        def as_tuple(field, positive=False, nonneg=False, allow_inf=False):
            value = getattr(self, field)
            if np.isscalar(value):
                value = (value,) * n
            try:
                value = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise ValueError(f'{self.name}: {field} must be {n} numbers, got {value!r}') from None
            if len(value) != n:
                raise ValueError(
                    f'{self.name}: {field} must have {n} entries (one per joint), got {len(value)}: {value}')
            for v in value:
                if math.isnan(v) or (math.isinf(v) and not allow_inf):
                    raise ValueError(f'{self.name}: {field} must be finite, got {value}')
                if positive and not v > 0.0:
                    raise ValueError(f'{self.name}: {field} must be > 0, got {value}')
                if nonneg and not v >= 0.0:
                    raise ValueError(f'{self.name}: {field} must be >= 0, got {value}')
            object.__setattr__(self, field, value)
            return value

        names = tuple(str(s) for s in self.joint_names)
        if len(names) != n or len(set(names)) != n or not all(names):
            raise ValueError(f'{self.name}: joint_names must be {n} distinct non-empty names, got {names}')
        object.__setattr__(self, 'joint_names', names)
        length = as_tuple('link_length', positive=True)
        as_tuple('link_mass', positive=True)
        com = as_tuple('link_com', nonneg=True)
        as_tuple('link_inertia', nonneg=True)
        as_tuple('torque_limit', positive=True, allow_inf=True)
        for c, l in zip(com, length):
            if c > l:
                raise ValueError(f'{self.name}: link_com must lie on the link, in [0, link_length]; got {com}')
        gravity = float(self.gravity)
        if not (math.isfinite(gravity) and gravity >= 0.0):
            raise ValueError(f'{self.name}: gravity must be finite and >= 0 m/s^2, got {self.gravity}')
        object.__setattr__(self, 'gravity', gravity)
        if (self.joint_lower is None) != (self.joint_upper is None):
            raise ValueError(f'{self.name}: give both joint_lower and joint_upper, or neither')
        if self.joint_lower is not None:
            lower = as_tuple('joint_lower', allow_inf=True)
            upper = as_tuple('joint_upper', allow_inf=True)
            if not all(lo < up for lo, up in zip(lower, upper)):
                raise ValueError(f'{self.name}: need joint_lower < joint_upper, got {lower} and {upper}')
        push_link = int(self.push_link)
        if not -n <= push_link < n:
            raise ValueError(f'{self.name}: push_link must be in [{-n}, {n - 1}], got {self.push_link}')
        push_link %= n
        object.__setattr__(self, 'push_link', push_link)
        offset = float(self.push_offset)
        if not 0.0 <= offset <= length[push_link]:
            raise ValueError(
                f'{self.name}: push_offset must be in [0, {length[push_link]}] m (on link {push_link}), '
                f'got {self.push_offset}')
        object.__setattr__(self, 'push_offset', offset)

    @property
    def num_joints(self) -> int:
        """[-] n, number of links = number of actuated joints."""
        return len(self.link_length)

    @property
    def state_dim(self) -> int:
        """[-] 2n, length of a state row [q1..qn, dq1..dqn]."""
        return 2 * self.num_joints

    @property
    def has_limits(self) -> bool:
        return self.joint_lower is not None

    @cached_property
    def torque_limit_array(self) -> np.ndarray:
        """[N m] torque_limit as a read-only (n,) array, for clipping."""
        a = np.array(self.torque_limit, dtype=float)
        a.setflags(write=False)
        return a


def _uniform_rods(name, joint_names, length, mass, torque_limit, **extra) -> RobotModel:
    n = len(joint_names)
    return RobotModel(
        name=name, joint_names=joint_names,
        link_length=(length,) * n, link_mass=(mass,) * n, link_com=(length / 2.0,) * n,
        link_inertia=(mass * length ** 2 / 12.0,) * n, torque_limit=torque_limit, **extra)


def make_robot(name: str, **overrides) -> RobotModel:
    """Build one of the paper's robots, optionally with some fields replaced.

    - ``'pendulum1'``: one uniform rod, 1 m, 1 kg (COM at 0.5 m), no friction, no joint
      limits; push at the COM.
    - ``'pendulum2'``: two uniform rods, 1 m and 1 kg each, mass centred on each link,
      both joints actuated, no limits; push at the COM of link 2.
    - ``'balancer2'``: ankle (joint 1) and hip (joint 2); legs and upper body uniform rods
      of 1 m and 35 kg; ankle within [-0.8, 0.4] rad and +-70 N m, hip within [-0.1, 1.5]
      rad and +-500 N m. A push acts horizontally at the COM of the upper body (1.5 m high
      when upright). Why there: with the body held straight, the ankle torque limit can
      recover a push at height h = 1.5 m of up to about 17 N s (linearised capture bound
      ``F h <= tau_max / sqrt(m g h_c / I)`` with total mass m = 70 kg, COM height
      h_c = 1 m, inertia about the ankle I = 93.3 kg m^2), which is the paper's boundary
      (17.5 N s, after Atkeson & Stephens 2007) between the ankle strategy
      (F = 10, 15 N s) and the ankle-hip strategy (F = 20, 25 N s). At the hip (1 m) the
      bound would be about 26 N s and every push of the paper could be recovered with
      the ankle alone.

    The swing-up robots' torque limits are generous defaults (twice the largest static
    gravity torque at each joint); tasks override them, e.g.
    ``make_robot('pendulum2', torque_limit=(20.0, 20.0))``. A scalar is broadcast to all
    joints. Any field of ``RobotModel`` except ``name`` can be overridden; unknown names
    and invalid values raise ``ValueError``.
    """
    if name == 'pendulum1':
        model = _uniform_rods('pendulum1', ('joint1',), PENDULUM1_LINK_LENGTH, PENDULUM1_LINK_MASS,
                              (PENDULUM1_TORQUE_LIMIT,), push_offset=PENDULUM1_LINK_LENGTH / 2.0)
    elif name == 'pendulum2':
        model = _uniform_rods('pendulum2', ('joint1', 'joint2'), PENDULUM2_LINK_LENGTH,
                              PENDULUM2_LINK_MASS, PENDULUM2_TORQUE_LIMIT,
                              push_offset=PENDULUM2_LINK_LENGTH / 2.0)
    elif name == 'balancer2':
        model = _uniform_rods('balancer2', ('ankle', 'hip'), BALANCER2_LINK_LENGTH,
                              BALANCER2_LINK_MASS, BALANCER2_TORQUE_LIMIT,
                              joint_lower=BALANCER2_JOINT_LOWER, joint_upper=BALANCER2_JOINT_UPPER,
                              push_link=1, push_offset=BALANCER2_PUSH_OFFSET)
    else:
        raise ValueError(f'unknown robot {name!r}; choose one of {", ".join(ROBOT_NAMES)}')
    if not overrides:
        return model
    allowed = sorted(f.name for f in dataclasses.fields(RobotModel) if f.name != 'name')
    unknown = sorted(set(overrides) - set(allowed))
    if unknown:
        raise ValueError(f'{name}: unknown override(s) {unknown}; allowed: {", ".join(allowed)}')
    return dataclasses.replace(model, **overrides)


#: The robot parameters a task file or ``--set`` may give, with their descriptions: one value
#: per joint (link 1 first); unset = the robot's default. ``torque_limit`` is a task
#: parameter as well (the executor clips to it); the rest are the simulator's.
ROBOT_PARAMETERS = {
    'link_length': '[m] joint-to-joint length of each link',
    'link_mass': '[kg] mass of each link',
    'link_com': '[m] distance of each link\'s centre of mass from its proximal joint; '
                'unset: half the link length (a uniform rod, also when link_length is set)',
    'link_inertia': '[kg m^2] inertia of each link about its centre of mass; unset: m l^2 / 12 '
                    'of the link\'s mass and length (a uniform rod, also when link_mass or '
                    'link_length is set)',
    'torque_limit': '[N m] symmetric torque limit of each joint',
    'joint_lower': '[rad] lower joint limits, leaving them is a fall (robots with limits: '
                   'balancer2)',
    'joint_upper': '[rad] upper joint limits (robots with limits: balancer2)',
}


def robot_from_parameters(name: str, values: Mapping) -> RobotModel:
    """Robot ``name`` with the ``ROBOT_PARAMETERS`` found in ``values`` (a task's or a
    node's parameter dict; other keys are ignored; a missing, None or empty entry keeps the
    robot's default; a single number is broadcast to every joint).

    The robots are uniform rods, so what follows from the rod follows a changed rod: unless
    given, ``link_com`` is l/2 and ``link_inertia`` m l^2 / 12 of the (possibly changed)
    length and mass, not the default robot's stale values; a push acts at the COM of its
    link, as in ``make_robot``. Raises ``ValueError`` naming the parameter and what is allowed.
    """
    default = make_robot(name)
    n = default.num_joints
    given = {}
    for key in ROBOT_PARAMETERS:
        value = values.get(key)
        if value is None or (not np.isscalar(value) and len(value) == 0):
            continue
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = (value,) * n
        try:
            value = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f'{name}: {key} must be {n} number(s), one per joint, got '
                             f'{value!r}') from None
        if len(value) != n:
            raise ValueError(f'{name}: {key} must have {n} entries (one per joint: '
                             f'{", ".join(default.joint_names)}), got {len(value)}: {list(value)}')
        given[key] = value
    if not default.has_limits and given.keys() & {'joint_lower', 'joint_upper'}:
        raise ValueError(f'{name} has continuous joints (no limits, it cannot fall); '
                         'joint_lower and joint_upper apply to balancer2')
    length = given.get('link_length', default.link_length)
    mass = given.get('link_mass', default.link_mass)
    com = given.get('link_com', tuple(l / 2.0 for l in length))
    inertia = given.get('link_inertia', tuple(m * l ** 2 / 12.0 for m, l in zip(mass, length)))
    return dataclasses.replace(
        default, link_length=length, link_mass=mass, link_com=com, link_inertia=inertia,
        torque_limit=given.get('torque_limit', default.torque_limit),
        joint_lower=given.get('joint_lower', default.joint_lower),
        joint_upper=given.get('joint_upper', default.joint_upper),
        push_offset=com[default.push_link])


def joint_positions(q, link_length) -> tuple[list[float], list[float]]:
    """(xs, ys) [m] of the pivot, every joint after it and the tip for the joint angles ``q``
    [rad] of one robot (the module's geometry: 0 = upright, positive towards +x, y up, each
    angle relative to the link before). What the markers and the animations draw."""
    xs, ys, angle = [0.0], [0.0], 0.0
    for qj, length in zip(q, link_length):
        angle += float(qj)
        xs.append(xs[-1] + length * math.sin(angle))
        ys.append(ys[-1] + length * math.cos(angle))
    return xs, ys
