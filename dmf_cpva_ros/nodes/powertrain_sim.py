"""powertrain_sim: the live powertrain + measurement-chain simulator.

Publishes, in batches of `batch` samples (default 100 = 50 ms at 2 kHz): /dmf/speeds
(pickup-derived speeds of the primary flywheel and the gearbox input shaft, every sample's time
exact), /dmf/true_accel (the model's J8 / J10 accelerations), optionally the raw tooth edges,
and /clock (clock QoS, the simulated time, before every batch: run the other nodes with
use_sim_time:=true to follow it).  rate 1 is real time, 10 ten times faster, 0 as fast as
possible.  The model is built (its kernels compiled on the very first run) before anything is
published; with wait_for N it then waits until N subscribers are matched on /dmf/speeds,
and until every subscriber the graph shows on its other topics is matched too.
Parameters are validated at start and on every change; a refused change leaves the running
simulation untouched.  SIGINT / SIGTERM / SIGHUP end it cleanly (exit 0).
"""
from collections import deque
import math
import sys
import time

from rcl_interfaces.msg import SetParametersResult
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from .. import topics
from ..config import ENGINE_RPM, load_config
from ..errors import DmfCpvaError
from ..live import LiveSimulator
from ..measure.pickup import WheelSpec
from ..measure.tacho import FLAG_BAD_INPUT
from .common import STREAM_QOS, FirstSubscriberBacklog, ParamNode, config_path, run_node

# name: (default, description, range, read_only).  The single source of --help, the declared
# descriptors (ros2 param describe) and config/params/powertrain_sim.yaml.
PARAMETERS = {
    'config': ('', "chain YAML file: a path, or a name in the package's config directory "
                   '(idle_dmf.yaml, calibrated/idle_dmf.yaml; empty: driving_bifilar.yaml)',
               None, True),
    'profile': ('runup', 'speed profile: idle | runup | steady | command', None, True),
    'rpm': (2000.0, 'steady / commanded engine speed [rpm]; settable while running with '
                    'profile command', (300.0, 7000.0)),
    'duration': (0.0, "simulated time [s]; 0: the profile's own (endless for steady, "
                      'command)', (0.0, 1.0e6), True),
    'rate': (1.0, 'real-time factor: 1 real time, 10 ten times faster, 0 as fast as possible',
             (0.0, 1000.0)),
    'batch': (100, 'samples per published batch (100 = 50 ms at 2 kHz)', (10, 2000), True),
    'teeth_primary': (133, 'teeth of the primary-flywheel wheel (J8)', (2, 1000), True),
    'teeth_gearbox': (60, 'teeth of the gearbox input-shaft wheel (J10)', (2, 1000), True),
    'clock_hz': (20.0e6, 'pickup counter clock [Hz] (0: exact edge times)', (0.0, 1.0e10),
                 True),
    'spacing_error_rms': (0.0, 'tooth spacing error, rms [rad]', (0.0, 0.01), True),
    'missing_probability': (0.0, 'probability that a tooth edge is missed', (0.0, 0.5), True),
    'publish_edges': (False, 'also publish the raw tooth-edge times', None, True),
    'exit_at_end': (True, 'exit when the profile ends (false: stay up, idle)', None, False),
    'wait_for': (0, 'start publishing once this many subscribers are matched on /dmf/speeds',
                 (0, 100), True),
    'wait_for_edges': (0, 'with publish_edges, also this many on each edge topic (an edges '
                          'tracker: wait_for counts /dmf/speeds only)', (0, 100), True),
    'wait_timeout': (120.0, 'how long to wait for them [s]; then exit with an error',
                     (0.0, 3600.0), True),
    'clock': (True, 'publish /clock, the simulated time, for nodes on use_sim_time (false: '
                    'another node is the time source)', None, True),
    'repeat': (1, 'run the profile this many times back to back, time running on '
                  '(0: forever; the first sample of each new run flagged bad input, 4)',
               (0, 1000000), True),
}
# Clock QoS as rclcpp's ClockQoS: keep last 1, best effort.
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)

CHECKS = {
    'rate': (lambda v: v >= 0 and math.isfinite(v),
             'a real-time factor >= 0 (0: fast as possible)'),
    'rpm': (lambda v: ENGINE_RPM.lo <= v <= ENGINE_RPM.hi,
            f'a speed in [{ENGINE_RPM.lo:g}, {ENGINE_RPM.hi:g}] rpm'),
    'batch': (lambda v: 10 <= v <= 2000, 'an integer in [10, 2000] samples'),
    'teeth_primary': (lambda v: 2 <= v <= 1000, 'an integer in [2, 1000]'),
    'teeth_gearbox': (lambda v: 2 <= v <= 1000, 'an integer in [2, 1000]'),
    'clock_hz': (lambda v: v >= 0, 'a counter clock >= 0 Hz'),
    'spacing_error_rms': (lambda v: 0 <= v <= 0.01, 'a tooth error in [0, 0.01] rad'),
    'missing_probability': (lambda v: 0 <= v <= 0.5, 'a probability in [0, 0.5]'),
    'duration': (lambda v: v == 0 or 0.05 <= v, 'a duration of at least 0.05 s (one batch), or 0'),
    'profile': (lambda v: v in ('idle', 'runup', 'steady', 'command'),
                'one of idle, runup, steady, command'),
    'repeat': (lambda v: v >= 0, 'a count >= 0 (0: repeat the profile forever)'),
    'wait_for': (lambda v: 0 <= v <= 100, 'a subscriber count in [0, 100]'),
    'wait_for_edges': (lambda v: 0 <= v <= 100, 'a subscriber count in [0, 100]'),
    'wait_timeout': (lambda v: 0 <= v <= 3600, 'seconds in [0, 3600]'),
}
RESTART = ('config', 'profile', 'duration', 'batch', 'teeth_primary', 'teeth_gearbox',
           'clock_hz', 'spacing_error_rms', 'missing_probability')


def kernels_are_cold(method):
    """True when the model's compiled integrator or the pickup and tacho kernels are not
    built yet (the first run compiles; a run stopped during its builds leaves some unbuilt,
    and the next one said nothing while it built them)."""
    from ..measure import pickup, tacho
    from ..model.chain import KERNELS
    return not (KERNELS[method].is_built() and
                all(pickup._jit(fn).is_built()
                    for fn in (pickup._edge_kernel, tacho._intervals, tacho._resample)))


class PowertrainSim(ParamNode):
    label = 'powertrain_sim'
    PARAMETERS = PARAMETERS
    EVENTS_EXECUTOR = True
    ACCEL_BACKLOG = 200     # /dmf/true_accel batches kept for its first subscriber (10 s)

    def __init__(self):
        super().__init__('powertrain_sim')
        self.declare_all(CHECKS)
        self.add_on_set_parameters_callback(self._on_params)
        self._edges_out = self.param('publish_edges')
        if self.param('wait_for_edges') and not self._edges_out:
            raise DmfCpvaError(f'parameter wait_for_edges {self.param("wait_for_edges")}: the '
                               'edge topics are published only with publish_edges:=true')
        log = self.get_logger()
        t0 = time.monotonic()
        self.sim = self._build()
        # the first chunk's batches, ready to publish (compiles / loads the kernels)
        with self.compiling('model', kernels_are_cold(self.sim.config.solver['method'])):
            self._queue = deque(self._prepare(b) for b in self.sim.next_batches(self.batch))
        log.info(f'model ready in {time.monotonic() - t0:.1f} s')
        # publishers only now: a subscriber that sees them will get data without delay
        # /dmf/speeds last: a recorder that has seen it has mostly seen the others too and
        # subscribes to them in the same round (not always: the endpoints' discovery data
        # can come out of order, a round apart; hence /dmf/true_accel's backlog)
        self.pub_accel = self.create_stream_publisher(Float64MultiArray, topics.TRUE_ACCEL,
                                                      STREAM_QOS)
        # /clock, unless another node is the time source (clock:=false); a second publisher
        # of it is named (_check_clocks): a use_sim_time node would follow both
        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, CLOCK_QOS) \
            if self.param('clock') else None
        self._clock_warned = False
        self.pub_edges = None
        if self.param('publish_edges'):
            self.pub_edges = [self.create_stream_publisher(Float64MultiArray, topics.EDGES[c],
                                                           STREAM_QOS)
                              for c in ('primary', 'gearbox')]
        self.pub_speeds = self.create_stream_publisher(Float64MultiArray, topics.SPEEDS,
                                                       STREAM_QOS)
        self.done = False
        # /dmf/true_accel batches made before it had any subscriber, for its first one
        self.accel_out = FirstSubscriberBacklog(self.pub_accel, self.ACCEL_BACKLOG)
        self.batches = 0
        self.samples = 0
        self.runs = 1
        self._model_cpu = 0.0                    # integration CPU of finished repetitions
        self._anchor = None                      # (wall, simulated time) of the pacing
        self._rate = self.param('rate')
        self._exit_at_end = self.param('exit_at_end')
        p = self.sim
        log.info(f'{p.config.name}: profile {p.profile}, '
                 + ('as fast as possible' if self._rate == 0 else f'{self._rate:g} x real time')
                 + f', {self.batch} samples per batch at {p.fs:g} Hz')

    # -- parameters ------------------------------------------------------------------------
    def early_qos_topics(self):
        """The streams it publishes, known from its parameters before the model is built."""
        names = [topics.TRUE_ACCEL, topics.SPEEDS]
        if self.param('publish_edges'):
            names += [topics.EDGES[c] for c in ('primary', 'gearbox')]
        # as rclpy names them: expanded in the namespace and remapped
        return {'publisher': [self.resolve_topic_name(self.stream_topic(n)) for n in names]}

    def _on_params(self, params):
        try:
            values = self.validate_change(params)
        except DmfCpvaError as err:
            return SetParametersResult(successful=False, reason=str(err))
        for p in params:
            if p.name in RESTART:
                return SetParametersResult(
                    successful=False, reason=f'{p.name} is fixed while running; restart the node')
        if 'rpm' in values and self.sim.profile != 'command':
            return SetParametersResult(successful=False,
                                       reason='rpm is commanded only with profile command')
        if 'rpm' in values:
            self.sim.command(values['rpm'])
            self.get_logger().info(f'commanded {values["rpm"]:g} rpm')
        if 'rate' in values:
            self._rate = values['rate']
            self._anchor = None                  # re-anchor the pacing
            # from the next chunk on
            self.sim.chunk = chunk_for(self.sim.profile, self._rate, self._edges_out)
            self.get_logger().info(
                'rate ' + ('0: as fast as possible' if self._rate == 0 else
                           f'{self._rate:g} x real time') + ' from the next batch on')
        if 'exit_at_end' in values:
            self._exit_at_end = values['exit_at_end']
        return SetParametersResult(successful=True)

    def _build(self):
        g = lambda n: self.param(n)  # noqa: E731
        cfg = load_config(config_path(g('config')))
        self.batch = int(g('batch'))
        wheels = (WheelSpec(teeth=int(g('teeth_primary')), clock_hz=g('clock_hz'),
                            spacing_error_rms=g('spacing_error_rms'),
                            missing_probability=g('missing_probability'), seed=1),
                  WheelSpec(teeth=int(g('teeth_gearbox')), clock_hz=g('clock_hz'),
                            spacing_error_rms=g('spacing_error_rms'),
                            missing_probability=g('missing_probability'), seed=2))
        return LiveSimulator(cfg, g('profile'), rpm=g('rpm'), duration=g('duration') or None,
                             wheels=wheels,
                             chunk=chunk_for(g('profile'), g('rate'), g('publish_edges')))

    # -- the loop ----------------------------------------------------------------------------
    def spin(self):
        """Wait for the subscribers, then publish batch by batch, sleeping (in the executor,
        so parameter services are answered) until each batch is due; no timers, so the loop
        runs the same with use_sim_time true or false."""
        import rclpy
        want, want_edges = self.param('wait_for'), self.param('wait_for_edges')
        if want or want_edges:
            self._wait_for_subscribers(want, self.param('wait_timeout'), want_edges)
        while rclpy.ok() and not self.done:
            item = self._next()
            if item is None:
                self._finish()
                if not self.done:                # exit_at_end false: stay up, idle
                    self.spin_once(timeout_sec=0.5)
                    if self.accel_out.waiting:   # a first subscriber after the profile
                        self.accel_out.flush()
                continue
            # sleep in the executor until the batch is due (one wake-up per batch, parameter
            # requests answered meanwhile); spin_once raises ExternalShutdownException once a
            # signal has shut the context down, so nothing is published after it
            if self._rate > 0:
                if self._anchor is None:
                    self._anchor = (time.monotonic(), item[0].t[0] - 1.0 / self.sim.fs)
                wall0, sim0 = self._anchor
                due = (item[0].t[-1] - sim0) / self._rate      # [wall s after the anchor]
                while True:
                    wait = wall0 + due - time.monotonic()
                    if wait <= 0 or self._anchor is None:
                        break
                    self.spin_once(timeout_sec=min(wait, 0.1))
            else:
                self.spin_once(timeout_sec=0.0)
            self._publish(item)
        self._drain()

    def _wait_for_subscribers(self, want, timeout, want_edges=0):
        """Until ``want`` subscribers are matched on /dmf/speeds and ``want_edges`` on each
        edge topic (an edges tracker's subscriptions can be discovered after the first batch
        otherwise: it lost the first 0.25 s chunk of edges, under load seconds), then the
        others the graph shows (:meth:`_wait_for_other_subscribers`)."""
        import rclpy
        pubs = [(self.pub_speeds, want)] + [(p, want_edges) for p in self.pub_edges or []]
        pubs = [(p, n) for p, n in pubs if n]
        self.get_logger().info('waiting for ' + ', '.join(
            f'{n} subscriber(s) on {p.topic_name}' for p, n in pubs) + ' ...')
        end = time.monotonic() + timeout
        while rclpy.ok():
            short = [(p, n, p.get_subscription_count()) for p, n in pubs]
            short = [(p, n, have) for p, n, have in short if have < n]
            if not short:
                self._wait_for_other_subscribers(min(5.0, max(0.5, end - time.monotonic())))
                return
            if time.monotonic() > end:
                raise DmfCpvaError(f'waited {timeout:g} s for ' + ', '.join(
                    f'{n} subscriber(s) on {p.topic_name}; {have} matched'
                    + self._unmatchable(p) for p, n, have in short))
            self.spin_once(timeout_sec=0.05)

    def _unmatchable(self, pub):
        """For the wait's time-out: the subscribers of ``pub``'s topic that never match it
        (DDS says nothing of another type; rclpy's incompatible-QoS warning names no node):
        another type than its Float64MultiArray, or a request its offer cannot meet (a
        transient-local late joiner of the volatile streams, reliable of a best-effort
        override)."""
        offer = pub.qos_profile
        other, asks = set(), set()
        for i in self.get_subscriptions_info_by_topic(pub.topic_name):
            node = i.node_namespace.rstrip('/') + '/' + i.node_name
            if i.topic_type != topics.FLOAT_ARRAY:
                other.add((node, i.topic_type))
            elif not _can_match(offer, i.qos_profile):
                asks.add((node, 'reliable reliability'
                          if i.qos_profile.reliability == ReliabilityPolicy.RELIABLE and
                          offer.reliability == ReliabilityPolicy.BEST_EFFORT else
                          'transient_local durability'))
        parts = [f'{node} subscribes with {kind}' for node, kind in sorted(other)]
        if other:
            parts[-1] += f'; the topic is {topics.FLOAT_ARRAY}'
        if asks:
            kinds = {kind for _, kind in asks}
            what = ' and '.join(offered for policy, offered in (
                ('reliability', 'best_effort'), ('durability', 'volatile'))
                if any(policy in k for k in kinds))
            parts += [f'{node} requests {kind}' for node, kind in sorted(asks)]
            parts[-1] += f'; the topic offers {what}'
        return f' ({", ".join(parts)})' if parts else ''

    def _wait_for_other_subscribers(self, timeout):
        """Then every subscriber the graph shows on each of the other topics published here
        (/dmf/true_accel, /clock, the edges) whose request can match the offer: a recorder
        that subscribed to /dmf/speeds gets its other topics from the first batch too (a
        topic nobody is matched on is not published), and one on sim time does not get the
        data before its clock (its first batches at the wrong log time)."""
        import rclpy
        # by each publisher's own name (its namespace and remapping applied) and its own QoS
        # (a user's qos_overrides applied)
        pubs = [(pub.topic_name, pub, pub.qos_profile)
                for pub in [self.pub_accel, self.pub_clock] + list(self.pub_edges or [])
                if pub is not None]
        end = time.monotonic() + timeout
        while rclpy.ok():
            short = []
            for topic, pub, offer in pubs:
                can = sum(1 for i in self.get_subscriptions_info_by_topic(topic)
                          if _can_match(offer, i.qos_profile))
                have = pub.get_subscription_count()
                if have < can:
                    short.append(f'{topic}: {have} of {can}')
            if not short:
                return
            if time.monotonic() > end:
                self.get_logger().warn(f'subscriber(s) matched after {timeout:.1f} s: '
                                       f'{"; ".join(short)}; starting anyway')
                return
            self.spin_once(timeout_sec=0.02)

    def _next(self):
        """The next prepared batch, or None at the end.  A chunk's batches are prepared
        together (integration, pickups, tachos, the messages' bytes) right after the last
        batch of the chunk before went out: one burst of work per chunk, warm in the caches,
        and the wake-ups between only publish."""
        if not self._queue:
            batches = self.sim.next_batches(self.batch) or self._again()
            self._queue.extend(self._prepare(b) for b in batches)
        return self._queue.popleft() if self._queue else None

    def _prepare(self, b):
        """(batch, its messages serialized): a cached CDR prefix + the samples' bytes, no
        message objects, no per-sample conversion in rclpy."""
        return (b, topics.clock_cdr(b.t[-1]),
                topics.pack_speeds(b.t, b.omega[0], b.omega[1], b.flags[0], b.flags[1]),
                topics.pack_accel(b.accel_t, b.accel[0], b.accel[1]) if len(b.accel_t)
                else None,
                [topics.encode_stack(e) for e in b.edges] if self._edges_out
                else None)

    def _publish(self, item):
        # A topic nobody subscribes to is skipped (volatile durability: no subscriber could
        # ever receive that message).
        # /dmf/true_accel's first subscriber also gets the batches made before it came
        # (ACCEL_BACKLOG of them at most), then this batch.
        b, clock, speeds, accel, edges = item
        if self.pub_clock is not None and self.pub_clock.get_subscription_count():
            self.pub_clock.publish(clock)              # the time first, then the data
            if self.batches % 100 == 0:
                self._check_clocks()
        self.pub_speeds.publish(speeds)
        if accel is not None:
            self.accel_out.publish((accel,))
        if self.pub_edges:
            for pub, e in zip(self.pub_edges, edges):
                if pub.get_subscription_count():
                    pub.publish(e)
        self.batches += 1
        self.samples += len(b.t)

    def _check_clocks(self):
        """Name, once, another publisher of /clock (a simulator, Gazebo, a bag player with
        clock:=true): two time sources, between which a use_sim_time node's time jumps (a
        recorder's log times mix them)."""
        if self._clock_warned:
            return
        others = [f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                  if i.node_name != '_NODE_NAME_UNKNOWN_' else
                  'a node (its name not discovered yet)'
                  for i in self.get_publishers_info_by_topic(self.pub_clock.topic_name)
                  if (i.node_name, i.node_namespace) != (self.get_name(),
                                                         self.get_namespace())]
        if others:
            self._clock_warned = True
            self.get_logger().warn(
                f'{self.pub_clock.topic_name} is also published by {", ".join(others)}: two '
                f'time sources, a use_sim_time node follows both (its time jumps between '
                f'them); clock:=false on this simulator when another node is the time source')

    def _drain(self):
        """Hold on until every reliable subscriber has acknowledged the last batches (5 s at
        most per topic), in slices, so that a signal (Ctrl-C) ends the wait; what was not
        acknowledged is said also then.  Not after a signal ended the run mid-profile."""
        from .common import wait_acked
        if not self.done:
            return
        for pub in [self.pub_speeds, self.pub_accel] + list(self.pub_edges or []):
            topic = pub.topic_name
            try:
                matched = f'{pub.get_subscription_count()} subscriber(s) matched, '
            except Exception:  # noqa: BLE001 - a signal came meanwhile: the graph is gone
                matched = ''
            if not wait_acked(pub, 5.0):
                print(f'powertrain_sim: warning: {topic}: {matched}not all acknowledged the '
                      f'last batches (a stalled subscriber, or a signal ended the wait): they '
                      f'may miss the end of the stream', file=sys.stderr, flush=True)

    def _again(self):
        """Start the next repetition of the profile: a new model run from the profile's start,
        its time axis continuing where the last one ended (the tracker sees one stream); its
        first chunk's batches, none after the last repetition."""
        repeat = self.param('repeat')
        if repeat and self.runs >= repeat:
            return []
        self.runs += 1
        last = self.sim.last_time
        self._model_cpu += self.sim.model_cpu
        self.sim = self._build()
        self.sim.chunk = chunk_for(self.sim.profile, self._rate, self._edges_out)
        out = self.sim.next_batches(self.batch)
        if not out or last is None:
            return out
        # continue the time line with the next 2 kHz sample (no gap in the stream)
        shift = last + 1.0 / self.sim.fs - out[0].t[0]
        self.sim.time_offset = shift
        for b in out:
            b.t, b.accel_t = b.t + shift, b.accel_t + shift
            b.edges = tuple(e + shift for e in b.edges)
        # the speeds jump there (a new run from the profile's start, a run-up's top speed
        # back to idle): its first sample flagged bad input on both shafts, so that every
        # estimate whose window spans the seam is flagged (they were clean, of a window
        # holding two runs' speeds)
        out[0].flags = out[0].flags.copy()
        out[0].flags[:, 0] |= FLAG_BAD_INPUT
        return out

    def _finish(self):
        if not getattr(self, '_finished', False):
            self._finished = True
            self.get_logger().info(
                f'profile finished: {self.samples} samples in {self.batches} batches '
                f'({self.samples / self.sim.fs:.2f} s simulated; the integration '
                f'{self._model_cpu + self.sim.model_cpu:.2f} CPU s)')
        if self._exit_at_end:
            self.done = True

    def close(self):
        pass


def chunk_for(profile, rate, edges=False):
    """Simulated seconds integrated per chunk (all its batches prepared in one go).  A
    longer chunk costs less CPU per simulated second (each chunk's fixed costs, and a paced
    simulator's burst of work starts on caches its sleep let go cold): 1 s.  The model runs
    up to a chunk ahead of the published stream, so with profile command (an rpm command acts
    from the model's time on) 0.25 s; above real time at most 1/rate s (the burst stays
    within a few batch periods).  With publish_edges 0.25 s too: the edges a chunk found go
    out with its first batch, so the chunk is their messages' grouping."""
    if profile == 'command' or edges:
        return 0.25
    if rate > 1.0:
        return max(0.25, 1.0 / rate)
    return 1.0


def _can_match(offer, request):
    """Whether a subscription's ``request`` can match a publisher's ``offer`` (reliability
    and durability, the policies a mismatch is usual in)."""
    from rclpy.qos import DurabilityPolicy
    if offer.reliability == ReliabilityPolicy.BEST_EFFORT and \
            request.reliability == ReliabilityPolicy.RELIABLE:
        return False
    return not (offer.durability == DurabilityPolicy.VOLATILE
                and request.durability == DurabilityPolicy.TRANSIENT_LOCAL)


def main(args=None):
    sys.exit(run_node(PowertrainSim, args, __doc__))


if __name__ == '__main__':
    main()
