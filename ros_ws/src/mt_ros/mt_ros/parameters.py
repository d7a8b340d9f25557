"""Parameter declaration with a descriptor, as every node declares its parameters: once, in
its constructor, with a description and (for numbers) the allowed range, read-only unless
said otherwise."""
from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor


def descriptor(text: str, lower=None, upper=None, kind=None, read_only: bool = True,
               choices=()) -> ParameterDescriptor:
    """``kind`` int or float with both bounds: an inclusive range; ``choices``: the allowed
    strings, as a constraint shown by ``ros2 param describe``."""
    d = ParameterDescriptor(description=text, read_only=read_only)
    if choices:
        d.additional_constraints = f'one of: {", ".join(choices)}'
    elif kind is int and lower is not None and upper is not None:
        d.integer_range = [IntegerRange(from_value=int(lower), to_value=int(upper), step=1)]
    elif kind is float and lower is not None and upper is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lower),
                                                     to_value=float(upper), step=0.0)]
    return d


def kind_of(default):
    """int or float for a number default (a bool is neither), else None."""
    if isinstance(default, bool):
        return None
    return int if isinstance(default, int) else float if isinstance(default, float) else None


def declare(node, name: str, default, text: str, lower=None, upper=None,
            read_only: bool = True, choices=()):
    """``node.declare_parameter`` with `descriptor` (the range's type follows ``default``);
    returns the value."""
    return node.declare_parameter(name, default, descriptor(
        text, lower, upper, kind_of(default), read_only, choices)).value
