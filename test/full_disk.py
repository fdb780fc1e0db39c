"""A bag written by BagWriter until the disk is full (a file size limit, as `ulimit -f`:
Python ignores SIGXFSZ and gets EFBIG), in a child process: what the recorder's bag is when
the disk fills (test_bags, test_outputs_full)."""
import os
import re
import resource
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

WRITE_UNTIL_FULL = r"""
import sys
from dmf_cpva_ros.bag.writer import BagWriter
from dmf_cpva_ros.errors import BagError
bag = BagWriter(sys.argv[1], chunk_size=16_384, custom_data={'run': 'full'}).open()
bag.add_topic('/chatter', 'std_msgs/msg/String')
bag.add_topic('/dmf/speeds', 'std_msgs/msg/Float64MultiArray')
written = 0
try:
    for k in range(100_000):
        bag.write('/chatter', b'\x00\x01\x00\x00' + (996).to_bytes(4, 'little') + b'x' * 996,
                  1_000_000 * (k + 1))
        written += 1
except BagError as err:
    print('write:', err)
try:
    bag.close()
except BagError as err:
    print('close:', err)
print('accepted', written, 'kept', bag.kept_counts[0])
"""


def file_size_limit(size):
    """preexec_fn: a file size limit of ``size`` bytes."""
    def apply():
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))
    return apply


def write_until_full(path, limit=150_000):
    """``/chatter`` messages of 1 kB written to a bag at ``path`` until ``limit`` bytes:
    (what the child printed, messages accepted, messages the bag keeps)."""
    res = subprocess.run([sys.executable, '-c', WRITE_UNTIL_FULL, str(path)],
                         capture_output=True, text=True, timeout=120,
                         preexec_fn=file_size_limit(limit),
                         env=dict(os.environ, PYTHONPATH=ROOT))
    assert res.returncode == 0 and 'Traceback' not in res.stderr, res.stderr
    accepted, kept = (int(x) for x in re.search(r'accepted (\d+) kept (\d+)',
                                                res.stdout).groups())
    return res.stdout, accepted, kept
