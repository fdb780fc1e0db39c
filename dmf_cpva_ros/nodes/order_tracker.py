"""order_tracker: live order tracking of the primary-flywheel and gearbox-shaft speeds.

Subscribes to /dmf/speeds (input speeds) or, for a real bench, to the raw tooth-edge times
/dmf/primary/edges and /dmf/gearbox/edges (input edges; the tacho reconstruction then runs
here).  Publishes one /dmf/orders estimate every hop seconds (default 20 ms = 50 Hz): time,
rpm, flags, overall amplitudes and, per order, the J8 and J10 amplitudes and the attenuation
J8 -> J10 [%]; and /diagnostics once a second (dropped samples, gaps, flagged estimates, speed
below the minimum, incompatible QoS).  On exit (end of stream, SIGINT or SIGTERM) it prints
its summary and the report once, and writes report_csv.
"""
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from std_msgs.msg import Float64MultiArray

from .. import topics
from ..errors import DmfCpvaError, SignalError
from ..measure.tacho import FLAG_BELOW_MIN, TachoChannel
from ..paper.attenuation import estimates_from_rows, format_report
from ..tracking import DualTracker
from ..tracking.rows import RowBuffer
from ..units import RPM_TO_RAD_S
from .common import (
    STATUS_QOS,
    STREAM_QOS,
    STREAM_SUB_QOS,
    FirstSubscriberBacklog,
    ParamNode,
    run_node,
)

FS = 2000.0
DAMPERS = ('dmf', 'bifilar', 'simple', 'none')

# name: (default, description, range, read_only): --help, descriptors, config/params.
PARAMETERS = {
    'orders': ([2.0], 'engine orders to track, a list in (0, 24]', (0.0, 24.0), True),
    'revs': (2.0, 'analysis window [revolutions]', (0.5, 64.0), True),
    'hop': (0.02, 'time between estimates [s]', (0.001, 0.05)),
    'window': ('rect', 'rect | hann', None, True),
    'min_rpm': (300.0, 'estimates below this speed are flagged [rpm]', (0.0, 3000.0)),
    'reference': ('primary', 'order reference: primary (J8 angle for both) | own', None, True),
    'input': ('speeds', 'speeds (/dmf/speeds) | edges (raw tooth edges)', None, True),
    'teeth_primary': (133, 'teeth of the primary wheel (input edges)', (2, 1000), True),
    'teeth_gearbox': (60, 'teeth of the gearbox wheel (input edges)', (2, 1000), True),
    'damper': ('none', "the paper's column in the report: dmf | bifilar | simple | none"),
    'report': ('auto', 'closing report: auto | idle | runup | none'),
    'exit_on_idle': (0.0, 'exit that long [s] after the last data, counted from the first data '
                          'or a matched publisher (0: never)', (0.0, 3600.0)),
    'exit_at_end': (False, 'exit once the stream has ended: data came and every publisher '
                           'of the input is gone'),
    'report_csv': ('', 'write every estimate to this CSV file at exit (empty: none)', None,
                   True),
    'max_rows': (200000, 'estimates kept for the report (200000 = 67 min)', (1, 100000000),
                 True),
}

CHECKS = {
    'orders': (lambda v: len(v) > 0 and len(set(v)) == len(v) and
               all(isinstance(k, float) and 0 < k <= 24 for k in v),
               'a list of distinct orders in (0, 24], e.g. [2.0, 4.0]'),
    'revs': (lambda v: 0.5 <= v <= 64, 'revolutions in [0.5, 64]'),
    'hop': (lambda v: 0.001 <= v <= 0.05, 'seconds in [0.001, 0.05] (>= 20 Hz)'),
    'window': (lambda v: v in ('rect', 'hann'), 'rect or hann'),
    'min_rpm': (lambda v: 0 <= v <= 3000, 'a speed in [0, 3000] rpm'),
    'reference': (lambda v: v in ('primary', 'own'), 'primary or own'),
    'input': (lambda v: v in ('speeds', 'edges'), 'speeds or edges'),
    'report': (lambda v: v in ('auto', 'idle', 'runup', 'none'), 'auto, idle, runup or none'),
    'damper': (lambda v: v in DAMPERS + ('',), 'one of ' + ', '.join(DAMPERS)),
    'exit_on_idle': (lambda v: 0 <= v <= 3600, 'seconds in [0, 3600] (0: never)'),
    'max_rows': (lambda v: v >= 1, 'a count >= 1'),
}


class OrderTracker(ParamNode):
    label = 'order_tracker'
    PARAMETERS = PARAMETERS
    EVENTS_EXECUTOR = True
    BACKLOG = 500           # estimates kept for the first subscriber (10 s at the 20 ms hop)

    def __init__(self):
        super().__init__('order_tracker')
        self.declare_all(CHECKS)
        if self.param('report_csv'):            # refused now, not after the whole run
            from ..outputs import output_file
            output_file(self.param('report_csv'), 'parameter report_csv', ('.csv',))
        self.add_on_set_parameters_callback(self._on_params)
        self.orders = tuple(float(k) for k in self.param('orders'))
        self._make_trackers()
        self._warm_kernels()                # before subscribing: publishers wait for us
        events = SubscriptionEventCallbacks(
            incompatible_qos=self.guarded(self._on_incompatible))
        self.incompatible_qos = 0
        if self.param('input') == 'speeds':
            # raw: the serialized batch itself, read as a numpy view (no message object, no
            # conversion of 500 doubles into a Python array per batch)
            subs = [self.create_stream_subscription(
                Float64MultiArray, topics.SPEEDS, self.guarded(self._on_speeds), STREAM_SUB_QOS,
                event_callbacks=events, raw=True)]
        else:
            self.tacho = {}
            subs = [self.create_stream_subscription(
                Float64MultiArray, topics.EDGES[name],
                self.guarded(lambda m, c=ch: self._on_edges(c, m)), STREAM_SUB_QOS,
                event_callbacks=events) for ch, name in enumerate(('primary', 'gearbox'))]
            self._edge_out = [[], []]
        self.pub_orders = self.create_stream_publisher(Float64MultiArray, topics.ORDERS,
                                                       STREAM_QOS)
        # the estimates made before /dmf/orders had any subscriber, for its first one
        self.orders_out = FirstSubscriberBacklog(
            self.pub_orders, self.BACKLOG,
            lambda row: topics.pack_order_estimate(row, self.orders))
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, STATUS_QOS)
        # the diagnostics (1 Hz) and the idle check (10 Hz) run from the loop (spin), on the
        # steady clock, after messages: no timer, no wake-up of their own while data flow
        self.matched_at = None                 # when a publisher of the input first appeared
        self._warned_publishers = False
        self._publishers_seen = 0              # the input's publishers at the last graph query
        self._wrong_types = set()              # (topic, node, type) of publishers of another type
        # the input's names as subscribed (namespace and remapping applied), for the graph
        # queries and the messages
        self._input_topics = [s.topic_name for s in subs]
        keep = (self.param('report') != 'none' or
                bool(self.param('report_csv')))
        # estimates kept for the closing report: bounded, none at all without a report;
        # packed (a deque of one numpy view per row took 4 x the numbers: 45 MB an hour)
        self.rows = RowBuffer(int(self.param('max_rows')) if keep else 0)
        self.n_estimates = 0
        self.stream = topics.StreamCounts(FS)
        self.runs = 1                          # runs of the source (its time going back)
        self.flagged = 0
        self.below_min = 0
        self.last_rpm = float('nan')
        self.last_wall = None
        self.done = False
        # parameters the loop reads, kept here (updated by _on_params), not looked up per tick
        self._exit_on_idle = self.param('exit_on_idle')
        self._exit_at_end = self.param('exit_at_end')
        self.get_logger().info(f'tracking orders {", ".join(f"{k:g}" for k in self.orders)} '
                               f'over {self.param("revs"):g} revolutions')
        if self.tracker.teeth is not None:
            from ..measure.tacho import wheel_notes
            for z, name in zip(self.tracker.teeth, ('the primary wheel', 'the gearbox wheel')):
                for note in wheel_notes(self.orders, z, name):
                    self.get_logger().warn(note)

    # -- parameters --------------------------------------------------------------------------
    @staticmethod
    def _validate(values):
        for name, value in values.items():
            if name not in CHECKS:
                continue
            ok, expect = CHECKS[name]
            try:
                good = ok(list(value) if name == 'orders' else value)
            except TypeError:
                good = False
            if not good:
                return f'parameter {name} = {value!r}: expected {expect}'
        return None

    def _on_params(self, params):
        try:
            values = self.validate_change(params)
        except DmfCpvaError as err:
            return SetParametersResult(successful=False, reason=str(err))
        if {'orders', 'revs', 'window', 'input', 'reference'} & set(values):
            return SetParametersResult(successful=False,
                                       reason='orders, revs, window, input and reference are '
                                              'fixed while running; restart the node')
        if values.get('report', 'none') != 'none' and getattr(self, 'rows', None) is not None \
                and self.rows.maxlen == 0:
            # started with report none and no report_csv: no estimate was kept for one (it
            # was accepted, and no report came)
            return SetParametersResult(
                successful=False, reason=f'report {values["report"]}: this tracker keeps no '
                                         f'estimates (started with report none and no '
                                         f'report_csv); restart it with report:='
                                         f'{values["report"]}')
        if 'hop' in values or 'min_rpm' in values:     # applied from the next batch on
            self.tracker.retune(hop=values.get('hop'), min_speed=(
                values['min_rpm'] * RPM_TO_RAD_S if 'min_rpm' in values else None))
            self.get_logger().info(', '.join(
                f'{k} {values[k]:g}' + (' s' if k == 'hop' else ' rpm')
                for k in ('hop', 'min_rpm') if k in values) + ' from the next batch on')
        if 'exit_on_idle' in values:
            self._exit_on_idle = values['exit_on_idle']
        if 'exit_at_end' in values:
            self._exit_at_end = values['exit_at_end']
        return SetParametersResult(successful=True)

    def _warm_kernels(self):
        """Load the compiled streaming tracker (compile it on a first run) now, so that no
        data waits for it and the simulator's wait for matched subscribers covers it."""
        from .. import tracking
        t0 = time.monotonic()
        with self.compiling('tracker', not tracking.kernels_built()):
            tracking.warm_kernel()
        self.get_logger().info(f'tracker ready in {time.monotonic() - t0:.1f} s')

    def _make_trackers(self):
        g = lambda n: self.param(n)  # noqa: E731
        # from tooth edges the wheels are known: their response is divided out, as track of
        # edges does; speeds from elsewhere are taken as they are
        teeth = ((g('teeth_primary'), g('teeth_gearbox')) if g('input') == 'edges' else None)
        self.tracker = DualTracker(self.orders, revs=g('revs'), hop=g('hop'), fs=FS,
                                   min_speed=g('min_rpm') * RPM_TO_RAD_S, window=g('window'),
                                   reference=g('reference'), teeth=teeth)

    # -- input --------------------------------------------------------------------------------
    def _on_incompatible(self, event):
        from rclpy.qos import QoSPolicyKind
        self.incompatible_qos += 1
        what = ' / '.join(self._input_topics)
        try:                            # the policy's name (it was the rmw enum's repr,
            policy = QoSPolicyKind(event.last_policy_kind).name     # rmw_qos_policy_kind_t...)
        except ValueError:
            policy = str(event.last_policy_kind)
        hint = ''
        if policy == 'RELIABILITY':     # a best-effort source (qos_profile_sensor_data)
            hint = (f' (a best-effort publisher and this reliable subscription; to take it: '
                    f'-p qos_overrides.{self._input_topics[0]}.subscription.reliability:='
                    f'best_effort)')
        self.get_logger().warn(f'incompatible QoS with a publisher of {what}: policy '
                               f'{policy}{hint}; no data will flow')

    def _on_speeds(self, raw):
        try:
            t, omega, flags = topics.unpack_speeds(topics.rows_from_cdr(raw))
            topics.check_batch_rate(t, FS)
            self._ingest(t, omega, flags)
        except SignalError as err:
            self.stream.bad += 1
            self.last_wall = time.monotonic()  # data came (exit_at_end), if none it could use
            self.get_logger().error(f'dropped a message: {err}', throttle_duration_sec=5.0)

    def _on_edges(self, ch, msg):
        if ch not in self.tacho:
            self.tacho[ch] = TachoChannel(self.param(
                'teeth_primary' if ch == 0 else 'teeth_gearbox'), fs=FS)
        try:
            edges = topics.edge_times(msg, self._input_topics[ch])
        except SignalError as err:
            self.stream.bad += 1
            self.get_logger().error(f'dropped a message: {err}', throttle_duration_sec=5.0)
            return
        t, w, f = self.tacho[ch].push(edges)
        self._edge_out[ch].append((t, w, f))
        # feed the samples both channels have
        a = [np.concatenate([x[k] for x in self._edge_out[c]]) if self._edge_out[c] else
             np.zeros(0) for c in (0, 1) for k in range(3)]
        t0, w0, f0, t1, w1, f1 = a
        if not (len(t0) and len(t1)):
            return
        k0, k1 = np.round(t0 * FS).astype(int), np.round(t1 * FS).astype(int)
        common = np.intersect1d(k0, k1)
        if not len(common):
            return
        i0, i1 = np.isin(k0, common), np.isin(k1, common)
        self._ingest(t0[i0], np.vstack([w0[i0], w1[i1]]), np.vstack([f0[i0], f1[i1]]))
        last = common[-1]
        self._edge_out = [[(t0[k0 > last], w0[k0 > last], f0[k0 > last])],
                          [(t1[k1 > last], w1[k1 > last], f1[k1 > last])]]

    # the input's time going back (or jumping ahead) by more than this is a new run of its
    # source, as on the live page (topics.run_break); less back is a reordered batch, dropped
    NEW_RUN_BACK = topics.NEW_RUN_BACK

    def _ingest(self, t, omega, flags):
        self.last_wall = time.monotonic()
        last = self.stream.last_t
        how = topics.run_break(last, t[0]) if len(t) else None
        if how is not None:
            self._new_run(last, t[0], how)
        first = self.stream.first_t is None
        self.stream.add(t)
        if first and len(t):
            self.get_logger().info(f'receiving: first sample at t = {t[0]:.4f} s')
        rows = self.tracker.push_array(t, omega, flags)
        if len(rows):
            self.rows.extend(rows)
            self.n_estimates += len(rows)
            # nobody subscribed: not published (a paced publish costs about 0.1 ms here,
            # 2 - 3 per input message at 50 Hz), but kept for the first subscriber
            self.orders_out.publish(rows)
            if rows[:, 2].any():                  # flags counted only when there are some
                fl = rows[:, 2].astype(np.int64)
                self.flagged += int(np.count_nonzero(fl))
                self.below_min += int(np.count_nonzero(fl & FLAG_BELOW_MIN))
            self.last_rpm = float(rows[-1, 1])
        self.last_wall = time.monotonic()      # idle counts from the end of the work

    def _new_run(self, last, t0, how='went back'):
        """The source started again (its time went back, or jumped ahead past any window):
        fresh trackers (clean estimates two revolutions into the new run), continuity
        counted from it; every estimate stays in the report."""
        self.runs += 1
        self.get_logger().warn(
            f'input time {how} from {last:.4f} s to {t0:.4f} s: a new run of the source '
            f'(run {self.runs}); tracking starts afresh', throttle_duration_sec=5.0)
        self._make_trackers()
        self.stream.restart()

    # -- status ------------------------------------------------------------------------------
    def _publish_diagnostics(self):
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        # named by the node's full name: 'order_tracker: input' in the root namespace,
        # 'car1/order_tracker: input' in /car1 (two cars' trackers share /diagnostics)
        who = self.get_fully_qualified_name().lstrip('/')
        st = DiagnosticStatus(name=f'{who}: input', hardware_id='dmf_cpva_ros')
        if self.incompatible_qos:
            st.level, st.message = DiagnosticStatus.ERROR, 'incompatible QoS: no data'
        elif self._wrong_types and self.stream.samples == 0:
            st.level, st.message = DiagnosticStatus.ERROR, 'publisher of another type: no data'
        elif self.stream.dropped or self.stream.bad:
            st.level, st.message = DiagnosticStatus.WARN, 'samples lost or malformed'
        elif self.stream.samples == 0:
            st.level, st.message = DiagnosticStatus.WARN, 'waiting for data'
        else:
            st.level, st.message = DiagnosticStatus.OK, 'receiving'
        st.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ('samples', self.stream.samples), ('dropped_samples', self.stream.dropped),
            ('gaps', self.stream.gaps), ('malformed_or_reordered', self.stream.bad),
            ('incompatible_qos', self.incompatible_qos),
            ('incompatible_type', len(self._wrong_types)), ('runs', self.runs))]
        tr = DiagnosticStatus(name=f'{who}: estimates', hardware_id='dmf_cpva_ros')
        tr.level = DiagnosticStatus.WARN if self.below_min or self.flagged else DiagnosticStatus.OK
        tr.message = 'some estimates flagged' if self.flagged else 'clean'
        tr.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ('estimates', self.n_estimates), ('flagged', self.flagged),
            ('below_min_speed', self.below_min),
            ('rpm', f'{self.last_rpm:.1f}' if math.isfinite(self.last_rpm) else 'nan'))]
        arr.status = [st, tr]
        self.pub_diag.publish(arr)

    def _input_publishers(self, now):
        """Publishers of the input (a graph query): remembers when the first appeared and
        warns once about more than one source."""
        publishers = sum(self.count_publishers(tp) for tp in self._input_topics)
        if publishers != self._publishers_seen:     # rare: the endpoints' types only then
            if not publishers or self._check_publisher_types():
                self._publishers_seen = publishers
        if publishers and self.matched_at is None:
            self.matched_at = now
        if publishers > len(self._input_topics) and not self._warned_publishers:
            self._warned_publishers = True     # two simulators on one domain, say
            self.get_logger().warn(
                f'{publishers} publishers on {", ".join(self._input_topics)}: their streams '
                f'interleave into one input (time going back and forth); one source per '
                f'domain')
        return publishers

    INPUT_TYPE = topics.FLOAT_ARRAY

    def _check_publisher_types(self):
        """A publisher of the input of another type (Float32MultiArray, say) never matches
        and nothing arrives from it; DDS tells nobody (Fast DDS raises no incompatible-type
        event), so the tracker waited silently, 'waiting for data'.  Named once per
        publisher, and on /diagnostics.  False while a publisher's node is not known yet
        (its endpoint is discovered before its node's name: asked again at the next query,
        up to 10 times)."""
        for tp in self._input_topics:
            for info in self.get_publishers_info_by_topic(tp):
                if info.topic_type == self.INPUT_TYPE:
                    continue
                if info.node_name.startswith('_NODE_NAME_UNKNOWN') and \
                        self.__dict__.setdefault('_type_retries', 0) < 10:
                    self._type_retries += 1
                    return False
                node = (info.node_namespace.rstrip('/') + '/' + info.node_name)
                key = (tp, node, info.topic_type)
                if key not in self._wrong_types:
                    self._wrong_types.add(key)
                    self.get_logger().warn(
                        f'a publisher of {tp} (node {node}) publishes {info.topic_type}; this '
                        f'tracker takes {self.INPUT_TYPE}: nothing arrives from it')
        return True

    def _check_idle(self):
        """exit_on_idle counts from the last data, or from the first matched publisher while
        none came (a simulator still compiling its model has no publisher yet); exit_at_end
        ends the run once data came and the input's publishers are all gone."""
        now = time.monotonic()
        publishers = self._input_publishers(now)
        limit = self._exit_on_idle
        last = self.last_wall if self.last_wall is not None else self.matched_at
        if limit > 0 and last is not None and now - last > limit:
            self.done = True
        if self._exit_at_end and self.last_wall is not None and publishers == 0 and \
                now - self.last_wall > 0.3:
            self.done = True

    DIAG_PERIOD = 1.0
    IDLE_PERIOD = 0.1

    def spin(self):
        """Messages as they come; between them the idle check (IDLE_PERIOD) and the
        diagnostics (DIAG_PERIOD).  While data flow (the last message less than IDLE_PERIOD
        ago) neither has a wake-up of its own: the loop's time-out reaches IDLE_PERIOD past
        the last message, so at 20 messages a second it never fires; the diagnostics go out
        with the first message after they are due (at most one message period late), the
        idle check (a graph query) waits until the data stop (exit_at_end needs 0.3 s
        without data; an exit_on_idle below IDLE_PERIOD acts IDLE_PERIOD after the last
        data, as on the former 0.1 s tick), and the check for a second source runs with the
        diagnostics."""
        import rclpy
        now = time.monotonic()
        next_diag, next_idle = now + self.DIAG_PERIOD, now + self.IDLE_PERIOD
        period = self.IDLE_PERIOD
        while rclpy.ok() and not self.done:
            due = min(next_diag, next_idle)
            if self.last_wall is not None:
                due = max(due, self.last_wall + period)
            self.spin_once(timeout_sec=max(0.0, due - now))
            now = time.monotonic()
            flowing = self.last_wall is not None and now - self.last_wall < period
            if now >= next_idle and not flowing:
                self._check_idle()
                next_idle = now + period
                if self.orders_out.waiting:  # a first subscriber after the data stopped
                    self.orders_out.flush()
            if now >= next_diag:
                if flowing:
                    self._input_publishers(now)
                self._publish_diagnostics()
                next_diag = max(next_diag + self.DIAG_PERIOD, now + 0.5 * self.DIAG_PERIOD)

    def close(self):
        if getattr(self, '_closed', False):
            return
        self._closed = True
        import rclpy
        if rclpy.ok():                   # after SIGINT the context is already shut down
            self._publish_diagnostics()
        st = self.stream
        print(f'order_tracker: {st.samples} samples, {st.dropped} dropped, {st.gaps} gaps, '
              f'{self.n_estimates} estimates ({self.flagged} flagged)'
              + (f', {self.runs} runs of the source' if self.runs > 1 else '')
              + (f', {st.bad} batches dropped as malformed or reordered' if st.bad else '')
              + (f', first sample at t = {st.first_t:.4f} s' if st.first_t is not None
                 else ''), flush=True)
        mode = self.param('report')
        path = self.param('report_csv')
        failed = None
        if path:            # also without an estimate: the header (it wrote no file), and
            from ..outputs import atomic  # complete or not at all under its name
            from ..topics import order_fields
            names = order_fields(self.orders)
            try:
                with atomic(path, report=False) as tmp:
                    # %.17g: every double as it was (round trip), without %.18e's padding
                    np.savetxt(tmp, self.rows.array().reshape(-1, len(names)), delimiter=',',
                               header=','.join(names), comments='', fmt='%.17g')
            except DmfCpvaError as err:
                # a full disk: the table below is still printed (it had been lost with the
                # CSV, the run's only result), then the error ends the node
                failed = err
        if mode != 'none' and self.rows and 2.0 in self.orders:
            est = estimates_from_rows(self.rows.array(), self.orders)
            damper = self.param('damper')
            print(format_report(est, '' if damper == 'none' else damper,
                                'auto' if mode == 'auto' else mode), flush=True)
        if failed is not None:
            raise failed


def main(args=None):
    sys.exit(run_node(OrderTracker, args, __doc__))


if __name__ == '__main__':
    main()
