"""rclpy glue every node shares: parameter descriptors and declaration, message classes by name,
the main loop."""

import importlib
import sys

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.parameter import Parameter


class UnknownMessageType(LookupError):
    pass


def float_param(lo: float, hi: float, text: str, *, read_only: bool = False) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, read_only=read_only, floating_point_range=[
        FloatingPointRange(from_value=float(lo), to_value=float(hi))])


def int_param(lo: int, hi: int, text: str, *, read_only: bool = False) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, read_only=read_only,
                               integer_range=[IntegerRange(from_value=lo, to_value=hi)])


def text_param(text: str, *, read_only: bool = True, **kw) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, read_only=read_only, **kw)


def declare_parameters(node, parameters: dict) -> dict:
    """Declares every ``name: (default, descriptor)`` of ``parameters`` on ``node`` (a default may
    be a ``Parameter.Type``: declared by type alone); returns their values by name, overrides
    applied."""
    for name, (default, descriptor) in parameters.items():
        node.declare_parameter(name, default, descriptor)
    return {name: node.get_parameter_or(name, Parameter(name, value=[])).value for name in parameters}


def message_class(msgtype: str):
    """'sensor_msgs/msg/Image' -> sensor_msgs.msg.Image (raises UnknownMessageType)."""
    package, _, name = msgtype.rpartition('/')
    try:
        if not package.endswith('/msg') or not name:
            raise ValueError(msgtype)
        return getattr(importlib.import_module(package.replace('/', '.')), name)
    except (ImportError, AttributeError, ValueError) as err:
        raise UnknownMessageType(f'message type {msgtype!r} is not installed here') from err


def spin(make_node, args=None, *, done=None, errors: tuple = (), name: str = 'node') -> int:
    """A node's main(): init, spin until Ctrl-C or shutdown, always destroy the node; the exit code.

    With ``done`` (node -> bool) the node also ends when it says so, with code 1 if it set an
    ``error``; an exception of ``errors`` raised while the node is made or spun is printed as
    ``name: error: ...`` and gives code 1."""
    rclpy.init(args=args)
    node, code = None, 0
    try:
        node = make_node()
        if done is None:
            rclpy.spin(node)
        else:
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            while rclpy.ok() and not done(node):
                executor.spin_once(timeout_sec=0.1)
            code = 1 if getattr(node, 'error', None) is not None else 0
    except errors as err:
        print(f'{name}: error: {err}', file=sys.stderr)
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # Ctrl-C shut the context down while a callback ran, and its publish failed: a clean stop
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
