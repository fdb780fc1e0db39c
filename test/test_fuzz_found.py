"""Bad input a seeded fuzzer found to end in a traceback, a hang or a crash: each is now one
line naming what is wrong and a non-zero exit."""
import os

import pytest

from dmf_cpva_ros import cli

CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'config')


def _one_error(capsys, argv):
    code = cli.main(argv)
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    assert code == 2 and 'Traceback' not in out.err, (argv, code, out.err)
    assert len(lines) == 1 and lines[0].startswith('dmf-cpva: error: '), out.err
    return lines[0]


@pytest.mark.parametrize('firing', ['[1, 3, null, 2]', "[1, 3, '4', 2]", '[1, [3], 4, 2]',
                                    '[1, 3, 4.5, 2]', '[true, 3, 4, 2]'])
def test_a_firing_order_entry_that_is_no_integer_is_named(firing, tmp_path, capsys):
    """`firing_order: [1, 3, null, 2]` was "TypeError: '<' not supported between instances of
    'NoneType' and 'int'" out of sorted(), a traceback."""
    text = open(os.path.join(CONFIG, 'idle_dmf.yaml')).read()
    assert 'firing_order: [1, 3, 4, 2]' in text
    path = tmp_path / 'chain.yaml'
    path.write_text(text.replace('firing_order: [1, 3, 4, 2]', f'firing_order: {firing}'))
    line = _one_error(capsys, ['modal', str(path)])
    assert 'engine.firing_order' in line and 'permutation of cylinders 1..4' in line


def _small_bag(tmp_path, capsys):
    """A bag of /dmf/speeds and /clock written by `dmf-cpva import` of a 1500 rpm speed CSV."""
    src = tmp_path / 'speed.csv'
    t = [k / 2000.0 for k in range(4000)]
    src.write_text('t_s,omega_rad_s\n' + ''.join(f'{a:.6f},157.0\n' for a in t))
    bag = tmp_path / 'bag'
    assert cli.main(['import', str(src), '-o', str(bag)]) == 0
    capsys.readouterr()
    return bag


@pytest.mark.parametrize('command', [['bag', 'info'], ['track']])
@pytest.mark.parametrize('edit', [('depth: 0', 'depth: {}'),
                                  ('sec: 9223372036', 'sec: forever')])
def test_a_metadata_qos_profile_of_the_wrong_type_is_named(command, edit, tmp_path, capsys):
    """`depth: {}` or a duration's `sec: forever` in metadata.yaml was a TypeError /
    ValueError traceback out of int() (bag info, track, replay); now one line naming the
    topic, and `bag repair` (which reads the MCAP file itself) writes the bag anew."""
    bag = _small_bag(tmp_path, capsys)
    meta = bag / 'metadata.yaml'
    text = meta.read_text()
    assert edit[0] in text
    meta.write_text(text.replace(edit[0], edit[1]))
    argv = command + [str(bag)] + (['-o', str(tmp_path / 'o.csv')] if command == ['track']
                                   else [])
    line = _one_error(capsys, argv)
    assert 'offered QoS profiles of /' in line and 'metadata.yaml' in line
    assert 'dmf-cpva bag repair' in line


@pytest.mark.parametrize('command', [['bag', 'info'], ['track']])
@pytest.mark.parametrize('length,was', [(2 ** 64 - 16, 'index-sized integer'),
                                        (2 ** 62, 'the memory')])
def test_an_mcap_summary_record_of_an_impossible_length_is_a_damaged_file(command, length, was,
                                                                          tmp_path, capsys):
    """A damaged length of the first summary record: 2**64 - 16 bytes was "OverflowError:
    cannot fit 'int' into an index-sized integer" out of rosbags, a traceback; 2**62 bytes
    was 'out of memory (a shorter --duration or fewer cases?)', of a file of 50 kB.  Now the
    damaged-MCAP line that names `bag repair`."""
    import struct
    bag = _small_bag(tmp_path, capsys)
    mcap = next(bag.glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    # footer: opcode 0x02, u64 length 20, u64 summary_start, u64 summary_offset_start,
    # u32 crc, then the 8-byte magic
    footer = len(data) - 8 - 29
    assert data[footer] == 0x02
    summary_start = struct.unpack_from('<Q', data, footer + 9)[0]
    # the index rosbags reads starts at the data end: the DataEnd record (0x0F, 13 bytes)
    # just before the summary section
    data_end = summary_start - 13
    assert data[data_end] == 0x0F
    struct.pack_into('<Q', data, summary_start + 1, length)
    mcap.write_bytes(bytes(data))
    argv = command + [str(bag)] + (['-o', str(tmp_path / 'o.csv')] if command == ['track']
                                   else [])
    line = _one_error(capsys, argv)
    assert 'damaged MCAP file' in line and 'dmf-cpva bag repair' in line
    assert was in line or length < 2 ** 63


@pytest.mark.parametrize('node,extra', [('order_tracker', []),
                                        ('bag_recorder', ['-p', 'output:={d}/rec'])])
@pytest.mark.parametrize('param', ['use_sim_time', 'start_type_description_service'])
def test_an_empty_list_for_an_rclpy_parameter_is_one_line(node, extra, param, ros_env,
                                                          tmp_path):
    """`-p use_sim_time:=[]` (rcl reads an empty list as no value) was "internal error:
    ParameterUninitializedException: The parameter 'use_sim_time' is not initialized",
    status 1; now one line naming the parameter, status 2, and no bag is created."""
    from procs import Node
    args = ['--ros-args', '-p', f'{param}:=[]'] + [a.replace('{d}', str(tmp_path))
                                                   for a in extra]
    code, text = Node(node, args, ros_env).finish(timeout=120)
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert code == 2 and 'Traceback' not in text and len(lines) == 1, text
    assert lines[0] == (f'{node}: error: parameter {param}: no value (an empty list?); '
                        f'expected true or false'), text
    assert not (tmp_path / 'rec').exists()


@pytest.mark.parametrize('command', ['track', 'import'])
def test_lenient_of_a_csv_whose_time_stamps_all_repeat_is_one_line(command, tmp_path, capsys):
    """Every time stamp the same (a logger that wrote its start time on each row): with
    --lenient, `track` was "ZeroDivisionError: float division by zero" in sample_rate() and
    `import` "ValueError: zero-size array to reduction operation minimum", tracebacks; both
    keep one sample after dropping the others.  Now one line saying so."""
    src = tmp_path / 'speed.csv'
    src.write_text('t_s,omega_rad_s\n' + ''.join(f'1.0,{157.0 + 0.01 * k:.3f}\n'
                                                 for k in range(400)))
    out = tmp_path / ('o.csv' if command == 'track' else 'bag')
    line = _one_error(capsys, [command, str(src), '-o', str(out), '--lenient'])
    assert 'of its 400 time stamps increase' in line and 'at least 8' in line
    assert not out.exists()


def test_a_csv_whose_tail_a_crash_left_as_nul_bytes_is_named_in_a_short_line(tmp_path, capsys):
    """A logger's file cut by a power loss ends in a block of NUL bytes (the file system
    allocated it, the data never came): the refusal quoted the whole cell, a line of 150 kB
    of '\\x00'.  Now the cell's start and its length."""
    text = 't_s,omega_rad_s\n' + ''.join(f'{k / 2000.0:.6f},157.0\n' for k in range(4000))
    data = text.encode()
    src = tmp_path / 'speed.csv'
    src.write_bytes(data[:len(data) - 20000] + b'\0' * 20000)
    line = _one_error(capsys, ['track', str(src), '-o', str(tmp_path / 'o.csv')])
    assert 'a value is not a number' in line and 'characters)' in line
    assert len(line) < 300 + len(str(src)), len(line)


def _limited(argv, tmp_path):
    """`dmf-cpva ARGV` in a child of at most 4 GB of address space: the cases below asked
    for 16 GB to 477 GiB before they were refused (the first drew the OOM killer)."""
    import resource
    import subprocess
    import sys

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
    root = os.path.dirname(CONFIG)
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1',
               PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get('PYTHONPATH')])))
    proc = subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli'] + argv, cwd=tmp_path,
                          env=env, preexec_fn=limit, capture_output=True, text=True,
                          timeout=300)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr, proc.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith('dmf-cpva: error: '), proc.stderr
    return lines[0]


@pytest.mark.parametrize('kind,flags', [
    ('speed', ['track', '--lenient']),
    ('speed', ['track', '--lenient', '--method', 'streaming']),
    ('speed', ['import', '--lenient']),
    ('edges', ['track', '--teeth', '60']),
    ('edges', ['import', '--teeth', '60'])])
def test_a_time_stamp_far_off_the_others_is_named_not_out_of_memory(kind, flags, tmp_path):
    """One time stamp 1e6 s off a 2 s record (the rows after it shifted): `import --lenient`
    filled the hole at 2 kHz (16 GB: the OOM killer ended it, SIGKILL), `track --lenient`
    asked for a 477 GiB angle grid, the streaming method worked through 5e7 hops, and an
    edge file 2e9 samples: 'out of memory (a shorter --duration or fewer cases?)', an option
    track has not.  Now one line naming the hole."""
    if kind == 'speed':
        rows = [(k / 2000.0, 157.0) for k in range(4000)]
        text = 't_s,omega_rad_s\n' + ''.join(
            f'{t + (1e6 if k >= 600 else 0.0):.6f},{w:.3f}\n' for k, (t, w) in enumerate(rows))
    else:
        rows = [k * 2.0 * 3.141592653589793 / 60 / 157.0 for k in range(1, 1800)]
        text = 't_s\n' + ''.join(f'{t + (1e6 if k >= 900 else 0.0):.9f}\n'
                                 for k, t in enumerate(rows))
    (tmp_path / 'in.csv').write_text(text)
    out = 'o.csv' if flags[0] == 'track' else 'bag'
    line = _limited([flags[0], 'in.csv', '-o', out] + flags[1:], tmp_path)
    assert 'resampling grid' in line and 'largest hole is 1e+06 s' in line, line
    assert not (tmp_path / out).exists()


@pytest.mark.parametrize('command', [['simulate', '--method', m] for m in
                                     ('rk4', 'etd4', 'exp', 'verlet')] + [['modal']])
@pytest.mark.parametrize('key', ['K', 'c'])
def test_a_shaft_value_of_1e308_is_named_not_a_linalg_traceback(command, key, tmp_path,
                                                                capsys):
    """`K: 1e308` (or `c:`) is in the schema's range (> 0) but overflows the chain's
    matrices: simulate was "numpy.linalg.LinAlgError: Array must not contain infs or NaNs"
    (rk4, verlet) or "OverflowError: cannot convert float infinity to integer" in expm (etd4,
    exp), modal "LinAlgError: The algorithm failed to compute an eigenvalue", tracebacks.
    Now one line naming the config's largest value."""
    text = open(os.path.join(CONFIG, 'idle_dmf.yaml')).read()
    old = '{type: shaft, between: [cyl1, cyl2], K: 3.0e5, c: 6.0}'
    assert old in text
    new = old.replace('K: 3.0e5', 'K: 1.0e308') if key == 'K' else old.replace('c: 6.0',
                                                                                 'c: 1.0e308')
    path = tmp_path / 'chain.yaml'
    path.write_text(text.replace(old, new))
    if command[0] == 'modal' and key == 'c':
        assert cli.main(['modal', str(path)]) == 0       # the damping is not in the modes
        return
    out = ['--duration', '0.05', '-o', str(tmp_path / 'x.npz')] if command[0] == 'simulate' \
        else []
    line = _one_error(capsys, [command[0], str(path)] + command[1:] + out)
    assert 'the linearised chain overflows' in line, line
    assert f'its largest value is couplings[2].{key} = 1e+308' in line, line


@pytest.mark.parametrize('edit,needle', [
    (('r_arc: 0.1 ', 'r_arc: 1.0e308 '), 'couplings[7].r_arc: 1e+308 m is out of range; '
                                         'expected >= 0 m and <= 1 m'),
    (('output_rate: 4000.0', 'output_rate: 1.0e-308'),
     'solver.output_rate: 1e-308 Hz stores one sample every 1e+308 s')])
@pytest.mark.parametrize('command', ['modal', 'simulate'])
def test_an_arc_radius_or_output_rate_past_the_floats_is_one_line(edit, needle, command,
                                                                  tmp_path, capsys):
    """Each numeric key of idle_dmf.yaml set to 1e308, 1e-308, -0 and 1e15 in turn: two were
    tracebacks.  `r_arc: 1e308` overflowed r_arc^2 ("OverflowError: (34, 'Numerical result
    out of range')", modal and simulate); it is a radius in m, at most 1 m as engine.bore.
    `output_rate: 1e-308` was math.ceil(inf) in the step choice (simulate)."""
    text = open(os.path.join(CONFIG, 'idle_dmf.yaml')).read()
    assert edit[0] in text
    path = tmp_path / 'chain.yaml'
    path.write_text(text.replace(edit[0], edit[1]))
    argv = [command, str(path)] + (['--duration', '0.05', '-o', str(tmp_path / 'x.npz')]
                                   if command == 'simulate' else [])
    if command == 'modal' and 'output_rate' in edit[0]:
        assert cli.main(argv) == 0                      # no time step in the modes
        return
    assert needle in _one_error(capsys, argv)


@pytest.mark.parametrize('value', [-1e308, 1e19, 2.0 ** 63])
def test_an_integer_parameter_past_64_bits_is_named_as_given(value):
    """``-p teeth_primary:=-1e308`` (a float that is a whole number) was converted to its
    integer and refused for its range with all 309 digits of it; ROS's integers have 64 bits,
    so it is refused as it was given."""
    from dmf_cpva_ros.errors import DmfCpvaError
    from dmf_cpva_ros.nodes.common import coerce
    with pytest.raises(DmfCpvaError) as err:
        coerce('teeth_primary', value, 133)
    text = str(err.value)
    assert text == f"parameter teeth_primary = {value!r}: expected an integer of ROS's 64 bits"
    assert coerce('teeth_primary', 60.0, 133) == 60
