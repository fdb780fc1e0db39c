"""``dmf-cpva``: the command-line front end (simulate, modal, study, track, import,
calibrate, sweep, report, bags, view).

Every failure the user can cause (bad config, file, signal, bag) ends with one line
``dmf-cpva: error: ...`` and exit status 2, never a traceback.
"""
import argparse
import math
import os
import re
import sys

from .errors import DmfCpvaError
from .outputs import input_dir, not_an_input, output_dir, output_file, say
from .units import RPM_TO_RAD_S

# The same ranges as the nodes' parameters (order_tracker: revs in [0.5, 64], orders (0, 24]).
REVS_RANGE = (0.5, 64.0)
ORDER_RANGE = (0.0, 24.0)
CHANNELS = {'primary': 0, 'gearbox': 1, '0': 0, '1': 1}
DOMAIN_RANGE = (0, 232)          # Fast DDS with localhost discovery (dmf_cpva_ros/domains.py)
MAX_DURATION = 3600.0            # s of simulated time in one run (7.2 M steps of 50 us per DOF)
# track: estimates whose window holds a speed below this are flagged (bit 3): below any
# engine's cranking speed, far above a standstill's noise (the order_tracker node: min_rpm 300)
MIN_RPM = 100.0


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``dmf-cpva track: error: ... (see dmf-cpva track
    --help)``, exit status 2, no usage block."""

    def error(self, message):
        self.exit(2, f'{self.prog}: error: {message} (see {self.prog} --help)\n')

    def parse_known_args(self, args=None, namespace=None):
        """Every command's own arguments (each sub-command parses its own): an empty one is
        refused here.  ``dmf-cpva view ''`` (an unset shell variable, quoted) named the
        current directory, read in its place ("/home/me: not a bag directory"); ``track ''``
        said ": no such file"."""
        namespace, extras = super().parse_known_args(args, namespace)
        for action in self._actions:
            value = getattr(namespace, action.dest, None)
            # a string taken as given (no type, no choices: paths, names, topics, hosts)
            if action.type is None and action.choices is None and isinstance(value, str) \
                    and not value.strip() and value is not action.default:
                name = (max(action.option_strings, key=len) if action.option_strings
                        else action.metavar or action.dest)      # --out, not -o/--out
                what = 'empty' if not value else f'blank ({value!r})'
                # what it is: its help's first words, without its default (there is none to
                # fall back on) or its explanation
                help_ = re.split(r' \(default|; |: ', (action.help or '').replace('%%', '%'))[0]
                expected = f'; expected {help_}' if help_ else ''
                self.error(f'argument {name}: {what}{expected}')
        return namespace, extras


class Orders(argparse.Action):
    """``--order 2 --order 4`` and ``--order 2,4`` both give [2.0, 4.0] (the node's
    ``orders:=[2.0, 4.0]``); each order in (0, 24]."""

    def __call__(self, parser, namespace, values, option_string=None):
        current = getattr(namespace, self.dest, None)
        # the default list itself (identity, not equality: `--order 2 --order 4` must not
        # start over when the first order equals the default)
        current = [] if current is None or current is self.default else list(current)
        for item in values.split(','):
            try:
                k = float(item)
            except ValueError:
                parser.error(f'{option_string} {values}: {item!r} is not a number')
            if not (ORDER_RANGE[0] < k <= ORDER_RANGE[1]):
                parser.error(f'{option_string} {item}: expected an order in (0, 24]')
            if k in current:
                parser.error(f'{option_string} {values}: order {k:g} given twice; expected '
                             f'distinct orders')
            current.append(k)
        setattr(namespace, self.dest, current)


def channel(text):
    """--channel primary | gearbox (or 0 | 1)."""
    if text not in CHANNELS:
        raise argparse.ArgumentTypeError(f'{text!r}: expected primary or gearbox (0 or 1)')
    return CHANNELS[text]


def in_range(lo, hi, unit='', kind=float):
    def convert(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
        if not (lo <= v <= hi) or not math.isfinite(v):
            raise argparse.ArgumentTypeError(f'{text}: expected a value in [{lo:g}, {hi:g}]'
                                             f'{" " + unit if unit else ""}')
        return v
    return convert


def rate_flag(value, flag='--rate'):
    """--rate: a real-time factor >= 0 (0: as fast as possible), the nodes' meaning."""
    if not (math.isfinite(value) and value >= 0):
        raise DmfCpvaError(f'{flag} {value:g}: expected a real-time factor >= 0 (1: real '
                           f'time, 0: as fast as possible)')
    return value


TEST_CHAINS = ('idle_dmf', 'idle_bifilar', 'driving_dmf', 'driving_bifilar')


def load_chain_file(path):
    """A chain config loaded and validated; an error names the file (a typo'd key in one of
    the ten chains of a --config-dir is otherwise not found): config.load_config does."""
    from .config import load_config
    return load_config(path)


def check_chains(config_dir, names=TEST_CHAINS):
    """The chain configs a command needs, loaded (and so validated) before it starts."""
    for name in names:
        load_chain_file(os.path.join(config_dir, f'{name}.yaml'))


def domain_flag(value):
    if value is not None and not (DOMAIN_RANGE[0] <= value <= DOMAIN_RANGE[1]):
        raise DmfCpvaError(f'--domain {value}: expected a ROS_DOMAIN_ID in '
                           f'[{DOMAIN_RANGE[0]}, {DOMAIN_RANGE[1]}]')
    return value


def _cmd_simulate(args):
    from .config import ENGINE_RPM, check_value
    from .model.chain import simulate
    if args.rpm is not None:
        check_value(args.rpm, '--rpm', ENGINE_RPM)
    if args.duration is not None and not (0 < args.duration <= MAX_DURATION):
        raise DmfCpvaError(f'--duration {args.duration:g}: expected a simulated time in '
                           f'(0, {MAX_DURATION:g}] s')
    if args.rpm is not None and args.profile != 'steady':
        raise DmfCpvaError(f'--rpm is the speed of --profile steady; the {args.profile} '
                           f'profile takes its speeds from profiles.{args.profile} of the config')
    output_file(args.out, '--out', ('.npz',))
    cfg = load_chain_file(args.config)
    if args.profile == 'steady' and args.rpm is None:
        args.rpm = cfg.profiles['steady']['rpm']
    print(f'{cfg.name}: {cfg.n} inertias, {len(cfg.absorbers)} absorber(s), profile '
          f'{args.profile}', flush=True)
    from .model.chain import KERNELS
    if not KERNELS[args.method or cfg.solver['method']].is_built():
        print('compiling the integrator (first run on this machine only, about half a '
              'minute) ...', flush=True)
    res = simulate(cfg, args.profile, rpm=args.rpm, duration=args.duration, method=args.method)
    if len(res.t) < 2:
        raise DmfCpvaError(f'--duration {args.duration:g}: {len(res.t)} output sample(s) at '
                           f'{cfg.solver["output_rate"]:g} Hz; expected at least two')
    from .outputs import atomic
    with atomic(args.out) as tmp:            # never a half-written .npz under its name
        res.save(tmp)
    span = res.t[-1] - res.t[0] + (res.t[1] - res.t[0])
    print(f'wrote {args.out}: {len(res.t)} samples at {res.rate:.0f} Hz of '
          f'{", ".join(res.names)}')
    print(f'simulated {span:.3f} s in {res.wall_time:.3f} s wall')


def _cmd_modal(args):
    from .config import ENGINE_RPM
    from .model.analysis import natural_frequencies, resonance_speeds
    from .model.chain import Model
    if not (0 <= args.rpm <= ENGINE_RPM.hi):      # standstill too: the linear chain at rest
        raise DmfCpvaError(f'--rpm {args.rpm:g}: expected a mean speed in '
                           f'[0, {ENGINE_RPM.hi:g}] rpm')
    if args.order is not None and not args.resonances:
        raise DmfCpvaError('--order is the order of --resonances; give both, or neither')
    args.order = 2.0 if args.order is None else args.order
    if not (ORDER_RANGE[0] < args.order <= ORDER_RANGE[1]):
        raise DmfCpvaError(f'--order {args.order:g}: expected an engine order in (0, 24]')
    model = Model(load_chain_file(args.config))
    freqs, _ = natural_frequencies(model, (args.rpm or 0.0) * RPM_TO_RAD_S, stick=args.stick)
    for f in freqs:
        print(f'{f:.4f}')
    if args.resonances:
        # on stdout with the frequencies (results there, messages on stderr), as comment
        # lines: numpy.loadtxt and the like still read the frequencies alone.  Each mode's
        # frequency at the resonance's own speed, not at --rpm (the pendulums' stiffness is
        # centrifugal: 312 rpm's 10.42 Hz is the mode listed as 15.6 Hz at 800 rpm)
        print(f'# order {args.order:g} resonances over 300-7000 rpm (each mode at that speed):')
        for mode, rpm, f in resonance_speeds(model, args.order, stick=args.stick):
            print(f'# mode {mode}: order {args.order:g} resonance at {rpm:.0f} rpm ({f:.2f} Hz)')


def _cmd_study(args):
    from .paper.study import DAMPERS, PAPER_TABLE4, default_study_dir, format_table, run_study
    if args.workers is not None and args.workers < 1:
        raise DmfCpvaError(f'--workers {args.workers}: expected >= 1')
    input_dir(args.config_dir, '--config-dir')
    check_chains(args.config_dir or default_study_dir(),
                 [f'{c}_{d}' for c in ('idle', 'driving') for d in DAMPERS])
    output_dir(args.out)
    overall, second, rl_rows = run_study(args.out, config_dir=args.config_dir,
                                         plots=not args.no_plots, workers=args.workers)
    print(format_table('Table 4: overall amplitude, model (paper)', overall, PAPER_TABLE4))
    print()
    print(format_table("Table 5: 2nd-order amplitude, model (the paper's Table 5 values were "
                       'lost with its tables)', second))
    print()
    print('R + l study (R = 4 l): J10 2nd-order amplitude')
    for r_sum, amp in rl_rows:
        print(f'  R + l = {r_sum * 1000:6.1f} mm   {amp:8.2f} rad/s^2')
    print(f'wrote {args.out}/table4.csv, table5.csv, rl_study.csv'
          + ('' if args.no_plots else ' and figures'))


def _cmd_track(args):
    import numpy as np
    if args.revs is not None and args.method == 'vold_kalman':
        raise DmfCpvaError(f'--revs {args.revs:g} sets the window of the angle and streaming '
                           f'methods; --method vold_kalman has none (its filter bandwidth is '
                           f'fixed)')
    if args.revs is None:
        args.revs = 2.0
    if args.window is not None and args.method == 'vold_kalman':
        raise DmfCpvaError(f'--window {args.window} weights the window of the angle and '
                           f'streaming methods; --method vold_kalman has none (it smooths in '
                           f'time)')
    if args.window is None:
        args.window = 'rect'
    if args.hop is not None and args.method != 'streaming':
        raise DmfCpvaError(f'--hop {args.hop:g} spaces the estimates of --method streaming; '
                           f'--method {args.method} places its own (angle: every quarter '
                           f'revolution, vold_kalman: every 10 ms)')
    if args.hop is None:
        args.hop = 0.01

    from .formats.csv_files import plot_order_cut, read_pitches, read_signal_csv, write_track_csv
    from .measure.tacho import reconstruct_speed
    from .tracking import track
    orders = tuple(args.order)
    wheel_teeth = None                 # the teeth of the wheel whose edges are tracked
    slow = None                        # an imported slow speed channel: the band it carries
    max_hz = None                      # the band the input carries (None: 0.3 fs)
    read_notes = []                    # what the user should know of the reading
    if args.teeth is not None and args.teeth < 2:
        raise DmfCpvaError(f'--teeth {args.teeth}: expected at least 2 teeth per revolution')
    if args.calibration and not os.path.isfile(args.calibration):
        raise DmfCpvaError(f'--calibration {args.calibration}: no such file (a CSV '
                           f'tooth,pitch_rad)')
    # an option that does not apply to this input is refused, not ignored
    from .formats.readers import is_bag as bag_input
    is_bag = bag_input(args.input)        # by content, as the recording readers tell it
    if args.topic and not is_bag:
        raise DmfCpvaError(f'--topic {args.topic}: picks a topic of a bag; {args.input} is not '
                           f'a bag')
    if args.channel is not None and not (is_bag and args.topic):
        raise DmfCpvaError(f"--channel picks the shaft of a bag's --topic; {args.input} is "
                           + ('a bag read without --topic (both shafts of /dmf/speeds)'
                              if is_bag else 'not a bag (--primary / --gearbox name the '
                                             'channels of a recording)'))
    from .formats import recording
    if recording.wants_recording(args):       # MDF / UFF in, channel options, UFF / MDF out
        return recording.track_recording(args)
    if is_bag:
        from .bag.reader import BagReader, read_speed_topic
        if not args.topic:
            raise DmfCpvaError(f'{args.input} is a bag: --topic is required (e.g. --topic '
                               f'/dmf/speeds)')
        shaft_index = args.channel or 0
        t, omega, flags = read_speed_topic(args.input, args.topic, channel=shaft_index,
                                           notes=read_notes)
        shaft = ('primary flywheel (J8)', 'gearbox input (J10)')[shaft_index]
        kind = f'bag {args.input} topic {args.topic}, {shaft}'
        from .formats.recording import imported_slow_speeds
        with BagReader(args.input) as bag:
            slow = imported_slow_speeds(bag.custom_data).get(('primary', 'gearbox')[shaft_index])
        max_hz = slow['max_hz'] if slow else None
        if args.teeth or args.calibration:
            raise DmfCpvaError(f'--teeth and --calibration apply to tooth-edge input; '
                               f'{args.input} carries speeds')
    else:
        kind, t, omega, flags = read_signal_csv(args.input)
        if kind != 'edges' and (args.teeth or args.calibration):
            raise DmfCpvaError(f'--teeth and --calibration apply to tooth-edge input; '
                               f'{args.input} holds speeds (t_s,omega_rad_s)')
        if kind == 'edges':
            if not args.teeth:
                raise DmfCpvaError(f'{args.input} holds tooth-edge times: --teeth is required')
            pitches = None
            if args.calibration:
                pitches = read_pitches(args.calibration, args.teeth)
            from .measure.analog import gap_filled
            edges, _, missing = gap_filled(t, args.teeth, name=args.input)
            wheel_teeth = args.teeth
            t, omega, flags = reconstruct_speed(edges, args.teeth, pitches=pitches)
            wheel = (f'a {args.teeth}-{missing} wheel, the missing teeth interpolated'
                     if missing else f'{args.teeth} teeth')
            kind = f'{len(t)} speed samples from tooth edges ({wheel})'
        else:
            kind = f'{len(t)} speed samples'
    if not args.out.lower().endswith('.csv'):
        raise DmfCpvaError(f'--out {args.out}: this input writes .csv (MDF / UFF recordings '
                           f'also write .uff and .mf4)')
    from .tracking.core import band_error
    err = band_error(t, omega, orders, max_hz=max_hz, source=args.input)
    if err:
        raise DmfCpvaError(err)
    output_file(args.out)
    not_an_input(args.out, (args.input,))
    if not args.lenient:
        # the earliest fault is the one named (a hole late in the run before a NaN early on
        # sent the user to the wrong place)
        faults = [f for f in (_first_hole(t, args.input), _first_bad_speed(t, omega, args.input))
                  if f is not None]
        if faults:
            raise min(faults, key=lambda f: f[0])[1]
    res = track(t, omega, orders=orders, method=args.method, flags=flags, revs=args.revs,
                strict=not args.lenient, min_speed=args.min_rpm * RPM_TO_RAD_S,
                max_hz=max_hz, window=args.window, hop=args.hop)
    notes = []
    if wheel_teeth:
        # the wheel's own response to each order (tooth average, resampling) divided out
        from .measure.tacho import wheel_corrected, wheel_notes
        res.amplitude = wheel_corrected(res.amplitude, res.orders, args.teeth)
        notes = wheel_notes(res.orders, args.teeth, f"{args.input}'s wheel")
    png = os.path.splitext(args.out)[0] + '.png'
    where = kind.split(', ', 1)[1] if ', ' in kind else os.path.basename(args.input)
    n_flag = int(np.sum(res.flags != 0))
    names = ', '.join(f'{k:g}' for k in orders)
    name = os.path.basename(args.input)
    head = name if where == name else f'{name}: {where}'
    from .outputs import atomic_set
    # the estimates and their figure appear together, or neither (an old pair stays)
    with atomic_set([args.out, png]) as (csv_tmp, png_tmp):
        write_track_csv(csv_tmp, res, orders)
        plot_order_cut(png_tmp, res, orders, f'{head}, order {names}{_condition(args.input)}')
    print(f'{kind}: {len(res.t)} estimates of order {names} ({args.method}), '
          f'{n_flag} flagged; wrote {args.out} and {png}')
    from .tracking.core import band_notes, sample_rate
    why = None
    if max_hz is not None:
        why = (f'the bag carries (its speeds were imported from a channel sampled at '
               f'{slow["fs_hz"]:.6g} Hz: fs / 5, as tracking that recording)')
    for note in read_notes + band_notes(res.rpm, res.orders, sample_rate(t), max_hz, why) + \
            notes:
        print(note)


def _condition(path):
    """', run-up DMF' from a bag's metadata (what the recorder was told), else ''."""
    try:
        from .pipeline import bag_labels
        damper, profile = bag_labels(path) if os.path.isdir(path) else ('', '')
    except Exception:  # noqa: BLE001 - a label only; the bag was read already
        return ''
    words = [w for w in ({'idle': 'idle', 'runup': 'run-up', 'steady': 'steady'}.get(profile, ''),
                         {'dmf': 'DMF', 'bifilar': 'DMF + bifilar', 'simple': 'DMF + simple'}
                         .get(damper, '')) if w]
    return ', ' + ' '.join(words) if words else ''


def _first_hole(t, source):
    """The strict tracker refuses a hole in the time stamps (more than 1.5 sample steps):
    (the sample after the first hole, its error), or None."""
    import numpy as np
    t = np.asarray(t, dtype=float)
    if len(t) < 3:
        return None
    dt = np.diff(t)
    if not np.all(np.isfinite(dt)) or np.any(dt <= 0):
        return None               # the tracker's own check names the bad stamp
    step = float(np.median(dt))
    holes = np.nonzero(dt > 1.5 * step)[0]
    if not len(holes):
        return None
    k = int(holes[0])
    return k + 1, DmfCpvaError(
        f'{source}: a hole of {dt[k]:.4g} s in the time stamps after t = {t[k]:.6f} s (sample '
        f'{k + 1}; {len(holes)} hole(s) in all); --lenient tracks through holes, flagging the '
        f'estimates around them')


def _first_bad_speed(t, omega, source):
    """The strict tracker refuses a non-finite speed (a blank or NaN cell of a CSV, a NaN in
    a bag), named here with the flag that tracks through it: (its sample, the error), or
    None."""
    import numpy as np
    bad = ~np.isfinite(np.asarray(omega, dtype=float))
    if not (bad.any() and len(t) == len(bad)):
        return None
    k = int(np.nonzero(bad)[0][0])
    return k, DmfCpvaError(
        f'{source}: non-finite speed at sample {k} (t = {t[k]:.6f} s; {int(bad.sum())} blank '
        f'or non-finite in all); --lenient tracks through it, flagging the estimates around it')


def _cmd_bag(args):
    if args.bag_command == 'repair':
        from .bag.repair import salvage
        if args.out is not None and not args.out.strip():
            raise DmfCpvaError('--out: empty path; expected the new bag directory')
        if args.out is not None and os.path.realpath(args.out) == os.path.realpath(args.path):
            raise DmfCpvaError(f'--out {args.out}: the bag being repaired; expected a new '
                               f'directory (default: {args.path.rstrip("/")}_repaired)')
        report = salvage(args.path, args.out, overwrite=args.force)
        print(report.summary())
    else:
        from .bag.info import format_info
        print(format_info(args.path, utc=args.utc), end='')


def _cmd_vehicle_tests(args):
    from .paper.study import default_config_dir
    from .pipeline import vehicle_tests
    rate_flag(args.rate)
    domain_flag(args.domain)
    input_dir(args.config_dir, '--config-dir')
    output_dir(args.out)
    config_dir = args.config_dir or default_config_dir()
    calibrated = os.path.join(config_dir, 'calibrated')
    if not args.default and os.path.isfile(os.path.join(calibrated, 'driving_bifilar.yaml')):
        config_dir, which = calibrated, 'calibrated chains (config/calibrated, dmf-cpva calibrate)'
    else:
        which = 'default chains (config/)'
    check_chains(config_dir)
    print('vehicle tests (paper section 6) through the live ROS 2 pipeline: simulator, tracker '
          f'and recorder as separate processes; {which}', flush=True)
    vehicle_tests(args.out, config_dir, rate=args.rate,
                  progress=lambda m: print(m, flush=True), domain=args.domain)


def _cmd_replay(args):
    from .bag.reader import open_bag_check
    from .pipeline import replay
    rate_flag(args.rate)
    domain_flag(args.domain)
    from .topics import SPEEDS
    if args.topic is not None and not args.topic.startswith('/'):
        raise DmfCpvaError(f'--topic {args.topic}: expected an absolute topic name '
                           f'(/car1/dmf/speeds)')
    speeds = open_bag_check(args.bag, args.topic or SPEEDS, namespaced=args.topic is None)
    inside = f' ({speeds} as {SPEEDS})' if speeds != SPEEDS else ''
    print(f'replaying {args.bag}{inside}: bag_player -> order_tracker ...', flush=True)
    text, _ = replay(args.bag, args.damper, domain=args.domain, rate=args.rate,
                     speeds_topic=speeds, progress=lambda m: print(m, flush=True))
    print(text)


def _cmd_calibrate(args):
    from .paper import calibration as cal
    from .paper.study import default_config_dir
    if args.max_evals < 1:
        raise DmfCpvaError(f'--max-evals {args.max_evals}: expected an evaluation budget >= 1')
    free = [n.strip() for n in args.free.split(',') if n.strip()] if args.free else None
    if args.free is not None and not free:
        raise DmfCpvaError('--free: no parameter named; expected NAME[,NAME...] of '
                           'calibration.csv')
    cal.check_free(free or ())                # before the output directory is made
    input_dir(args.config_dir, '--config-dir')
    config_dir = args.config_dir or default_config_dir()
    if args.out is not None and os.path.isdir(args.out) and \
            os.path.samefile(args.out, config_dir):
        # the calibrated chains carry the names of the chains they start from
        raise DmfCpvaError(f'--out {args.out}: the directory of the chains the fit starts '
                           f'from (--config-dir); the calibrated chains would replace them: '
                           f'choose another (default: {os.path.join(config_dir, "calibrated")})')
    # every chain the fit reads, before minutes of fitting (a bad one was a rejected trial)
    check_chains(config_dir, sorted(set(cal.TEST_SOURCES.values()) | set(cal.STUDY_CHAINS)))
    out = output_dir(args.out or os.path.join(config_dir, 'calibrated'))
    res = cal.run_calibration(config_dir, out, max_evals=args.max_evals, warm=not args.cold,
                              progress=say,
                              free=free)
    print(cal.describe(res['values'], res['std']))
    print(f'{"point":28s} {"paper":>9s} {"model":>9s} {"error/tol":>9s}')
    for key in sorted(res['pred']):
        v = res['pred'][key]
        role = 'held out' if cal.is_held_out(key) else 'fit'
        print(f'{key[0] + " " + str(key[1]) + " " + key[2]:28s} {cal.paper_value(key):9.4g} '
              f'{v:9.4g} {cal.scaled_error(key, v):+9.2f}  {role}')
    for line in cal.near_bounds(res['values']):
        print(f'warning: {line}')
    print(f'wrote {out}/calibration.csv, fit_points.csv, ablation.csv and '
          f'{len(res["paths"])} chains ({res["wall"]:.0f} s fit)')


def _cmd_sweep(args):
    from .sweep import main as sweep_main
    sweep_main(args)


def _cmd_report(args):
    from .paper.report import run_report
    input_dir(args.config_dir, '--config-dir')
    output_dir(args.out)
    from .paper.study import default_config_dir
    config_dir = args.config_dir or default_config_dir()
    calibrated = os.path.join(config_dir, 'calibrated')
    check_chains(calibrated if not args.default and os.path.isfile(
        os.path.join(calibrated, 'driving_bifilar.yaml')) else config_dir)
    run_report(args.out, config_dir=args.config_dir, use_default=args.default)
    print(f'wrote {args.out}/report.md, {args.out}/attenuation.csv and the figures')


def build_parser():
    from .formats import recording
    p = Parser(prog='dmf-cpva', description='The command-line front end of dmf_cpva_ros: '
               'the DMF + CPVA powertrain model, the measurement chain and order tracking, '
               'bags and the live page (README.md, docs/).')
    sub = p.add_subparsers(dest='command', required=True, metavar='COMMAND')
    s = sub.add_parser('simulate', help='integrate one chain for one operating profile')
    s.add_argument('config')
    s.add_argument('--profile', choices=('idle', 'steady', 'runup'), default='steady',
                   help='operating profile')
    s.add_argument('--rpm', type=float, help='steady speed [rpm], in [300, 7000] (default: '
                   'profiles.steady.rpm of the config; --profile steady only)')
    s.add_argument('--duration', type=float, help="simulated time [s], in (0, 3600] (default: "
                   "the profile's own duration in the config)")
    s.add_argument('-o', '--out', required=True, help='output .npz')
    s.add_argument('--method', choices=('etd4', 'rk4', 'exp', 'verlet'),
                   help='integrator (default: solver.method of the config)')
    s.set_defaults(func=_cmd_simulate)
    s = sub.add_parser('modal', help='natural frequencies of the linearised chain [Hz]')
    s.add_argument('config')
    s.add_argument('--rpm', type=float, default=0.0,
                   help='mean engine speed [rpm] for the pendulum stiffness')
    s.add_argument('--stick', action='store_true',
                   help='add the stuck-friction stiffness (k_h + its speed-dependent part) A '
                        '(not the spring-force friction of wrap_angle, which depends on the '
                        'load)')
    s.add_argument('--resonances', action='store_true', help='also list order resonances')
    s.add_argument('--order', type=float, default=None,
                   help='engine order of the resonances to list (with --resonances; default 2)')
    s.set_defaults(func=_cmd_modal)
    s = sub.add_parser('study', help="the paper's simulation study: Tables 4, 5, R + l")
    s.add_argument('-o', '--out', required=True, help='output directory')
    s.add_argument('--config-dir', help="directory of the chain configs (default: the "
                                        "package's identified study chains)")
    s.add_argument('--no-plots', action='store_true', help='tables only, no figures')
    s.add_argument('--workers', type=int, help='worker processes (default: every core)')
    s.set_defaults(func=_cmd_study)
    s = sub.add_parser('track', help='order tracking of a recording (MDF, UFF), a tooth-edge '
                                     'CSV, speed CSV or bag')
    s.add_argument('input', help='MDF4/MDF3, UFF58, CSV (t_s | t_s,omega_rad_s) or a bag '
                                 'directory')
    s.add_argument('--order', action=Orders, default=[2.0], metavar='K[,K...]',
                   help='engine order(s) to track, in (0, 24]; repeat or separate by commas')
    s.add_argument('--teeth', type=int, help='teeth of the wheel (tooth-edge CSV input only)')
    s.add_argument('--calibration',
                   help='CSV tooth,pitch_rad: the pitches of the wheel, e.g. from '
                        'dmf_cpva_ros.measure.tacho.calibrate_pitches (tooth-edge input)')
    s.add_argument('--topic', help='speed topic in a bag directory, e.g. /dmf/speeds')
    s.add_argument('--channel', type=channel,
                   help='shaft of a bag topic: primary (J8, 0; the default) or gearbox (J10, 1)')
    s.add_argument('--method', choices=('angle', 'vold_kalman', 'streaming'), default='angle',
                   help='angle-domain order sections, Vold-Kalman filter or the live '
                        "node's causal tracker")
    s.add_argument('--revs', type=in_range(*REVS_RANGE, 'revolutions'), default=None,
                   help='analysis window in revolutions, in [0.5, 64] (default 2; angle and '
                        'streaming methods)')
    s.add_argument('--window', choices=('rect', 'hann'), default=None,
                   help="window weighting, as the order_tracker node's window parameter: "
                        'rect (default; cancels every order a whole number of cycles away '
                        'at steady speed) or hann (far less leakage from neighbours that '
                        'sweep or from non-order tones; give --revs 4 for half orders); '
                        'angle and streaming methods')
    s.add_argument('--hop', type=in_range(0.001, 0.05, 's'), default=None,
                   help="time between the streaming method's estimates [s], in [0.001, 0.05] "
                        "as the order_tracker node's hop (default 0.01; the node's 0.02 and "
                        '--min-rpm 300 give its estimates)')
    s.add_argument('--lenient', action='store_true',
                   help='flag bad samples and holes and track through them (default: refuse '
                        'them, naming the sample)')
    s.add_argument('--min-rpm', type=in_range(0.0, 3000.0, 'rpm'), default=MIN_RPM,
                   help='flag estimates whose window holds a speed below this (bit 3; a '
                        'standstill, an engine stopping or starting), in [0, 3000] rpm')
    s.add_argument('-o', '--out', required=True, help='output .csv, .uff / .unv or .mf4 / .mdf (a '
                                                'PNG is written beside it)')
    recording.add_input_args(s)
    s.set_defaults(func=_cmd_track)
    recording.add_import_parser(sub)
    s = sub.add_parser('calibrate', help='fit the unknown parameters to the test fit points')
    s.add_argument('-o', '--out',
                   help='directory of the calibrated chains (default config/calibrated)')
    s.add_argument('--config-dir', help="directory of the chain configs to start from "
                                        "(default: the package's config/)")
    s.add_argument('--max-evals', type=int, default=40,
                   help='evaluation budget of the fit (each: 20 steady simulations)')
    s.add_argument('--free', metavar='NAME[,NAME...]',
                   help='the parameters to fit, names of calibration.csv; the others stay at '
                        'the start values, the uncertainty is that of all')
    s.add_argument('--cold', action='store_true',
                   help='start from the documented defaults, not from OUT/calibration.csv')
    s.set_defaults(func=_cmd_calibrate)
    s = sub.add_parser('sweep', help='grid / Monte Carlo over config keys, cases in parallel')
    s.add_argument('spec', help='sweep spec YAML (docs/sweeps.md)')
    s.add_argument('-o', '--out', help='output directory (default out/sweeps/NAME)')
    s.add_argument('--workers', type=int, help='worker processes (default: every core)')
    s.add_argument('--dask', action='store_true', help='run on a Dask LocalCluster')
    s.add_argument('--scheduler', help='address of a running Dask scheduler (tcp://host:port)')
    s.add_argument('--no-plots', action='store_true', help='sweep.csv only, no figures')
    s.add_argument('--resume', action='store_true',
                   help="run only the cases an interrupted run's OUT/sweep.partial.csv lacks")
    s.set_defaults(func=_cmd_sweep)
    s = sub.add_parser('report', help='the paper end to end: report.md, figures, attenuation.csv')
    s.add_argument('-o', '--out', required=True, help='output directory')
    s.add_argument('--config-dir', help="directory of the chain configs (default: the "
                                        "package's config/)")
    s.add_argument('--default', action='store_true', help='ignore config/calibrated/')
    s.set_defaults(func=_cmd_report)
    s = sub.add_parser('vehicle-tests', help='record the four vehicle-test bags live and print '
                                             'the attenuation tables (Tables 6-11)')
    s.add_argument('-o', '--out', required=True, help='directory for the four bags')
    s.add_argument('--rate', type=float, default=0.0,
                   help='real-time factor of the simulator (0: as fast as possible)')
    s.add_argument('--config-dir', help="directory of the chain configs (default: the "
                                        "package's config/, its calibrated/ chains if present)")
    s.add_argument('--domain', type=int,
                   help='ROS_DOMAIN_ID (default: a free one, leased for the run)')
    s.add_argument('--default', action='store_true', help='ignore config/calibrated/')
    s.set_defaults(func=_cmd_vehicle_tests)
    s = sub.add_parser('replay', help='replay a bag through order_tracker and print its table')
    s.add_argument('bag', help='bag directory or .mcap file (its /dmf/speeds are replayed)')
    s.add_argument('--damper', choices=('dmf', 'bifilar', 'simple', 'none'), default=None,
                   help="the paper's column to compare (default: the damper the bag's "
                        'metadata names, else none)')
    s.add_argument('--rate', type=float, default=0.0,
                   help='replay rate, 1 = recorded timing (default 0: as fast as possible)')
    s.add_argument('--domain', type=int,
                   help='ROS_DOMAIN_ID (default: a free one, leased for the run)')
    s.add_argument('--topic', metavar='NAME',
                   help='the speeds topic to replay, laid out as /dmf/speeds (default: '
                        '/dmf/speeds, or the one namespaced /car1/dmf/speeds); for a bag of '
                        'several cars, one of theirs')
    s.set_defaults(func=_cmd_replay)
    s = sub.add_parser('bag', help='inspect or repair a bag directory')
    bsub = s.add_subparsers(dest='bag_command', required=True, metavar='{info,repair}')
    b = bsub.add_parser('info', help='what "ros2 bag info" prints: files, size, storage, '
                        'duration, start, end, messages, topics with type, count and format')
    b.add_argument('path', help='bag directory, .mcap file or directory of .mcap files')
    b.add_argument('--utc', action='store_true', help='times in UTC (default: local time, as '
                   'ros2 bag info)')
    b = bsub.add_parser('repair', help='salvage every intact message into a new valid bag')
    b.add_argument('path', help='bag directory (or .mcap file) to salvage')
    b.add_argument('-o', '--out', help='new bag directory (default: PATH_repaired)')
    b.add_argument('--force', action='store_true', help='overwrite --out if it exists')
    s.set_defaults(func=_cmd_bag)
    from .dashboard import add_view_parser
    add_view_parser(sub)
    for name in ('simulate', 'modal'):
        for action in sub.choices[name]._actions:
            if action.dest == 'config' and not action.help:
                action.help = 'chain YAML file, e.g. config/driving_bifilar.yaml'
    _defaults_shown(p)
    return p


class _HelpWithDefaults(argparse.HelpFormatter):
    """Adds "(default: X)" to an option's help unless it has none or already says it."""

    def _get_help_string(self, action):
        text = action.help or ''
        # identity, not equality: a default of 0 or 0.0 (== False) is shown
        if not text or 'default' in text or any(action.default is v for v in (None, False, True))\
                or action.default is argparse.SUPPRESS or not action.option_strings:
            return text
        return text + ' (default: %(default)s)'


def _defaults_shown(parser):
    """Every --help shows the defaults ("(default: ...)") of the options it describes."""
    parser.formatter_class = _HelpWithDefaults
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                _defaults_shown(child)


_RUNNING = {}        # no_files: None, or the command that writes none (replay, bag info)


def interrupted_line(signum):
    """The one line an interrupt ends with: the signal, and what was kept."""
    from .outputs import KEPT, SIGNAL_NAMES
    name = SIGNAL_NAMES.get(signum, f'signal {signum}')
    if not KEPT and _RUNNING.get('no_files'):       # nothing written, and nothing to be:
        return (f'dmf-cpva: interrupted ({name}); {_RUNNING["no_files"]} stopped before its '
                f'end (it writes no files)')
    if KEPT:
        folders = {}
        for path in KEPT:
            folder, base = os.path.split(path)
            folders.setdefault(folder, []).append(base)
        what = '; '.join(f'{os.path.join(folder, names[0])}' if len(names) == 1 else
                         f'{len(names)} in {folder or "."}: {", ".join(names[:6])}'
                         + (f', ... ({len(names) - 6} more)' if len(names) > 6 else '')
                         for folder, names in folders.items())
        return f'dmf-cpva: interrupted ({name}); kept: {what}'
    return (f'dmf-cpva: interrupted ({name}); no output was complete yet: none written '
            f'(outputs of earlier runs left as they were)')


def _end_interrupted(signum, argv):
    """The end of an interrupted command: its line, and for the command itself (not a caller
    in Python) an immediate exit with 128 + signum; its cleanup is done (children ended,
    partial files removed), and an interrupted process pool's threads would hold the
    interpreter's exit."""
    from .outputs import own_line, write_line
    write_line(own_line(signum, sys.stderr) + interrupted_line(signum), sys.stderr)
    if argv is None:
        try:
            sys.stdout.flush()
        except OSError:
            pass
        os._exit(128 + signum)
    return 128 + signum


def main(argv=None):
    import gc
    import signal

    from .errors import Interrupted
    from .outputs import HANDLED, finished, handle_signals, release_signals
    previous = {s: signal.getsignal(s) for s in HANDLED}
    _RUNNING['no_files'] = None
    # no cyclic garbage collection while the modules load (their objects are not garbage;
    # the collections cost ~5 % of a run-up's `simulate`) nor during `simulate`, which makes
    # no reference cycles to speak of; back on for the other commands and the caller
    gc_was = gc.isenabled()
    gc.disable()
    try:
        try:
            # inside the try: a signal that came while the early handler was in is run by
            # the handler being installed (Python runs the one in place when it gets to it),
            # and its Interrupted was raised out of main() as a traceback (1 CI run in ~20)
            handle_signals(watchdog=argv is None)
        except ValueError:                   # not the main thread (an embedding program)
            pass
        parser = build_parser()
        args = parser.parse_args(argv)
        if gc_was and args.func is not _cmd_simulate:
            gc.enable()
        # "no output was complete yet: none written" said of replay, which writes none
        writes = args.func not in (_cmd_modal, _cmd_replay) and not (
            args.func is _cmd_bag and args.bag_command == 'info')
        _RUNNING['no_files'] = None if writes else ' '.join(
            filter(None, (args.command, getattr(args, 'bag_command', None))))
        args.func(args)
        sys.stdout.flush()                   # a closed pipe shows here, not at exit
    except KeyboardInterrupt as stop:        # SIGINT 130, SIGTERM 143, SIGHUP 129
        signum = stop.signum if isinstance(stop, Interrupted) else signal.SIGINT
        return _end_interrupted(signum, argv)
    except Exception as err:
        from .outputs import stopping
        if stopping() is not None:           # the interrupt, made another error by the code it
            return _end_interrupted(stopping(), argv)   # cut (numpy's C import: ImportError)
        if isinstance(err, DmfCpvaError):
            print(f'dmf-cpva: error: {err}', file=sys.stderr)
            return 2
        if isinstance(err, BrokenPipeError):  # `dmf-cpva modal ... | head`
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            if argv is None:
                # `dmf-cpva study 2>&1 | head -2`: the pool was stopped mid-case, and its
                # manager thread, left reading a result a killed worker never finished,
                # held the interpreter's exit for ever (1 run in ~5); as _end_interrupted
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stderr.fileno())
                os._exit(0)
            return 0
        if isinstance(err, OSError):          # a file the checks above could not foresee
            where = f'{err.filename}: ' if err.filename else ''
            print(f'dmf-cpva: error: {where}{err.strerror or err}', file=sys.stderr)
            return 2
        if isinstance(err, MemoryError):
            print('dmf-cpva: error: out of memory (a shorter --duration or fewer cases?)',
                  file=sys.stderr)
            return 2
        raise
    finally:
        if argv is None:                     # what is left is the interpreter's exit: a signal
            # there ends it quietly (the early handler of dmf_cpva_ros/__init__.py, restored
            # below, and ours until then)
            finished()
            from . import _EARLY
            _EARLY[0] = 'cli-finished'
        if gc_was:
            gc.enable()
        for sig, handler in previous.items():
            try:
                signal.signal(sig, handler)
            except (ValueError, TypeError):
                pass
        release_signals()
    return 0


if __name__ == '__main__':
    sys.exit(main())
