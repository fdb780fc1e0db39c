"""Inputs found wrong in the user audit of record / replay and the measurement formats."""
import os
import re
import shutil

import numpy as np

from dmf_cpva_ros import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BAG = os.path.join(ROOT, 'bags', 'runup_dmf')


def run(argv, capsys):
    code = cli.main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def read_csv(path):
    return np.genfromtxt(path, delimiter=',', names=True)



def _assert_exact_second_order(out):
    """The steady 1500 rpm recordings of these tests: J8 1000, J10 200 rad/s^2 at order 2."""
    res = read_csv(out)
    ok = (res['flags'] == 0) & (res['t_s'] > 0.5) & (res['t_s'] < 5.5)
    assert ok.sum() > 400
    np.testing.assert_allclose(res['o2_J8_rad_s2'][ok], 1000.0, rtol=2e-3)
    np.testing.assert_allclose(res['o2_J10_rad_s2'][ok], 200.0, rtol=2e-3)

def test_track_reads_a_bag_directory_without_metadata(tmp_path, capsys):
    """A bag directory that holds only its .mcap (as the README says every reader takes) is
    tracked like the bag with its metadata.yaml, with --topic and without."""
    bare = tmp_path / 'bare'
    bare.mkdir()
    shutil.copy(os.path.join(BAG, 'runup_dmf_0.mcap'), bare)
    for extra in ([], ['--topic', '/dmf/speeds']):
        ref, got = str(tmp_path / 'ref.csv'), str(tmp_path / 'got.csv')
        code, _, err = run(['track', BAG, '--out', ref] + extra, capsys)
        assert code == 0, err
        code, _, err = run(['track', str(bare), '--out', got] + extra, capsys)
        assert code == 0, err
        a, b = read_csv(ref), read_csv(got)
        assert len(a) > 100 and a.dtype.names == b.dtype.names
        for name in a.dtype.names:
            np.testing.assert_array_equal(a[name], b[name])


def test_track_of_a_killed_recording_names_the_repair(tmp_path, capsys):
    """A recorder killed before it wrote metadata.yaml leaves a directory with an unfinished
    .mcap: track says so and how to salvage it (as bag info and replay do), not "not a bag"."""
    killed = tmp_path / 'killed'
    killed.mkdir()
    data = open(os.path.join(BAG, 'runup_dmf_0.mcap'), 'rb').read()
    (killed / 'killed_0.mcap').write_bytes(data[:len(data) // 2])
    for extra in ([], ['--topic', '/dmf/speeds']):
        code, _, err = run(['track', str(killed), '--out', str(tmp_path / 'o.csv')] + extra,
                           capsys)
        assert code == 2
        lines = err.strip().splitlines()
        assert len(lines) == 1 and 'metadata.yaml is missing' in lines[0], err
        assert 'dmf-cpva bag repair' in lines[0]
    empty = tmp_path / 'empty'
    empty.mkdir()
    code, _, err = run(['track', str(empty), '--out', str(tmp_path / 'o.csv')], capsys)
    assert code == 2 and 'not a bag' in err and len(err.strip().splitlines()) == 1


def test_replay_of_a_damaged_bag_says_why(tmp_path, capsys):
    """A bag whose middle chunk is damaged opens (its summary is intact), so the player fails
    part-way; the replay's error is the player's reason, not its closing message count."""
    bad = tmp_path / 'damaged'
    shutil.copytree(BAG, bad)
    f = bad / 'runup_dmf_0.mcap'
    data = bytearray(f.read_bytes())
    mid = len(data) // 3
    data[mid:mid + 200] = bytes(b ^ 0xff for b in data[mid:mid + 200])
    f.write_bytes(bytes(data))
    code, _, err = run(['replay', str(bad)], capsys)
    assert code == 2, err
    first = err.strip().splitlines()[0]
    assert 'bag_player failed (exit 2)' in first, err
    assert 'damaged MCAP file' in first and 'dmf-cpva bag repair' in first, err
    assert 'messages replayed' not in first
    assert 'Traceback' not in err


def _view(args, timeout=300):
    """dmf-cpva view as a process (a view that starts serves until stopped: the timeout)."""
    import subprocess
    import sys
    return subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', 'view', BAG, '--all',
                           '--port', '0'] + args, capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_view_refuses_an_unknown_damper_and_takes_orders_as_track_does(capsys):
    """docs/dashboard.md: --damper dmf|bifilar.  A typo is refused (the node refuses it too)
    instead of serving a page with no paper points; --orders 2,4 is read as track's
    --order 2,4."""
    res = _view(['--damper', 'bifilr'])
    assert res.returncode == 2, res
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "invalid choice: 'bifilr'" in lines[0], res.stderr
    for bad, expect in ((['--orders', '2,x'], "'x' is not a number"),
                        (['--orders', '2,2'], 'order 2 given twice'),
                        (['--orders', '30'], 'expected orders in (0, 24]')):
        res = _view(bad)
        assert res.returncode == 2, res
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and expect in lines[0], res.stderr
    from dmf_cpva_ros.dashboard import orders_arg
    assert orders_arg(['2,4']) == orders_arg(['2', '4']) == (2.0, 4.0)


def _speed_mdf(path, fs, rpm=1500.0, amp=(1000.0, 200.0), duration=6.0):
    """Two speed channels in rpm, sampled at ``fs`` (asammdf's writer); the 2nd order of the
    angular acceleration is exactly ``amp`` (speed W + A / (2 W) sin(2 W t + phi))."""
    import math

    from asammdf import MDF, Signal
    w0 = rpm * math.pi / 30.0
    t = np.arange(0.0, duration, 1.0 / fs)
    m = MDF(version='4.10')
    m.append([Signal((w0 + a / (2 * w0) * np.sin(2 * w0 * t + phi)) * 30.0 / math.pi, t,
                     name=name, unit='rpm')
              for name, a, phi in (('EngSpd', amp[0], 0.3), ('GbxSpd', amp[1], 1.0))])
    m.save(str(path), overwrite=True)
    m.close()
    return str(path)


def test_a_slowly_sampled_speed_channel_is_not_tracked_silently(tmp_path, capsys):
    """A 100 Hz speed channel at 1500 rpm has its 2nd order (50 Hz) at the Nyquist frequency:
    the tracker gave J8 2e-11 rad/s^2, J10 166 and an attenuation of -7e14 %, unflagged,
    exit 0.  Now refused naming the channel and its rate, before any work (with --lenient as
    well: no estimate could be sound; a channel that carries the order over part of the
    run is flagged there with --lenient, test_audit18_nvh); a channel fast enough (1 kHz:
    the order at fs / 20) is tracked to the exact amplitude."""
    slow = _speed_mdf(tmp_path / 'can100.mf4', 100.0)
    argv = ['track', slow, '--primary', 'EngSpd', '--gearbox', 'GbxSpd']
    out = str(tmp_path / 'o.csv')
    for lenient in ([], ['--lenient']):
        code, _, err = run(argv + ['--out', out] + lenient, capsys)
        assert code == 2, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "channel 'EngSpd' is sampled at 100 Hz" in lines[0], err
        assert re.search(r'order 2 is at (49|50)[.0-9]* Hz already at its lowest speed '
                         r'\(1[45]\d\d rpm\): no estimate of it is possible$', lines[0]), err
        assert not os.path.exists(out)
    fast = _speed_mdf(tmp_path / 'daq1k.mf4', 1000.0)
    code, text, err = run(['track', fast, '--primary', 'EngSpd', '--gearbox', 'GbxSpd',
                           '--out', out], capsys)
    assert code == 0, err
    _assert_exact_second_order(out)
    code, text, err = run(['import', slow, '--primary', 'EngSpd', '--out',
                           str(tmp_path / 'bag')], capsys)
    assert code == 0, err
    assert "note: channel 'EngSpd' is sampled at 100 Hz" in text
    assert re.search(r'rpm orders up to 0\.[78]\d*;', text), text


def test_a_channel_name_in_two_mdf_groups_is_not_picked_silently(tmp_path, capsys):
    """A rig logs the same name in two groups (here 'n': the engine at 1 kHz, the gearbox at
    500 Hz).  --primary n took the first group without a word; now it is refused listing
    n@0, n@1, and NAME@GROUP picks one (each gives its own exact amplitude)."""
    import math

    from asammdf import MDF, Signal
    w0 = 1500.0 * math.pi / 30.0
    m = MDF(version='4.10')
    for fs, a in ((1000.0, 1000.0), (500.0, 200.0)):
        t = np.arange(0.0, 6.0, 1.0 / fs)
        m.append([Signal((w0 + a / (2 * w0) * np.sin(2 * w0 * t)) * 30.0 / math.pi, t,
                         name='n', unit='1/min')])
    path = str(tmp_path / 'dup.mf4')
    m.save(path, overwrite=True)
    m.close()
    out = str(tmp_path / 'o.csv')
    code, _, err = run(['track', path, '--primary', 'n', '--out', out], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "channel 'n' is in 2 groups; choose one of n@0, n@1" in lines[0]
    code, _, err = run(['track', path, '--primary', 'n@0', '--gearbox', 'n@1', '--out', out],
                       capsys)
    assert code == 0, err
    _assert_exact_second_order(out)
    code, _, err = run(['track', path, '--primary', 'x', '--out', out], capsys)
    assert code == 2 and 'channels: n@0, n@1' in err


def test_lenient_tracks_through_nan_and_dropped_samples_of_a_speed_channel(tmp_path, capsys):
    """--lenient was accepted for recordings and did nothing: a NaN or a dropped sample in an
    MDF speed channel (CAN dropouts) was refused either way.  Now the strict default says
    that --lenient bridges it, and --lenient flags the estimates around t = 2 s (NaN) and
    t = 4 s (three samples missing); the clean ones keep the exact amplitude."""
    import math

    from asammdf import MDF, Signal
    w0 = 1500.0 * math.pi / 30.0
    t = np.arange(0.0, 6.0, 1e-3)
    n = (w0 + 1000.0 / (2 * w0) * np.sin(2 * w0 * t)) * 30.0 / math.pi
    n[2000] = np.nan
    keep = np.ones(len(t), dtype=bool)
    keep[4000:4003] = False
    m = MDF(version='4.10')
    m.append([Signal(n[keep], t[keep], name='EngSpd', unit='rpm')])
    path = str(tmp_path / 'can.mf4')
    m.save(path, overwrite=True)
    m.close()
    out = str(tmp_path / 'o.csv')
    code, _, err = run(['track', path, '--primary', 'EngSpd', '--out', out], capsys)
    assert code == 2 and 'expected uniform sampling' in err      # the hole, found first
    assert 'track --lenient bridges it' in err and len(err.strip().splitlines()) == 1
    code, _, err = run(['track', path, '--primary', 'EngSpd', '--lenient', '--out', out],
                       capsys)
    assert code == 0, err
    res = read_csv(out)
    flagged = res['flags'] != 0
    inner = (res['t_s'] > 0.3) & (res['t_s'] < 5.7)
    window = 2 * 60.0 / 1500.0                     # 2 revolutions: 80 ms
    near = (np.abs(res['t_s'] - 2.0) < window) | (np.abs(res['t_s'] - 4.0) < window)
    assert flagged[inner & near].sum() >= 4
    assert not flagged[inner & ~near].any()
    ok = inner & ~flagged
    np.testing.assert_allclose(res['o2_J8_rad_s2'][ok], 1000.0, rtol=2e-3)


def test_a_speed_csv_with_a_byte_order_mark_is_read(tmp_path, capsys):
    """A spreadsheet's UTF-8 CSV starts with a byte-order mark: the format was told a CSV,
    then its header refused as '\\ufefft_s,omega_rad_s'.  It reads as without the mark."""
    t = np.arange(4000) / 2000.0
    w = 157.0 + 0.5 * np.sin(2.0 * 157.0 * t)
    text = 't_s,omega_rad_s\n' + ''.join(f'{a:.6f},{b:.9f}\n' for a, b in zip(t, w))
    plain, marked = tmp_path / 'plain.csv', tmp_path / 'marked.csv'
    plain.write_text(text)
    marked.write_bytes(b'\xef\xbb\xbf' + text.encode())
    outs = []
    for src in (plain, marked):
        out = tmp_path / f'o_{src.stem}.csv'
        code, _, err = run(['track', str(src), '--out', str(out)], capsys)
        assert code == 0, err
        outs.append(out.read_text())
    assert outs[0] == outs[1] and len(outs[0].splitlines()) > 100


def _speed_text(n=4000):
    t = np.arange(n) / 2000.0
    w = 1570.0 + 0.5 * np.sin(2.0 * 157.0 * t)
    return 't_s,omega_rad_s\n' + ''.join(f'{a:.6f},{b:.9f}\n' for a, b in zip(t, w))


def test_a_csv_cut_inside_its_last_row_drops_that_row_and_says_so(tmp_path, capsys):
    """A logger killed mid-write leaves '2.000000,15' for '2.000000,1570.12...': read as a
    number it was a speed of 15 rad/s; the cut row is not used, one note names it."""
    from dmf_cpva_ros.formats.csv_files import read_signal_csv
    text = _speed_text()
    whole = tmp_path / 'whole.csv'
    whole.write_text(text)
    cut = tmp_path / 'cut.csv'
    last = text.rstrip('\n').rsplit('\n', 1)[1]
    cut.write_text(text.rstrip('\n')[:-len(last) + len(last.split(',')[0]) + 3])   # 't,15'
    _, t0, w0, _ = read_signal_csv(str(whole))
    capsys.readouterr()
    _, t1, w1, _ = read_signal_csv(str(cut))
    err = capsys.readouterr().err.strip().splitlines()
    assert len(t1) == len(t0) - 1 and np.array_equal(w1, w0[:-1])
    assert len(err) == 1 and err[0].startswith(f'note: {cut}: row 4001 ') and 'cut off' in err[0]
    # cut before its comma: one column where two belong, the same
    cut.write_text(text.rstrip('\n')[:-len(last) + 4])
    _, t2, _, _ = read_signal_csv(str(cut))
    assert len(t2) == len(t0) - 1 and 'row 4001' in capsys.readouterr().err


def test_a_last_row_without_a_line_break_is_kept_when_it_is_whole(tmp_path, capsys):
    """No line break after a whole last row (a hand-written file): every row is used, quietly;
    the same short row after a line break is a value like any other."""
    from dmf_cpva_ros.formats.csv_files import read_signal_csv
    text = _speed_text()
    whole = tmp_path / 'whole.csv'
    whole.write_text(text.rstrip('\n'))
    _, t, w, _ = read_signal_csv(str(whole))
    assert len(t) == 4000 and capsys.readouterr().err == ''
    short = tmp_path / 'short.csv'
    short.write_text(text + '2.000000,1570.1\n')
    _, t, w, _ = read_signal_csv(str(short))
    assert len(t) == 4001 and w[-1] == 1570.1 and capsys.readouterr().err == ''


def test_view_of_a_bag_without_the_topics_refuses_before_its_address(tmp_path):
    """A bag with neither /dmf/speeds nor /dmf/orders: the page's address was printed, then the
    refusal; now one line and no address."""
    import subprocess
    import sys

    from dmf_cpva_ros.bag.writer import BagWriter
    bag = str(tmp_path / 'other')
    with BagWriter(bag) as w:
        w.add_topic('/chatter', 'std_msgs/msg/String')
        w.write('/chatter', b'\x00\x01\x00\x00\x02\x00\x00\x00a\x00', 1_000_000)
    res = subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', 'view', bag, '--port', '0'],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 2, res.stderr
    assert res.stdout == '', res.stdout
    assert res.stderr == (f'dmf-cpva: error: {bag}: neither /dmf/speeds nor /dmf/orders; the '
                          f'bag has /chatter\n'), res.stderr
