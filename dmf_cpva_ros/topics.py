"""The topic contract in one place (names, types, row layouts); pure numpy, no rclpy.

Every stream is a ``std_msgs/msg/Float64MultiArray`` whose ``layout.dim`` is
``[('row', R, R*N), ('sample', N, N)]``; rows are listed here and in the README.
"""
import functools
import re
import struct

import numpy as np

from .bag.cdr import (
    FLOAT_ARRAY,  # noqa: F401  (the contract's stream type, named here too)
    HEADER,
    decode_f64_array,
    encode_f64_array,
)
from .errors import BagError, SignalError

SPEEDS = '/dmf/speeds'            # rows: t_s, omega_primary, omega_gearbox, flags_p, flags_g
TRUE_ACCEL = '/dmf/true_accel'    # rows: t_s, a_J8, a_J10 [rad/s^2] from the model itself
ORDERS = '/dmf/orders'            # one estimate per message, see ORDER_FIELDS
EDGES = {'primary': '/dmf/primary/edges', 'gearbox': '/dmf/gearbox/edges'}
DIAGNOSTICS = '/diagnostics'
CLOCK = '/clock'


def node_topic(name):
    """The name a node creates its publisher or subscription of ``name`` with.  The stream
    topics relative (``dmf/speeds``): in the root namespace they are the contract's
    ``/dmf/...`` names, and a node pushed into a namespace (``--ros-args -r __ns:=/car1``)
    takes them along (``/car1/dmf/speeds``), so that two simulated powertrains can share a
    domain; an absolute name ignores the namespace.  ``/clock`` and ``/diagnostics`` stay
    absolute, as ROS's time source and diagnostic aggregators expect them."""
    return name if name in (CLOCK, DIAGNOSTICS) else name.lstrip('/')


SPEED_ROWS = ('t_s', 'omega_primary_rad_s', 'omega_gearbox_rad_s', 'flags_primary',
              'flags_gearbox')
ACCEL_ROWS = ('t_s', 'a_J8_rad_s2', 'a_J10_rad_s2')


# Serialized messages are built as a cached CDR prefix (encapsulation header, layout, data
# length: the same for every batch of a size) + the samples' bytes, as exact as
# bag.cdr.encode_rows (test_nodes compares them) and without a per-message Python loop.
_PREFIX = {}


def _prefix(r, n, labels=('row', 'sample')):
    key = (r, n, labels)
    if key not in _PREFIX:
        dims = ((labels[0], r, r * n), (labels[1], n, n)) if len(labels) == 2 else (
            (labels[0] if labels else 'field', n, n),)
        full = encode_f64_array(np.zeros(r * n), dims)
        _PREFIX[key] = full[:len(full) - 8 * r * n]
    return _PREFIX[key]


def encode_stack(*rows):
    """Equal-length 1-D arrays as the rows of one serialized Float64MultiArray."""
    n = len(rows[0])
    buf = np.empty((len(rows), n))
    for k, x in enumerate(rows):
        buf[k] = x
    return _prefix(len(rows), n) + buf.tobytes()


def pack_speeds(t, omega_p, omega_g, flags_p, flags_g):
    return encode_stack(t, omega_p, omega_g, flags_p, flags_g)


def unpack_speeds(rows, topic=SPEEDS):
    """rows (5, N) of ``topic`` (laid out as /dmf/speeds) -> t (N,), omega (2, N), flags (2, N)
    int."""
    rows = np.asarray(rows)
    if rows.ndim != 2 or rows.shape[0] != len(SPEED_ROWS):
        raise SignalError(f'{topic}: expected {len(SPEED_ROWS)} rows as {SPEEDS} '
                          f'({", ".join(SPEED_ROWS)}), got shape {rows.shape}')
    return rows[0], rows[1:3], rows[3:5].astype(np.int64)


def check_batch_rate(t, fs=2000.0, topic=SPEEDS):
    """A batch of ``topic`` must be sampled at the contract's ``fs``: a stream of another rate
    (another tool's bag or bridge at 1 kHz) was taken as 2 kHz samples with a gap after every
    batch, every estimate flagged and nothing said.  A SignalError names the rate."""
    if len(t) < 3:
        return
    if abs((t[-1] - t[0]) * fs - (len(t) - 1)) < 0.5:
        return          # the usual batch, evenly at fs: no median on every message's path
    step = float(np.median(np.diff(t)))
    if not np.isfinite(step) or step <= 0 or abs(step * fs - 1.0) > 0.01:
        rate = f'{1.0 / step:.6g} Hz' if np.isfinite(step) and step > 0 else 'no rate'
        raise SignalError(f'{topic}: a batch sampled every {step * 1e3:.6g} ms '
                          f'({rate}); expected {fs:g} Hz samples (t_s step '
                          f'{1e3 / fs:g} ms, the topic contract)')


def edge_times(msg, topic='/dmf/primary/edges'):
    """A Float64MultiArray of tooth-edge times [s] (powertrain_sim's publish_edges) -> its
    edge times: the values after ``layout.data_offset``, which another writer may put before
    the array (the node took them as edges); a SignalError for an offset beyond the data."""
    data = np.frombuffer(msg.data, dtype=float) if len(msg.data) else np.zeros(0)
    offset = int(msg.layout.data_offset)
    if offset > len(data):
        raise SignalError(f'{topic}: layout.data_offset {offset} is beyond its {len(data)} '
                          f'values')
    return data[offset:]


def rows_from_cdr(raw, topic=SPEEDS, rows=len(SPEED_ROWS)):
    """A serialized Float64MultiArray (as a raw subscription delivers it) -> its (R, N) rows;
    a SignalError when it is not one or its layout does not match the data.  A message laid
    out as :func:`encode_stack` writes it with ``rows`` rows (what powertrain_sim and the
    shipped bags carry) is read with one comparison and a view; any other through the full
    parser."""
    fixed = len(_prefix(rows, 0))            # the prefix's length does not depend on N
    n, rest = divmod(len(raw) - fixed, 8 * rows)
    if n > 0 and not rest and raw[:fixed] == _prefix(rows, n):
        return np.frombuffer(raw, dtype='<f8', offset=fixed).reshape(rows, n)
    try:
        data, dims = decode_f64_array(raw)
    except BagError as err:
        raise SignalError(f'{topic}: {err}') from None
    if len(dims) != 2 or dims[0][1] * dims[1][1] != data.size:
        raise SignalError(f'{topic}: layout does not match the data')
    return data.reshape(dims[0][1], dims[1][1])


def pack_accel(t, a8, a10):
    return encode_stack(t, a8, a10)


def clock_cdr(t):
    """rosgraph_msgs/Clock for the time ``t`` [s], serialized (int32 sec, uint32 nanosec)."""
    ns = int(round(t * 1e9))
    return HEADER + struct.pack('<iI', ns // 1_000_000_000, ns % 1_000_000_000)


def clock_ns(raw):
    """The time [ns] of a serialized rosgraph_msgs/Clock (either byte order)."""
    raw = bytes(raw)
    order = '<' if raw[1] == 1 else '>'
    sec, nsec = struct.unpack(order + 'iI', raw[4:12])
    return sec * 1_000_000_000 + nsec


def order_fields(orders):
    names = ['t_s', 'rpm', 'flags', 'overall_J8_rad_s2', 'overall_J10_rad_s2']
    for k in orders:
        names += [f'o{k:g}_J8_rad_s2', f'o{k:g}_J10_rad_s2', f'o{k:g}_attenuation_pct']
    return names


def order_label(orders):
    """The ``layout.dim[0].label`` of a /dmf/orders estimate: its fields' names, comma
    separated (``t_s,rpm,...,o2_J8_rad_s2,o2_J10_rad_s2,o2_attenuation_pct``), so that a
    reader of a bag or a subscriber can tell which orders the values are of."""
    return ','.join(order_fields(orders))


def orders_of_label(label):
    """The orders a /dmf/orders estimate's dim label names (:func:`order_label`), or None
    for a label that does not list the contract's fields (``field``: estimates published
    before the labels, or another writer's)."""
    names = label.split(',')
    if len(names) < 8 or (len(names) - 5) % 3 or names[:5] != order_fields(())[:5]:
        return None
    orders = []
    for i in range(5, len(names), 3):
        m = re.fullmatch(r'o([0-9.eE+-]+)_J8_rad_s2', names[i])
        try:
            k = float(m.group(1)) if m else None
        except ValueError:
            k = None
        if k is None or names[i:i + 3] != order_fields((k,))[5:]:
            return None
        orders.append(k)
    return tuple(orders)


def pack_order_estimate(values, orders=None):
    """One estimate (a row of :func:`order_fields`) as a serialized Float64MultiArray: one
    dim, labelled with the fields' names when ``orders`` is given (else ``field``)."""
    values = np.asarray(values, dtype=float).ravel()
    label = 'field' if orders is None else _label(tuple(orders))
    if label.count(',') + 1 not in (1, values.size):
        raise SignalError(f'{ORDERS}: {values.size} values, expected '
                          f'{len(order_fields(orders))} for orders {list(orders)}')
    return _prefix(1, values.size, (label,)) + values.tobytes()


def check_estimate_orders(dims, orders):
    """A SignalError when an estimate's layout (``dims`` as bag.cdr.decode_f64_array returns
    them) labels its values as of other orders than ``orders``: with the same number of orders
    they would be drawn as the wrong ones.  Unlabelled estimates pass (their count is all that
    can be checked)."""
    if len(dims) == 1 and dims[0][0] != 'field' and dims[0][0] != _label(tuple(orders)):
        theirs = orders_of_label(dims[0][0])
        if theirs is not None:
            err = SignalError(f"an estimate of order {order_names(theirs)} (its layout's "
                              f'labels), expected order {order_names(orders)}')
            err.orders = tuple(theirs)
            raise err


def order_names(orders, sep=', '):
    """Orders as people write them: (2.0, 4.5) -> '2, 4.5'."""
    return sep.join(f'{k:g}' for k in orders)


_label = functools.lru_cache(maxsize=16)(order_label)


def unpack_order_estimate(data, orders):
    names = order_fields(orders)
    if len(data) != len(names):
        raise SignalError(f'{ORDERS}: {len(data)} fields, expected {len(names)} for orders '
                          f'{orders}')
    return dict(zip(names, data))


# A stream's time going back by more than NEW_RUN_BACK is a new run of its source (a restarted
# simulator, a bag played again); less is a reordered batch.  Jumping ahead by more than
# NEW_RUN_AHEAD is one too: no window spans such a hole, and tracked through it one batch 1e6 s
# ahead (a source switched to epoch time stamps) made 5e7 flagged estimates, 19 s of CPU and
# gigabytes in the tracker (session 27's fuzzing).  Both the tracker node and the live page.
NEW_RUN_BACK = 0.5       # [s]
NEW_RUN_AHEAD = 10.0     # [s]


def run_break(last, t0):
    """'went back' / 'jumped ahead' when a batch starting at ``t0`` [s] after one ending at
    ``last`` starts a new run of its source, else None."""
    if last is None:
        return None
    if t0 < last - NEW_RUN_BACK:
        return 'went back'
    if t0 > last + NEW_RUN_AHEAD:
        return 'jumped ahead'
    return None


class StreamCounts:
    """Continuity of a sample stream delivered batch by batch (what order_tracker reports on
    /diagnostics): samples, dropped samples and the gaps they make, malformed or reordered
    batches, the first and last sample time."""

    def __init__(self, fs=2000.0):
        self.fs = float(fs)
        self.samples = self.dropped = self.gaps = self.bad = 0
        self.first_t = self.last_t = None

    def add(self, t):
        """Count one batch of sample times ``t`` [s].  A batch that goes back in time is
        counted as reordered and leaves the continuity where it was (a tracker drops such
        samples), so the next batch in order is not counted as a gap."""
        if self.last_t is not None and len(t):
            missing = int(round((t[0] - self.last_t) * self.fs)) - 1
            if missing > 0:
                self.dropped += missing
                self.gaps += 1
            elif missing < 0:
                self.bad += 1
        if len(t):
            self.last_t = t[-1] if self.last_t is None else max(self.last_t, t[-1])
            if self.first_t is None:
                self.first_t = t[0]
        self.samples += len(t)

    def restart(self):
        """A new run of the source (its time started again): continuity counts from its
        next batch on; the totals go on."""
        self.last_t = None
