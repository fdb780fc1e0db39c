"""The dashboard's HTTP server: standard library only (ThreadingHTTPServer, Server-Sent Events).

Routes::

    GET  /                   the page (static/index.html)
    GET  /static/NAME        the page's scripts and styles, uPlot included (nothing from a CDN)
    GET  /api/events         Server-Sent Events: a snapshot, then deltas as data arrives (at
                             most ``update_hz`` a second), a status heartbeat when it does not
    GET  /api/snapshot       the whole state as JSON
    GET  /api/status         stream ages, counters, input errors
    GET  /api/export.csv     the current run's estimates as CSV (``?run=previous``: the
                             dashed one), a download named after the run
    POST /api/reset          start a new run (the page's button); the last one stays

A route asked with another method (GET /api/reset, PUT, DELETE, PATCH) is a 405 naming the one
it takes; no such route a 404; HEAD is a GET's headers.

The API takes only the query parameters named here (``run`` of the export, nothing on the
others): any other, or a run that is not ``current`` or ``previous``, is refused in one line
naming it (the export of ``?run=bogus`` was the current run's CSV, as if asked for).

Bound to 127.0.0.1 unless told otherwise.
"""
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
import json
import os
import re
import socket
import sys
import threading
import time
from urllib.parse import parse_qsl

from ..errors import DmfCpvaError

STATIC = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'static')
TYPES = {'.html': 'text/html; charset=utf-8', '.js': 'text/javascript; charset=utf-8',
         '.css': 'text/css; charset=utf-8', '.png': 'image/png', '.txt': 'text/plain',
         '.md': 'text/plain; charset=utf-8', '': 'text/plain; charset=utf-8'}
HEARTBEAT = 0.25     # [s] a status event at least this often, data or not
MAX_BODY = 65536     # [bytes] the most a POST may carry (the page's POSTs carry nothing)
# [s] a connection that takes nothing for this long is closed: a client that stopped reading
# its event stream without closing it (a frozen tab, a script that stopped) held its thread
# and socket blocked in a write for as long as the node ran, one more each time, and an idle
# keep-alive connection that never sent its next request did the same
STALL_TIMEOUT = 30.0
RUNS = ('current', 'previous')    # the runs an export names (State.export_csv)
# the query parameters each API route takes; the page and its static files ignore theirs
QUERY = {'/api/events': (), '/api/snapshot': (), '/api/status': (), '/api/reset': (),
         '/api/export.csv': ('run',)}


def static_files():
    return sorted(f for f in os.listdir(STATIC) if os.path.isfile(os.path.join(STATIC, f)))


def dumps(obj):
    return json.dumps(obj, separators=(',', ':'), allow_nan=False)


class Handler(BaseHTTPRequestHandler):
    server_version = 'dmf_cpva_dashboard'
    protocol_version = 'HTTP/1.1'

    def log_message(self, fmt, *args):     # quiet: the node logs what matters
        pass

    def setup(self):
        # the socket's timeout bounds every read and every write (STALL_TIMEOUT)
        self.timeout = self.server.stall_timeout
        super().setup()

    def _send(self, code, body, ctype='application/json', cache=False):
        if isinstance(body, str):
            body = body.encode('utf-8')
        self.send_response(code)
        self.send_header('Content-Type', ctype)
        self.send_header('Content-Length', str(len(body)))
        self.send_header('Cache-Control', 'max-age=3600' if cache else 'no-store')
        self.end_headers()
        self._body(body)

    def _body(self, body):
        """Write ``body``, unless the request is a HEAD: a GET's headers only (curl -I, is the
        page up?), where it was http.server's HTML 501 page."""
        if self.command != 'HEAD':
            self.wfile.write(body)

    def _query(self, path, text=False):
        """The query parameters of a request to ``path`` ({name: value}), or None once it has
        been answered 400: a parameter the route does not take, or one given twice, would
        otherwise be ignored and the answer be another than asked for.  ``text``: the error
        as a line of text (a CSV download), else as JSON."""
        query = self.path.partition('?')[2]
        pairs = parse_qsl(query, keep_blank_values=True)
        takes = QUERY[path]
        names = [k for k, _ in pairs]
        problem = None
        for name in names:
            if name not in takes:
                problem = (f'{path}: no query parameter {name!r}; it takes '
                           + (', '.join(f'{t}=' for t in takes) if takes else 'none'))
                break
            if names.count(name) > 1:
                problem = f'{path}: query parameter {name!r} given {names.count(name)} times'
                break
        if problem is None and query and not pairs:
            problem = f'{path}: query {query!r} is no name=value; it takes ' + \
                (', '.join(f'{t}=' for t in takes) if takes else 'none')
        if problem is None:
            return dict(pairs)
        self._error(400, problem, text)
        return None

    def _error(self, code, message, text=False):
        if text:
            return self._send(code, message + '\n', 'text/plain; charset=utf-8')
        return self._send(code, dumps({'error': message}))

    def _allowed(self, path):
        """The method ``path`` takes ('GET', 'POST'), None for no such route."""
        if path == '/api/reset':
            return 'POST'
        if path in QUERY or path in ('/', '/index.html') or path.startswith('/static/'):
            return 'GET'
        return None

    def _wrong_method(self, path):
        """A route asked with a method it does not take: 405 naming the one it takes (GET
        /api/reset was 'no such page'; PUT, DELETE, PATCH answered http.server's HTML 501
        page), else the 404 of no such route.  The connection closes: a body is not read."""
        self.close_connection = True
        allow = self._allowed(path)
        if allow is None:
            return self._send(404, dumps({'error': f'no such page: {path}'}))
        body = dumps({'error': f'{path}: method {self.command} not allowed; it takes {allow}'})
        self.send_response(405)
        self.send_header('Allow', allow)
        self.send_header('Content-Type', 'application/json')
        self.send_header('Content-Length', str(len(body)))
        self.send_header('Cache-Control', 'no-store')
        self.end_headers()
        self._body(body.encode('utf-8'))

    def _other_method(self):
        return self._wrong_method(self.path.split('?', 1)[0])

    do_PUT = do_DELETE = do_PATCH = _other_method       # noqa: N815 - http.server's names

    def do_HEAD(self):                             # noqa: N802
        return self.do_GET()                       # with the bodies left out (_body)

    def do_GET(self):                              # noqa: N802 - http.server's name
        path = self.path.split('?', 1)[0]
        state = self.server.state
        if self._allowed(path) == 'POST':
            return self._wrong_method(path)
        if path in QUERY and path != '/api/export.csv' and self._query(path) is None:
            return None
        if path in ('/', '/index.html'):
            return self._file('index.html')
        if path.startswith('/static/'):
            return self._file(path[len('/static/'):])
        if path == '/api/events':
            return self._events()
        if path == '/api/snapshot':
            return self._send(200, dumps(state.snapshot()))
        if path == '/api/export.csv':
            return self._export()
        if path == '/api/status':
            with state.cond:
                return self._send(200, dumps(state.status()))
        return self._send(404, dumps({'error': f'no such page: {path}'}))

    def do_POST(self):                             # noqa: N802
        path = self.path.split('?', 1)[0]
        length = (self.headers.get('Content-Length') or '0').strip()
        if not length.isdigit() or int(length) > MAX_BODY:
            self.close_connection = True
            return self._send(400, dumps({'error': f'Content-Length {length!r}: expected a '
                                                   f'byte count up to {MAX_BODY}'}))
        if int(length):
            self.rfile.read(int(length))
        if path == '/api/reset':
            if self._query(path) is None:
                return None
            run = self.server.state.reset()
            return self._send(200, dumps({'run': run}))
        if self._allowed(path) == 'GET':
            return self._wrong_method(path)
        return self._send(404, dumps({'error': f'no such action: {path}'}))

    def _export(self):
        """The CSV of ``?run=current`` (the default) or ``?run=previous``; an unknown run is
        a 404 naming it and the runs there are, in one line of text."""
        query = self._query('/api/export.csv', text=True)
        if query is None:
            return None
        which = query.get('run', 'current')
        state = self.server.state
        with state.cond:
            labels = dict(zip(RUNS, [r.label for r in reversed(state.runs)]))
        known = ' and '.join(f'{k} ({labels[k]!r})' for k in RUNS if k in labels)
        if which not in RUNS:
            return self._error(404, f'run {which!r}: no such run; the runs are {known}', True)
        got = state.export_csv(which)
        if got is None:
            return self._error(404, f'run {which!r}: no {which} run yet; the only run is '
                                    f'{known}', True)
        label, text = got
        name = re.sub(r'[^A-Za-z0-9_.-]+', '_', label).strip('_') or 'run'
        body = text.encode('utf-8')
        self.send_response(200)
        self.send_header('Content-Type', 'text/csv; charset=utf-8')
        self.send_header('Content-Disposition', f'attachment; filename="{name}_orders.csv"')
        self.send_header('Content-Length', str(len(body)))
        self.send_header('Cache-Control', 'no-store')
        self.end_headers()
        self._body(body)

    def _file(self, name):
        if name not in self.server.files:          # a fixed list: no path tricks
            return self._send(404, dumps({'error': f'no such file: {name}'}))
        with open(os.path.join(STATIC, name), 'rb') as fh:
            body = fh.read()
        ext = os.path.splitext(name)[1]
        return self._send(200, body, TYPES.get(ext, 'application/octet-stream'),
                          cache=name.startswith('uPlot'))

    def _events(self):
        state = self.server.state
        min_gap = 1.0 / self.server.update_hz
        self.send_response(200)
        self.send_header('Content-Type', 'text/event-stream')
        self.send_header('Cache-Control', 'no-store')
        self.send_header('Connection', 'close')
        self.end_headers()
        self.close_connection = True
        if self.command == 'HEAD':
            return
        try:
            self.wfile.write(b'retry: 1000\n\n')      # reconnect after 1 s if cut
        except OSError:
            return
        cursor, seen, last_send = None, -1, 0.0
        try:
            while not self.server.stopping.is_set():
                with state.cond:
                    state.cond.wait_for(lambda: state.version != seen or  # noqa: B023
                                        self.server.stopping.is_set(), timeout=HEARTBEAT)
                    seen = state.version
                    event, cursor = state.payload(cursor)
                self.wfile.write(b'data: ' + dumps(event).encode('utf-8') + b'\n\n')
                self.wfile.flush()
                last_send = time.monotonic()
                # at most update_hz events a second: what arrives meanwhile goes in the next
                rest = last_send + min_gap - time.monotonic()
                if rest > 0:
                    self.server.stopping.wait(rest)
        except (BrokenPipeError, ConnectionResetError, OSError):
            return


class DashboardServer(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, state, host='127.0.0.1', port=8080, update_hz=25.0):
        self.state = state
        self.update_hz = float(update_hz)
        self.files = set(static_files())
        self.stopping = threading.Event()
        self.stall_timeout = STALL_TIMEOUT
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except socket.gaierror as err:
            raise DmfCpvaError(f'host {host!r}: not an address of this machine ({err})') \
                from None
        self.address_family = infos[0][0]
        try:
            super().__init__((host, port), Handler)
        except OSError as err:
            raise DmfCpvaError(f'cannot listen on {host}:{port}: {err.strerror or err}') \
                from None
        self._thread = None

    def handle_error(self, request, client_address):
        """A client gone mid-answer (a reload, a closed tab, a script's timeout) is no error
        of the page; anything else is one line on stderr, not socketserver's traceback."""
        err = sys.exc_info()[1]
        if isinstance(err, (ConnectionError, TimeoutError)):
            return
        print(f'dashboard: a request from {client_address[0]} failed: '
              f'{type(err).__name__}: {err}', file=sys.stderr, flush=True)

    @property
    def url(self):
        host, port = self.server_address[:2]
        if ':' in host:
            host = f'[{host}]'
        return f'http://{host}:{port}/'

    def start(self):
        self._thread = threading.Thread(target=self.serve_forever, kwargs={'poll_interval': 0.2},
                                        name='dashboard_http', daemon=True)
        self._thread.start()
        return self

    def stop(self):
        self.stopping.set()
        with self.state.cond:
            self.state.cond.notify_all()
        self.shutdown()
        self.server_close()
