"""A live pipeline left running for a long session (a soak of 13 min at rate 1, README
"Soak"): what grew there without bound, each shown here in seconds by driving the code that
grew many times in-process."""
import socket
import threading
import time
import tracemalloc

import numpy as np

from dmf_cpva_ros.dashboard.server import DashboardServer
from dmf_cpva_ros.dashboard.state import State
from dmf_cpva_ros.topics import order_fields


def _handlers():
    """The dashboard's request threads alive now (socketserver names them after their
    target)."""
    return [t for t in threading.enumerate() if 'process_request' in t.name and t.is_alive()]


def test_a_client_that_stops_reading_its_stream_does_not_hold_a_thread_for_ever():
    """A client that stopped reading /api/events without closing it (a frozen tab, a script
    that stopped reading) held its handler thread and its socket blocked in a write for as
    long as the dashboard ran: in the soak one more thread and fd per such client (+1 each,
    never released).  So did a keep-alive connection that never sent its next request.  A
    connection that takes or sends nothing for the stall timeout is closed now."""
    st = State(max_points=20000)
    width = len(order_fields((2.0,)))
    server = DashboardServer(st, port=0, update_hz=50.0)
    server.stall_timeout = 1.0
    server.start()
    port = server.server_address[1]
    before = len(_handlers())
    held = []
    try:
        idle = socket.create_connection(('127.0.0.1', port), timeout=5)       # sends nothing
        stalled = socket.create_connection(('127.0.0.1', port), timeout=5)
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.sendall(b'GET /api/events HTTP/1.1\r\nHost: x\r\n\r\n')
        assert stalled.recv(1024).startswith(b'HTTP/1.1 200')
        held += [idle, stalled]          # never read again, never closed
        row = [0.0, 2000.0, 0.0, 1.0, 1.0] + [1234.5678901234, 250.12345678, 79.7] * \
            ((width - 5) // 3)
        t, deadline = 0.0, time.monotonic() + 20.0
        # the stream's deltas fill both socket buffers, then the server's write blocks
        while time.monotonic() < deadline:
            for _ in range(200):
                t += 0.02
                st.add_estimate([t] + row[1:])
            time.sleep(0.02)
            if len(_handlers()) == before and time.monotonic() > deadline - 15.0:
                break
        assert len(_handlers()) == before, \
            f'{len(_handlers()) - before} handler thread(s) still blocked on silent clients'
        # and the page still answers
        fresh = socket.create_connection(('127.0.0.1', port), timeout=5)
        fresh.sendall(b'GET /api/status HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n')
        assert fresh.recv(1024).startswith(b'HTTP/1.1 200')
        fresh.close()
    finally:
        server.stop()
        for s in held:
            s.close()


def test_the_trackers_report_keeps_its_estimates_packed():
    """order_tracker keeps the last max_rows estimates for its closing report.  They were a
    deque of one numpy view per estimate row: about 250 bytes each for 64 bytes of numbers,
    so the tracker's RSS grew by 45 MB an hour at 50 estimates a second (the soak: +0.8 MB a
    minute), up to 50 MB at the default 200000.  Packed in blocks now: under 100 bytes an
    estimate, the same rows, oldest first, as the deque kept them."""
    from collections import deque

    from dmf_cpva_ros.tracking.rows import RowBuffer
    width = len(order_fields((2.0,)))
    rng = np.random.default_rng(3)
    batches = [rng.normal(size=(int(rng.integers(0, 4)), width)) for _ in range(3000)]
    for maxlen in (1, 7, 100, 5000, 10 ** 6):
        store, ref = RowBuffer(maxlen, block=64), deque(maxlen=maxlen)
        for b in batches:
            store.extend(b)
            ref.extend(b)
            assert len(store) == len(ref)
        np.testing.assert_array_equal(store.array(), np.array(ref).reshape(-1, width))
    none = RowBuffer(0)
    none.extend(batches[1])
    assert len(none) == 0 and not none and none.array().shape[0] == 0
    with np.testing.assert_raises(ValueError):
        store.extend(np.zeros((1, width + 1)))

    n = 200000                     # the default max_rows, in the node's batches of 2-3 rows
    tracemalloc.start()
    try:
        store = RowBuffer(n)
        base = tracemalloc.get_traced_memory()[0]
        out = np.zeros((5, width))
        for i in range(2 * n // 5):
            store.extend(out[:2 + i % 2])
        per_row = (tracemalloc.get_traced_memory()[0] - base) / len(store)
    finally:
        tracemalloc.stop()
    assert len(store) == n
    assert per_row < 100, f'{per_row:.0f} bytes per kept estimate of {8 * width} bytes'


def test_the_closing_report_spans_every_run_of_a_restarted_source():
    """The simulator stopped and started twice in a session (its time back to 0 each
    time): the tracker's closing report said 'over 235.8 s' for 745 s of data, the last
    run's end minus the first one's start.  Each run's span is summed now, and the line says
    how many runs of the source there were; a single run reads as before."""
    from dmf_cpva_ros.paper.attenuation import describe_run

    def est(t):
        t = np.asarray(t, dtype=float)
        return {'t': t, 'rpm': np.full(len(t), 2000.0), 'flags': np.zeros(len(t), int)}
    one = np.arange(0.07, 240.0, 0.02)
    three = np.concatenate([np.arange(0.07, 240.0, 0.02), np.arange(0.07, 240.0, 0.02),
                            np.arange(0.07, 236.0, 0.02)])
    assert 'over 239.9 s, 2000-2000 rpm' in describe_run(est(one))
    line = describe_run(est(three))
    assert 'over 715.8 s in 3 runs of the source, ' in line, line
    # a reordered estimate (time back by less than 0.5 s) is no new run
    assert 'runs of the source' not in describe_run(est(np.r_[one[:100], one[98:]]))
