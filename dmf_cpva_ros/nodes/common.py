"""Shared node plumbing: environment, QoS, the Jazzy main() pattern, parameter checks."""
import importlib
import math
import os
import signal
import sys

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')

from rcl_interfaces.msg import ParameterDescriptor  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import (  # noqa
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from ..errors import DmfCpvaError  # noqa: E402


def coerce(name, value, default):
    """A parameter value converted to the type of its default, or a clear DmfCpvaError.
    (Parameters are declared with dynamic typing so that `-p rate:=2` is not refused for
    being an integer; the check is ours.)"""
    def fail(kind):
        raise DmfCpvaError(f'parameter {name} = {value!r}: expected {kind}')
    if isinstance(default, bool):
        if not isinstance(value, bool):
            fail('true or false')
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail('a number')
        return float(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(value) or int(value) != value:
            fail('an integer')
        return int(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            fail('a string')
        return value
    if isinstance(default, (list, tuple)):
        if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
            fail('a list')
        items = list(value)
        kind = type(default[0]) if default else str
        if kind is float:
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
                fail('a list of numbers')
            return [float(v) for v in items]
        if not all(isinstance(v, str) for v in items):
            fail('a list of strings')
        return items
    return value


class ParamNode(Node):
    """A Node whose parameters are declared once with a default that fixes their type."""

    def declare(self, name, default):
        self.__dict__.setdefault('_defaults', {})[name] = default
        self.declare_parameter(name, default, ParameterDescriptor(dynamic_typing=True))
        coerce(name, self.get_parameter(name).value, default)     # fail early, clearly

    def param(self, name):
        return coerce(name, self.get_parameter(name).value, self._defaults[name])

# Streams: reliable, deep history, so that a slow subscriber never loses a batch.
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
STATUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                        reliability=ReliabilityPolicy.RELIABLE)


def message_class(type_name):
    """'std_msgs/msg/Float64MultiArray' -> the Python message class."""
    try:
        pkg, kind, name = type_name.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        raise DmfCpvaError(f'message type {type_name!r} is not installed') from None


def default_config(name='driving_bifilar.yaml'):
    """A shipped config: from the installed share/ (colcon) or the source tree."""
    here = os.path.dirname(os.path.abspath(__file__))
    candidates = [os.path.join(here, '..', '..', 'config', name)]
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.insert(0, os.path.join(get_package_share_directory('dmf_cpva_ros'),
                                          'config', name))
    except Exception:   # noqa: BLE001 - not installed through colcon: use the source tree
        pass
    for c in candidates:
        if os.path.isfile(c):
            return os.path.abspath(c)
    return os.path.abspath(candidates[-1])


def qos_to_dicts(infos):
    """Offered QoS of the publishers (TopicEndpointInfo list) as rosbag2 v9 dictionaries."""
    def dur(d):
        ns = d.nanoseconds
        if ns >= 9223372036854775807 or ns < 0:
            return {'sec': 9223372036, 'nsec': 854775807}
        return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}

    def name(policy):
        text = policy.name.lower()
        return 'unknown' if text == 'unknown' else text

    out = []
    for info in infos:
        q = info.qos_profile
        out.append({
            'history': name(q.history), 'depth': int(q.depth),
            'reliability': name(q.reliability), 'durability': name(q.durability),
            'deadline': dur(q.deadline), 'lifespan': dur(q.lifespan),
            'liveliness': name(q.liveliness),
            'liveliness_lease_duration': dur(q.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(q.avoid_ros_namespace_conventions),
        })
    return out


def run_node(factory, args=None, doc=''):
    """The Jazzy main(): init, spin, clean shutdown on SIGINT / SIGTERM / external shutdown.
    Bad parameters or inputs end with one clear line and exit status 2."""
    argv = sys.argv[1:] if args is None else list(args)
    if '--help' in argv[:1] or '-h' in argv[:1]:
        exe = os.path.basename(sys.argv[0])
        print(f'usage: {exe} [--ros-args -p NAME:=VALUE ... | --params-file FILE]\n')
        print(doc.strip())
        return 0
    rclpy.init(args=args)
    node = None
    code = 0

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    try:
        node = factory()
        node.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except DmfCpvaError as err:
        print(f'{getattr(factory, "label", "dmf_cpva_ros")}: error: {err}', file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            try:
                node.close()
            except DmfCpvaError as err:
                print(f'error while closing: {err}', file=sys.stderr)
                code = code or 2
            node.destroy_node()
        rclpy.try_shutdown()
    return code
