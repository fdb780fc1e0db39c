"""Wrong inputs to every command and node: one clear line naming the problem, a non-zero exit
status, never a traceback.

The CLI cases run ``cli.main`` in this process (the same code the console script runs, without
a Python start-up per case); the pipe and signal cases and the nodes run as processes.  Every
case fails before any real work, so the table is quick."""
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest

from dmf_cpva_ros import cli

from conftest import CONFIG, ROOT
from procs import Node, ctrl_c_default, wait_ready

BAGS = os.path.join(ROOT, 'bags')
IDLE_BAG = os.path.join(BAGS, 'idle_dmf')
CFG = os.path.join(CONFIG, 'idle_dmf.yaml')
RL = os.path.join(CONFIG, 'sweeps', 'rl_study.yaml')
BIF = os.path.join(CONFIG, 'driving_bifilar.yaml')


def _speed_csv(n=4000):
    import math
    rows = ['t_s,omega_rad_s']
    for i in range(n):
        t = i / 2000.0
        rows.append(f'{t:.6f},{157.0 + 3.0 * math.sin(314.0 * t):.6f}')
    return '\n'.join(rows) + '\n'


@pytest.fixture(scope='module')
def d(tmp_path_factory):
    """A directory of bad inputs (and one good speed CSV)."""
    root = tmp_path_factory.mktemp('wrong')
    files = {
        'empty.csv': '', 'empty.yaml': '',
        'text.csv': 't_s,omega_rad_s\n0,abc\n0.0005,80\n',
        'one.csv': 't_s,omega_rad_s\n0,80\n',
        'nonmono.csv': 't_s,omega_rad_s\n0,80\n0.001,80\n0.0005,80\n0.0015,80\n',
        'dupcol.csv': 't_s,omega_rad_s,omega_rad_s\n0,80,80\n0.0005,80,80\n',
        'nan.csv': 't_s,omega_rad_s\n0,nan\n0.0005,80\n0.001,80\n',
        # a NaN at sample 2, a hole after sample 5: the earlier is named
        'nan_then_hole.csv': 't_s,omega_rad_s\n' + ''.join(
            f'{k * 0.0005:.4f},{"nan" if k == 2 else 80}\n' for k in (0, 1, 2, 3, 4, 5, 9, 10)),
        'flags_frac.csv': 't_s,omega_rad_s,flags\n0,80,0\n0.0005,80,0.5\n0.001,80,0\n',
        'flags_neg.csv': 't_s,omega_rad_s,flags\n0,80,-1\n0.0005,80,0\n0.001,80,0\n',
        'flags_nan.csv': 't_s,omega_rad_s,flags\n0,80,0\n0.0005,80,0\n0.001,80,nan\n',
        'inf_t.csv': 't_s,omega_rad_s\n0,80\ninf,80\n0.001,80\n',
        'bad.yaml': 'a: [1, 2\n',
        'unknown.yaml': 'foo: 1\n',
        'list.yaml': '- 1\n- 2\n',
        'speed.csv': _speed_csv(),
        'afile': '',
        'fake.mcap': 't_s,omega_rad_s\n0,80\n0.0005,80\n',
        'sw_unknown.yaml': f'name: x\nconfig: {BIF}\nmode: grid\nfoo: 1\nparameters:\n'
                           f'  rpm: [1000]\n',
        'sw_badkey.yaml': f'name: x\nconfig: {BIF}\nmode: grid\nparameters:\n  dmf.Kx: [1]\n',
        'sw_nan.yaml': f'name: x\nconfig: {BIF}\nmode: grid\nparameters:\n'
                       f'  rpm: {{range: [1000, .nan], points: 3}}\n',
        'sw_samples.yaml': f'name: x\nconfig: {BIF}\nmode: monte_carlo\nsamples: -3\n'
                           f'parameters:\n  rpm: {{uniform: [1000, 2000]}}\n',
        'sw_huge_grid.yaml': f'name: x\nconfig: {BIF}\nmode: grid\nparameters:\n'
                             f'  rpm: {{range: [1000, 3000], points: 100000000}}\n',
        'sw_grid_product.yaml': f'name: x\nconfig: {BIF}\nmode: grid\nparameters:\n'
                                f'  rpm: {{range: [1000, 3000], points: 1000}}\n'
                                f'  dmf.K1: {{range: [400, 800], points: 1000}}\n',
        'sw_huge_mc.yaml': f'name: x\nconfig: {BIF}\nmode: monte_carlo\nsamples: 100000000\n'
                           f'parameters:\n  rpm: {{uniform: [1000, 2000]}}\n',
        'sw_dup.yaml': f'name: x\nconfig: {BIF}\nmode: grid\nparameters:\n  rpm: [1000]\n'
                       f'parameters:\n  rpm: [2000]\n',
        'sw_resp.yaml': f'name: x\nconfig: {BIF}\nmode: grid\nparameters:\n  rpm: [1000]\n'
                        f'responses: [nope]\n',
        'sw_index.yaml': f'name: x\nconfig: {BIF}\nmode: grid\nparameters:\n'
                         f'  absorbers[5].R: [0.1]\n',
        'sw_noconf.yaml': 'name: x\nconfig: nonexist.yaml\nmode: grid\nparameters:\n'
                          '  rpm: [1000]\n',
    }
    with open(CFG) as fh:
        idle = fh.read()
    assert '{name: cyl3, J: 0.003' in idle and 'dt_max: 2.5e-4' in idle
    files['tiny_j.yaml'] = idle.replace('{name: cyl3, J: 0.003', '{name: cyl3, J: 1.0e-30')
    files['tiny_dt.yaml'] = idle.replace('dt_max: 2.5e-4', 'dt_max: 1.0e-12')
    files['euler.yaml'] = idle.replace('method: rk4', 'method: euler')
    files['dup_key.yaml'] = idle + 'solver: {method: exp}\n'
    files['null_j.yaml'] = idle.replace('{name: cyl3, J: 0.003', '{name: cyl3, J: null')
    assert 'firing_order: [1, 3, 4, 2]' in idle
    files['no_firing.yaml'] = idle.replace('firing_order: [1, 3, 4, 2]', '# no firing order')
    for name, text in files.items():
        (root / name).write_text(text)
    (root / 'bin.dat').write_bytes(bytes(range(256)) * 2)
    (root / 'old.bag').write_bytes(b'#ROSBAG V2.0\n' + bytes(range(256)))   # a ROS 1 bag's head
    (root / 'adir').mkdir()
    # a whole MCAP bag file under another name (its content tells what it is, its name not)
    shutil.copyfile(os.path.join(IDLE_BAG, 'idle_dmf_0.mcap'), root / 'run.bin')
    with open(os.path.join(IDLE_BAG, 'idle_dmf_0.mcap'), 'rb') as fh:
        head = fh.read(3000)
    for name, meta, data in (('trunc_bag', None, head), ('csv_bag', None, b'1,2\n3,4\n'),
                             ('badmeta_bag', b'rosbag2_bagfile_information: [\n', head),
                             ('binmeta_bag', bytes(range(256)), head)):
        bag = root / name
        bag.mkdir()
        if meta is None:
            with open(os.path.join(IDLE_BAG, 'metadata.yaml'), 'rb') as fh:
                meta = fh.read()
        (bag / 'metadata.yaml').write_bytes(meta)
        (bag / 'idle_dmf_0.mcap').write_bytes(data)
    from dmf_cpva_ros.bag.importer import encode_clock
    from dmf_cpva_ros.bag.writer import BagWriter
    with BagWriter(str(root / 'clock_bag')) as bag:      # a readable bag without /dmf/speeds
        bag.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        for k in range(1, 11):
            bag.write('/clock', encode_clock(0.1 * k), int(0.1e9) * k)
    import numpy as np

    from vehicle_data import write_mdf
    t = np.arange(400) / 200.0
    write_mdf(root / 'run.mf4', {'engine_speed': (t, np.full(400, 1000.0), 'rpm'),
                                 'gear_speed': (t, np.full(400, 1000.0), 'rpm'),
                                 'odd': (t, np.full(400, 1.0), 'furlongs')})
    return str(root)


# (id, argv with {d} for the inputs' directory, a substring the error line must contain)
CLI_CASES = [
    # simulate
    ('sim-binary-config', 'simulate {d}/bin.dat --out {d}/o.npz', 'not a YAML text file'),
    ('sim-malformed-yaml', 'simulate {d}/bad.yaml --out {d}/o.npz', 'not valid YAML at line'),
    ('sim-empty-yaml', 'simulate {d}/empty.yaml --out {d}/o.npz', 'expected a mapping'),
    ('sim-list-yaml', 'simulate {d}/list.yaml --out {d}/o.npz', 'expected a mapping'),
    ('sim-unknown-key', 'simulate {d}/unknown.yaml --out {d}/o.npz',
     "unknown top-level key 'foo'"),
    ('sim-config-is-dir', 'simulate {d}/adir --out {d}/o.npz', 'Is a directory'),
    ('sim-rpm-nan', f'simulate {CFG} --rpm nan --out {{d}}/o.npz', '--rpm: nan rpm is not'),
    ('sim-rpm-huge', f'simulate {CFG} --rpm 1e9 --out {{d}}/o.npz',
     '--rpm: 1000000000.0 rpm is out of range; expected >= 300 rpm and <= 7000 rpm'),
    ('sim-rpm-text', f'simulate {CFG} --rpm fast --out {{d}}/o.npz',
     "invalid float value: 'fast'"),
    ('sim-duration-huge', f'simulate {CFG} --duration 1e9 --out {{d}}/o.npz', '(0, 3600] s'),
    ('sim-out-under-file', f'simulate {CFG} --duration 0.01 --out {{d}}/afile/o.npz',
     'is a file, not a directory'),
    ('sim-out-is-dir', f'simulate {CFG} --duration 0.01 --out {{d}}/adir', 'is a directory'),
    ('sim-out-suffix', f'simulate {CFG} --duration 0.01 --out {{d}}/o.txt', 'ending in .npz'),
    ('sim-out-unwritable', f'simulate {CFG} --duration 0.01 --out /proc/o.npz',
     'cannot write into /proc'),
    ('sim-unknown-flag', f'simulate {CFG} --rmp 800 --out {{d}}/o.npz', 'unrecognized arguments'),
    ('sim-rpm-with-runup', f'simulate {CFG} --profile runup --rpm 2000 --out {{d}}/o.npz',
     '--rpm is the speed of --profile steady'),
    ('sim-method-unknown', 'simulate {d}/euler.yaml --out {d}/o.npz',
     "solver.method: 'euler'; expected one of etd4, exp, verlet, rk4"),
    ('sim-null-value', 'simulate {d}/null_j.yaml --out {d}/o.npz',
     'inertias[4].J: no value (null)'),
    ('sim-no-firing-order', 'simulate {d}/no_firing.yaml --out {d}/o.npz',
     'engine.firing_order: missing'),
    ('track-accel-topic', f'track {IDLE_BAG} --topic /dmf/true_accel --out {{d}}/o.csv',
     '/dmf/true_accel: expected 5 rows as /dmf/speeds'),
    ('sim-duplicate-key', 'simulate {d}/dup_key.yaml --out {d}/o.npz', "duplicate key 'solver'"),
    ('sweep-duplicate-key', 'sweep {d}/sw_dup.yaml', "duplicate key 'parameters'"),
    ('sim-shorter-than-a-sample', f'simulate {CFG} --duration 0.0001 --out {{d}}/short.npz',
     'shorter than one output sample'),
    ('sim-one-sample', f'simulate {CFG} --duration 0.00025 --out {{d}}/short.npz',
     'expected at least two'),
    ('sim-tiny-inertia', 'simulate {d}/tiny_j.yaml --duration 0.1 --out {d}/short.npz',
     'steps (at most 2e+09)'),
    ('sim-tiny-step', 'simulate {d}/tiny_dt.yaml --duration 1 --out {d}/short.npz',
     'check solver.dt_max'),
    # modal
    ('modal-rpm-huge', f'modal {CFG} --rpm 1e12', 'mean speed in [0, 7000] rpm'),
    ('modal-order-inf', f'modal {CFG} --order inf --resonances', 'engine order in (0, 24]'),
    # was taken and did nothing
    ('modal-order-alone', f'modal {CFG} --order 3', '--order is the order of --resonances'),
    ('modal-missing', 'modal {d}/nonexist.yaml', 'config file not found'),
    # track
    ('track-empty', 'track {d}/empty.csv --out {d}/o.csv', 'empty file'),
    ('track-binary', 'track {d}/bin.dat --out {d}/o.csv', 'not an MDF, UFF or CSV recording'),
    ('track-ros1-bag', 'track {d}/old.bag --out {d}/o.csv', 'a ROS 1 bag, which is not read'),
    ('bag-info-ros1-bag', 'bag info {d}/old.bag', 'a ROS 1 bag, which is not read here'),
    ('track-text-value', 'track {d}/text.csv --out {d}/o.csv', 'a value is not a number'),
    ('track-single-row', 'track {d}/one.csv --out {d}/o.csv', 'a single data row'),
    ('track-non-monotonic', 'track {d}/nonmono.csv --out {d}/o.csv', 'non-monotonic time stamp'),
    ('track-duplicate-column', 'track {d}/dupcol.csv --out {d}/o.csv',
     'column omega_rad_s appears twice'),
    ('track-nan-speed', 'track {d}/nan.csv --out {d}/o.csv', 'non-finite speed at sample 0'),
    ('track-nan-before-hole', 'track {d}/nan_then_hole.csv --out {d}/o.csv',
     'non-finite speed at sample 2'),
    # flags of 0.5, -1 or NaN were taken as 0, every bit set, or -2^63, without a word
    ('track-flags-fraction', 'track {d}/flags_frac.csv --out {d}/o.csv',
     'row 3: flags 0.5 is not a flag word'),
    ('track-flags-negative', 'track {d}/flags_neg.csv --lenient --out {d}/o.csv',
     'row 2: flags -1 is not a flag word'),
    ('import-flags-nan', 'import {d}/flags_nan.csv --out {d}/fbag',
     'row 4: flags nan is not a flag word'),
    ('track-inf-time', 'track {d}/inf_t.csv --out {d}/o.csv', 't_s is not finite'),
    ('track-dir-not-bag', 'track {d}/adir --out {d}/o.csv', 'not a bag'),
    ('track-mcap-that-is-csv', 'track {d}/fake.mcap --out {d}/o.csv', 'damaged MCAP file'),
    # an MCAP file named .bin: was "--topic picks a topic of a bag; run.bin is not a bag", and
    # without --topic "not an MDF, UFF or CSV recording (starts with b'\\x89MCAP0...')"
    ('track-mcap-misnamed', 'track {d}/run.bin --out {d}/o.csv',
     'an MCAP file, but not named .mcap'),
    ('track-mcap-misnamed-topic', 'track {d}/run.bin --topic /dmf/speeds --out {d}/o.csv',
     'run.bin: an MCAP file, but not named .mcap (a bare storage file is read by its '
     'ending); rename it to'),
    ('bag-info-mcap-misnamed', 'bag info {d}/run.bin', 'an MCAP file, but not named .mcap'),
    ('track-out-under-file', 'track {d}/speed.csv --out {d}/afile/o.csv',
     'is a file, not a directory'),
    ('track-out-extension', 'track {d}/speed.csv --out {d}/o.txt', "unknown extension '.txt'"),
    ('track-revs-nan', 'track {d}/speed.csv --revs nan --out {d}/o.csv',
     'expected a value in [0.5, 64]'),
    ('track-order-empty-item', 'track {d}/speed.csv --order 2, --out {d}/o.csv',
     "'' is not a number"),
    ('track-order-twice', 'track {d}/speed.csv --order 2 --order 2.0 --out {d}/o.csv',
     'order 2 given twice'),
    ('track-calibration-missing', 'track {d}/speed.csv --calibration {d}/nope.csv --out {d}/o.csv',
     '--calibration'),
    ('track-calibration-speed-input', 'track {d}/speed.csv --calibration {d}/speed.csv '
     '--out {d}/o.csv', 'apply to tooth-edge input'),
    ('track-bag-topic-missing', f'track {IDLE_BAG} --topic /nope --out {{d}}/o.csv',
     'no topic /nope'),
    ('track-channel-number', f'track {IDLE_BAG} --topic /dmf/speeds --channel 3 --out {{d}}/o.csv',
     'expected primary or gearbox'),
    # import
    ('import-bag-already', f'import {IDLE_BAG} --out {{d}}/imp', 'is a bag already'),
    ('import-binary', 'import {d}/bin.dat --out {d}/imp', 'not an MDF, UFF or CSV recording'),
    ('track-mdf-channel', 'track {d}/run.mf4 --primary nope --out {d}/o.csv', "no channel 'nope'"),
    ('track-mdf-same-channel', 'track {d}/run.mf4 --primary engine_speed --gearbox engine_speed '
     '--out {d}/o.csv', 'both name channel'),
    ('track-mdf-teeth', 'track {d}/run.mf4 --primary engine_speed --teeth-primary 0 '
     '--out {d}/o.csv', '--teeth-primary 0'),
    ('track-mdf-unit', 'track {d}/run.mf4 --primary odd --out {d}/o.csv',
     "unit 'furlongs' cannot be converted"),
    ('track-mdf-level-nan', 'track {d}/run.mf4 --primary engine_speed --level nan '
     '--out {d}/o.csv', '--level nan: expected a finite voltage'),
    ('track-channel-on-csv', 'track {d}/speed.csv --channel gearbox --out {d}/o.csv',
     "--channel picks the shaft of a bag's --topic"),
    ('track-topic-on-csv', 'track {d}/speed.csv --topic /x --out {d}/o.csv',
     '--topic /x: picks a topic of a bag'),
    ('track-channel-bag-no-topic', f'track {IDLE_BAG} --channel 1 --out {{d}}/o.csv',
     'a bag read without --topic'),
    ('track-bag-primary', f'track {IDLE_BAG} --primary foo --out {{d}}/o.csv',
     '--primary: name and convert the channels of a recording'),
    ('track-mdf-teeth-on-speed', 'track {d}/run.mf4 --primary engine_speed --teeth-primary 60 '
     '--out {d}/o.csv', "--teeth-primary applies to tooth edges and tacho voltages; channel "
     "'engine_speed' is a speed"),
    ('track-mdf-speed-channel-on-speeds', 'track {d}/run.mf4 --primary engine_speed '
     '--speed-channel gear_speed --out {d}/o.csv', 'the channels read from'),
    ('track-mdf-level-on-speed', 'track {d}/run.mf4 --primary engine_speed --level 1.5 '
     '--out {d}/o.csv', 'apply to tacho voltage channels'),
    ('track-mdf-out-under-file', 'track {d}/run.mf4 --primary engine_speed --out {d}/afile/o.uff',
     'is a file, not a directory'),
    ('import-out-is-file', 'import {d}/run.mf4 --primary engine_speed --out {d}/afile --force',
     'exists and is a file'),
    ('import-out-exists', 'import {d}/run.mf4 --primary engine_speed --out {d}/adir',
     '--force to overwrite'),
    ('import-out-empty', 'import {d}/run.mf4 --primary engine_speed --out=',
     'argument --out: empty; expected bag directory to create'),
    # sweep
    ('sweep-binary', 'sweep {d}/bin.dat', 'not a YAML text file'),
    ('sweep-malformed', 'sweep {d}/bad.yaml', 'not valid YAML at line'),
    ('sweep-unknown-key', 'sweep {d}/sw_unknown.yaml', "unknown key 'foo'"),
    ('sweep-unknown-config-key', 'sweep {d}/sw_badkey.yaml', "unknown key 'Kx'"),
    ('sweep-nan-range', 'sweep {d}/sw_nan.yaml', 'nan is not a finite number'),
    ('sweep-negative-samples', 'sweep {d}/sw_samples.yaml', 'samples: -3'),
    ('sweep-unknown-response', 'sweep {d}/sw_resp.yaml', "unknown response 'nope'"),
    ('sweep-huge-grid', 'sweep {d}/sw_huge_grid.yaml', 'points: 100000000; at most 100000'),
    ('sweep-huge-product', 'sweep {d}/sw_grid_product.yaml', '1000000 cases; at most 100000'),
    ('sweep-huge-monte-carlo', 'sweep {d}/sw_huge_mc.yaml', 'samples: 100000000; at most'),
    ('sweep-index', 'sweep {d}/sw_index.yaml', 'index 5 does not exist'),
    ('sweep-config-missing', 'sweep {d}/sw_noconf.yaml', 'config file not found'),
    ('sweep-out-is-file', f'sweep {RL} --out {{d}}/afile', 'exists and is a file'),
    ('sweep-scheduler', f'sweep {RL} --scheduler nonsense --out {{d}}/sw',
     'expected a Dask scheduler address'),
    ('sweep-workers', f'sweep {RL} --workers 0', '--workers 0'),
    # study, report, calibrate, vehicle-tests, replay
    ('study-out-is-file', 'study --out {d}/afile', 'exists and is a file'),
    ('study-config-dir-missing', 'study --out {d}/st --config-dir {d}/nope', 'does not exist'),
    ('report-out-is-file', 'report --out {d}/afile', 'exists and is a file'),
    ('report-config-dir-file', 'report --out {d}/rp --config-dir {d}/afile', 'is a file'),
    ('calibrate-max-evals', 'calibrate --max-evals 0 --out {d}/cal', '--max-evals 0'),
    ('calibrate-out-is-file', 'calibrate --out {d}/afile', 'exists and is a file'),
    ('vehicle-tests-rate-inf', 'vehicle-tests --out {d}/vt --rate inf', '--rate inf'),
    ('vehicle-tests-domain', 'vehicle-tests --out {d}/vt --domain 500', '--domain 500'),
    ('vehicle-tests-no-chains', 'vehicle-tests --out {d}/vt --config-dir {d}/adir',
     'idle_dmf.yaml: config file not found'),
    ('report-no-chains', 'report --out {d}/rp --config-dir {d}/adir',
     'idle_dmf.yaml: config file not found'),
    ('vehicle-tests-out-is-file', 'vehicle-tests --out {d}/afile', 'exists and is a file'),
    ('replay-csv', 'replay {d}/speed.csv', 'not a bag'),
    ('replay-csv-in-bag', 'replay {d}/csv_bag', 'damaged MCAP file'),
    # it started the player and the tracker, then ended with the player's error and a log line
    ('replay-no-speeds', 'replay {d}/clock_bag', 'no topic /dmf/speeds to replay; the bag has '
     '/clock'),
    ('replay-rate-nan', f'replay {IDLE_BAG} --rate nan', '--rate nan'),
    ('replay-domain-negative', f'replay {IDLE_BAG} --domain -1', '--domain -1'),
    ('replay-damper', f'replay {IDLE_BAG} --damper bifillar', "invalid choice: 'bifillar'"),
    # bag info / repair, view
    ('bag-info-truncated', 'bag info {d}/trunc_bag', 'damaged MCAP file'),
    ('bag-info-bad-metadata', 'bag info {d}/badmeta_bag', 'not valid YAML at line'),
    ('bag-info-binary-metadata', 'bag info {d}/binmeta_bag', 'binary, not UTF-8'),
    ('bag-info-csv', 'bag info {d}/speed.csv', 'not a bag'),
    ('bag-repair-missing', 'bag repair {d}/nope', 'nope: no such bag directory or .mcap file'),
    ('bag-repair-nothing', 'bag repair {d}/csv_bag --out {d}/rep', 'nothing to salvage'),
    ('bag-repair-onto-itself', f'bag repair {IDLE_BAG} --out {IDLE_BAG}/ --force',
     'the bag being repaired'),
    ('bag-repair-existing-out', f'bag repair {IDLE_BAG} --out {{d}}/adir', '--force'),
    ('view-not-bag', 'view {d}/speed.csv', 'not a bag'),
    ('view-rate', f'view {IDLE_BAG} --rate nan', '--rate nan'),
    ('view-port', f'view {IDLE_BAG} --port 70000', '--port 70000'),
    ('no-such-command', 'simulat', "invalid choice: 'simulat'"),
    ('calibrate-free-unknown', 'calibrate --free car_bifilar_l,nope --out {d}/cal',
     '--free nope: not a parameter of the fit'),
    ('calibrate-free-empty', 'calibrate --free , --out {d}/cal', '--free: no parameter named'),
]


@pytest.mark.parametrize('argv,needle', [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES])
def test_cli_wrong_input(argv, needle, d, capsys, monkeypatch):
    monkeypatch.chdir(d)
    args = [a.replace('{d}', d) for a in argv.split()]
    try:
        code = cli.main(args)
    except SystemExit as stop:                    # argparse refusals
        code = stop.code
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    assert code not in (0, None), f'{argv}: exit 0\n{out.out}{out.err}'
    assert 'Traceback' not in out.err
    assert len(lines) == 1, f'{argv}: expected one line on stderr, got:\n{out.err}'
    assert 'error:' in lines[0] and needle in lines[0], lines[0]
    assert not os.path.exists(os.path.join(d, 'short.npz')), 'a refused run wrote its output'


# (argv, the start of its error line): an empty argument, as an unset shell variable quoted
# gives it, named as empty; `view ''` named the current directory, read in its place
EMPTY_CASES = [
    (['view', ''], 'dmf-cpva view: error: argument bag: empty; expected bag directory (see '),
    (['view', ' '], "dmf-cpva view: error: argument bag: blank (' '); expected bag directory"),
    (['replay', ''], 'dmf-cpva replay: error: argument bag: empty; expected bag directory or '
                     '.mcap file'),
    (['bag', 'info', ''], 'dmf-cpva bag info: error: argument path: empty; expected bag '
                          'directory, .mcap file or directory of .mcap files'),
    (['bag', 'repair', ''], 'dmf-cpva bag repair: error: argument path: empty; expected bag '
                            'directory'),
    (['track', '', '--out', 'o.csv'], 'dmf-cpva track: error: argument input: empty; expected '
                                      'MDF4/MDF3'),
    (['import', '', '--out', 'b'], 'dmf-cpva import: error: argument input: empty; expected '
                                   'MDF'),
    (['simulate', '', '--out', 'o.npz'], 'dmf-cpva simulate: error: argument config: empty; '
                                         'expected chain YAML file'),
    (['modal', ''], 'dmf-cpva modal: error: argument config: empty; expected chain YAML file'),
    (['sweep', ''], 'dmf-cpva sweep: error: argument spec: empty; expected sweep spec YAML'),
    # options taken as given (an empty --host was refused later, as not an address here)
    (['view', IDLE_BAG, '--host', ''], 'dmf-cpva view: error: argument --host: empty; '
                                       'expected address to listen on (see'),
    (['view', IDLE_BAG, '--topic', ''], 'dmf-cpva view: error: argument --topic: empty; '
                                        'expected the speeds topic to show, laid out as '
                                        '/dmf/speeds (see'),
    (['study', '--out', 'st', '--config-dir', ''], 'dmf-cpva study: error: argument '
                                                   '--config-dir: empty; expected directory '
                                                   'of the chain configs (see'),
    (['track', 'speed.csv', '--out='], 'dmf-cpva track: error: argument --out: empty; '
                                       'expected output .csv'),
]


@pytest.mark.parametrize('argv,start', EMPTY_CASES, ids=[' '.join(c[0]) for c in EMPTY_CASES])
def test_an_empty_argument_is_named_as_empty(argv, start, d, capsys, monkeypatch):
    """`dmf-cpva view ''` said "/home/me: not a bag directory (it holds ...)": the empty path
    read as the current directory; `track ''` said ": no such file".  Every command refuses an
    empty (or blank) argument of its own in one line naming the argument, before any work."""
    monkeypatch.chdir(d)
    with pytest.raises(SystemExit) as stop:
        cli.main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2 and err.count('\n') == 1 and err.startswith(start), err
    assert d not in err and not os.path.exists(os.path.join(d, 'st')), err


def _cli(*args, **kw):
    kw.setdefault('preexec_fn', ctrl_c_default)
    return subprocess.Popen([sys.executable, '-m', 'dmf_cpva_ros.cli', *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_sigpipe_and_ctrl_c_end_quietly(tmp_path):
    """``| head -1`` ends with status 0 and nothing on stderr; SIGINT during a long command
    (a sweep: worker processes, the output not yet written) ends with one line, status 130,
    no traceback, from the parent or from any worker."""
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    head = subprocess.run(f'{sys.executable} -m dmf_cpva_ros.cli modal {CFG} --resonances '
                          f'2>&1 | head -1', shell=True, capture_output=True, text=True, env=env)
    assert head.returncode == 0 and 'Traceback' not in head.stdout + head.stderr
    assert head.stdout.strip() and 'Error' not in head.stdout
    # long enough (400 cases, a minute or more) that the interrupt lands mid-run however
    # slowly this test's reader sees the first finished case
    spec = tmp_path / 'long.yaml'
    spec.write_text(f'name: long\nconfig: {os.path.join(CONFIG, "driving_bifilar.yaml")}\n'
                    'rpm: 1500\nparameters:\n  dmf.K1: {range: [450.0, 750.0], points: 400}\n'
                    'responses: [j10_order]\n')
    proc = _cli('sweep', str(spec), '--workers', '2', '--out', str(tmp_path / 'sw'),
                '--no-plots', env=env)
    lines = []                          # stderr: the progress, then the interrupt's line
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    end = time.monotonic() + 240
    while not any(ln.startswith('[') for ln in lines) and time.monotonic() < end and \
            proc.poll() is None:
        time.sleep(0.1)
    assert proc.poll() is None, 'the sweep ended before it could be interrupted'
    assert any(ln.startswith('[') for ln in lines), 'no case finished within 240 s'
    proc.send_signal(signal.SIGINT)
    code = proc.wait(120)
    reader.join(30)
    err = ''.join(lines)
    assert code == 130, (code, err)
    assert 'Traceback' not in err and 'KeyboardInterrupt' not in err, err
    said = [ln for ln in err.splitlines()
            if ln.strip() and not ln.startswith('[') and not ln.startswith('sweep long: ')]
    assert len(said) == 1 and said[0].startswith('dmf-cpva: interrupted (SIGINT); '), err
    assert said[0] == err.strip().splitlines()[-1], err
    assert proc.stdout.read() == ''     # nothing on stdout: no summary of a run not finished
    assert not (tmp_path / 'sw' / 'sweep.csv').exists()


def test_scheduler_address_that_is_no_dask_scheduler(d, capsys):
    """--scheduler at a port nobody listens on fails at once; at a server that answers with
    something else (an SSH banner) it fails with one line naming that, not 'out of memory'
    (distributed reads the banner as a 2.8 EiB frame length)."""
    import socket
    free = socket.socket()
    free.bind(('127.0.0.1', 0))
    closed_port = free.getsockname()[1]
    free.close()
    srv = socket.socket()
    srv.bind(('127.0.0.1', 0))
    srv.listen()

    def serve():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            conn.sendall(b'SSH-2.0-OpenSSH_9.2p1 Debian-2\r\n' * 4)
            conn.close()
    threading.Thread(target=serve, daemon=True).start()
    try:
        for port, needle in ((closed_port, 'cannot connect'),
                             (srv.getsockname()[1], 'is not a Dask scheduler')):
            code = cli.main(['sweep', RL, '--scheduler', f'tcp://127.0.0.1:{port}',
                             '--out', os.path.join(d, 'sw_sched'), '--no-plots'])
            err = capsys.readouterr().err
            last = err.strip().splitlines()[-1]
            assert code == 2 and 'Traceback' not in err, err
            assert last.startswith('dmf-cpva: error: --scheduler') and needle in last, last
            assert 'out of memory' not in err
    finally:
        srv.close()


def test_ctrl_c_interrupts_a_long_simulation(tmp_path):
    """A simulation of an hour runs in pieces (Model.run), so SIGINT ends it between two of
    them: one line, status 130, no output file, long before the hour's integration (about
    80 s of wall here) could have finished."""
    _long_simulation_ended_by(signal.SIGINT, tmp_path)


def test_ctrl_c_interrupts_a_command_started_with_sigint_ignored(tmp_path):
    """`dmf-cpva simulate ... &` in a script (a shell without job control starts it with
    SIGINT ignored): a SIGINT sent to it still ends it, as it ends the nodes so started
    (session 19's audit: `view` served on until SIGTERM)."""
    def ignored():
        ctrl_c_default()
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    _long_simulation_ended_by(signal.SIGINT, tmp_path, preexec_fn=ignored)


def _long_simulation_ended_by(sig, tmp_path, preexec_fn=ctrl_c_default):
    """An hour's simulation, ``sig`` once it integrates: one line naming the signal, status
    128 + sig, no output file."""
    name = signal.Signals(sig).name
    out = tmp_path / 'long.npz'
    proc = _cli('simulate', BIF, '--duration', '3600', '--out', str(out), preexec_fn=preexec_fn)
    # the header (its first line): the integration starts; read with a deadline, so a
    # process that never prints fails the test instead of hanging the suite
    first = wait_ready(proc, 'simulate', word='', prefix=True, timeout=180)
    assert 'profile steady' in first, first
    proc.send_signal(sig)
    try:
        code = proc.wait(40)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f'simulate went on for 40 s after {name}')
    err = proc.stderr.read()
    assert code == 128 + sig and err.strip().startswith(f'dmf-cpva: interrupted ({name}); '), \
        (code, err)
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()


# (id, node, parameters, a substring of the error line)
NODE_CASES = [
    ('sim-binary-config', 'powertrain_sim', ['-p', 'config:={d}/bin.dat'],
     'not a YAML text file'),
    ('sim-malformed-config', 'powertrain_sim', ['-p', 'config:={d}/bad.yaml'],
     'not valid YAML at line'),
    ('sim-unknown-config-key', 'powertrain_sim', ['-p', 'config:={d}/unknown.yaml'],
     "unknown top-level key 'foo'"),
    ('sim-duration-inf', 'powertrain_sim', ['-p', 'duration:=inf'], 'parameter duration = inf'),
    ('sim-duration-too-short', 'powertrain_sim', ['-p', 'duration:=0.01'],
     'at least 0.05 s'),
    ('sim-teeth-float', 'powertrain_sim', ['-p', 'teeth_primary:=1.5'], 'expected an integer'),
    ('sim-empty-value', 'powertrain_sim', ['-p', 'rpm:='], 'expected -p NAME:=VALUE'),
    ('sim-non-ros-argument', 'powertrain_sim', ['--', '--rate', '2'],
     "unexpected argument '--rate 2': the node takes ROS parameters only, as --ros-args "
     '-p rate:=2'),
    ('sim-params-file-bad', 'powertrain_sim', ['--params-file', '{d}/bad.yaml'],
     'not a ROS 2 parameter file'),
    # a directory was "no such file", which it is not
    ('sim-params-file-a-directory', 'powertrain_sim', ['--params-file', '{d}'],
     ': a directory, not a file; expected a YAML file'),
    # a pipe or a device (/dev/null, <(...), /dev/stdin) was "no such file" too
    ('sim-params-file-not-regular', 'powertrain_sim', ['--params-file', '/dev/null'],
     '--params-file /dev/null: not a regular file (a pipe or a device'),
    # an option rcl does not know inside --ros-args was rclpy's UnknownROSArgsError traceback
    ('sim-unknown-ros-argument', 'powertrain_sim', ['--rate', '2'],
     "unknown ROS argument(s) ['--rate', '2']; expected -p NAME:=VALUE"),
    ('tracker-empty-orders', 'order_tracker', ['-p', 'orders:=[]'], 'parameter orders: no value'),
    ('tracker-report-csv-under-file', 'order_tracker', ['-p', 'report_csv:={d}/afile/o.csv'],
     'is a file, not a directory'),
    ('tracker-orders-twice', 'order_tracker', ['-p', 'orders:=[2.0,2.0]'],
     'distinct orders'),
    ('tracker-hop', 'order_tracker', ['-p', 'hop:=-1.0'], 'parameter hop = -1.0'),
    # rclpy's own parameters: it was 'internal error: InvalidParameterTypeException', status 1
    ('tracker-use-sim-time-number', 'order_tracker', ['-p', 'use_sim_time:=1'],
     'parameter use_sim_time = 1: expected true or false'),
    ('recorder-custom-data', 'bag_recorder', ['-p', 'output:={d}/rec', '-p',
                                              'custom_data:=[novalue]'], 'not KEY=VALUE'),
    # the first value was dropped without a word
    ('recorder-custom-data-twice', 'bag_recorder', ['-p', 'output:={d}/rec2', '-p',
                                                     'custom_data:=[a=1,a=2]'],
     "parameter custom_data: key 'a' is given twice"),
    ('recorder-output-under-file', 'bag_recorder', ['-p', 'output:={d}/afile/rec'],
     'cannot create the bag'),
    # a bag named by its date is a YAML integer for rcl: the answer says how to quote it
    ('recorder-output-a-number', 'bag_recorder', ['-p', 'output:=20261224'],
     'expected a string; ROS read the value as a number: quote it as YAML text, -p '
     + '''output:="'20261224'"'''),
    ('player-csv-bag', 'bag_player', ['-p', 'bag:={d}/csv_bag'], 'damaged MCAP file'),
    ('player-offset-past-end', 'bag_player', ['-p', f'bag:={IDLE_BAG}', '-p',
                                              'start_offset:=1e9'], 'the bag lasts'),
    ('player-loop-text', 'bag_player', ['-p', f'bag:={IDLE_BAG}', '-p', 'loop:=maybe'],
     'expected true or false'),
    ('dashboard-host', 'order_dashboard', ['-p', 'host:=999.1.1.1'],
     'not an address of this machine'),
]


def test_an_argument_outside_the_ros_arguments_is_refused_not_ignored():
    from dmf_cpva_ros.errors import DmfCpvaError
    from dmf_cpva_ros.nodes.common import check_ros_args
    for argv, needle in ((['--rate', '1'], "'--rate 1'"), (['x', '--ros-args'], "'x'"),
                         (['--ros-args', '-p', 'a:=1', '--', 'y'], "'y'")):
        with pytest.raises(DmfCpvaError, match=needle):
            check_ros_args(argv)
    check_ros_args(['--ros-args', '-p', 'rate:=1.0', '--'])
    check_ros_args([])


def test_node_wrong_parameters(d, ros_env):
    """Each node started with a bad parameter: status != 0, one error line naming it, no
    traceback.  The nodes refuse before any DDS work, so the cases run two at a time."""
    failures = []
    pending = list(NODE_CASES)
    while pending:
        batch, pending = pending[:2], pending[2:]
        procs = [(case, Node(case[1], ['--ros-args'] + [a.replace('{d}', d) for a in case[2]],
                             ros_env)) for case in batch]
        for (name, node, _params, needle), proc in procs:
            code, text = proc.finish(timeout=120)
            errors = [ln for ln in text.splitlines() if f'{node}: error' in ln]
            if code == 0 or 'Traceback' in text or len(errors) != 1 or needle not in errors[0]:
                failures.append(f'{name}: exit {code}\n{text[-1500:]}')
    assert not failures, '\n\n'.join(failures)


# (node, ROS arguments rcl refuses, a substring of the one line)
RCL_REFUSED = [
    ('powertrain_sim', ['-r', '__ns:=car1'], 'not a valid namespace (namespace must be absolute'),
    ('powertrain_sim', ['-r', '__node:=bad-name'], 'not a valid node name'),
    ('order_tracker', ['-r', 'dmf/speeds'], '-r dmf/speeds: expected -r FROM:=TO'),
    ('order_tracker', ['-r', 'dmf/speeds:=/bad name'], 'not a valid topic name'),
    ('bag_player', ['--log-level', 'debug2'], '--log-level debug2: expected one of debug'),
    ('order_tracker', ['-p', 'orders:=[2.0, 4]'], 'mixes integers and doubles'),
    # refused by rcl itself: its message, on the node's one line
    ('order_tracker', ['-p', 'orders:=[a, 1]'], 'Sequence should be of same type'),
]


def test_ros_arguments_rcl_refuses_are_one_line(ros_env):
    """A remap rule, log level or list rcl cannot parse: the node's one line says what is
    wrong, and nothing else is printed (rcl's own '[WARN] [rcl]: Namespace not remapped ...'
    and '[ERROR] [rcl]: Failed to parse global arguments' came first, and the line said
    'Expected lexeme type 19, got 18 at index 6')."""
    failures = []
    for node, args, needle in RCL_REFUSED:
        proc = Node(node, ['--ros-args'] + args, ros_env)
        code, text = proc.finish(timeout=120)
        lines = [ln for ln in text.splitlines() if ln.strip()]
        if code != 2 or len(lines) != 1 or not lines[0].startswith(f'{node}: error: ') or \
                needle not in lines[0]:
            failures.append(f'{node} {" ".join(args)}: exit {code}\n{text[-1500:]}')
    assert not failures, '\n\n'.join(failures)



@pytest.mark.parametrize('flags,orders', [(['--order', '2', '--order', '4'], [2.0, 4.0]),
                                          (['--order', '4', '--order', '2'], [4.0, 2.0]),
                                          (['--order', '2,4'], [2.0, 4.0]), ([], [2.0])])
def test_repeated_orders_accumulate(flags, orders):
    """`--order 2 --order 4` is [2, 4] even though the first equals the default [2]."""
    args = cli.build_parser().parse_args(['track', 'x.csv', '--out', 'o.csv'] + flags)
    assert args.order == orders


def _one_error(capsys, argv):
    code = cli.main(argv)
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    assert code == 2 and 'Traceback' not in out.err, (argv, code, out.out, out.err)
    assert len(lines) == 1 and 'error:' in lines[0], out.err
    return lines[0]


def test_force_replaces_only_a_bag_never_the_input_or_other_files(d, tmp_path, capsys,
                                                                   monkeypatch):
    """``import --force`` and ``bag repair --force`` deleted whatever directory --out named:
    one holding the input recording (``import run/x.mf4 --out run --force`` lost the
    recording), the parent of the bag being repaired (every bag beside it), the current
    directory (``--out .``: emptied, then an error), a directory of other files.  Each is
    refused now, with its files kept."""
    import shutil
    mine = tmp_path / 'mine'
    mine.mkdir()
    (mine / 'thesis.txt').write_text('years of work\n')
    run = tmp_path / 'run'
    run.mkdir()
    shutil.copy(os.path.join(d, 'run.mf4'), run / 'run.mf4')
    bags = tmp_path / 'bags'
    bags.mkdir()
    shutil.copytree(IDLE_BAG, bags / 'idle_dmf')
    (bags / 'notes.txt').write_text('notes\n')
    here = tmp_path / 'here'
    here.mkdir()
    (here / 'keep.txt').write_text('keep\n')
    monkeypatch.chdir(here)
    src = os.path.join(d, 'run.mf4')
    cases = [
        (['import', src, '--primary', 'engine_speed', '--out', str(mine), '--force'],
         'not a bag (it holds thesis.txt)'),
        (['import', str(run / 'run.mf4'), '--primary', 'engine_speed', '--out', str(run),
          '--force'], 'holds the input'),
        (['import', src, '--primary', 'engine_speed', '--out', '.', '--force'],
         'holds the current directory'),
        (['bag', 'repair', str(bags / 'idle_dmf'), '--out', str(bags), '--force'],
         'holds the input'),
        (['bag', 'repair', IDLE_BAG, '--out', str(mine), '--force'], 'not a bag'),
    ]
    for argv, needle in cases:
        line = _one_error(capsys, argv)
        assert needle in line, (argv, line)
    assert (mine / 'thesis.txt').read_text() == 'years of work\n'
    assert (run / 'run.mf4').stat().st_size == os.path.getsize(src)
    assert sorted(os.listdir(bags)) == ['idle_dmf', 'notes.txt']
    assert sorted(os.listdir(bags / 'idle_dmf')) == sorted(os.listdir(IDLE_BAG))
    assert os.listdir(here) == ['keep.txt']
    # a bag is still replaced with --force, and an import that fails keeps the old one
    bag = tmp_path / 'imported'
    assert cli.main(['import', src, '--primary', 'engine_speed', '--out', str(bag)]) == 0
    before = {n: (bag / n).read_bytes() for n in os.listdir(bag)}
    (tmp_path / 'short.csv').write_text(_speed_csv(50))
    line = _one_error(capsys, ['import', str(tmp_path / 'short.csv'), '--out', str(bag),
                               '--force'])
    assert 'need at least one batch' in line
    assert {n: (bag / n).read_bytes() for n in os.listdir(bag)} == before
    assert not [n for n in os.listdir(tmp_path) if 'partial' in n]
    assert cli.main(['import', str(tmp_path / 'missing.csv'),
                     '--out', str(bag), '--force']) == 2       # no such file: kept too
    capsys.readouterr()
    assert {n: (bag / n).read_bytes() for n in os.listdir(bag)} == before
    (tmp_path / 'long.csv').write_text(_speed_csv(400))
    assert cli.main(['import', str(tmp_path / 'long.csv'), '--out', str(bag), '--force']) == 0
    assert sorted(os.listdir(bag)) == ['imported_0.mcap', 'metadata.yaml']
    assert (bag / 'imported_0.mcap').read_bytes() != before['imported_0.mcap']
    assert not [n for n in os.listdir(tmp_path) if 'partial' in n]


@pytest.mark.parametrize('name', ['speed.csv', 'run.mf4'])
def test_track_refuses_to_write_its_results_over_its_input(name, d, tmp_path, capsys):
    """``track run.mf4 --out run.mf4`` replaced the recording by its results (exit 0)."""
    import shutil
    src = tmp_path / name
    shutil.copy(os.path.join(d, name), src)
    data = src.read_bytes()
    extra = ['--primary', 'engine_speed'] if name.endswith('.mf4') else []
    line = _one_error(capsys, ['track', str(src), *extra, '--out', str(src)])
    assert 'is the input' in line
    assert src.read_bytes() == data


def test_calibrate_never_writes_over_the_chains_it_starts_from(tmp_path, capsys, monkeypatch):
    """``calibrate --config-dir C --out C`` (or ``--out config``) wrote the calibrated chains,
    which carry the names of the chains they start from, over them.  Refused before the fit."""
    import shutil

    from dmf_cpva_ros.paper import calibration
    chains = tmp_path / 'chains'
    chains.mkdir()
    for name in os.listdir(CONFIG):
        if name.endswith('.yaml'):
            shutil.copy(os.path.join(CONFIG, name), chains / name)
    before = {n: (chains / n).read_bytes() for n in os.listdir(chains)}
    monkeypatch.setattr(calibration, 'run_calibration',
                        lambda *a, **k: pytest.fail('the fit started'))
    monkeypatch.chdir(tmp_path)
    for out in (str(chains), 'chains', str(chains) + '/'):
        line = _one_error(capsys, ['calibrate', '--config-dir', str(chains), '--out', out,
                                   '--max-evals', '1'])
        assert 'the directory of the chains the fit starts from' in line, line
    assert {n: (chains / n).read_bytes() for n in os.listdir(chains)} == before


def test_sighup_ends_a_long_command_as_sigterm_and_nohup_keeps_it_running(tmp_path):
    """A closed terminal (SIGHUP) killed a long command without a word; now it ends as
    SIGTERM does: one line naming SIGHUP, status 129, no output.  Under nohup (SIGHUP ignored
    on entry) it stays ignored and the command runs on."""
    _long_simulation_ended_by(signal.SIGHUP, tmp_path)
    out = tmp_path / 'long.npz'

    def nohup():
        ctrl_c_default()
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
    proc = _cli('simulate', BIF, '--duration', '3600', '--out', str(out), preexec_fn=nohup)
    assert 'profile steady' in wait_ready(proc, 'simulate', word='', prefix=True, timeout=180)
    proc.send_signal(signal.SIGHUP)
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(2)                                # still integrating
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(40) == 143, proc.stderr.read()


@pytest.mark.parametrize('node', ['powertrain_sim', 'order_tracker', 'bag_recorder',
                                  'bag_player', 'order_dashboard'])
def test_a_domain_id_dds_cannot_take_is_one_line(ros_env, node):
    """ROS_DOMAIN_ID=233: Fast DDS ended the node itself, status 1, with its own two lines
    (one in colour escapes) and no word of ours; `dmf-cpva --domain` was checked, the
    environment was not.  Now one line naming it, status 2, before ROS starts."""
    from dmf_cpva_ros import pipeline
    env = dict(ros_env, ROS_DOMAIN_ID='233')
    proc = subprocess.run(pipeline.executable(node) + ['--ros-args', '-p', 'exit_on_idle:=1.0']
                          if node == 'order_tracker' else pipeline.executable(node), env=env,
                          capture_output=True, text=True, timeout=300)
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, (proc.returncode, lines)
    assert lines[0] == (f'{node}: error: ROS_DOMAIN_ID=233: expected a domain in [0, 232] '
                        f'(the DDS ports computed from it would pass 65535)'), lines
