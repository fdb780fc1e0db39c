"""The figures as an NVH engineer reads them: the axes, scales, legends, colours and line data
of every PNG the package writes, checked on the matplotlib objects (captured as they are
saved), not on pixels."""
import math
import os
import runpy

import matplotlib

matplotlib.use('Agg')
import matplotlib.colors as mcolors  # noqa: E402
import matplotlib.figure  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dmf_cpva_ros import cli  # noqa: E402

FS = 2000.0
ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')


@pytest.fixture
def saved(monkeypatch):
    """Every Figure saved while the test runs (the file is written as usual)."""
    figs = []
    original = matplotlib.figure.Figure.savefig

    def capture(self, *args, **kw):
        figs.append(self)
        return original(self, *args, **kw)
    monkeypatch.setattr(matplotlib.figure.Figure, 'savefig', capture)
    return figs


def speeds(t, rpm, a2=300.0, a4=0.0, phase=0.0):
    """A speed [rad/s] whose angular acceleration has orders 2 and 4 of amplitude a2, a4."""
    w = np.asarray(rpm, float) * math.pi / 30.0
    th = np.cumsum(w) / FS
    return (w + a2 / (2 * w) * np.sin(2 * th + phase)
            + a4 / (4 * w) * np.sin(4 * th + phase))


def table(path, t, w8, w10=None):
    """Another tool's CSV table of channels in rpm (a recording for ``track``)."""
    with open(path, 'w') as fh:
        fh.write('Time [s];EngSpd [rpm]' + (';GbxSpd [rpm]' if w10 is not None else '') + '\n')
        for k in range(len(t)):
            row = [f'{t[k]:.6f}', f'{w8[k] * 30 / math.pi:.5f}']
            if w10 is not None:
                row.append(f'{w10[k] * 30 / math.pi:.5f}')
            fh.write(';'.join(row) + '\n')
    return str(path)


def speed_csv(path, t, w, flags=None):
    with open(path, 'w') as fh:
        fh.write('t_s,omega_rad_s' + (',flags' if flags is not None else '') + '\n')
        for k in range(len(t)):
            fh.write(f'{t[k]:.6f},{w[k]:.6f}' + (f',{int(flags[k])}' if flags is not None
                                                  else '') + '\n')
    return str(path)


def offsets(ax):
    """The offset / scientific texts of the axis' tick labels after a draw ('' when none)."""
    ax.figure.canvas.draw()
    return [a.get_major_formatter().get_offset() for a in (ax.xaxis, ax.yaxis)]


def legend_texts(ax):
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg else []


def test_track_steady_recording_is_drawn_against_time_without_offset(tmp_path, saved):
    """A steady 2000 rpm recording: against rpm it was two columns of dots over an axis
    labelled '1e-5+2e3'; against time, plain labels, as track's CSV figure does."""
    t = np.arange(0, 2.0, 1 / FS)
    src = table(tmp_path / 'steady.csv', t, speeds(t, 2000 + 0 * t),
                speeds(t, 2000 + 0 * t, 90.0, phase=1.0))
    cli.main(['track', src, '--primary', 'EngSpd', '--gearbox', 'GbxSpd',
              '-o', str(tmp_path / 'o.csv')])
    ax = saved[-1].axes[0]
    assert ax.get_xlabel().startswith('time [s]')
    assert '2000 rpm' in ax.get_xlabel()
    assert offsets(ax) == ['', '']


def test_track_one_shaft_recording_says_so(tmp_path, saved):
    """Only --primary: the title had claimed 'J8 (primary) and J10 (gearbox)'."""
    t = np.arange(0, 4.0, 1 / FS)
    src = table(tmp_path / 'one.csv', t, speeds(t, 1000 + 250 * t))
    cli.main(['track', src, '--primary', 'EngSpd', '-o', str(tmp_path / 'o.csv')])
    ax = saved[-1].axes[0]
    assert 'J10' not in ax.get_title()
    assert 'J8' in ax.get_title()
    assert all('J8' in s for s in legend_texts(ax))


def test_track_recording_draws_every_order_on_a_log_axis(tmp_path, saved):
    """--order 2,4: only order 2 had been drawn (linear); both now, log (they span decades)."""
    t = np.arange(0, 4.0, 1 / FS)
    rpm = 1000 + 250 * t
    src = table(tmp_path / 'runup.csv', t, speeds(t, rpm, 300.0, 3.0),
                speeds(t, rpm, 90.0, 1.0, phase=1.0))
    cli.main(['track', src, '--primary', 'EngSpd', '--gearbox', 'GbxSpd', '--order', '2,4',
              '-o', str(tmp_path / 'o.csv')])
    ax = saved[-1].axes[0]
    texts = ' | '.join(legend_texts(ax))
    for name in ('J8 order 2', 'J10 order 2', 'J8 order 4', 'J10 order 4'):
        assert name in texts
    assert ax.get_yscale() == 'log'
    assert ax.get_xlabel() == 'speed [rpm]'


def test_track_recording_flagged_estimates_drawn_apart_and_match_the_csv(tmp_path, saved):
    """--min-rpm 1500 flags the start of the run-up: those estimates had vanished from the
    figure; now crosses.  The clean dots are the CSV's numbers."""
    t = np.arange(0, 4.0, 1 / FS)
    rpm = 1000 + 250 * t
    src = table(tmp_path / 'runup.csv', t, speeds(t, rpm), speeds(t, rpm, 90.0, phase=1.0))
    out = tmp_path / 'o.csv'
    cli.main(['track', src, '--primary', 'EngSpd', '--gearbox', 'GbxSpd', '--min-rpm', '1500',
              '-o', str(out)])
    ax = saved[-1].axes[0]
    flagged = [ln for ln in ax.get_lines() if ln.get_label().startswith('flagged')]
    assert flagged and all(ln.get_marker() == 'x' for ln in flagged)
    import csv
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    clean = [r for r in rows if int(float(r['flags'])) == 0]
    j8 = next(ln for ln in ax.get_lines() if ln.get_label().startswith('J8 order 2'))
    assert len(j8.get_xdata()) == len(clean)
    k = len(clean) // 2
    assert j8.get_xdata()[k] == pytest.approx(float(clean[k]['rpm']), abs=0.01)
    key = next(c for c in rows[0] if c.startswith('o2_J8'))
    assert j8.get_ydata()[k] == pytest.approx(float(clean[k][key]), rel=1e-4)


def test_track_all_flagged_run_up_is_against_rpm_and_says_so(tmp_path, saved):
    """Every estimate flagged: the run-up had been drawn against time with a '+3e2' offset
    over the amplitude axis; now against rpm, from zero, the title saying all are flagged."""
    t = np.arange(0, 4.0, 1 / FS)
    src = speed_csv(tmp_path / 'flagged.csv', t, speeds(t, 1000 + 500 * t),
                    np.full(len(t), 2))
    cli.main(['track', src, '--lenient', '-o', str(tmp_path / 'o.csv')])
    ax = saved[-1].axes[0]
    assert ax.get_xlabel() == 'speed [rpm]'
    assert 'flagged' in ax.get_title()
    assert ax.get_ylim()[0] == 0.0
    assert offsets(ax) == ['', '']


def test_track_csv_orders_a_decade_apart_on_a_log_axis(tmp_path, saved):
    """Order 2 at 300 and order 4 at 3 rad/s^2: on a linear axis order 4 lay on zero."""
    t = np.arange(0, 4.0, 1 / FS)
    src = speed_csv(tmp_path / 's.csv', t, speeds(t, 1000 + 500 * t, 300.0, 3.0))
    cli.main(['track', src, '--order', '2,4', '-o', str(tmp_path / 'o.csv')])
    ax = saved[-1].axes[0]
    assert ax.get_yscale() == 'log'
    lo, hi = ax.get_ylim()
    assert lo < 3.0 and hi > 300.0


def _run(damper, profile='runup', n=4000, flagged=slice(100, 150)):
    """A synthetic vehicle test for the report's figures: 2 s run-up, 400 estimates of which
    50 flagged (100-149)."""
    t = np.arange(n) / FS
    rpm = 1000 + 500 * t
    w8, w10 = speeds(t, rpm), speeds(t, rpm, 90.0, phase=1.0)
    m = 400
    est = {'t': np.linspace(0.1, 1.9, m), 'rpm': np.linspace(1050, 1950, m),
           'flags': np.zeros(m, int), 'o2_J8': np.full(m, 300.0), 'o2_J10': np.full(m, 90.0)}
    est['flags'][flagged] = 1
    return {'t': t, 'omega': np.vstack([w8, w10]), 'est': est}


def _hex(c):
    return mcolors.to_hex(c)


def test_report_vehicle_test_colours_per_damper_and_gaps(tmp_path, saved):
    """J8 red and J10 green whatever the damper (green is the DMF's, red the simple
    pendulum's in the study's figures); and the 2nd-order line had bridged flagged
    estimates."""
    from dmf_cpva_ros.paper import report
    report.run_figures(str(tmp_path), {('runup', 'bifilar', 32): _run('bifilar')})
    fig = next(f for f in saved if any('Fig. 34' in a.get_title() for a in f.axes))
    ax = next(a for a in fig.axes if 'Fig. 34' in a.get_title())
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert _hex(lines['J8 2nd order'].get_color()) == _hex('tab:blue')
    assert _hex(lines['J10 2nd order'].get_color()) == _hex('black')
    y = np.asarray(lines['J10 2nd order'].get_ydata(), float)
    assert len(y) == 400 and np.isnan(y[100:150]).all() and np.isfinite(y[:100]).all()


def test_report_order_map_shares_one_colour_scale(tmp_path, saved):
    """J8 and J10 order maps side by side had each their own colour scale."""
    from dmf_cpva_ros.paper import report
    report.waterfall(str(tmp_path), _run('dmf'), 'dmf')
    fig = saved[-1]
    maps = [a for a in fig.axes if 'order map' in a.get_title()]
    meshes = [c for a in maps for c in a.collections
              if isinstance(c, matplotlib.collections.QuadMesh)]
    assert len(meshes) == 2
    assert meshes[0].get_clim() == pytest.approx(meshes[1].get_clim())


def test_report_fig40_breaks_lines_at_flagged_estimates(tmp_path, saved):
    from dmf_cpva_ros.paper import report
    from dmf_cpva_ros.paper.study import SPEEDS
    runs = {('runup', 'dmf', 36): _run('dmf'), ('runup', 'bifilar', 32): _run('bifilar')}
    second = {(r, d): (300.0, 90.0) for r in SPEEDS for d in ('dmf', 'simple', 'bifilar')}
    report.fig40_41(str(tmp_path), runs, second, None)
    fig = saved[-1]
    for ax in (fig.axes[0], fig.axes[2]):
        model = [ln for ln in ax.get_lines() if ln.get_label() in
                 ('J10 dmf', 'J10 bifilar', 'model dmf', 'model bifilar')]
        assert len(model) == 2
        for ln in model:
            y = np.asarray(ln.get_ydata(), float)
            assert len(y) == 400 and np.isnan(y[100:150]).all() and np.isfinite(y[:100]).all()
    colours = {ln.get_label(): _hex(ln.get_color()) for ln in fig.axes[0].get_lines()}
    assert colours == {'J10 dmf': _hex('tab:green'), 'J10 bifilar': _hex('black')}


SPEC = """
name: figs
config: {config}
rpm: 2000
duration: 0.8
settle: 0.4
set:
  absorbers[0].order: 2.0
parameters:
  absorbers[0].R: [0.11, 0.115, 0.12]
  dmf.K1: [500.0, 700.0]
responses: [j10_order]
"""


def test_sweep_plot_units_in_legend_and_failed_cases_marked(tmp_path, saved):
    """Two swept keys: the legend had named dmf.K1 = 500 without its unit, the amplitude
    axis read 'rad/s^2' (a caret), and a failed case was a silent hole in its line."""
    from dmf_cpva_ros import sweep
    from dmf_cpva_ros.paper.study import default_config_dir
    path = tmp_path / 'spec.yaml'
    path.write_text(SPEC.format(config=os.path.join(default_config_dir(),
                                                    'driving_bifilar.yaml')))
    spec = sweep.Spec(str(path))
    results = []
    for k, v in enumerate(spec.values):
        res = {r: 10.0 + v['absorbers[0].R'] + v['dmf.K1'] / 100 for r in sweep.RESPONSES}
        res['error'] = ''
        if k == 2:
            res = {r: math.nan for r in sweep.RESPONSES}
            res['error'] = 'case 2: refused'
        results.append(res)
    sweep.write_plots(str(tmp_path), spec, results)
    ax = saved[-1].axes[0]
    unit = sweep.unit_of('dmf.K1', spec.raw)
    assert unit
    texts = legend_texts(ax)
    assert any(s.startswith('dmf.K1 = 500') and s.endswith(unit) for s in texts)
    assert '^2' not in ax.get_ylabel().replace('$^{2}$', '')
    failed = [ln for ln in ax.get_lines() if ln.get_label().startswith('failed')]
    assert failed and failed[0].get_xdata()[0] == pytest.approx(spec.values[2]['absorbers[0].R'])


def test_plot_runup_bags_breaks_at_the_bags_flags(tmp_path, saved, monkeypatch):
    """The script had tracked the bag's flagged samples (a dropout) as data."""
    import dmf_cpva_ros.bag.reader as reader
    n = int(6 * FS)
    t = np.arange(n) / FS
    rpm = 1000 + 400 * t
    flags = np.zeros(n, np.uint8)
    flags[int(3 * FS):int(3.5 * FS)] = 1

    def fake(path, topic, channel=0, notes=None):
        w = speeds(t, rpm) if channel == 0 else speeds(t, rpm, 90.0, phase=1.0)
        return t, w, flags
    monkeypatch.setattr(reader, 'read_speed_topic', fake)
    monkeypatch.setattr('sys.argv', ['plot_runup_bags.py', str(tmp_path),
                                     str(tmp_path / 'f.png')])
    runpy.run_path(os.path.join(ROOT, 'scripts', 'plot_runup_bags.py'), run_name='__main__')
    ax = saved[-1].axes[0]
    for ln in ax.get_lines():
        y = np.asarray(ln.get_ydata(), float)
        x = np.asarray(ln.get_xdata(), float)
        inside = (x > 1000 + 400 * 3.1) & (x < 1000 + 400 * 3.4)
        assert inside.any() and np.isnan(y[inside]).all(), ln.get_label()


def test_study_spectra_on_a_log_amplitude_axis(tmp_path, saved):
    """fft_RPMrpm.png: J8's 2nd order at 600 rad/s^2 on a linear axis left the bifilar's J10
    (20) and every higher order as a line on zero; the spectra span decades: log."""
    from types import SimpleNamespace

    from dmf_cpva_ros.paper import study
    fs = 4000.0
    t = np.arange(0, 1.0, 1 / fs)
    runs = {}
    for rpm in study.SPEEDS:
        w = rpm * math.pi / 30
        q = np.column_stack([w * t, w * t])
        for j10, damper in ((150.0, 'dmf'), (100.0, 'simple'), (20.0, 'bifilar')):
            a = np.column_stack([600 * np.sin(2 * w * t) + 60 * np.sin(6 * w * t),
                                 j10 * np.sin(2 * w * t) + 0.5 * np.sin(6 * w * t)])
            cfg = SimpleNamespace(role=lambda name: 0 if name == 'engine' else 1,
                                  profiles={'steady': {'settle': 0.2}})
            runs[rpm, damper] = (cfg, SimpleNamespace(t=t, q=q, a=a))
    table = {(r, d): (600.0, 50.0) for r in study.SPEEDS for d in study.DAMPERS}
    study.write_figures(str(tmp_path), runs, table, table, [(0.14, 30.0), (0.15, 27.0)], 1500)
    spectra = [a for f in saved for a in f.axes if 'FFT' in a.get_title()]
    assert len(spectra) == len(study.SPEEDS)
    for ax in spectra:
        assert ax.get_yscale() == 'log'
        lo, hi = ax.get_ylim()
        assert lo < 2.0 < 20.0 < 600.0 < hi       # 60 dB under the largest peak
    times = [a for f in saved for a in f.axes if 'angular acceleration (paper' in a.get_title()]
    assert times and all(a.get_yscale() == 'linear' for a in times)   # a signal: linear
