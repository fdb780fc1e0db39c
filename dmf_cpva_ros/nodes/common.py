"""Shared node plumbing: environment, QoS, the Jazzy main() pattern, parameter checks."""
import contextlib
import importlib
import math
import os
import signal
import sys
import time

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')

from rcl_interfaces.msg import ParameterDescriptor  # noqa: E402
import rclpy  # noqa: E402
import rclpy.exceptions  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import (  # noqa
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from ..errors import DmfCpvaError, did_you_mean  # noqa: E402
from .entry import limit_text  # noqa: E402


def coerce(name, value, default):
    """A parameter value converted to the type of its default, or a clear DmfCpvaError.
    (Parameters are declared with dynamic typing so that `-p rate:=2` is not refused for
    being an integer; the check is ours.)"""
    def fail(kind):
        raise DmfCpvaError(f'parameter {name} = {value!r}: expected {kind}')
    if value is None:                   # `-p orders:=[]`: ROS cannot type an empty list
        example = f'like {default!r}'
        if isinstance(default, list) and default and not any(default):   # [''] = every topic
            example = 'like [/dmf/speeds], or leave it out for its default'
        raise DmfCpvaError(f'parameter {name}: no value (an empty list?); expected '
                           f'{"a non-empty list" if isinstance(default, list) else "a value"}'
                           f' {example}')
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
        if not -2 ** 63 <= value < 2 ** 63:    # -1e308 was taken for its 309-digit integer
            fail("an integer of ROS's 64 bits")
        return int(value)
    if isinstance(default, str):
        if isinstance(value, (bool, int, float)):     # -p output:=20261224 is a YAML integer
            kind = 'true or false' if isinstance(value, bool) else 'a number'
            text = str(value).lower() if isinstance(value, bool) else str(value)
            fail(f"a string; ROS read the value as {kind}: quote it as YAML text, "
                 f"-p {name}:=\"'{text}'\" (in a params file {name}: '{text}')")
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


_KEPT_EXECUTORS = []       # EventsExecutors, never destroyed (see ParamNode.stop_executor)


class QuietExecutor(SingleThreadedExecutor):
    """rclpy's SingleThreadedExecutor, whose construction a signal may cut short: the signal
    shuts the context down, the executor's guard condition then cannot be created, and the
    half-built executor's ``__del__`` (reading ``_sigint_gc``, not set yet) printed an
    "Exception ignored ... AttributeError" traceback at exit although the node stopped
    cleanly.  With the attribute's default here there is nothing to destroy."""

    _sigint_gc = None


class ParamNode(Node):
    """A Node whose parameters come from its module's ``PARAMETERS`` table: each typed by its
    default, with a description, a range (``ros2 param describe`` shows them) and read_only
    where it cannot change while running.  Overrides the node does not have are refused."""

    PARAMETERS = {}
    # The streaming nodes (simulator, tracker) run on rclpy's compiled EventsExecutor: the
    # Python SingleThreadedExecutor rebuilds its wait set from every entity (parameter
    # services, event handlers, timers) on each spin_once, about 0.3 ms of CPU per call here,
    # once per batch or message; the EventsExecutor costs about 0.03 ms.
    # DMF_CPVA_EXECUTOR=single selects the Python executor for every node (a comparison).
    EVENTS_EXECUTOR = False

    def __init__(self, name, **kw):
        import warnings

        from rclpy.exceptions import InvalidParameterTypeException, ParameterUninitializedException
        with warnings.catch_warnings():      # a signal during the node's creation: rclpy
            warnings.filterwarnings(          # warns while it unwinds; the exit says enough
                'ignore', 'Failed to fini rosout publisher', RuntimeWarning)
            guard_clock_source()
            try:
                super().__init__(name, **kw)
            except InvalidParameterTypeException as err:
                # rclpy's own parameters (use_sim_time, start_type_description_service)
                # given a value of another type, -p use_sim_time:=1: it was 'internal error:
                # InvalidParameterTypeException ...', status 1
                import re
                found = re.search(r"parameter '([^']*)' to '(.*)' of type '\w+', expecting "
                                  r"type '(?:Type\.)?(\w+)'", str(err))
                if found is None:
                    raise DmfCpvaError(f'a parameter: {err}') from None
                pname, value, kind = found.groups()
                over = getattr(self, '_parameter_overrides', {}).get(pname)
                value = over.value if over is not None else value
                kind = {'BOOL': 'true or false'}.get(kind, f'a value of type {kind.lower()}')
                raise DmfCpvaError(f'parameter {pname} = {value!r}: expected {kind}') \
                    from None
            except ParameterUninitializedException as err:
                # -p use_sim_time:=[] (rcl: an empty list, no type): rclpy's own boolean
                # parameters read back unset; it was 'internal error:
                # ParameterUninitializedException ...', status 1
                import re
                found = re.search(r"parameter '([^']*)'", str(err))
                pname = found.group(1) if found else str(err)
                raise DmfCpvaError(f'parameter {pname}: no value (an empty list?); expected '
                                   f'true or false') from None
        type(self).instance = self          # run_node closes it even if __init__ is cut short
        # an executor of its own: the global one is reset when a signal shuts the context
        # down, and re-creating it on a dead context fails noisily
        self._events = (self.EVENTS_EXECUTOR and
                        os.environ.get('DMF_CPVA_EXECUTOR', 'events') != 'single')
        if self._events:
            try:
                from rclpy.experimental.events_executor import EventsExecutor
            except ImportError:     # rclpy of Jazzy before 7.1.4 (2025-04) has none
                self._events = False
                self.get_logger().info('this rclpy has no EventsExecutor (Jazzy before '
                                       'rclpy 7.1.4): running on the Python executor')
        if self._events:
            self._own_executor = EventsExecutor(context=self.context)
        else:
            self._own_executor = QuietExecutor(context=self.context)
        self._own_executor.add_node(self)
        self.add_pre_set_parameters_callback(self._typed_like_defaults)

    def _typed_like_defaults(self, params):
        """Pre-set callback: ``ros2 param set /powertrain_sim rpm 3000`` sends an integer
        for a double parameter (and ``2.0`` for an integer one): converted to the declared
        type, as the ``-p`` overrides are, instead of refused for its type."""
        from rclpy.parameter import Parameter
        out = []
        for p in params:
            default = getattr(self, '_defaults', {}).get(p.name)
            kind = type(default[0]) if isinstance(default, list) and default else type(default)
            value = p.value
            if kind is float and p.type_ == Parameter.Type.INTEGER:
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(value))
            elif kind is float and p.type_ == Parameter.Type.INTEGER_ARRAY:
                p = Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in value])
            elif kind is int and p.type_ == Parameter.Type.DOUBLE and \
                    math.isfinite(value) and int(value) == value:
                p = Parameter(p.name, Parameter.Type.INTEGER, int(value))
            out.append(p)
        return out

    def check_alive(self):
        """After a long step of start-up (building a model, loading kernels): raise
        ExternalShutdownException if a signal has shut the context down meanwhile, so that
        the node stops there instead of logging into a dead context ("Failed to publish log
        message to rosout") and creating entities on it."""
        if not self.context.ok():
            raise ExternalShutdownException()

    @contextlib.contextmanager
    def compiling(self, what, cold):
        """A block that loads compiled kernels, building them when ``cold`` (a first run on
        this machine: said).  A signal shuts the context down at once, but nothing looked at
        it until every build (four, up to a minute here) had ended: a Ctrl-C took effect 39 -
        51 s later, and the node then ended without a word.  Now a thread says within a
        second that the node stops once the build under way has ended (numba's compiler
        cannot be cut), no further build starts (aot.while_building), and the node says it
        stopped while compiling."""
        import threading

        from .. import aot
        done = threading.Event()

        def acknowledge():
            while not done.wait(0.1):
                if not self.context.ok():
                    print(f'{self.label}: stopping once the kernel being built for the '
                          f'{what} is compiled (first run only; it cannot be cut) ...',
                          file=sys.stderr, flush=True)
                    return
        if cold:
            self.get_logger().info(f'compiling the {what} (first run only) ...')
            threading.Thread(target=acknowledge, name='compile-ack', daemon=True).start()
        try:
            with aot.while_building(self.check_alive):
                yield
            self.check_alive()
        except ExternalShutdownException:
            if cold:
                print(f'{self.label}: stopped by a signal while compiling the {what} (the '
                      f'kernels built so far are kept; the next run builds the rest)',
                      file=sys.stderr, flush=True)
            raise
        finally:
            done.set()

    def spin_once(self, timeout_sec=None):
        """Handle one callback or wait up to ``timeout_sec``; raises ExternalShutdownException
        once the context is shut down (SIGINT, SIGTERM), and what a callback raised."""
        self._own_executor.spin_once(timeout_sec=timeout_sec)
        if self._events:
            err = self.__dict__.pop('_callback_error', None)
            if not self.context.ok():
                raise ExternalShutdownException()    # what the Python executor raises
            if err is not None:
                raise err

    def guarded(self, callback):
        """``callback`` as the node's executor should run it.  The compiled EventsExecutor
        logs what a callback raises (as FATAL, with a stack) and goes on; here the exception
        is kept and raised from :meth:`spin_once`, as the Python executor does, and one raised
        because a signal shut the context down under the callback (a publish on a dead
        context) is dropped: the shutdown itself ends the loop."""
        if not self._events:
            return callback

        def run(*args):
            try:
                callback(*args)
            except Exception as err:  # noqa: BLE001 - handed to spin_once
                if self.context.ok():
                    self.__dict__.setdefault('_callback_error', err)
        return run

    def stop_executor(self):
        """Shut the node's executor down.  The compiled EventsExecutor is then kept, never
        destroyed: its destructor aborts the process ("Destroying callback manager with
        callbacks remaining") when a signal has shut the context down under it, so a node
        running on it leaves through ``os._exit`` once its outputs are complete (run_node)."""
        executor = self.__dict__.pop('_own_executor', None)
        if executor is None:
            return
        if self._events:
            _KEPT_EXECUTORS.append(executor)
            try:
                executor.remove_node(self)
            except Exception:  # noqa: BLE001 - already torn down with the context
                pass
        try:
            executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001
            pass

    # the graph looked at once a second for the first 10 s (discovery takes a moment), then
    # every 10 s: a namesake started later (or slowly, on a busy machine) is found too
    NAMESAKE_FAST = 10
    NAMESAKE_SLOW = 10

    def watch_namesakes(self):
        """Warn once if another node of this node's full name is in the graph (a second
        order_tracker started without -r __node:= or a namespace): ROS runs both, and
        ``ros2 param set /order_tracker`` then reaches either, their log lines and
        diagnostics look like one node's.  rcl itself says nothing (only ``ros2 node list``
        warns)."""
        self._namesake_checks = 0
        self._namesake_timer = steady_timer(self, 1.0, self.guarded(self._check_namesakes))

    def _check_namesakes(self):
        self._namesake_checks += 1
        k = self._namesake_checks
        if k > self.NAMESAKE_FAST and k % self.NAMESAKE_SLOW:
            return
        me = self.get_fully_qualified_name()
        same = sum(1 for name, ns in self.get_node_names_and_namespaces()
                   if ns.rstrip('/') + '/' + name == me)
        if same > 1:
            self._namesake_timer.cancel()
            self.get_logger().warning(
                f'{same} nodes named {me} in this domain (another one running, or one '
                f'killed moments ago that DDS still lists): parameter requests (ros2 param) '
                f"reach either one and their logs and diagnostics read as one node's; give "
                f'each its own name (-r __node:=NAME) or namespace (-r __ns:=/car2)')

    def declare_all(self, checks=None):
        """Declare every parameter of ``PARAMETERS``; ``checks`` maps a name to
        ``(predicate, expected)`` for a clear message on a refused value."""
        self._defaults = {}
        self._checks = dict(checks or {})
        for name, spec in self.PARAMETERS.items():
            default, text, limits, read_only = (tuple(spec) + (None, False))[:4]
            if name == 'config' and not default:
                default = default_config()
            self._declare(name, default, text, limits, read_only)
        # a misspelt parameter before any work; the QoS overrides once the node has made its
        # publishers and subscriptions (run_node checks again after the node's construction)
        self.check_overrides(qos_too=False)
        self._check_qos_depths()

    # the values of the policies rclpy maps (case-insensitive) to one DDS can take: its
    # enums' UNKNOWN member passed on to rmw printed rcutils' error-state dump
    QOS_VALUES = {'history': ('keep_last', 'keep_all', 'system_default'),
                  'reliability': ('reliable', 'best_effort', 'best_available',
                                  'system_default')}

    def _check_qos_depths(self):
        """``qos_overrides.TOPIC.publisher.depth`` as DDS can take it, in [1, 2^31 - 1]: rclpy
        passed -5 on (rcutils' multi-line error-state dump, then the failure), took 0 as the
        system default after a UserWarning, and 3e9 was a pybind signature error.  History
        and reliability likewise, before the node's work (a first run compiles for a
        minute): ``unknown`` was that dump too, ``bogus`` refused only once the model was
        built."""
        import re
        for name, over in self._parameter_overrides.items():
            m = re.fullmatch(r'qos_overrides\..+\.(publisher|subscription)\.(history|'
                             r'reliability)', name)
            if m is not None:
                value, valid = over.value, self.QOS_VALUES[m.group(2)]
                if not isinstance(value, str) or value.lower() not in valid:
                    raise DmfCpvaError(f'parameter {name} = {value!r}: expected '
                                       f'{", ".join(valid[:-1])} or {valid[-1]}')
                continue
            if not re.fullmatch(r'qos_overrides\..+\.(publisher|subscription)\.depth', name):
                continue
            value = over.value
            if isinstance(value, bool) or not isinstance(value, int) or \
                    not 1 <= value <= 2 ** 31 - 1:
                raise DmfCpvaError(f'parameter {name} = {value!r}: expected a history depth, '
                                   f'an integer in [1, 2147483647]')

    def declare(self, name, default, text='', limits=None, read_only=False):
        """Declare one parameter outside ``PARAMETERS`` (same typing and checks)."""
        self.__dict__.setdefault('_defaults', {})
        self.__dict__.setdefault('_checks', {})
        self._declare(name, default, text, limits, read_only)

    def _declare(self, name, default, text, limits, read_only):
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange
        from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
        from rclpy.parameter import Parameter
        self._defaults[name] = default
        ptype = Parameter.Type.from_parameter_value(default)
        desc = ParameterDescriptor(name=name, type=ptype.value, description=text,
                                   read_only=bool(read_only))
        if limits is not None and isinstance(default, bool) is False:
            lo, hi = limits
            if isinstance(default, float) or (isinstance(default, list) and default and
                                              isinstance(default[0], float)):
                desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                                to_value=float(hi), step=0.0)]
            elif isinstance(default, int):
                desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi),
                                                   step=1)]
        # `-p rate:=2` is an integer for a double parameter: accept it as ROS users expect
        over = self._parameter_overrides.get(name)
        if over is not None:
            value = coerce(name, over.value, default)
            self._check(name, value)
            self._parameter_overrides[name] = Parameter(name, ptype, value)
        try:
            self.declare_parameter(name, default, desc)
        except (InvalidParameterTypeException, InvalidParameterValueException) as err:
            if limits is not None and over is not None:
                raise DmfCpvaError(f'parameter {name} = {over.value!r}: expected a value in '
                                   f'[{limit_text(limits[0])}, {limit_text(limits[1])}]') from None
            raise DmfCpvaError(f'parameter {name}: {err}') from None

    def _check(self, name, value):
        if name in self._checks:
            ok, expect = self._checks[name]
            try:
                good = not isinstance(value, bool) and ok(value)
            except TypeError:
                good = False
            if not good:
                raise DmfCpvaError(f'parameter {name} = {value!r}: expected {expect}')
        elif name in self.PARAMETERS:
            limits = (tuple(self.PARAMETERS[name]) + (None,))[2]
            values = value if isinstance(value, list) else [value]
            if limits is not None and not isinstance(value, (bool, str)) and \
                    not all(limits[0] <= v <= limits[1] for v in values):
                raise DmfCpvaError(f'parameter {name} = {value!r}: expected a value in '
                                   f'[{limit_text(limits[0])}, {limit_text(limits[1])}]')

    def check_overrides(self, qos_too=True):
        """Refuse ``-p NAME:=...`` for a parameter this node does not have (``qos_too``: a
        QoS override of a topic or policy it does not offer one for included; it was ignored
        without a word)."""
        known = set(self._defaults) | {'use_sim_time', 'start_type_description_service'}
        qos = {n for n in self._parameters if n.startswith('qos_overrides.')}
        if not qos_too:
            # before any work (a first run compiles for a minute): what a QoS override can
            # name at all, and the topics a node knows it will make
            self._check_qos_names()
        for name in self._parameter_overrides:
            if name in known or name in qos:
                continue
            if self._shared_elsewhere(name):
                continue
            if name.startswith('qos_overrides.'):
                if not qos_too:
                    continue
                if self._shared_only(name):
                    # a shared section's override of an entity this node does not make (the
                    # tracker's subscription in a file for the simulator too): ignored, as
                    # ROS ignores it (both nodes refused such a file)
                    self.get_logger().info(
                        f'{ARG_SOURCES["shared"][name]}: ignoring {name} of its shared '
                        f'section ({self.get_name()} makes no such publisher or subscription)')
                    continue
                hint = did_you_mean(name, sorted(qos)) + (
                    f' ({self.get_name()} takes QoS overrides of history, depth and '
                    f'reliability for {", ".join(sorted({q.split(".")[1] for q in qos}))})'
                    if qos else f' ({self.get_name()} takes no QoS overrides)')
                raise DmfCpvaError(f'unknown QoS override {name!r}{hint}')
            hint = did_you_mean(name, sorted(known))
            raise DmfCpvaError(f'unknown parameter {name!r} for {self.get_name()}{hint} '
                               f'(see --help)')

    # the policies QoSOverridingOptions.with_default_policies() declares
    QOS_POLICIES = ('history', 'depth', 'reliability')

    def early_qos_topics(self):
        """{'publisher' | 'subscription': full topic names} this node will make with
        overridable QoS, when known before its work (None: known only once it made them)."""
        return None

    def _check_qos_names(self):
        """Refuse, before any work, a QoS override no node could have
        (``qos_overrides./dmf/speeds.publisher.relability``, ``.publsher.``) and, where the
        node knows its topics already (:meth:`early_qos_topics`), one for another topic."""
        import difflib
        import re
        early = self.early_qos_topics()
        offered = set()
        if early is not None:
            offered = {f'qos_overrides.{t}.{kind}.{p}' for kind, names in early.items()
                       for t in names for p in self.QOS_POLICIES}
        for name in self._parameter_overrides:
            if not name.startswith('qos_overrides.'):
                continue
            m = re.fullmatch(r'qos_overrides\.(/.+)\.(publisher|subscription)\.(\w+)', name)
            if m is None or m.group(3) not in self.QOS_POLICIES:
                policy = name.rsplit('.', 1)[-1]
                near = difflib.get_close_matches(policy, self.QOS_POLICIES, n=1)
                hint = (f'; did you mean {name[:-len(policy)]}{near[0]}?'
                        if m is not None and near else '')
                raise DmfCpvaError(
                    f'unknown QoS override {name!r}{hint} (expected qos_overrides.TOPIC.'
                    f'publisher|subscription.history|depth|reliability, TOPIC in full: '
                    f'qos_overrides./dmf/speeds.publisher.reliability)')
            if early is not None and name not in offered and not self._shared_only(name):
                hint = did_you_mean(name, sorted(offered))
                topics_text = ', '.join(sorted({t for v in early.values() for t in v}))
                raise DmfCpvaError(
                    f'unknown QoS override {name!r}{hint} ({self.get_name()} takes QoS '
                    f'overrides of history, depth and reliability for '
                    f'{topics_text or "no topic"})')

    @staticmethod
    def _shared_only(name):
        """True when ``name`` came only from a parameter file's wildcard section (``/**``),
        not from -p nor a section of this node's own name."""
        return name in ARG_SOURCES['shared'] and name not in ARG_SOURCES['cmdline']

    def _shared_elsewhere(self, name):
        """A name of a parameter file's wildcard section (``/**``) that another node of the
        suite has, and no -p gave: a file shared by several nodes (``/**: {rate: 0.0,
        damper: bifilar}`` for the simulator and the tracker), not a misspelling; ignored
        with one line, as ROS ignores an override a node does not declare."""
        from .entry import NODES, parameter_table
        source = ARG_SOURCES['shared'].get(name)
        if source is None or name in ARG_SOURCES['cmdline']:
            return False
        owners = [n for n in NODES if n != getattr(self, 'label', '') and
                  name in parameter_table(n)]
        if not owners:
            return False
        told = self.__dict__.setdefault('_told_shared', set())
        if name not in told:
            told.add(name)
            self.get_logger().info(f'{source}: ignoring {name} of its shared section, a '
                                   f'parameter of {", ".join(owners)}')
        return True

    def param(self, name):
        return coerce(name, self.get_parameter(name).value, self._defaults[name])

    def overridable(self, qos):
        """(a copy of ``qos``, the options) for a publisher or subscription whose history,
        depth and reliability a user may override as in any ROS 2 node
        (``-p qos_overrides./dmf/speeds.publisher.reliability:=best_effort``; rclpy declares
        them as read-only parameters).  A copy: rclpy writes the overrides into the profile
        it is given, and the module's profiles are shared."""
        import copy

        from rclpy.qos_overriding_options import QoSOverridingOptions
        return copy.copy(qos), QoSOverridingOptions.with_default_policies()

    def create_stream_publisher(self, msg_type, name, qos, **kw):
        """A publisher of the contract's topic ``name`` (:meth:`stream_topic`), its QoS
        overridable (:meth:`overridable`); a bad override is one line."""
        qos, options = self.overridable(qos)
        with _qos_override_errors(name):
            return self.create_publisher(msg_type, self.stream_topic(name), qos,
                                         qos_overriding_options=options, **kw)

    def create_stream_subscription(self, msg_type, name, callback, qos, **kw):
        """A subscription of the contract's topic ``name``, as
        :meth:`create_stream_publisher`."""
        qos, options = self.overridable(qos)
        with _qos_override_errors(name):
            return self.create_subscription(msg_type, self.stream_topic(name), callback, qos,
                                            qos_overriding_options=options, **kw)

    def stream_topic(self, name):
        """The name to create a publisher or subscription of the contract's topic ``name``
        with: relative (:func:`topics.node_topic`) and expanded in the node's namespace
        (``/dmf/speeds``, ``/car1/dmf/speeds``), so that rclpy's own messages (an
        incompatible QoS) name it in full; remapping still applies."""
        from .. import topics
        return self.resolve_topic_name(topics.node_topic(name), only_expand=True)

    def on_params_validated(self, params):
        """An on-set-parameters callback for nodes whose parameters need no action when they
        change: validated like overrides, refused with the reason."""
        from rcl_interfaces.msg import SetParametersResult
        try:
            self.validate_change(params)
        except DmfCpvaError as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def set_parameters_atomically(self, parameter_list):
        """rclpy's, with a parameter the node does not have named as the start-up overrides
        name it: ``ros2 param set /order_tracker revz 3`` was answered "('Invalid access to
        undeclared parameter(s)', ['revz'])".  The parameter service puts the exception's
        text in its refusal; called in the process it raises as rclpy's does."""
        unknown = [p.name for p in parameter_list if not self.has_parameter(p.name)]
        if unknown and not self._allow_undeclared_parameters:
            raise UnknownParameter(self, unknown)
        return super().set_parameters_atomically(parameter_list)

    def validate_change(self, params):
        """For on-set-parameters callbacks: the coerced values, or a DmfCpvaError."""
        values = {}
        for p in params:
            if p.name not in self._defaults:
                continue
            values[p.name] = coerce(p.name, p.value, self._defaults[p.name])
            self._check(p.name, values[p.name])
        return values


class UnknownParameter(rclpy.exceptions.ParameterNotDeclaredException):
    """A parameter set at run time that the node does not have, with the nearest name."""

    def __init__(self, node, names):
        super().__init__(names)
        known = sorted(node._parameters)
        hints = []
        for name in names:
            near = did_you_mean(name, known)           # '; did you mean X?', or ''
            hints.append(f'{name!r}' + (f' ({near[2:]})' if near else ''))
        self.text = (f'{node.get_name()} has no parameter {", ".join(hints)}; its '
                     f'parameters: ros2 param list {node.get_fully_qualified_name()}')

    def __str__(self):
        return self.text


@contextlib.contextmanager
def _qos_override_errors(topic):
    """A QoS override rclpy cannot apply (``reliability:=maybe``, a depth of the wrong type)
    as one line naming the topic, not a traceback."""
    import rclpy
    from rclpy.exceptions import InvalidParameterTypeException
    from rclpy.qos_overriding_options import InvalidQosOverridesError
    try:
        yield
    except (InvalidQosOverridesError, InvalidParameterTypeException, KeyError, ValueError,
            TypeError, RuntimeError) as err:     # RuntimeError: 'Unexpected QoS override ...'
        if not rclpy.ok():
            # a signal shut the context down while the entity was made (rcl: "publisher's
            # context is invalid"): a stop, not a bad override (it exited 2 naming one)
            from rclpy.executors import ExternalShutdownException
            raise ExternalShutdownException() from None
        why = err.args[0] if isinstance(err, KeyError) and err.args else err
        raise DmfCpvaError(f'qos_overrides for {topic}: {why} (history keep_last | keep_all, '
                           f'depth an integer, reliability reliable | best_effort)') from None


# Streams: reliable, deep history, so that a slow subscriber never loses a batch.
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# The suite's subscriptions of the streams keep all: a burst faster than the callback (a bag
# played at rate 0, 20 000 batches a second) waits in the reader's history instead of
# overwriting what was not yet taken (a keep-last 1000 tracker lost 45 % of a 180 s bag
# played at rate 0, reporting it as dropped samples).  History does not decide QoS
# compatibility: any publisher matches.
STREAM_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,   # depth: for a
                            reliability=ReliabilityPolicy.RELIABLE,   # history overridden
                            durability=DurabilityPolicy.VOLATILE)     # to keep_last
STATUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                        reliability=ReliabilityPolicy.RELIABLE)


def wait_acked(pub, timeout, step=0.1):
    """Wait until every reliable subscriber of ``pub`` has acknowledged what it published:
    True then (or with none to wait for), False when ``timeout`` [s] passes first or a
    shutdown (a signal) cuts the wait short.  In slices of ``step``: one call of
    ``wait_for_all_acked`` holds the process in rcl, deaf to Ctrl-C, for all of its timeout."""
    import rclpy
    from rclpy.duration import Duration
    try:
        if pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE or \
                not pub.get_subscription_count():
            return True
        end = time.monotonic() + timeout
        while True:
            if pub.wait_for_all_acked(Duration(seconds=min(step, timeout))):
                return True
            if not rclpy.ok() or time.monotonic() >= end:
                return False
    except Exception:  # noqa: BLE001 - the publisher or context gone with a shutdown
        return False


class FirstSubscriberBacklog:
    """A volatile stream topic published only while someone is matched (no one else could
    ever receive it), with what was made before its first subscriber kept (the last
    ``keep`` items) and sent to that one first, oldest first, then nothing kept any more.
    A recorder started with the pipeline can discover a publisher a discovery round after
    the data began (endpoints' discovery data come in no fixed order, even one process's),
    and at rate 0 a round is seconds of data.  ``pack``: item -> message, applied only to
    what goes out (a tracker's estimate rows are packed only when someone listens)."""

    def __init__(self, pub, keep, pack=None):
        from collections import deque
        self.pub, self.pack = pub, pack or (lambda item: item)
        self.kept = deque(maxlen=keep)        # None once sent

    @property
    def waiting(self):
        """Items kept for a first subscriber that has not come yet."""
        return bool(self.kept)

    def flush(self):
        """True when the topic has a subscriber, what was kept (if anything) sent to it."""
        if not self.pub.get_subscription_count():
            return False
        if self.kept is not None:
            for item in self.kept:
                self.pub.publish(self.pack(item))
            self.kept = None
        return True

    def publish(self, items):
        """``items`` out now if someone is matched (after the backlog); else kept, until the
        first subscriber came once."""
        if self.flush():
            for item in items:
                self.pub.publish(self.pack(item))
        elif self.kept is not None:
            self.kept.extend(items)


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


def config_path(name):
    """The chain config the simulator's ``config`` names: a path as given (relative to the
    current directory), or else a file of the package's config directory
    (``idle_dmf.yaml``, ``calibrated/idle_dmf.yaml``: share/dmf_cpva_ros/config on an
    install, config/ of the source tree), so that ``ros2 run`` from any directory can name a
    shipped chain (it was 'HOME/idle_dmf.yaml: config file not found').  Empty is the
    default chain, as the parameter's description says: config/params/powertrain_sim.yaml
    (and so the launch file) gives ``config: ''``, which read the current directory
    ('cannot read: Is a directory')."""
    if not name:
        return default_config()
    if os.path.isabs(name) or os.path.exists(name):
        return name
    found = default_config(name)
    if os.path.isfile(found):
        return found
    folder = os.path.dirname(default_config())
    shipped = sorted(
        os.path.relpath(os.path.join(d, f), folder) for d, _, files in os.walk(folder)
        for f in files if f.endswith('.yaml') and
        os.path.basename(d) not in ('params', 'sweeps', 'study'))
    raise DmfCpvaError(f'parameter config = {name!r}: no such file in {os.getcwd()} nor in '
                       f"the package's config directory {folder}; expected a chain file, "
                       f'e.g. one shipped there: {", ".join(shipped)}')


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


def guard_clock_source():
    """rclpy's time source (use_sim_time) with a /clock before 0 passed over, said once per
    node.  int32 seconds allow one; rclpy's callback raised "Seconds value must not be
    negative" inside the executor, and every node on use_sim_time in the domain (simulator,
    tracker, recorder, dashboard) ended with an internal error on one such message from
    another publisher (session 27's audit).  ROS time stays at the last valid /clock."""
    from rclpy.time_source import TimeSource
    if getattr(TimeSource, '_dmf_cpva_guarded', False):
        return
    original = TimeSource.clock_callback

    def clock_callback(self, msg):
        if msg.clock.sec >= 0:
            return original(self, msg)
        if getattr(self, '_dmf_cpva_negative_said', False):
            return None
        self._dmf_cpva_negative_said = True
        node = self._get_node()
        text = (f'use_sim_time: /clock at {msg.clock.sec + msg.clock.nanosec * 1e-9:g} s '
                f'(before 0) passed over: ROS time cannot be negative; the node keeps the '
                f'last valid /clock (said once)')
        if node is not None:
            node.get_logger().warning(text)
        else:
            print(text, file=sys.stderr, flush=True)
        return None

    TimeSource.clock_callback = clock_callback
    TimeSource._dmf_cpva_guarded = True


def steady_timer(node, period, callback):
    """A timer on the steady (wall) clock: it fires with or without use_sim_time."""
    from rclpy.clock import Clock, ClockType
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def _check_domain_id():
    """ROS_DOMAIN_ID above 232: Fast DDS's ports, computed from it, pass 65535, and it ended
    the process itself (status 1, its own two lines, one in colour escapes); refused in one
    line instead.  One that is not a number is rcl's to refuse (it does, in one line)."""
    from ..domains import LAST
    text = os.environ.get('ROS_DOMAIN_ID', '').strip()
    if text.isdigit() and int(text) > LAST:
        raise DmfCpvaError(f'ROS_DOMAIN_ID={text}: expected a domain in [0, {LAST}] (the DDS '
                           f'ports computed from it would pass 65535)')


def check_ros_args(argv):
    """No argument outside ``--ros-args``, and ``-p NAME:=VALUE`` and ``--params-file FILE``
    checked before rcl parses them (rcl would print its own log line and a multi-line
    message)."""
    import re

    import yaml
    ARG_SOURCES['cmdline'], ARG_SOURCES['shared'] = set(), {}
    extra, in_ros = [], False
    for tok in argv:
        if tok == '--ros-args':
            in_ros = True
        elif tok == '--' and in_ros:
            in_ros = False
        elif not in_ros:
            extra.append(tok)
    if extra:            # `powertrain_sim --rate 1` would otherwise run at the default rate
        hint = '-p NAME:=VALUE'
        if extra[0].startswith('--') and len(extra) > 1 and not extra[1].startswith('-'):
            hint = f'-p {extra[0][2:].replace("-", "_")}:={extra[1]}'
        raise DmfCpvaError(f'unexpected argument {" ".join(extra)!r}: the node takes ROS '
                           f'parameters only, as --ros-args {hint} (--help lists them)')
    if '--ros-args' not in argv:
        return
    rest = argv[argv.index('--ros-args') + 1:]
    for k, tok in enumerate(rest):
        nxt = rest[k + 1] if k + 1 < len(rest) else None
        if tok in ('-p', '--param'):
            # a name may hold '/': qos_overrides./dmf/speeds.publisher.depth:=10
            if nxt is None or not re.fullmatch(r'[A-Za-z_][\w./]*:=\S.*', nxt):
                raise DmfCpvaError(f'{tok} {nxt or ""}'.rstrip() + ': expected -p NAME:=VALUE, '
                                   'e.g. -p rpm:=2000.0')
            _check_param_value(tok, nxt)
            ARG_SOURCES['cmdline'].add(nxt.split(':=', 1)[0])
        elif tok in ('-r', '--remap'):
            _check_remap(tok, nxt)
        elif tok == '--log-level':
            _check_log_level(nxt)
        elif tok == '--params-file':
            if nxt is None or not os.path.isfile(nxt):
                # a directory (`--params-file config/params`) is there, and is not a file; nor
                # is a pipe or a device (`<(...)`, /dev/stdin), which cannot be read twice
                # (here, then by rcl): 'no such file' of either sent users looking for a path
                what = ('no such file' if not nxt or not os.path.exists(nxt) else
                        'a directory, not a file' if os.path.isdir(nxt) else
                        'not a regular file (a pipe or a device: it is read twice, here and '
                        'by rcl)')
                raise DmfCpvaError(f'--params-file {nxt or ""}: {what}; expected a YAML '
                                   f'file like config/params/<node>.yaml')
            why = ''
            try:
                with open(nxt, encoding='utf-8') as fh:
                    data = yaml.safe_load(fh)
            except yaml.YAMLError as err:
                data, mark = None, getattr(err, 'problem_mark', None)
                why = (f' (not valid YAML at line {mark.line + 1}, column {mark.column + 1}: '
                       f'{getattr(err, "problem", None) or err})' if mark else
                       ' (not valid YAML)')
            except (UnicodeDecodeError, OSError):
                data = None
            if not isinstance(data, dict) or not data or \
                    not all(_params_section(v) for v in data.values()):
                raise DmfCpvaError(f'--params-file {nxt}: not a ROS 2 parameter file{why}; '
                                   f'expected YAML "NODE: {{ros__parameters: {{NAME: VALUE}}}}" '
                                   f'as in config/params/<node>.yaml (NODE /**, a name, '
                                   f'/ns/name, or namespaces as nested keys)')
            for path, params in _sections(data):
                if path[-1] in ('*', '**'):      # /**, /car1/*: shared by several nodes
                    for name in _flat_names(params):
                        ARG_SOURCES['shared'].setdefault(name, nxt)


# where the overrides came from (check_ros_args): the names given by -p, and those of the
# wildcard sections of parameter files (name -> file); ParamNode.check_overrides tolerates
# a name of another node of the suite in a shared section, as ROS ignores overrides a node
# does not declare
ARG_SOURCES = {'cmdline': set(), 'shared': {}}


def _sections(data, path=()):
    """(the node path's components, its ros__parameters) of every section of a parameter
    file (``/car1/powertrain_sim`` and ``car1: {powertrain_sim: ...}`` alike)."""
    for key, value in data.items():
        here = path + tuple(c for c in str(key).split('/') if c)
        if 'ros__parameters' in value:
            yield here or ('',), value['ros__parameters']
        else:
            yield from _sections(value, here)


def _flat_names(params, prefix=''):
    """Parameter names of a ros__parameters mapping, nested keys joined by '.' as rcl does
    (``qos_overrides: {/dmf/speeds: {publisher: {depth: 10}}}``)."""
    for key, value in params.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            yield from _flat_names(value, name + '.')
        else:
            yield name


def _check_param_value(tok, rule):
    """``-p orders:=[2.0, 4]``: rcl refuses a list that mixes integers and doubles ("Sequence
    should be of same type ... at line_num 1", after a log line of its own); said here."""
    import yaml
    try:
        value = yaml.safe_load(rule.split(':=', 1)[1])
    except yaml.YAMLError:
        return                                  # rcl's own message (one line, run_node)
    if isinstance(value, list):
        kinds = {type(v) for v in value}
        if kinds == {int, float}:
            fixed = '[' + ', '.join(repr(float(v)) for v in value) + ']'
            raise DmfCpvaError(f'{tok} {rule}: a ROS list holds values of one type, and this '
                               f'one mixes integers and doubles; write every item with a '
                               f'decimal point, e.g. {rule.split(":=", 1)[0]}:={fixed}')


def _name_error(err):
    """The first line of rclpy's name-validation message, without its 'Invalid ...:'."""
    import re
    text = str(err).splitlines()[0].split(', at /')[0].rstrip(':')
    return re.sub(r"^(Invalid [a-z ]+: |topic name '[^']*' is invalid: )", '', text)


def _check_remap(tok, rule):
    """``-r FROM:=TO`` as rcl reads it (an optional ``node:`` prefix; ``__ns``, ``__node``
    and topic names): rcl refused a bad one with its lexer's words ("Expected lexeme type
    19, got 18 at index 6") after two log lines; here one line names what is wrong."""
    from rclpy.exceptions import (
        InvalidNamespaceException,
        InvalidNodeNameException,
        InvalidTopicNameException,
    )
    from rclpy.expand_topic_name import expand_topic_name
    from rclpy.validate_full_topic_name import validate_full_topic_name
    from rclpy.validate_namespace import validate_namespace
    from rclpy.validate_node_name import validate_node_name
    example = 'e.g. -r __ns:=/car1, -r __node:=sim2 or -r /dmf/speeds:=/bench/speeds'
    lhs, sep, rhs = (rule or '').partition(':=')
    if '://' in lhs:                              # rostopic://from, rosservice://from
        lhs = lhs.split('://', 1)[1]
    if ':' in lhs:                                # node:from:=to applies to one node only
        lhs = lhs.split(':', 1)[1]
    if not sep or not lhs or not rhs:
        raise DmfCpvaError(f'{tok} {rule or ""}'.rstrip() + f': expected {tok} FROM:=TO, '
                           f'{example}')
    try:
        if lhs == '__ns':
            validate_namespace(rhs)
        elif lhs in ('__node', '__name'):
            validate_node_name(rhs)
        else:
            for name in (lhs, rhs):
                validate_full_topic_name(expand_topic_name(name, 'node', '/'))
    except (InvalidNamespaceException, InvalidNodeNameException, InvalidTopicNameException,
            ValueError) as err:
        what = {'__ns': 'namespace', '__node': 'node name', '__name': 'node name'}.get(
            lhs, 'topic name')
        raise DmfCpvaError(f'{tok} {rule}: not a valid {what} ({_name_error(err)}); '
                           f'{example}') from None


LOG_LEVELS = ('debug', 'info', 'warn', 'warning', 'error', 'fatal', 'unset')


def _check_log_level(value):
    """``--log-level LEVEL`` or ``--log-level LOGGER:=LEVEL``."""
    level = (value or '').rpartition(':=')[2]
    if level.lower() not in LOG_LEVELS:
        raise DmfCpvaError(f'--log-level {value or ""}'.rstrip() + ': expected one of debug, '
                           'info, warn, error, fatal (or LOGGER:=LEVEL)')


def _params_section(value):
    """A node's section of a parameter file as rcl reads it: ``{ros__parameters: {...}}``,
    or a namespace holding such sections as nested keys (``car1: {powertrain_sim:
    {ros__parameters: ...}}`` is the node /car1/powertrain_sim)."""
    if not isinstance(value, dict) or not value:
        return False
    if 'ros__parameters' in value:
        return isinstance(value['ros__parameters'], dict)
    return all(_params_section(v) for v in value.values())


@contextlib.contextmanager
def _rcl_log_held():
    """stderr (fd 2) held in a temporary file while rcl parses the arguments: for one it
    refuses, rcl logs its own lines ('[ERROR] [rcl]: Failed to parse global arguments', a
    [WARN] before it) before the node's one line says what is wrong; they are dropped then,
    and passed on when the arguments are fine."""
    import tempfile
    sys.stderr.flush()
    saved = os.dup(2)
    ok = False
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
            ok = True
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if ok:
                held.seek(0)
                text = held.read()
                if text:
                    os.write(2, text)


class _GoneReader:
    """A node's ``sys.stdout`` / ``sys.stderr`` whose reader may go away while it runs: the
    terminal closed (a write gives EIO; SIGHUP comes with it) or the pipe's reader ended
    (``order_tracker | head``: EPIPE).  Such a write raised in the middle of ``close()``, so
    the tracker's ``report_csv`` (written after its summary line) was lost and the node ended
    with status 1 ("internal error while closing: OSError: [Errno 5]").  Nobody can read that
    text any more: the descriptor is pointed at /dev/null and the node carries on, its
    outputs complete.  Any other error (a full disk under ``> log``) still raises."""

    def __init__(self, stream):
        self._stream = stream

    def _gone(self, err):
        from ..outputs import reader_gone
        if not reader_gone(self._stream, err):
            raise err

    def write(self, text):
        try:
            return self._stream.write(text)
        except OSError as err:
            self._gone(err)
            return len(text)

    def flush(self):
        try:
            self._stream.flush()
        except OSError as err:
            self._gone(err)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def run_node(factory, args=None, doc=''):
    """:func:`_run_node` with stdout and stderr that survive their reader (:class:`_GoneReader`),
    put back as they were at the end (the tests run nodes in-process)."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _GoneReader(sys.stdout), _GoneReader(sys.stderr)
    try:
        return _run_node(factory, args, doc)
    finally:
        sys.stdout, sys.stderr = saved


def _run_node(factory, args=None, doc=''):
    """The Jazzy main(): init, spin, clean shutdown on SIGINT / SIGTERM / SIGHUP / external
    shutdown.

    rclpy's own signal handlers shut the context down on SIGINT and SIGTERM; the Python
    SIGINT handler is a no-op, so that no KeyboardInterrupt can land in the middle of a
    write: every node loop ends at a safe point (``rclpy.ok()`` false, or the executor's
    ExternalShutdownException), then ``close()`` completes the outputs.  Exit 0.
    Bad parameters or inputs end with one clear line and exit status 2."""
    from rclpy._rclpy_pybind11 import RCLError, UnknownROSArgsError
    argv = sys.argv[1:] if args is None else list(args)
    from . import exit_watchdog
    from .entry import print_help, wants_help
    if wants_help(argv):                # also `--ros-args --help`, and `| head` quietly
        return print_help(getattr(factory, 'label', ''))
    # rclpy's handlers chain to these; one that comes before rclpy.init has installed them
    # (while the arguments are checked) is remembered, not lost: the node is not started
    early = []
    hup_ignored = signal.getsignal(signal.SIGHUP) is signal.SIG_IGN      # under nohup
    for sig in (signal.SIGINT, signal.SIGTERM) + (() if hup_ignored else (signal.SIGHUP,)):
        signal.signal(sig, lambda signum, frame: early.append(signum))
    label = getattr(factory, 'label', 'dmf_cpva_ros')
    try:
        check_ros_args(argv)
        _check_domain_id()
        with _rcl_log_held():
            rclpy.init(args=args)
        if early:                    # nothing opened yet: a quiet exit, as before the imports
            rclpy.try_shutdown()
            return 0
        if not hup_ignored:
            # SIGHUP (the terminal or ssh session closed) ends the node as SIGTERM does, through
            # rclpy's handler: outputs complete (by default it killed a recorder mid-chunk,
            # without its metadata.yaml)
            signal.signal(signal.SIGHUP, lambda signum, frame: signal.raise_signal(
                signal.SIGTERM))
    except DmfCpvaError as err:
        print(f'{label}: error: {err}', file=sys.stderr)
        return 2
    except RCLError as err:             # what the check above does not foresee
        text = ' '.join(str(err).split(', at /')[0].split())
        print(f'{label}: error: the ROS arguments: {text}', file=sys.stderr)
        return 2
    except UnknownROSArgsError as err:  # `--ros-args --rate 1`: rcl's list of what it refused
        print(f'{label}: error: unknown ROS argument(s) {err}; expected -p NAME:=VALUE, '
              f'--params-file FILE, -r FROM:=TO, --log-level LEVEL ({label} --help lists '
              f'the parameters)', file=sys.stderr)
        return 2
    node = None
    code = 0
    try:
        node = factory()
        node.check_overrides()
        node.watch_namesakes()
        profile_dir = os.environ.get('DMF_CPVA_PROFILE')
        if profile_dir:       # a profiling hook: cProfile of the node's loop, one file a node
            import cProfile
            prof = cProfile.Profile()
            try:
                prof.runcall(node.spin)
            finally:
                prof.dump_stats(os.path.join(profile_dir, f'{label}.{os.getpid()}.prof'))
        else:
            node.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError as err:
        if rclpy.ok():                 # a real failure, not the context shut down by a signal
            print(f'{label}: error: {err}', file=sys.stderr)
            code = 1
    except DmfCpvaError as err:
        print(f'{label}: error: {err}', file=sys.stderr)
        code = 2
    except Exception as err:  # noqa: BLE001 - a bug: one line, not a traceback, status 1
        print(f'{label}: internal error: {type(err).__name__}: {err} '
              f'(DMF_CPVA_DEBUG=1 for the traceback)', file=sys.stderr)
        if os.environ.get('DMF_CPVA_DEBUG'):
            raise
        code = 1
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)           # the outputs complete first
        partial = node is None
        node = node or getattr(factory, 'instance', None)
        if node is not None:
            try:
                node.close()
            except DmfCpvaError as err:
                print(f'{label}: error while closing: {err}', file=sys.stderr)
                code = code or 2
            except Exception as err:  # noqa: BLE001
                if not partial:               # a node stopped mid-construction has less to close
                    print(f'{label}: internal error while closing: {type(err).__name__}: '
                          f'{err}', file=sys.stderr)
                    code = code or 1
        # the outputs are complete: the teardown of the ROS entities below can hang inside
        # rcl / Fast DDS (holding the GIL); past a deadline the process ends with this status
        exit_watchdog.arm(code)
        if node is not None:
            try:
                node.stop_executor()
                node.destroy_node()
            except Exception:  # noqa: BLE001 - already torn down with the context
                pass
        rclpy.try_shutdown()
    if _KEPT_EXECUTORS:          # outputs complete, node and context gone: skip the destructors
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code
