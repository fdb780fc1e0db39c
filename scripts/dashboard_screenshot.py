"""docs/dashboard.png: the page on a recorded run-up (dmf-cpva view) in headless Chromium.

    .venv/bin/python scripts/dashboard_screenshot.py [BAG] [OUT.png] [--rate R]

Replays BAG (default bags/runup_bifilar) at R x real time (default 2) into the page and takes
the screenshot as the last estimate is drawn, while the streams still show as live.
"""
import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from dmf_cpva_ros.dashboard.browser import Chromium  # noqa: E402
from dmf_cpva_ros.pipeline import executable  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('bag', nargs='?', default=os.path.join(HERE, '..', 'bags', 'runup_bifilar'))
    ap.add_argument('out', nargs='?', default=os.path.join(HERE, '..', 'docs', 'dashboard.png'))
    ap.add_argument('--rate', type=float, default=2.0)
    args = ap.parse_args()
    view = subprocess.Popen(executable('dmf-cpva') + ['view', args.bag, '--port', '0',
                                                      '--rate', str(args.rate)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    browser = None
    try:
        head = view.stdout.readline()
        m = re.search(r'(http://\S+/)', head)
        if not m:
            sys.exit(f'dmf-cpva view did not start: {head}{view.stdout.read()}')
        profile = tempfile.mkdtemp(prefix='dmf_dash_shot_')
        browser = Chromium(profile, width=1400, height=1250)
        browser.navigate(m.group(1))
        browser.wait_for('window.__dash && __dash.plots.cut8', 60, 'the page')
        end = view.stdout.readline()          # the replay's summary: the last estimate is in
        browser.wait_for('(() => { const r = __dash.runs[__dash.runs.length - 1];'
                         ' return r.t.length && __dash.pending.length === 0 &&'
                         ' r.t[r.t.length - 1] > 17.9; })()', 30, 'the whole run-up')
        browser.evaluate('new Promise(r => requestAnimationFrame(() => '
                         'requestAnimationFrame(r)))')
        browser.screenshot(args.out)
        print(f'{end.strip()}\nwrote {args.out}')
    finally:
        if browser is not None:
            browser.close()
            shutil.rmtree(profile, ignore_errors=True)      # the browser's profile
        view.terminate()
        view.wait(10)


if __name__ == '__main__':
    main()
