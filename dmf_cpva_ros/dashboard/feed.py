"""Feeding the dashboard state from the topic contract's wire bytes (live or from a bag).

The node and ``dmf-cpva view`` both hand over raw CDR (``/dmf/orders``, ``/dmf/speeds``) and
decode it here with the package's own CDR reader, so that the live page and the replayed one
go through one code path.  The order map is computed here from the speeds (a streaming
tracker over many orders, coarser hop), in a worker thread so that it never delays the
estimates on their way to the page.
"""
import queue
import threading

from ..bag.cdr import decode_f64_array, decode_rows
from ..errors import DmfCpvaError
from ..topics import check_estimate_orders, unpack_speeds
from ..tracking import DualTracker
from ..units import RPM_TO_RAD_S

FS = 2000.0


class Feeder:
    def __init__(self, state, map_hop=0.1, min_rpm=300.0, threaded=True):
        self.state = state
        self.map_hop = float(map_hop)
        self.min_rpm = float(min_rpm)
        self._tracker = None
        self._tracker_run = None
        self._queue = queue.Queue(maxsize=20000) if threaded else None
        self._thread = None
        if threaded:
            self._thread = threading.Thread(target=self._work, name='order_map', daemon=True)
            self._thread.start()

    # -- input ------------------------------------------------------------------------------
    def orders_raw(self, raw, received=None):
        try:
            data, dims = decode_f64_array(raw)
            check_estimate_orders(dims, self.state.orders)
        except DmfCpvaError as err:
            theirs = getattr(err, 'orders', None)
            # the page showed 'no data' while the estimates came at 50 Hz: say the fix
            fix = ('' if theirs is None else
                   f"; start the dashboard with the tracker's orders (order_dashboard -p "
                   f"orders:=[{', '.join(f'{float(k)!r}' for k in theirs)}])")
            with self.state.cond:
                self.state._error(f'/dmf/orders: {err}{fix}')
            return
        self.state.add_estimate(data, received)

    def speeds_raw(self, raw, received=None):
        try:
            rows, _ = decode_rows(raw)
            t, omega, flags = unpack_speeds(rows)
        except DmfCpvaError as err:
            with self.state.cond:
                self.state._error(f'/dmf/speeds: {err}')
            return
        self.speeds(t, omega, flags, received)

    def speeds(self, t, omega, flags, received=None):
        run = self.state.add_speeds(t, omega, received)
        if run is None:
            return
        if self._queue is None:
            self._map(run, t, omega, flags)
        else:
            try:
                self._queue.put_nowait((run, t, omega, flags))
            except queue.Full:            # the map falls behind: it skips, the cuts do not
                pass

    # -- order map --------------------------------------------------------------------------
    def _map(self, run, t, omega, flags):
        if run is not self._tracker_run:
            self._tracker = DualTracker(self.state.map_orders, hop=self.map_hop, fs=FS,
                                        min_speed=self.min_rpm * RPM_TO_RAD_S)
            self._tracker_run = run
        try:
            rows = self._tracker.push(t, omega, flags)
        except DmfCpvaError:
            return
        if rows:
            self.state.add_map_rows(run, rows)

    def _work(self):
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                self._map(*item)
            finally:
                self._queue.task_done()

    def drain(self):
        """Wait until the order map has caught up with every batch handed over."""
        if self._queue is not None:
            self._queue.join()

    def close(self):
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout=2.0)


def diagnostics_from_msg(msg):
    """A diagnostic_msgs/DiagnosticArray (any object with .status) -> list of dicts."""
    out = []
    for st in msg.status:
        level = st.level
        if isinstance(level, (bytes, bytearray)):
            level = level[0]
        out.append({'name': st.name, 'level': int(level), 'message': st.message,
                    'values': {kv.key: kv.value for kv in st.values}})
    return out
