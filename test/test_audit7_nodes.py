"""bag_recorder and bag_player closing lines, found misleading in the user audit."""
import json
import os
import signal
import subprocess
import sys

from dmf_cpva_ros import pipeline

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)


def test_an_empty_recording_says_why(ros_env, tmp_path):
    """A recorder that got nothing printed 'wrote 0 messages to BAG ()'; it names the topics
    no publisher appeared for."""
    out = str(tmp_path / 'empty')
    res = subprocess.run(pipeline.executable('bag_recorder') + [
        '--ros-args', '-p', f'output:={out}', '-p', 'topics:=[/a7/nobody]',
        '-p', 'max_duration:=1.0'], env=ros_env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    line = [ln for ln in res.stdout.splitlines() if ln.startswith('bag_recorder: wrote')]
    assert line == [f'bag_recorder: wrote 0 messages to {out} (no publisher of /a7/nobody '
                    f'appeared)'], res.stdout
    assert os.path.isfile(os.path.join(out, 'metadata.yaml'))


def test_a_looping_player_counts_its_passes(ros_env, tmp_path):
    """With loop:=true the closing line said 'log time spanned' the first message of the first
    pass to the last of the last one (the passes' span looked like the bag's); it counts the
    passes and their messages instead."""
    from test_bags import listen

    from dmf_cpva_ros.bag.reader import BagReader
    bag = os.path.join(ROOT, 'bags', 'idle_dmf')
    with BagReader(bag) as reader:
        start = reader.start_ns + int(19.0e9)
        n = sum(1 for *_, ns, _ in reader.messages(['/dmf/speeds']) if ns >= start)
    assert 5 < n < 40
    spec = {'/dmf/speeds': {'type': 'std_msgs/msg/Float64MultiArray', 'expect': 3 * n}}
    listener, heard = listen(ros_env, tmp_path, spec)
    player = subprocess.Popen(pipeline.executable('bag_player') + [
        '--ros-args', '-p', f'bag:={bag}', '-p', 'topics:=[/dmf/speeds]', '-p', 'loop:=true',
        '-p', 'start_offset:=19.0', '-p', 'rate:=5.0', '-p', 'wait_for:=1'], env=ros_env,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    listener.wait(timeout=300)
    assert len(json.load(open(heard))['/dmf/speeds']) >= 3 * n
    player.send_signal(signal.SIGINT)
    out, err = player.communicate(timeout=120)
    assert player.returncode == 0, err
    line = [ln for ln in out.splitlines() if ln.startswith('bag_player:')]
    assert len(line) == 1, out
    passes = int(line[0].split('(')[1].split(' passes')[0])
    assert passes >= 3 and f'passes of {n} messages' in line[0], line
    assert 'log time spanned' not in line[0]


def test_a_relative_topic_name_is_recorded_as_ros2_bag_record_does(ros_env, tmp_path):
    """``topics:=[dmf/speeds]`` (no leading slash: /dmf/speeds in the root namespace, as
    ``ros2 bag record`` expands it) was compared with the graph's names as given: the recorder
    never subscribed, and a simulator waiting for its subscriber waited for ever.  A name that
    is no topic name is refused in one line, before the bag is created."""
    import procs
    out = str(tmp_path / 'rel')
    rec = procs.Node('bag_recorder', [
        '--ros-args', '-p', f'output:={out}', '-p', 'topics:=[dmf/speeds]',
        '-p', 'exit_at_end:=true'], ros_env)
    sim = None
    try:
        rec.wait_line('recording /dmf/speeds into')
        sim = procs.Node('powertrain_sim', [
            '--ros-args', '-p', 'profile:=steady', '-p', 'duration:=0.5', '-p', 'rate:=0.0',
            '-p', 'wait_for:=1', '-p', 'wait_timeout:=60.0'], ros_env)
        code, text = sim.finish(timeout=180)
        assert code == 0, text
        code, text = rec.finish(timeout=120)
        assert code == 0, text
    finally:
        for proc in (sim, rec):
            if proc is not None and proc.popen.poll() is None:
                proc.signal(signal.SIGINT)
                proc.finish(timeout=120)
    assert f'bag_recorder: wrote 10 messages to {out} (/dmf/speeds: 10)' in text, text
    bad = subprocess.run(pipeline.executable('bag_recorder') + [
        '--ros-args', '-p', f'output:={tmp_path / "bad"}', '-p', 'topics:=[dmf speeds]'],
        env=ros_env, capture_output=True, text=True, timeout=120)
    errors = [ln for ln in bad.stderr.splitlines() if ln.strip()]
    assert bad.returncode == 2 and 'Traceback' not in bad.stderr, bad.stderr
    assert len(errors) == 1 and "parameter topics: 'dmf speeds' is not a topic name" in \
        errors[0], bad.stderr
    assert not (tmp_path / 'bad').exists()


def test_a_sim_time_recorder_without_a_clock_says_so(ros_env, tmp_path):
    """``use_sim_time:=true`` and nothing publishing /clock (a player without clock:=true,
    its /clock left out): every message is logged at sim time 0, as ros2 bag record
    --use-sim-time does, and the bag replays in an instant; nothing said so.  One warning
    now, and the closing line counts them.  With the player's /clock the bag has its time
    line."""
    from dmf_cpva_ros.bag.reader import BagReader
    bag = os.path.join(ROOT, 'bags', 'idle_dmf')
    with BagReader(bag) as reader:
        n = reader.topic_info['/dmf/speeds'].count
    for clock in (False, True):
        out = str(tmp_path / f'rec_{clock}')
        rec = subprocess.Popen(pipeline.executable('bag_recorder') + [
            '--ros-args', '-p', f'output:={out}', '-p', 'use_sim_time:=true',
            '-p', 'topics:=[/dmf/speeds]', '-p', 'exit_at_end:=true'], env=ros_env,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        player = subprocess.run(pipeline.executable('bag_player') + [
            '--ros-args', '-p', f'bag:={bag}', '-p', 'rate:=0.0', '-p', 'wait_for:=1',
            '-p', f'clock:={str(clock).lower()}', '-p', 'topics:=[/dmf/speeds]'],
            env=ros_env, capture_output=True, text=True, timeout=180)
        assert player.returncode == 0, player.stderr
        text, _ = rec.communicate(timeout=120)
        assert rec.returncode == 0, text
        warned = [ln for ln in text.splitlines() if 'no /clock received yet' in ln]
        line = [ln for ln in text.splitlines() if ln.startswith('bag_recorder: wrote')]
        assert len(line) == 1 and f'wrote {n} messages' in line[0], text
        with BagReader(out) as reader:
            span = (reader.end_ns - reader.start_ns) * 1e-9
        if clock:       # on the bag's time line (a first batch may beat the first /clock)
            assert span > 1.0 and 'at sim time 0' not in line[0], (span, text)
        else:
            assert span == 0.0, span
            assert len(warned) == 1, text
            assert f'{n} logged before any /clock arrived, at sim time 0' in line[0], text


RATE_SETTER = r"""
import sys, time
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import Float64MultiArray
from dmf_cpva_ros.nodes.common import STREAM_QOS
from dmf_cpva_ros.nodes.exit_watchdog import arm
rclpy.init()
node = rclpy.create_node('rate_setter')
got = []
node.create_subscription(Float64MultiArray, '/dmf/speeds', lambda m: got.append(1), STREAM_QOS)
client = AsyncParameterClient(node, '/bag_player')
assert client.wait_for_services(timeout_sec=120), 'no parameter services of /bag_player'
end = time.monotonic() + 120
while not got and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
first = time.monotonic()
future = client.set_parameters([Parameter('rate', value=float(sys.argv[1]))])
rclpy.spin_until_future_complete(node, future, timeout_sec=120)
print('SET', [r.successful for r in future.result().results], flush=True)
print(f'SET after {time.monotonic() - first:.3f} s', flush=True)
arm(0)
"""


def test_a_rate_set_while_playing_acts_from_the_next_message(ros_env):
    """``ros2 param set /bag_player rate 20`` while a bag plays at 1 x: it was accepted and
    acted only from a loop's next pass, so the 10 s left of the bag took 10 s; as
    ``ros2 bag play``'s rate service it paces from the next message on: the bag's time left
    when the setter had its answer (the setter's first message to the answer ran at 1 x)
    took less than half of it, not all of it."""
    bag = os.path.join(ROOT, 'bags', 'idle_dmf')
    setter = subprocess.Popen([sys.executable, '-c', RATE_SETTER, '20.0'], env=ros_env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    player = subprocess.run(pipeline.executable('bag_player') + [
        '--ros-args', '-p', f'bag:={bag}', '-p', 'topics:=[/dmf/speeds]', '-p', 'rate:=1.0',
        '-p', 'wait_for:=1'], env=ros_env, capture_output=True, text=True, timeout=300)
    said, _ = setter.communicate(timeout=120)
    assert player.returncode == 0 and 'SET [True]' in said, (player.stderr, said)
    line = [ln for ln in player.stdout.splitlines() if ln.startswith('bag_player:')][0]
    took = float(line.split(' replayed in ')[1].split(' s')[0])
    spanned = float(line.split('log time spanned ')[1].split(' s')[0])
    # raced: 'took < 5 s' of a 10 s bag left the set 4.5 s from the first message, a time
    # a loaded machine's parameter request exceeded.  The whole 20 s bag now, and the part
    # of it left at the answer is what must go at least twice as fast as real time
    t_set = float(said.split('SET after ')[1].split(' s')[0])
    left = spanned - t_set
    assert spanned > 19.5 and left > 2.0, (line, said)    # the answer came with bag to play
    assert took - t_set < left / 2, (line, said)


def test_use_sim_time_set_while_recording_is_refused(ros_env, tmp_path):
    """``ros2 param set /bag_recorder use_sim_time true`` was accepted and did nothing: the
    recorder chose its log times' base at the start and went on with the receive times.  It
    is refused now with the reason; other settable parameters still are set."""
    feeder = os.path.join(HERE, 'ros7_feeder.py')
    out = str(tmp_path / 'rec')
    # raced: max_duration 60 s (wall, from the recorder's start) against the feeder's start
    # and request on a loaded machine: a recorder already ended had no service to answer.
    # Its end now comes from the 0.5 s the feeder sets, the 600 s only a bound
    rec = subprocess.Popen(pipeline.executable('bag_recorder') + [
        '--ros-args', '-p', f'output:={out}', '-p', 'max_duration:=600.0'], env=ros_env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    plan = [{'set': {'use_sim_time': True, 'max_duration': 0.5}, 'node': '/bag_recorder'}]
    said = subprocess.run([sys.executable, feeder, json.dumps(plan)], env=ros_env,
                          capture_output=True, text=True, timeout=180).stdout
    text, _ = rec.communicate(timeout=120)          # ends by its new max_duration
    assert rec.returncode == 0, text
    assert 'set use_sim_time True False use_sim_time is fixed while recording' in said, said
    assert 'set max_duration 0.5 True' in said, said


def _empty_bag(path):
    """A bag of /dmf/speeds without a message, as another tool's writer leaves it."""
    from pathlib import Path

    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.add_connection('/dmf/speeds', 'std_msgs/msg/Float64MultiArray', typestore=store)


def test_a_player_of_an_empty_bag_says_there_is_nothing_to_replay(ros_env, tmp_path):
    """It said 'replaying /dmf/speeds from BAG' and ended without a word; with loop:=true it
    spun a core for ever, each pass publishing nothing."""
    bag = str(tmp_path / 'empty')
    _empty_bag(bag)
    for loop in ('false', 'true'):
        res = subprocess.run(pipeline.executable('bag_player') + [
            '--ros-args', '-p', f'bag:={bag}', '-p', f'loop:={loop}'], env=ros_env,
            capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        err = res.stderr + res.stdout
        assert f'{bag}: nothing to replay (/dmf/speeds holds no messages)' in err, err
        assert 'replaying /dmf/speeds' not in err
