#!/usr/bin/env python3
"""Figure 40 analog from the recorded run-up bags: 2nd-order amplitude of J8 and J10 against
rpm, DMF against DMF + bifilar CPVA (offline angle-domain tracking of /dmf/speeds, both
channels on the primary-flywheel angle).  Usage: plot_runup_bags.py [BAGS_DIR] [OUT.png]
(default: bags/ -> docs/fig40_runup_bags.png, the figure of the README)."""
import argparse
import os
import sys

try:
    import matplotlib
except ImportError:
    sys.exit(f'plot_runup_bags: error: this Python ({sys.executable}) has no matplotlib: run '
             f"it with the venv's, .venv/bin/python scripts/plot_runup_bags.py")

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
from dmf_cpva_ros.bag.reader import read_speed_topic  # noqa: E402
from dmf_cpva_ros.errors import DmfCpvaError  # noqa: E402
from dmf_cpva_ros.figures import COLOURS, gapped  # noqa: E402
from dmf_cpva_ros.tracking import track  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__.split('  Usage:')[0],
                             formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument('bags', nargs='?', default='bags',
                help='directory holding runup_dmf and runup_bifilar (default: bags)')
ap.add_argument('out', nargs='?', default='docs/fig40_runup_bags.png',
                help='the PNG to write (default: docs/fig40_runup_bags.png)')
args = ap.parse_args()
bags, out = args.bags, args.out
fig, ax = plt.subplots(figsize=(8, 4.5))
for name, colour in (('runup_dmf', COLOURS['dmf']), ('runup_bifilar', COLOURS['bifilar'])):
    path = os.path.join(bags, name)
    try:
        t, w8, f8 = read_speed_topic(path, '/dmf/speeds', 0)
        _, w10, f10 = read_speed_topic(path, '/dmf/speeds', 1)
    except DmfCpvaError as err:
        sys.exit(f'plot_runup_bags: error: {err}')
    # the bag's flags go in (a dropout had been tracked as if it were data)
    r8 = track(t, w8, hop_revs=1.0, flags=f8)
    r10 = track(t, w10, omega_ref=w8, hop_revs=1.0, flags=f10)
    label = name.split('_')[1].upper() if 'dmf' in name else 'DMF + bifilar'
    # broken where either shaft's estimate is flagged (not bridged as if it were data)
    ok = (r8.flags == 0) & (r10.flags == 0)
    if 'dmf' in name:
        ax.semilogy(r8.rpm, gapped(r8.order(2), ok), color=COLOURS['J8'], lw=1,
                    label='J8 (DMF run)')
    ax.semilogy(r10.rpm, gapped(r10.order(2), ok), color=colour, lw=1.2, label=f'J10 {label}')
ax.set_xlabel('engine speed [rpm]')
ax.set_ylabel('2nd-order amplitude [rad/s$^2$]')
ax.set_title('Run-up 1000 -> 3500 rpm in 17 s, through the 133/60-tooth pickup chain')
ax.grid(alpha=0.3, which='both')
ax.legend()
fig.tight_layout()
os.makedirs(os.path.dirname(out) or '.', exist_ok=True)
fig.savefig(out, dpi=90)
print(f'wrote {out}')
