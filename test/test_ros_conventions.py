"""ROS conventions a real install relies on: the launch file names only executables, params
files and parameters that exist; every params file is accepted by its node
(``--params-file``); node help is plain text and immediate; a misspelt override is refused."""
import ast
import os
import re
import signal
import subprocess
import sys

import pytest

from dmf_cpva_ros import pipeline

from conftest import ROOT, config_path
import procs

NODES_DIR = os.path.join(ROOT, 'dmf_cpva_ros', 'nodes')


def parameter_table(node):
    """The PARAMETERS table of a node module, read from its source."""
    with open(os.path.join(NODES_DIR, f'{node}.py'), encoding='utf-8') as fh:
        tree = ast.parse(fh.read())
    for item in tree.body:
        if isinstance(item, ast.Assign) and any(getattr(t, 'id', '') == 'PARAMETERS'
                                                for t in item.targets):
            return ast.literal_eval(item.value)
    return None


def console_scripts():
    with open(os.path.join(ROOT, 'setup.py'), encoding='utf-8') as fh:
        tree = ast.parse(fh.read())
    for item in tree.body:
        if isinstance(item, ast.Assign) and getattr(item.targets[0], 'id', '') == \
                'CONSOLE_SCRIPTS':
            return {s.split('=')[0].strip() for s in ast.literal_eval(item.value)}
    raise AssertionError('no CONSOLE_SCRIPTS in setup.py')


def launch_nodes():
    """(executable, params files, inline parameter names) of every Node(...) in launch/."""
    out = []
    for name in sorted(os.listdir(os.path.join(ROOT, 'launch'))):
        with open(os.path.join(ROOT, 'launch', name), encoding='utf-8') as fh:
            tree = ast.parse(fh.read())
        for call in ast.walk(tree):
            if not (isinstance(call, ast.Call) and getattr(call.func, 'id', '') == 'Node'):
                continue
            kw = {k.arg: k.value for k in call.keywords}
            exe = ast.literal_eval(kw['executable'])
            files, names = [], []
            for item in getattr(kw.get('parameters'), 'elts', []):
                if isinstance(item, ast.Call):        # params_file('node')
                    files.append(ast.literal_eval(item.args[0]))
                elif isinstance(item, ast.Dict):
                    names += [ast.literal_eval(k) for k in item.keys]
            out.append((exe, files, names))
    return out


def test_launch_file_names_what_exists():
    scripts = console_scripts()
    nodes = launch_nodes()
    assert {'powertrain_sim', 'order_tracker'} <= {exe for exe, _, _ in nodes}
    for exe, files, names in nodes:
        assert exe in scripts, exe
        for f in files:
            path = os.path.join(ROOT, 'config', 'params', f'{f}.yaml')
            assert os.path.isfile(path), path
        table = parameter_table(exe)
        if table is not None:
            assert set(names) - {'use_sim_time'} <= set(table), (exe, names)


def launch_parameters(args):
    """[(executable, {name: value})] of the launch file's inline parameters, its
    substitutions (LaunchConfiguration, PythonExpression, the function's local names)
    evaluated for the launch arguments ``args`` over the declared defaults, each resulting
    string read as YAML, as launch_ros passes parameter values."""
    import yaml
    with open(os.path.join(ROOT, 'launch', 'dmf_cpva.launch.py'), encoding='utf-8') as fh:
        tree = ast.parse(fh.read())
    func = next(f for f in tree.body if isinstance(f, ast.FunctionDef)
                and f.name == 'generate_launch_description')
    values, local = {}, {}
    for call in ast.walk(func):
        if isinstance(call, ast.Call) and getattr(call.func, 'id', '') == \
                'DeclareLaunchArgument':
            kw = {k.arg: ast.literal_eval(k.value) for k in call.keywords
                  if k.arg == 'default_value'}
            values[ast.literal_eval(call.args[0])] = kw.get('default_value', '')
    values.update(args)
    for item in func.body:
        if isinstance(item, ast.Assign) and isinstance(item.targets[0], ast.Name):
            local[item.targets[0].id] = item.value

    def text(node):
        if isinstance(node, ast.Constant):
            return str(node.value)
        if isinstance(node, ast.Name):
            return text(local[node.id])
        kind = getattr(node.func, 'id', '')
        if kind == 'LaunchConfiguration':
            return str(values[ast.literal_eval(node.args[0])])
        if kind == 'PythonExpression':
            return str(eval(''.join(text(e) for e in node.args[0].elts)))  # noqa: S307
        raise AssertionError(f'launch substitution {ast.dump(node)} not known to the test')

    out = []
    for call in ast.walk(func):
        if not (isinstance(call, ast.Call) and getattr(call.func, 'id', '') == 'Node'):
            continue
        kw = {k.arg: k.value for k in call.keywords}
        params = {}
        for item in getattr(kw.get('parameters'), 'elts', []):
            if isinstance(item, ast.Dict):
                for k, v in zip(item.keys, item.values):
                    value = v.value if isinstance(v, ast.Constant) else yaml.safe_load(text(v))
                    params[ast.literal_eval(k)] = value
        out.append((ast.literal_eval(kw['executable']), params))
    return out


@pytest.mark.parametrize('profile', ['idle', 'runup', 'steady', 'command'])
@pytest.mark.parametrize('record', ['true', 'false'])
def test_launch_parameters_pass_the_nodes_checks_for_every_profile(profile, record):
    """Every parameter the launch file gives a node, for each profile the simulator takes,
    passes that node's own checks (the tracker's report was the profile itself, and
    ``profile:=steady`` or ``command`` made it refuse ``report = 'steady'`` and exit)."""
    import importlib

    from dmf_cpva_ros.nodes.common import coerce
    from dmf_cpva_ros.nodes.powertrain_sim import CHECKS as SIM_CHECKS
    assert SIM_CHECKS['profile'][0](profile)
    for exe, params in launch_parameters({'profile': profile, 'record': record}):
        module = importlib.import_module(f'dmf_cpva_ros.nodes.{exe}')
        checks = getattr(module, 'CHECKS', {})
        for name, value in params.items():
            if name == 'use_sim_time':
                assert isinstance(value, bool), (exe, name, value)
                continue
            value = coerce(name, value, module.PARAMETERS[name][0])
            if name in checks:
                assert checks[name][0](value), (exe, name, value, checks[name][1])


@pytest.mark.parametrize('node', ['powertrain_sim', 'order_tracker', 'bag_recorder',
                                  'bag_player', 'order_dashboard'])
def test_params_file_lists_every_parameter_at_its_default(node):
    import yaml
    with open(os.path.join(ROOT, 'config', 'params', f'{node}.yaml'), encoding='utf-8') as fh:
        values = yaml.safe_load(fh)['/**']['ros__parameters']
    table = parameter_table(node)
    assert set(values) == set(table)
    for name, value in values.items():
        assert value == table[name][0], name


def test_an_empty_config_is_the_default_chain():
    """``config: ''`` (the simulator's params file, so the launch file) is the default chain,
    as the parameter's description says; it read the current directory ('cannot read: Is a
    directory')."""
    from dmf_cpva_ros.nodes.common import config_path as node_config_path
    from dmf_cpva_ros.nodes.common import default_config
    assert node_config_path('') == default_config()
    assert os.path.basename(default_config()) == 'driving_bifilar.yaml'


def test_params_files_are_accepted_by_their_nodes(ros_env, tmp_path):
    # the file as shipped, its config '' included (the launch file gives it so)
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '--params-file', os.path.join(ROOT, 'config', 'params',
                                                    'powertrain_sim.yaml'),
        '-p', 'duration:=0.3', '-p', 'rate:=0.0'], ros_env)
    code, out = sim.finish(timeout=300)
    assert code == 0 and 'profile finished' in out and 'driving_bifilar:' in out, out
    trk = procs.Node('order_tracker', [
        '--ros-args', '--params-file', os.path.join(ROOT, 'config', 'params',
                                                    'order_tracker.yaml')], ros_env)
    trk.wait_line('tracking orders')
    trk.signal(signal.SIGTERM)
    code, out = trk.finish()
    assert code == 0 and 'order_tracker: 0 samples' in out, out


def test_a_params_file_with_namespaces_as_nested_keys_is_read_as_rcl_reads_it(ros_env,
                                                                             tmp_path):
    """``car1: {powertrain_sim: {ros__parameters: ...}}`` is rcl's form for the node
    /car1/powertrain_sim (namespaces as nested keys, as ``/car1/powertrain_sim:`` is): it
    was refused as 'not a ROS 2 parameter file' before rcl saw it.  A malformed file names
    the line."""
    from dmf_cpva_ros.errors import DmfCpvaError
    from dmf_cpva_ros.nodes.common import check_ros_args
    nested = tmp_path / 'nested.yaml'
    nested.write_text('car1:\n  powertrain_sim:\n    ros__parameters:\n'
                      '      duration: 0.3\n      rate: 0.0\n')
    check_ros_args(['--ros-args', '--params-file', str(nested)])
    bad = tmp_path / 'bad.yaml'
    for text, needle in (('/**:\n  ros__parameters:\n    rpm: [2500\n', 'at line 4'),
                         ('car1:\n  powertrain_sim:\n    rpm: 1.0\n', 'not a ROS 2 parameter'),
                         ('/**:\n  ros__parameters:\n', 'not a ROS 2 parameter')):
        bad.write_text(text)
        with pytest.raises(DmfCpvaError, match=needle):
            check_ros_args(['--ros-args', '--params-file', str(bad)])
    # the node in /car1 takes the file's values (its duration: 0.3 s, not the profile's 20 s)
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-r', '__ns:=/car1', '--params-file', str(nested),
        '-p', 'profile:=idle', '-p', f'config:={config_path("idle_dmf.yaml")}'], ros_env)
    code, out = sim.finish(timeout=300)
    found = re.search(r'profile finished: (\d+) samples', out)
    assert code == 0 and found and int(found.group(1)) < 700, out


@pytest.mark.parametrize('node', ['powertrain_sim', 'order_tracker', 'bag_recorder',
                                  'bag_player', 'order_dashboard'])
def test_node_help_is_plain_text(node):
    proc = subprocess.run(pipeline.executable(node) + ['--help'], capture_output=True,
                          text=True, timeout=300)     # deadlines of a loaded machine's start
    assert proc.returncode == 0
    assert proc.stdout.startswith(f'usage: {node}')
    assert '``' not in proc.stdout and ':class:' not in proc.stdout
    # order_dashboard's said 'Parameters: see PARAMETERS below', a heading its help lacks
    assert 'see PARAMETERS' not in proc.stdout
    # `--ros-args --help` (rcl has no --help: it was rclpy's UnknownROSArgsError traceback)
    again = subprocess.run(pipeline.executable(node) + ['--ros-args', '--help'],
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and again.stdout == proc.stdout, again.stderr
    # into a pipe nobody reads (`| head` gone): quietly, by console script and python -m
    for exe in (pipeline.executable(node), [sys.executable, '-m', f'dmf_cpva_ros.nodes.{node}']):
        for args in (['--help'], ['--ros-args', '--help']):
            r, w = os.pipe()
            os.close(r)
            try:
                gone = subprocess.run(exe + args, stdout=w, stderr=subprocess.PIPE, text=True,
                                      timeout=300)
            finally:
                os.close(w)
            assert gone.returncode == 0 and not gone.stderr, (exe, args, gone.stderr)


def test_misspelt_override_is_refused_with_the_nearest_name(ros_env):
    proc = subprocess.run(pipeline.executable('powertrain_sim') + [
        '--ros-args', '-p', 'rmp:=2000.0'], env=ros_env, capture_output=True, text=True,
        timeout=300)
    assert proc.returncode == 2
    assert "unknown parameter 'rmp'" in proc.stderr and 'did you mean rpm' in proc.stderr
    assert 'Traceback' not in proc.stderr


DIAG_LISTENER = r"""
import sys, time
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from dmf_cpva_ros.nodes.common import STATUS_QOS
from dmf_cpva_ros.nodes.exit_watchdog import arm
want, seen = set(sys.argv[1:]), set()
rclpy.init()
node = rclpy.create_node('diagnostics_listener')
node.create_subscription(DiagnosticArray, '/diagnostics',
                         lambda m: seen.update(s.name for s in m.status), STATUS_QOS)
end = time.monotonic() + 300
while rclpy.ok() and not want <= seen and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
print('SEEN', sorted(seen), flush=True)
arm(0)
"""


def test_two_powertrains_in_their_own_namespaces_share_a_domain(ros_env, tmp_path):
    """``--ros-args -r __ns:=/car1`` moves a node's stream topics into the namespace
    (/car1/dmf/speeds): two simulators and their trackers share one domain, each tracker sees
    its own car only (with the absolute names both streams met on /dmf/speeds and interleaved),
    a recorder in /car1 records /car1's topics by default, and each tracker's statuses on the
    shared /diagnostics carry its namespace ('car1/order_tracker: input')."""
    from dmf_cpva_ros.bag.reader import BagReader
    bag = tmp_path / 'car1_bag'

    def ns(car):
        return ['--ros-args', '-r', f'__ns:=/{car}']
    trackers = {car: procs.Node('order_tracker', ns(car) + ['-p', 'exit_at_end:=true'],
                                ros_env) for car in ('car1', 'car2')}
    rec = procs.Node('bag_recorder', ns('car1') + ['-p', f'output:={bag}',
                                                   '-p', 'exit_at_end:=true'], ros_env)
    want = [f'{car}/order_tracker: {what}' for car in ('car1', 'car2')
            for what in ('input', 'estimates')]
    diag = subprocess.Popen([sys.executable, '-c', DIAG_LISTENER] + want, env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for node in list(trackers.values()) + [rec]:
        node.wait_line('tracking orders' if node.name == 'order_tracker' else 'recording')
    # each tracker's statuses on the shared /diagnostics carry its namespace: they go out
    # once a second from the start.  Raced: the listener was read only after the trackers
    # had ended (exit_at_end, 2.5 s of stream); one slower to start than they were lived
    # (a loaded machine) heard nobody.  Now the streams start once it has heard all four
    seen, _ = diag.communicate(timeout=400)
    assert 'SEEN' in seen and all(repr(w) in seen for w in want), seen
    sims = {car: procs.Node('powertrain_sim', ns(car) + [
        '-p', 'profile:=steady', '-p', f'rpm:={rpm}', '-p', 'duration:=2.5', '-p', 'rate:=1.0',
        '-p', f'wait_for:={n}', '-p', 'wait_timeout:=120.0'], ros_env)
        for car, rpm, n in (('car1', 1500.0, 2), ('car2', 2500.0, 1))}
    for car, sim in sims.items():
        code, out = sim.finish(timeout=300)
        assert code == 0 and f'on /{car}/dmf/speeds' in out, out
    for car, rpm in (('car1', 1500), ('car2', 2500)):
        code, out = trackers[car].finish(timeout=120)
        assert code == 0, out
        mean = re.search(r'mean speed (\d+) rpm', out)
        assert mean and abs(int(mean.group(1)) - rpm) < 20, out     # its own car's speed
        assert 'interleave' not in out, out
    code, out = rec.finish(timeout=120)
    assert code == 0, out
    with BagReader(str(bag)) as reader:
        names = set(reader.topic_info)
    assert '/car1/dmf/speeds' in names and '/car1/dmf/true_accel' in names, names
    assert not any(n.startswith(('/car2', '/dmf')) for n in names), names


def test_a_remapped_stream_connects_and_is_named_as_remapped(ros_env):
    """``-r /dmf/speeds:=/bench/speeds`` on simulator and tracker: they meet on
    /bench/speeds, the simulator's wait counts the remapped topic's subscribers and names it
    (it named /dmf/speeds), and the tracker gets every batch."""
    remap = ['--ros-args', '-r', '/dmf/speeds:=/bench/speeds']
    trk = procs.Node('order_tracker', remap + ['-p', 'exit_at_end:=true'], ros_env)
    trk.wait_line('tracking orders')
    sim = procs.Node('powertrain_sim', remap + [
        '-p', 'profile:=steady', '-p', 'rpm:=2000.0', '-p', 'duration:=1.0', '-p', 'rate:=0.0',
        '-p', 'wait_for:=1', '-p', 'wait_timeout:=120.0'], ros_env)
    code, out = sim.finish(timeout=300)
    assert code == 0 and 'subscriber(s) on /bench/speeds' in out, out
    code, out = trk.finish(timeout=120)
    assert code == 0 and ', 0 dropped, 0 gaps' in out, out
    assert re.search(r'order_tracker: 19\d\d samples', out), out     # the whole second


def test_qos_overrides_apply_and_a_wrong_one_is_one_line(ros_env):
    """``-p qos_overrides./dmf/speeds.publisher.reliability:=best_effort`` (any ROS 2 node's
    QoS overrides; it was refused as 'expected -p NAME:=VALUE').  Best effort on both ends:
    every batch arrives; best effort offered to the tracker's reliable request: the override
    is in force, the tracker names the incompatible QoS.  A misspelt topic or a value rclpy
    cannot apply: one line, status 2."""
    over = '-p qos_overrides./dmf/speeds.{}.reliability:=best_effort'

    def run(sim_args, trk_args):
        trk = procs.Node('order_tracker', ['--ros-args', '-p', 'exit_at_end:=true',
                                           '-p', 'exit_on_idle:=5.0'] + trk_args, ros_env)
        trk.wait_line('tracking orders')
        sim = procs.Node('powertrain_sim', ['--ros-args', '-p', 'profile:=steady',
                                            '-p', 'duration:=1.0', '-p', 'rate:=0.0',
                                            '-p', 'wait_for:=1'] + sim_args, ros_env)
        return sim, trk
    sim, trk = run(over.format('publisher').split(), over.format('subscription').split())
    assert sim.finish(timeout=300)[0] == 0
    code, out = trk.finish(timeout=120)
    assert code == 0 and re.search(r'order_tracker: 19\d\d samples, 0 dropped', out), out
    # the tracker names the incompatible QoS on discovering the publisher, which lives as
    # long as the simulator waits for a match: 3 s raced a loaded machine's discovery
    sim, trk = run(over.format('publisher').split() + ['-p', 'wait_timeout:=15.0'], [])
    trk.wait_line('incompatible QoS with a publisher of /dmf/speeds')
    code, out = sim.finish(timeout=300)
    assert code == 2 and 'subscriber(s) on /dmf/speeds; 0 matched' in out, out
    trk.signal(signal.SIGINT)
    assert trk.finish(timeout=120)[0] == 0
    for args, needle in (
            (['-p', 'qos_overrides./dmf/sped.publisher.depth:=5'],
             "unknown QoS override 'qos_overrides./dmf/sped.publisher.depth'; did you mean "
             'qos_overrides./dmf/speeds.publisher.depth?'),
            # a misspelt policy ran silently (ROS ignores an override no one declares)
            (['-p', 'qos_overrides./dmf/speeds.publisher.relability:=best_effort'],
             'did you mean qos_overrides./dmf/speeds.publisher.reliability?'),
            (['-p', 'qos_overrides./dmf/speeds.publsher.depth:=5'],
             'expected qos_overrides.TOPIC.publisher|subscription.'),
            # the edge streams exist only with publish_edges
            (['-p', 'qos_overrides./dmf/edges/primary.publisher.depth:=5'],
             "unknown QoS override 'qos_overrides./dmf/edges/primary.publisher.depth'"),
            (['-p', 'qos_overrides./dmf/speeds.publisher.reliability:=maybe'],
             "reliability = 'maybe': expected reliable, best_effort"),
            # a depth DDS cannot take: -5 was rcutils' multi-line error-state dump before the
            # failure, 0 ran on the system default after a UserWarning
            (['-p', 'qos_overrides./dmf/speeds.publisher.depth:=-5'],
             'depth = -5: expected a history depth, an integer in [1, 2147483647]'),
            (['-p', 'qos_overrides./dmf/speeds.publisher.depth:=0'],
             'depth = 0: expected a history depth')):
        sim = procs.Node('powertrain_sim', ['--ros-args', '-p', 'duration:=0.2'] + args, ros_env)
        code, out = sim.finish(timeout=300)
        errors = [ln for ln in out.splitlines() if 'error' in ln]
        assert code == 2 and len(errors) == 1 and needle in errors[0], out
        assert 'Traceback' not in out
        if 'unknown QoS override' in needle or 'did you mean' in needle or \
                'expected reliable' in needle:
            # refused before the model is built (a first run compiles for a minute)
            assert 'model ready' not in out, out


def test_a_second_node_of_the_same_name_is_warned_about(ros_env):
    """Two order_trackers started without a name or namespace of their own: ROS runs both
    silently (parameter requests reach either, their statuses share one name); each now
    warns once, naming the fix, and still ends cleanly."""
    first = procs.Node('order_tracker', [], ros_env)
    first.wait_line('tracking orders')
    second = procs.Node('order_tracker', [], ros_env)
    for node in (first, second):
        node.wait_line('2 nodes named /order_tracker in this domain', timeout=300)
    for node in (first, second):
        node.signal(signal.SIGINT)
        code, out = node.finish()
        assert code == 0 and out.count('nodes named /order_tracker') == 1, out
        assert '-r __node:=NAME' in out and 'Traceback' not in out, out


def test_a_shared_wildcard_params_file_serves_several_nodes(ros_env, tmp_path):
    """One ``/**:`` file for the simulator and the tracker (launch files pass one to
    several nodes): each takes its own parameters, and a parameter of another node of the
    suite is ignored with one line, as ROS ignores an override a node does not declare (the
    simulator refused "unknown parameter 'damper'", exit 2).  A name no node has is still
    refused, and so is another node's parameter given to this one by -p."""
    shared = tmp_path / 'shared.yaml'
    shared.write_text('/**:\n  ros__parameters:\n    rate: 0.0\n    duration: 0.3\n'
                      '    damper: bifilar\n    exit_at_end: true\n')
    idle = ['-p', 'profile:=idle', '-p', f'config:={config_path("idle_dmf.yaml")}']
    trk = procs.Node('order_tracker', ['--ros-args', '--params-file', str(shared)], ros_env)
    trk.wait_line('tracking orders')
    sim = procs.Node('powertrain_sim', ['--ros-args', '--params-file', str(shared)] + idle +
                     ['-p', 'wait_for:=1'], ros_env)
    code, out = sim.finish(timeout=300)
    assert code == 0 and 'ignoring damper of its shared section' in out, out
    assert re.search(r'profile finished: [1-6]\d\d samples', out), out     # its 0.3 s
    code, out = trk.finish(timeout=120)                         # exit_at_end from the file
    assert code == 0 and 'ignoring rate of its shared section' in out, out
    assert 'DMF + bifilar' in out, out                          # its damper from the file
    wrong = tmp_path / 'wrong.yaml'
    wrong.write_text(shared.read_text() + '    rmp: 2000.0\n')
    for args, needle in ((['--params-file', str(shared), '-p', 'damper:=dmf'],
                          "unknown parameter 'damper'"),
                         (['--params-file', str(wrong)], "unknown parameter 'rmp'")):
        proc = subprocess.run(pipeline.executable('powertrain_sim') + ['--ros-args'] + args +
                              idle, env=ros_env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2 and needle in proc.stderr, proc.stderr


def test_a_shared_params_file_may_hold_qos_overrides_for_both_ends(ros_env, tmp_path):
    """A ``/**:`` file with the QoS of both ends of /dmf/speeds (best effort for the
    simulator's publisher and the tracker's subscription): each node takes its own and
    ignores the other end's with one line, as ROS ignores an override a node does not
    declare (both refused the file: "unknown QoS override ...subscription.reliability").
    Every batch arrives."""
    shared = tmp_path / 'shared_qos.yaml'
    shared.write_text('/**:\n  ros__parameters:\n    qos_overrides:\n      /dmf/speeds:\n'
                      '        publisher: {reliability: best_effort}\n'
                      '        subscription: {reliability: best_effort}\n')
    files = ['--ros-args', '--params-file', str(shared)]
    trk = procs.Node('order_tracker', files + ['-p', 'exit_at_end:=true',
                                               '-p', 'exit_on_idle:=5.0'], ros_env)
    trk.wait_line('tracking orders')
    sim = procs.Node('powertrain_sim', files + [
        '-p', 'profile:=steady', '-p', 'duration:=1.0', '-p', 'rate:=0.0',
        '-p', 'wait_for:=1'], ros_env)
    code, out = sim.finish(timeout=300)
    assert code == 0, out
    assert out.count('ignoring qos_overrides./dmf/speeds.subscription.reliability') == 1, out
    code, out = trk.finish(timeout=120)
    assert code == 0 and re.search(r'order_tracker: 19\d\d samples, 0 dropped', out), out
    assert out.count('ignoring qos_overrides./dmf/speeds.publisher.reliability') == 1, out
    assert 'Traceback' not in out


NO_EVENTS_EXECUTOR = r"""
import sys
sys.modules['rclpy.experimental.events_executor'] = None     # as rclpy before 7.1.4
from dmf_cpva_ros.nodes import order_tracker
order_tracker.main(sys.argv[1:])
"""


def test_nodes_run_on_a_jazzy_rclpy_without_the_events_executor(ros_env):
    """rclpy.experimental.events_executor came to Jazzy with rclpy 7.1.4 (2025-04); on an
    install from before, simulator and tracker ended at start with 'internal error:
    ModuleNotFoundError' (status 1).  They fall back to the Python executor, say so, and
    track the whole stream."""
    trk = subprocess.Popen([sys.executable, '-c', NO_EVENTS_EXECUTOR, '--ros-args',
                            '-p', 'exit_at_end:=true'], env=ros_env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    sim = procs.Node('powertrain_sim', ['--ros-args', '-p', 'profile:=steady',
                                        '-p', 'duration:=1.0', '-p', 'rate:=0.0',
                                        '-p', 'wait_for:=1'], ros_env)
    code, out = sim.finish(timeout=300)
    assert code == 0, out
    text, _ = trk.communicate(timeout=120)
    assert trk.returncode == 0, text
    assert 'no EventsExecutor' in text and 'Traceback' not in text, text
    assert re.search(r'order_tracker: 19\d\d samples, 0 dropped', text), text


def test_a_shipped_chain_is_named_from_any_directory(ros_env, tmp_path):
    """``ros2 run dmf_cpva_ros powertrain_sim --ros-args -p config:=calibrated/idle_dmf.yaml``
    from a home directory: 'HOME/calibrated/idle_dmf.yaml: config file not found' (the
    shipped chains live in the package's share/config).  A name not found where the node
    runs is looked up there; one found nowhere is one line listing the shipped chains."""
    base = ['--ros-args', '-p', 'duration:=0.05', '-p', 'rate:=0.0']
    ok = subprocess.run(pipeline.executable('powertrain_sim') + base +
                        ['-p', 'config:=calibrated/idle_dmf.yaml'], cwd=tmp_path, env=ros_env,
                        capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0 and 'idle_dmf_calibrated: profile runup' in ok.stderr, ok.stderr
    bad = subprocess.run(pipeline.executable('powertrain_sim') + base +
                         ['-p', 'config:=calibrated/idle_dfm.yaml'], cwd=tmp_path,
                         env=ros_env, capture_output=True, text=True, timeout=300)
    lines = [ln for ln in bad.stderr.splitlines() if ln.strip()]
    assert bad.returncode == 2 and len(lines) == 1, bad.stderr
    assert "parameter config = 'calibrated/idle_dfm.yaml': no such file in" in lines[0]
    assert 'calibrated/idle_dmf.yaml' in lines[0] and 'params' not in lines[0], lines[0]
    # a file of that name where the node runs comes first
    (tmp_path / 'calibrated').mkdir()
    (tmp_path / 'calibrated' / 'idle_dmf.yaml').write_text('nmae: x\n')
    own = subprocess.run(pipeline.executable('powertrain_sim') + base +
                         ['-p', 'config:=calibrated/idle_dmf.yaml'], cwd=tmp_path,
                         env=ros_env, capture_output=True, text=True, timeout=300)
    assert own.returncode == 2 and 'nmae' in own.stderr, own.stderr
