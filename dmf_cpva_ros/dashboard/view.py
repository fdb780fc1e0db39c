"""``dmf-cpva view BAG``: a bag replayed into the dashboard page, without ROS.

Design: everything runs in this one process.  The bag is read with the package's own reader
(``bag/reader.py``); its ``/dmf/speeds`` batches go through the same :class:`DualTracker`
the ``order_tracker`` node runs (the vehicle-test bags hold no ``/dmf/orders``; a bag that
does is shown as recorded), and the estimates, the speeds and the input counters feed the
same :class:`State` and HTTP server as the live node.  ``--rate R`` paces the batches by
their own sample times (R = 1 real time), ``--all`` ingests the whole run at once.  The page
is served until Ctrl-C (or SIGTERM, SIGHUP), which ends it with one line saying what it served.
"""
import os
import re
import signal
import sys
import threading
import time

import numpy as np

from ..bag.cdr import decode_f64_array, decode_rows
from ..bag.reader import BagReader, ties_in_sample_order
from ..errors import DmfCpvaError, Interrupted, SignalError
from ..measure.tacho import FLAG_BELOW_MIN
from ..topics import (
    FLOAT_ARRAY,
    ORDERS,
    SPEEDS,
    StreamCounts,
    check_batch_rate,
    check_estimate_orders,
    order_fields,
    order_names,
    orders_of_label,
    unpack_speeds,
)
from ..tracking import DualTracker
from ..units import RPM_TO_RAD_S
from .feed import Feeder
from .server import DashboardServer
from .state import State

FS = 2000.0
MAP_ORDERS = tuple(np.arange(0.5, 8.01, 0.5))


def damper_from_name(path):
    m = re.search(r'(?:^|_)(dmf|bifilar)(?:_|$)', os.path.basename(os.path.normpath(path)))
    return m.group(1) if m else ''


def damper_of(reader):
    """The damper whose paper points to mark: the one the bag was recorded with (its
    metadata's custom_data, as ``dmf-cpva replay`` takes it), else the one its name says."""
    recorded = str(reader.custom_data.get('damper', '')).strip().lower()
    if recorded:
        return recorded if recorded in ('dmf', 'bifilar') else ''   # 'simple': no test data
    return damper_from_name(reader.path)


class InputCounters(StreamCounts):
    """What order_tracker reports on /diagnostics, for a bag replayed in-process."""

    def __init__(self):
        super().__init__(FS)
        self.estimates = self.flagged = self.below_min = 0
        self.rpm = float('nan')
        self.at_s = 0.0             # [s] how far into the bag (log time) the replay has come
        self.span_s = 0.0           # [s] the bag's log-time span
        self.recorded = False       # the bag's own /dmf/orders shown, not tracked here
        self.done = False           # replayed to its end

    def batch(self, t):
        self.add(t)

    def estimate(self, row):
        self.estimates += 1
        self.flagged += row[2] != 0
        self.below_min += (int(row[2]) & FLAG_BELOW_MIN) != 0
        self.rpm = row[1]

    def statuses(self, source):
        ok, warn = 0, 1
        return [
            {'name': f'{source}: input', 'level': warn if self.dropped or self.bad else ok,
             'message': 'samples lost or malformed' if self.dropped or self.bad else 'receiving',
             'values': {'samples': str(self.samples), 'dropped_samples': str(self.dropped),
                        'gaps': str(self.gaps), 'malformed_or_reordered': str(self.bad)}},
            {'name': f'{source}: estimates', 'level': warn if self.flagged else ok,
             'message': 'some estimates flagged' if self.flagged else 'clean',
             'values': {'estimates': str(self.estimates), 'flagged': str(self.flagged),
                        'below_min_speed': str(self.below_min), 'rpm': f'{self.rpm:.1f}'}},
        ]


def view_topics(reader, topic=None):
    """(speeds topic, orders topic) of a bag to show: the contract's names, or those of the
    one namespace that holds them (a recording made in /car1); with ``topic`` (one car of a
    bag of several, ``--topic /car2/dmf/speeds``) that topic and its namespace's /dmf/orders.
    A DmfCpvaError when there is neither."""
    if topic is None:
        speeds, orders = reader.contract_topic(SPEEDS), reader.contract_topic(ORDERS)
    elif topic not in reader.topics:
        raise DmfCpvaError(f'--topic {topic}: not in {reader.path}; the bag has '
                           f'{", ".join(sorted(reader.topics)) or "no topics"}')
    else:
        space = topic[:-len(SPEEDS)] if topic.endswith(SPEEDS) else None
        speeds = topic
        orders = space + ORDERS if space is not None and space + ORDERS in reader.topics \
            else None
    if speeds is None and orders is None:
        raise DmfCpvaError(f'{reader.path}: neither {SPEEDS} nor {ORDERS}; the bag has '
                           f'{", ".join(sorted(reader.topics)) or "no topics"}')
    # another type under the contract's name (Float32MultiArray from another tool's bridge):
    # the page said only 'truncated Float64MultiArray', without bag or topic; an /dmf/orders
    # of another type (another tool's) beside the speeds is not ours to show: they are tracked
    if orders is not None and speeds is not None and reader.topics.get(orders) != FLOAT_ARRAY:
        orders = None
    for name in (speeds, orders):
        if name is not None and reader.topics.get(name) != FLOAT_ARRAY:
            raise DmfCpvaError(f'{reader.path}: {name} is {reader.topics.get(name)}, expected '
                               f'{FLOAT_ARRAY}')
    # A topic recorded without messages (a tracker that advertised /dmf/orders and never
    # estimated, an empty recording) is as good as absent: an empty /dmf/orders beside the
    # speeds showed a page of no estimates 'recorded in the bag'; an empty /dmf/speeds an
    # empty page, where track refuses it
    if orders is not None and not _has_messages(reader, orders):
        if speeds is None:
            raise DmfCpvaError(f'{reader.path}: topic {orders} has no messages (and the bag '
                               f'has no {SPEEDS} to track)')
        orders = None
    if orders is None and not _has_messages(reader, speeds):
        raise DmfCpvaError(f'{reader.path}: topic {speeds} has no messages')
    return speeds, orders


def _has_messages(reader, topic):
    """Whether ``topic`` holds a message in the file (not the metadata's count, which
    another tool may have written wrong)."""
    for _ in reader.messages([topic]):
        return True
    return False


def replay_into(state, feeder, bag, rate=1.0, orders=(2.0,), stop=None, progress=None,
                topic=None, counters=None):
    """Read ``bag`` and feed ``state``; rate 0: all at once; ``topic``: the speeds topic
    (:func:`view_topics`).  Returns the counters (``counters``, an :class:`InputCounters`
    given, is filled as the replay goes: what an interrupted one had served)."""
    stop = stop or threading.Event()
    reader = BagReader(bag)
    speeds, orders_topic = view_topics(reader, topic)
    recorded = orders_topic is not None
    tracker = None if recorded else DualTracker(orders, min_speed=300.0 * RPM_TO_RAD_S)
    counters = InputCounters() if counters is None else counters
    counters.recorded = recorded
    counters.span_s = max(reader.duration_ns, 0) / 1e9
    source = 'view ' + os.path.basename(reader.path)
    wall0 = t0 = None
    last_diag = 0.0
    n_fields = len(order_fields(orders))
    # batches of one log time in the order of their samples (rosbag2 gives ties no order)
    for topic, _, raw, log_ns, _ in ties_in_sample_order(
            reader.messages([x for x in (speeds, orders_topic) if x]), [speeds]):
        if stop.is_set():
            break
        counters.at_s = max(0.0, (log_ns - reader.start_ns) / 1e9)
        if topic == orders_topic:
            data, dims = decode_f64_array(raw)
            try:
                check_estimate_orders(dims, orders)
            except SignalError as err:        # another tracker run's orders, later in the bag
                with state.cond:
                    state._error(f'{orders_topic}: {err}')
                counters.bad += 1
                continue
            if len(data) == n_fields:
                counters.estimate(data)
            t_data = float(data[0]) if len(data) else None
            rows, batch = [data], None
        else:
            r, _ = decode_rows(raw)
            t, omega, flags = unpack_speeds(r)
            try:
                check_batch_rate(t, topic=speeds)
            except SignalError:       # a batch of another rate among 2 kHz ones: dropped,
                counters.bad += 1     # counted as the tracker node counts it
                continue
            t_data = float(t[-1]) if len(t) else None
            rows, batch = [], (t, omega, flags)
        if rate > 0 and t_data is not None:
            if t0 is None or t_data < t0:
                wall0, t0 = time.monotonic(), t_data
            wait = wall0 + (t_data - t0) / rate - time.monotonic()
            if wait > 0 and stop.wait(wait):
                break
        if batch is not None:
            counters.batch(batch[0])
            feeder.speeds(*batch)
            if tracker is not None:
                rows = tracker.push(*batch)
                for row in rows:
                    counters.estimate(row)
        for row in rows:
            state.add_estimate(row)
        now = time.monotonic()
        if rate <= 0 or now - last_diag >= 1.0:
            last_diag = now
            if rate > 0:
                state.add_diagnostics(counters.statuses(source))
    else:
        counters.done = True
        counters.at_s = counters.span_s
    state.add_diagnostics(counters.statuses(source))
    feeder.drain()
    return counters


def stopped_line(signum, counters, path, url):
    """The line ``dmf-cpva view`` ends with on a stop signal: the signal, the bag and how far
    it was replayed, the estimates the page was given, its address (Ctrl-C left the terminal
    with nothing after the '^C')."""
    from ..outputs import SIGNAL_NAMES
    c = counters
    name = SIGNAL_NAMES.get(signum, f'signal {signum}')
    how = (f'replayed to its end ({c.span_s:.1f} s)' if c.done else
           f'replayed {c.at_s:.1f} s of {c.span_s:.1f} s')
    source = ' (recorded in the bag)' if c.recorded else f' from {c.samples} samples'
    return (f'dmf-cpva view: stopped ({name}); served bag {os.path.basename(path)}, {how}: '
            f'{c.estimates} estimates ({c.flagged} flagged){source}, at {url}')


def check_speed_rate(reader, topic=None):
    """The page tracks a bag's /dmf/speeds as 2 kHz samples (the topic contract): a bag of
    another rate (another tool's recording at 1 kHz) would show estimates of a wrong angle,
    or none.  Refused in one line, before the page is served, when its first batch is not;
    ``dmf-cpva replay`` and the tracker node refuse it as well."""
    topic, orders = view_topics(reader, topic)
    if topic is None or orders is not None:
        return                             # estimates recorded: shown as they are
    for _, _, raw, _, _ in reader.messages([topic]):
        t, _, _ = unpack_speeds(decode_rows(raw)[0], topic)
        if len(t) >= 3:
            try:
                check_batch_rate(t, topic=topic)
            except SignalError as err:
                raise DmfCpvaError(f'{reader.path}: {err}') from None
            return


def check_recorded_orders(reader, orders=None, speeds=None):
    """The orders to show a bag with; ``orders`` None: the ones its /dmf/orders estimates are
    labelled with (topics.order_label), else 2.  A bag that holds /dmf/orders is shown as
    recorded: its estimates must be of ``orders`` (the page would otherwise drop every one as
    malformed, or draw them as other orders).  Refused in one line, before the page is served,
    when its first estimate is not.  ``speeds``: the speeds topic (:func:`view_topics`)."""
    topic = view_topics(reader, speeds)[1]
    if topic is None:
        return orders or (2.0,)
    for _, _, raw, _, _ in reader.messages([topic]):
        data, dims = decode_f64_array(raw)
        n = len(data)
        break
    else:
        return orders or (2.0,)
    theirs = orders_of_label(dims[0][0]) if len(dims) == 1 else None
    if theirs is not None and len(order_fields(theirs)) == n:
        if orders is None or tuple(orders) == theirs:
            return theirs
        raise DmfCpvaError(f"--orders {order_names(orders, ' ')}: the bag's {topic} holds "
                           f"estimates of order {order_names(theirs)} (their layout's "
                           f'labels); leave --orders out to show those')
    orders = orders or (2.0,)
    want = len(order_fields(orders))
    if n == want:
        return orders
    ks = order_names(orders, ' ')
    k, rest = divmod(n - 5, 3)
    if n < 8 or rest:
        raise DmfCpvaError(f'{reader.path}: {topic} carries {n} values per estimate, not the '
                           f"topic contract's layout (5 + 3 per order; --orders {ks}: {want})")
    raise DmfCpvaError(f"--orders {ks}: the bag's {topic} holds estimates of {k} order"
                       f'{"s" if k > 1 else ""} ({n} values each, {want} for --orders {ks}); '
                       f'name the {k} its tracker ran with: --orders {" ".join(["K"] * k)}')


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _noted(signum, frame):
    """A further signal while the page is taken down: that is under way already."""


def _quiet():
    """From the first stop signal on, the others are noted only: a second one (a double
    Ctrl-C; `timeout` and service managers signal the process and then its group) would
    otherwise cut the teardown and end with status 130 and an 'interrupted' line."""
    for sig in STOP_SIGNALS:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, _noted)


def _interrupt(signum, frame):
    _quiet()
    raise Interrupted(signum)


def view(bag, rate=1.0, port=8080, host='127.0.0.1', damper=None, orders=None,
         out=print, topic=None):
    """The ``dmf-cpva view`` command: serve the page and replay ``bag`` into it."""
    if not (rate >= 0 and np.isfinite(rate)):
        raise DmfCpvaError(f'--rate {rate}: expected a real-time factor >= 0')
    if not 0 <= port <= 65535:
        raise DmfCpvaError(f'--port {port}: expected 0 (any free port) ... 65535')
    if orders is not None and (not orders or any(not (0 < k <= 24) for k in orders)):
        raise DmfCpvaError(f'--orders {list(orders)}: expected orders in (0, 24]')
    reader = BagReader(bag)                 # fails early, clearly, on a bad bag
    view_topics(reader, topic)              # before the page's address is printed
    orders = check_recorded_orders(reader, orders, topic)
    check_speed_rate(reader, topic)
    if damper is None:
        damper = damper_of(reader)
    state = State(orders=orders, damper=damper, map_orders=MAP_ORDERS,
                  source=f'bag {os.path.basename(reader.path)}', stale_after=1.0)
    state.current.label = os.path.basename(reader.path)
    feeder = Feeder(state, threaded=rate > 0)
    server = DashboardServer(state, host=host, port=port).start()
    how = 'all at once' if rate == 0 else f'at {rate:g} x real time'
    stop = threading.Event()
    c = InputCounters()             # filled as the replay goes: what a stop had served
    c.span_s = max(reader.duration_ns, 0) / 1e9
    signum = None
    # Ctrl-C, SIGTERM, SIGHUP end the page with status 0 (its normal end, as the node's; README
    # "Nodes"), the first one only (_interrupt), and one line saying what it served; one
    # ignored on entry (nohup, a background job) stays ignored.  In place before the line
    # that says 'Ctrl-C to stop': a signal sent as soon as it shows (a script, a test) had
    # met the command's generic handler, status 129 and no closing line
    for sig in STOP_SIGNALS:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, _interrupt)
    try:
        out(f'dmf-cpva view: {server.url} (bag {reader.path}, {how}'
            f'{", damper " + damper if damper else ""}); Ctrl-C to stop')
        sys.stdout.flush()
        replay_into(state, feeder, reader.path, rate=rate, orders=orders, stop=stop,
                    topic=topic, counters=c)
        state.finish('replay finished')
        out(f'dmf-cpva view: {c.samples} samples, {c.dropped} dropped, {c.gaps} gaps, '
            f'{c.estimates} estimates ({c.flagged} flagged); serving until Ctrl-C')
        sys.stdout.flush()
        while True:
            time.sleep(3600)
    except KeyboardInterrupt as err:
        signum = err.signum if isinstance(err, Interrupted) else signal.SIGINT
    finally:
        _quiet()
        stop.set()
        feeder.close()
        server.stop()
    if signum is not None:
        from ..outputs import own_line, write_line
        write_line(own_line(signum, sys.stdout) + stopped_line(signum, c, reader.path,
                                                                 server.url), sys.stdout)
    return 0
