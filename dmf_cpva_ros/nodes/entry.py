"""Console entry points of the nodes (``ros2 run dmf_cpva_ros NODE``).

``--help`` is answered from the node module's source (its docstring and ``PARAMETERS``
table, read with :mod:`ast`), without importing rclpy or numba, so it is immediate.  Until
rclpy takes over the signals, SIGINT and SIGTERM end the process at once and quietly with
status 0: nothing has been opened or recorded yet.
"""
import ast
import os
import re
import signal
import sys


def _quiet_exit(signum, frame):
    os._exit(0)


def plain(text):
    """reST markup to plain text: ``code`` -> code, :role:`x` -> x."""
    text = re.sub(r':[a-z]+:`~?([^`]+)`', r'\1', text)
    return text.replace('``', '')


STREAM_NODES = ('powertrain_sim', 'order_tracker', 'order_dashboard')   # create_stream_*


def limit_text(v):
    """A parameter's limit as written: an integer as an integer (1073741824, not 1.07374e+09);
    here, as ``--help`` must not import rclpy (nodes.common uses it too)."""
    return str(v) if isinstance(v, int) else f'{v:g}'


def describe(name):
    """Usage text of node ``name``: what it does, then one line per parameter."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), f'{name}.py')
    with open(path, encoding='utf-8') as fh:
        tree = ast.parse(fh.read())
    lines = [f'usage: {name} [--ros-args [-p NAME:=VALUE ...] [--params-file FILE]]',
             f'       ros2 run dmf_cpva_ros {name} [--ros-args ...]', '',
             plain(ast.get_docstring(tree) or '').strip(), '']
    table = parameter_table(name)
    if table:
        lines.append('parameters (name, type, default, range: description):')
        for pname, spec in table.items():
            default, text, limits, read_only = (tuple(spec) + (None, False))[:4]
            kind = {bool: 'bool', float: 'double', int: 'integer', str: 'string',
                    list: 'list'}[type(default)]
            rng = f', [{limit_text(limits[0])}, {limit_text(limits[1])}]' if limits else ''
            fixed = ' (fixed while running)' if read_only else ''
            lines.append(f'  {pname} ({kind}, default {default!r}{rng}): {text}{fixed}')
        # the recorder's log time follows its clock: not switched under a running bag
        lines.append('  use_sim_time (bool, default False): follow /clock'
                     + (' (fixed while running)' if name == 'bag_recorder' else ''))
    lines += ['', 'ROS arguments: -r __ns:=/car1 (the dmf/ stream topics move with the namespace: '
              '/car1/dmf/speeds), -r FROM:=TO (remapping), --log-level LEVEL']
    if name in STREAM_NODES:
        lines.append('QoS overrides of its stream topics: -p qos_overrides.TOPIC.'
                     '{publisher|subscription}.{history|depth|reliability}:=VALUE, e.g. '
                     'qos_overrides./dmf/speeds.publisher.reliability:=best_effort')
    if name == 'bag_player':
        lines.append('QoS overrides of the replayed topics: -p qos_overrides.TOPIC.publisher.'
                     '{history|depth|reliability}:=VALUE (the recorded offer otherwise), e.g. '
                     'qos_overrides./dmf/speeds.publisher.reliability:=reliable')
    return '\n'.join(lines)


def parameter_table(name):
    """The PARAMETERS table of node module ``name``, read from its source (no import)."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), f'{name}.py')
    with open(path, encoding='utf-8') as fh:
        tree = ast.parse(fh.read())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, 'id', '') == 'PARAMETERS'
                                                for t in node.targets):
            return ast.literal_eval(node.value)
    return {}


NODES = ('powertrain_sim', 'order_tracker', 'bag_recorder', 'bag_player', 'order_dashboard')


def wants_help(argv):
    """``--help`` / ``-h`` first, or anywhere after ``--ros-args`` (a ROS habit: rcl has no
    --help of its own and refused it with rclpy's UnknownROSArgsError traceback)."""
    return argv[:1] in (['--help'], ['-h']) or (
        '--ros-args' in argv and bool({'--help', '-h'} & set(argv)))


def print_help(name):
    try:
        print(describe(name), flush=True)
    except BrokenPipeError:                 # `powertrain_sim --help | head`
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _run(name):
    argv = sys.argv[1:]
    if wants_help(argv):
        return print_help(name)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        # nohup: SIGHUP stays ignored; an ignored SIGINT (`node &` in a script) does not, as
        # rclpy's handler takes it once the node starts (dmf_cpva_ros/__init__.py)
        if signal.getsignal(sig) is not signal.SIG_IGN or sig == signal.SIGINT:
            signal.signal(sig, _quiet_exit)
    import importlib
    try:
        module = importlib.import_module(f'dmf_cpva_ros.nodes.{name}')
    except BrokenPipeError:
        return 0
    return module.main()


def powertrain_sim():
    return _run('powertrain_sim')


def order_tracker():
    return _run('order_tracker')


def bag_recorder():
    return _run('bag_recorder')


def bag_player():
    return _run('bag_player')


def order_dashboard():
    return _run('order_dashboard')
