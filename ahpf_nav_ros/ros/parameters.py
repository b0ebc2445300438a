"""Parameter declaration helpers shared by the nodes.

Every parameter is declared with a description and, where numeric, its range, so that
``ros2 param describe`` documents it and rclpy itself rejects out-of-range values (from a
params file or ``-p name:=value`` at start-up, or ``ros2 param set`` later).
"""

import math

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter


class StartupError(RuntimeError):
    """A node cannot start: bad parameters or an unusable policy directory.

    ``main()`` logs the message once and exits non-zero.
    """


def declare(node, name, default, description, *, low=None, high=None, read_only=False,
            type_=None, constraints='', dynamic_typing=False):
    """Declare one parameter with its description and optional numeric range.

    Parameters
    ----------
    node : rclpy.node.Node
    name : str
    default : bool, int, float, str, list or None
        Its Python type fixes the parameter type. ``None`` declares a parameter without
        a default (its value is None unless overridden); ``type_`` then gives the type.
    description : str
        Shown by ``ros2 param describe``; include the unit.
    low, high : float or int, optional
        Inclusive range; both or neither. Enforced by rclpy on every set.
    read_only : bool
        True for parameters only read at start-up (changing them later would be ignored).
    type_ : rclpy.parameter.Parameter.Type, optional
        Needed only when ``default`` is None (an empty list cannot carry its type).
    constraints : str
        Extra constraints in words, for rules a range cannot express.
    dynamic_typing : bool
        Accept a value of any type (e.g. ``start: 3`` as well as ``start: nearest``,
        since ``-p start:=3`` arrives as an integer); the caller checks it.

    Returns
    -------
    The parameter's value after overrides.
    """
    descriptor = ParameterDescriptor(name=name, description=description,
                                     read_only=read_only, additional_constraints=constraints,
                                     dynamic_typing=dynamic_typing)
    if type_ is None:
        type_ = Parameter.Type.from_parameter_value(default)
    if not dynamic_typing:
        descriptor.type = type_.value
    if low is not None:
        if isinstance(default, int) and not isinstance(default, bool):
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                     step=0)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(low), to_value=float(high), step=0.0)]
    return node.declare_parameter(name, type_ if default is None else default,
                                  descriptor).value


def finite_triple(value, name):
    """Check a ``[x, y, yaw]`` double-array parameter and return it as a tuple.

    Raises
    ------
    StartupError
        If it does not have three finite entries.
    """
    value = list(value)
    if len(value) != 3 or not all(math.isfinite(v) for v in value):
        raise StartupError(f'parameter {name}: expected [x, y, yaw] with three finite '
                           f'numbers (metres, metres, radians), got {value}')
    return tuple(float(v) for v in value)


def one_of(value, name, choices):
    """Check a string parameter against its allowed values and return it."""
    if value not in choices:
        raise StartupError(f'parameter {name}: expected one of {", ".join(choices)}, '
                           f'got {value!r}')
    return value
