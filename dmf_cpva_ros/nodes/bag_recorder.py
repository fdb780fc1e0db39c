"""``bag_recorder``: record topics into a rosbag2 (Jazzy) MCAP bag directory.

Subscribes with ``raw=True`` (the exact wire bytes) to the wanted topics as their publishers
appear (type and offered QoS taken from the graph, as ``ros2 bag record`` does), with a QoS
request adapted to the offers (reliable / transient_local only when every publisher offers
it; a best-effort publisher is recorded best effort), and re-adapted when publishers join
later (the offers stored are those seen first, in the MCAP channel and metadata.yaml alike).
The topics found in one discovery round are subscribed with /dmf/speeds last: a simulator
that waits for its subscribers on /dmf/speeds then already sees the others.  Each message
is stored with ``log_time`` = the rmw receive timestamp and ``publish_time`` = the source
timestamp; with ``use_sim_time:=true`` the log time is the node clock (driven by
``/clock``), as ``ros2 bag record --use-sim-time`` does.  SIGINT / SIGTERM / SIGHUP (a
closed terminal) finish a complete bag; after SIGKILL every completed chunk is recoverable with
``dmf-cpva bag repair DIR``.  ``exit_on_idle`` and ``max_duration`` count wall time.
"""
import struct
import sys
import time

from .. import topics
from ..bag.qos import adapt_request_to_offers
from ..bag.writer import BagWriter
from ..errors import BagError, DmfCpvaError
from .bag_qos import describe, profile
from .common import ParamNode, message_class, qos_to_dicts, run_node, steady_timer

# topics: relative, as the nodes create them (topics.node_topic): a recorder records the
# streams of its own namespace
PARAMETERS = {
    'output': ('', 'bag directory to create (must not exist)', None, True),
    'topics': (['dmf/speeds', 'dmf/true_accel', 'dmf/orders', '/clock'],
               'topic names to record, picked up whenever their publishers appear', None, True),
    'compression': ('none', 'MCAP chunk compression: none | zstd | lz4', None, True),
    'chunk_size': (786432, 'MCAP chunk size [bytes]; SIGKILL loses at most one chunk',
                   (1024, 1073741824), True),
    'max_duration': (0.0, 'stop after this long [s, wall time]; 0: until stopped',
                     (0.0, 1.0e7)),
    'exit_on_idle': (0.0, 'stop this long [s, wall time] after the last message (or after '
                          'the first publisher appeared, if none came); 0: never', (0.0, 1.0e7)),
    'exit_at_end': (False, 'stop once every publisher is gone after the last message'),
    'custom_data': ([''], 'KEY=VALUE pairs for metadata.yaml custom_data (as ros2 bag record '
                          '--custom-data)', None, True),
}
CHECKS = {
    'compression': (lambda v: v in ('none', 'zstd', 'lz4'), 'one of none, zstd, lz4'),
    'chunk_size': (lambda v: 1024 <= v <= 1073741824, 'an integer in [1024, 1073741824] bytes'),
    'max_duration': (lambda v: v >= 0, 'a duration >= 0 s'),
    'exit_on_idle': (lambda v: v >= 0, 'a duration >= 0 s'),
}
DISCOVERY_PERIOD = 0.1      # [s] on the steady clock (a ROS timer would stall under sim time)


# use_sim_time: /clock going back by more than this is a new run of its source (as the
# tracker's NEW_RUN_BACK); its log times then continue one batch after the last run's
NEW_RUN_BACK_NS = 500_000_000
CLOCK_STEP_NS = 50_000_000


class BagRecorder(ParamNode):
    label = 'bag_recorder'

    PARAMETERS = PARAMETERS

    def __init__(self):
        super().__init__('bag_recorder')
        self.declare_all(CHECKS)
        self.add_on_set_parameters_callback(self._on_params)
        g = self.param
        out = g('output')
        if not out:
            raise DmfCpvaError('parameter output: expected the bag directory to create')
        self.wanted = [self._resolved(t) for t in g('topics') if t]
        self.speeds_topic = self._resolved(topics.node_topic(topics.SPEEDS))   # of this namespace
        if not self.wanted:
            raise DmfCpvaError('parameter topics: expected at least one topic name')
        custom = {'recorder': 'dmf_cpva_ros bag_recorder'}
        given = set()
        for item in g('custom_data'):
            if not item:
                continue
            key, sep, value = item.partition('=')
            if not sep or not key:
                raise DmfCpvaError(f'parameter custom_data: {item!r} is not KEY=VALUE')
            if key in given:          # one of the two would be lost without a word
                raise DmfCpvaError(f'parameter custom_data: key {key!r} is given twice; give '
                                   f'each key once')
            given.add(key)
            custom[key] = value
        self.sim_time = bool(self.get_parameter('use_sim_time').value)
        self.sim_ns = None
        self.clock_offset = 0            # [ns] added to /clock: runs after the first (_on_clock)
        self.clock_runs = 1
        self._held, self._held_since = [], None   # messages before the first /clock
        self.held_to_clock = 0
        if self.sim_time:
            # the log time: the last /clock taken *in step with the messages*, by a deep
            # subscription of its own.  The node clock's /clock subscription keeps only the
            # newest sample, so a recorder that falls behind a fast simulation (rate 0, a
            # busy machine) read a clock seconds ahead of the messages it was writing.
            from rclpy.qos import QoSProfile, ReliabilityPolicy
            from rosgraph_msgs.msg import Clock
            self.create_subscription(
                Clock, topics.CLOCK, self._on_clock,
                QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT), raw=True)
        self.bag = BagWriter(out, chunk_size=int(g('chunk_size')), compression=g('compression'),
                             custom_data=custom).open()
        self.subs = {}              # topic -> subscription (None: cannot be recorded)
        self.requests = {}          # topic -> adapted request dict
        self.offers = {}            # topic -> offered profiles seen
        self.done = False
        self.error = None
        self.t_start = time.monotonic()
        self.last_msg = None
        self.matched_at = None
        steady_timer(self, DISCOVERY_PERIOD, self._tick)
        self._discover()
        clock = ' (log time: the last /clock received, use_sim_time)' if self.sim_time else ''
        self.get_logger().info(f'recording {", ".join(self.wanted)} into {self.bag.path}{clock}')

    def _on_params(self, params):
        """Validated like the overrides; use_sim_time is refused while recording: the log
        times' time base is chosen at the start (it was accepted, and the bag went on at the
        receive times)."""
        from rcl_interfaces.msg import SetParametersResult
        for p in params:
            if p.name == 'use_sim_time' and bool(p.value) != getattr(self, 'sim_time', None):
                want = str(bool(p.value)).lower()
                return SetParametersResult(
                    successful=False, reason=f'use_sim_time is fixed while recording (the bag '
                                             f'keeps one time base for its log times); '
                                             f'restart the recorder with use_sim_time:={want}')
        return self.on_params_validated(params)

    def _resolved(self, name):
        """The fully qualified name, as ``ros2 bag record`` expands it: ``dmf/speeds`` is
        /dmf/speeds in the root namespace (it was compared with the graph's names as given,
        and nothing was ever recorded); a name that is no topic name is refused."""
        from rclpy._rclpy_pybind11 import RCLError
        try:
            return self.resolve_topic_name(name)
        except RCLError as err:
            why = str(err).split(', at /')[0].replace('failed to resolve name: ', '')
            raise DmfCpvaError(f'parameter topics: {name!r} is not a topic name ({why})') \
                from None

    def _discover(self):
        names = dict(self.get_topic_names_and_types())
        log = self.get_logger()
        # /dmf/speeds last: a simulator waiting for its subscribers counts those of
        # /dmf/speeds, and discovery data arrive in order, so it then sees the others too
        for topic in sorted(self.wanted, key=lambda t: t == self.speeds_topic):
            if topic not in names or self.subs.get(topic, 0) is None:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            offers = qos_to_dicts(infos)
            type_name = infos[0].topic_type
            if topic not in self.subs:
                request, warnings = adapt_request_to_offers(topic, offers)
                try:
                    cls = message_class(type_name)
                    # the offers go in once, into the MCAP channel and metadata.yaml
                    # alike, as rosbag2 records those seen at subscription: readers match
                    # the two (rosbags drops every message of a topic whose channel QoS
                    # differs from the metadata's), so publishers joining later leave them
                    empty = len(self.bag.empty_definitions)
                    self.bag.add_topic(topic, type_name, qos_profiles=offers,
                                       missing_definition='empty')
                    if len(self.bag.empty_definitions) > empty:
                        log.warning(f'{topic}: no message definition of {type_name} found '
                                    f'here; left empty in the bag, as rosbag2 does (a reader '
                                    f'that needs the definition cannot decode this topic)')
                except DmfCpvaError as err:
                    log.error(f'cannot record {topic}: {err}')
                    self.subs[topic] = None
                    continue
            else:
                # Publishers that joined later: the request adapts to every offer seen.
                merged = _merge(self.offers[topic], offers)
                if merged == self.offers[topic]:
                    continue
                self.offers[topic] = offers = merged
                request, warnings = adapt_request_to_offers(topic, merged)
                if request == self.requests[topic]:
                    continue
                cls = message_class(type_name)
                log.warning(f'{topic}: a publisher with another QoS joined; subscribing again '
                            f'with the adapted request')
                self.destroy_subscription(self.subs[topic])
            for w in warnings:
                log.warning(w)
            qos = profile(request, keep_all=True)
            self.offers[topic], self.requests[topic] = offers, request
            self.subs[topic] = self.create_subscription(
                cls, topic, lambda raw, info, t=topic: self._on_msg(t, raw, info), qos,
                raw=True)
            log.info(f'recording {topic} ({type_name}), requested {describe(qos)}')

    def _tick(self):
        self._discover()
        now = time.monotonic()
        if self._held and now - self._held_since >= self.HOLD_S:
            self._release_held()        # no /clock came: written (at sim time 0), not held
        limit = self.param('max_duration')
        if limit > 0 and now - self.t_start > limit:
            self.done = True
        # idle time counts from the last message, or from the first publisher seen
        publishers = sum(self.count_publishers(t) for t in self.wanted)
        if publishers and self.matched_at is None:
            self.matched_at = now
        idle = self.param('exit_on_idle')
        last = self.last_msg if self.last_msg is not None else self.matched_at
        if idle > 0 and last is not None and now - last > idle:
            self.done = True
        if self.param('exit_at_end') and self.last_msg is not None and publishers == 0 and \
                now - self.last_msg > 0.3:
            self.done = True

    def _on_clock(self, raw):
        try:
            ns = topics.clock_ns(raw)
        except (IndexError, ValueError, struct.error):
            return
        if ns < 0:
            # int32 seconds allow a time before 0, which no log time can be (it reached the
            # MCAP writer and broke the bag): passed over, the log times stay at the last
            # valid one; counted for the closing line (rclpy's guarded time source, which
            # this node also has on use_sim_time, says it once: common.guard_clock_source)
            self.negative_clocks = getattr(self, 'negative_clocks', 0) + 1
            return
        last = self.sim_ns
        run = getattr(self, '_run', None)     # (last run's end, its offset, new run's start)
        if last is not None and run is not None and ns > last + NEW_RUN_BACK_NS and \
                ns >= run[0] - NEW_RUN_BACK_NS and ns - last > last - run[2] and \
                not getattr(self, 'two_sources', False):
            # back on the last run's time line in one step, before the "new run" got that far
            # by itself: no new run but a second publisher of /clock, alternating with the
            # first (a simulator at clock:=true beside another time source).  Taken for runs,
            # each switch back added the other source's time to the log times (1.7e9 s for an
            # epoch clock: past 2^64 ns within a second, and the recorder died).  The offset
            # of that "run" is undone and the clock followed as rosbag2 follows it.
            self.two_sources = True
            self.clock_offset, self.clock_runs = run[1], self.clock_runs - 1
            self.get_logger().warning(
                f'use_sim_time: /clock comes from two sources (it went back from '
                f'{run[0] * 1e-9:.6g} s to {run[2] * 1e-9:.6g} s and returned to '
                f'{ns * 1e-9:.6g} s): log times follow the last /clock received, as ros2 bag '
                f'record --use-sim-time does, and jump between the two; record one time source '
                f'(clock:=false on powertrain_sim beside another, or a domain of its own)')
        elif last is not None and ns < last - NEW_RUN_BACK_NS and \
                not getattr(self, 'two_sources', False):
            # a new run of the time source (a simulator started again): its log times
            # continue after the last run's, so that the bag holds the runs one after the
            # other (followed back, the two interleaved in log-time order, and a replay lost
            # half of its batches as reordered); the messages' own stamps keep their time
            self._run = (last, self.clock_offset, ns)
            self.clock_offset += last + CLOCK_STEP_NS - ns
            self.clock_runs += 1
            self.get_logger().warning(
                f'use_sim_time: /clock went back from {last * 1e-9:.6g} s to '
                f'{ns * 1e-9:.6g} s, a new run of its source (run {self.clock_runs}): its log '
                f"times continue after the last run's (+{self.clock_offset * 1e-9:.6g} s), so "
                f'that the bag plays the runs one after the other', throttle_duration_sec=5.0)
        elif last is not None and ns < last and \
                not getattr(self, 'clock_back_said', False) and \
                not getattr(self, 'two_sources', False):
            self.clock_back_said = True
            self.get_logger().warning(
                f'use_sim_time: /clock went back from {last * 1e-9:.6g} s to '
                f'{ns * 1e-9:.6g} s (a clock that jumped): log times follow it, as ros2 bag '
                f'record --use-sim-time does (said once)')
        first = self.sim_ns is None
        self.sim_ns = ns                 # in arrival order
        if first and self._held:         # what came before it: logged at its time
            self._release_held()

    # use_sim_time: messages that come before the first /clock (a recorder started while a
    # simulation runs discovers its topics in no fixed order) are held this long, at most
    # this many, and logged at the first /clock's time; past that (nothing publishes /clock?)
    # they are written at sim time 0, so that a kill never loses more than that
    HOLD_S, HOLD_MAX = 2.0, 4000

    def _on_msg(self, topic, raw, info):
        if self.done:
            return
        send_ns = int(info['source_timestamp'])
        self.last_msg = time.monotonic()
        if self.sim_time:
            if self.sim_ns is None:
                if self._held_since is None:
                    self._held_since = self.last_msg
                if self.last_msg - self._held_since < self.HOLD_S and \
                        len(self._held) < self.HOLD_MAX:
                    self._held.append((topic, raw, send_ns))
                    return
                self._release_held()
                recv_ns = self.get_clock().now().nanoseconds
                self._no_clock(topic, recv_ns)
            else:
                recv_ns = self.sim_ns + self.clock_offset
        else:
            recv_ns = int(info['received_timestamp'])
        self._write(topic, raw, recv_ns, send_ns)

    def _write(self, topic, raw, recv_ns, send_ns):
        try:
            self.bag.write(topic, raw, recv_ns, send_ns)
        except BagError as err:
            self.error = err
            self.get_logger().error(str(err))
            self.done = True

    def _release_held(self):
        """Write the messages held for the first /clock: at its time once it came, else (held
        too long, or the recorder closing) at the node clock's, 0 before any /clock."""
        held, self._held = self._held, []
        if self.sim_ns is not None:
            self.held_to_clock += len(held)
        for topic, raw, send_ns in held:
            if self.sim_ns is not None:
                recv_ns = self.sim_ns + self.clock_offset
            else:
                recv_ns = self.get_clock().now().nanoseconds
                self._no_clock(topic, recv_ns)
            self._write(topic, raw, recv_ns, send_ns)

    def _no_clock(self, topic, recv_ns):
        """A message while use_sim_time has no /clock yet: logged at the sim clock's time
        (0 before any /clock, as ros2 bag record --use-sim-time does), said once, counted for
        the closing line (a whole bag at log time 0 replays in an instant; nothing said so)."""
        self.before_clock = getattr(self, 'before_clock', 0) + 1
        if self.before_clock == 1:
            self.get_logger().warning(
                f'use_sim_time: no /clock received yet; {topic} and every message until one '
                f'arrives is logged at {recv_ns * 1e-9:g} s of sim time (nothing publishes '
                f'/clock? powertrain_sim does, bag_player with clock:=true; or record without '
                f'use_sim_time)')

    def spin(self):
        import rclpy
        while rclpy.ok() and not self.done:
            self.spin_once(timeout_sec=0.05)

    def close(self):
        if getattr(self, 'bag', None) is None:           # stopped before the bag was opened
            return
        try:
            if getattr(self, '_held', None):
                self._release_held()
            self.bag.close()
        finally:
            total, per_topic = self.bag.kept_counts        # after a full disk: what it kept
            counts = ', '.join(f'{t}: {n}' for t, n in per_topic.items())
            if not self.bag.message_count:          # say why the bag is empty
                seen = [t for t in self.wanted if self.subs.get(t) is not None]
                counts = (f'no message arrived on {", ".join(seen)}' if seen else
                          f'no publisher of {", ".join(self.wanted)} appeared')
            if self.held_to_clock:
                counts += (f'; {self.held_to_clock} that came before the first /clock logged '
                           f'at its time')
            early = getattr(self, 'before_clock', 0)
            if early:
                counts += (f'; {early} logged before any /clock arrived, at sim time 0'
                           if self.sim_ns is None else
                           f'; {early} logged before the first /clock')
            if self.clock_runs > 1:
                counts += f'; {self.clock_runs} runs of the time source, one after the other'
            if getattr(self, 'negative_clocks', 0):
                counts += (f'; {self.negative_clocks} /clock before 0 passed over as log '
                           f'times')
            if getattr(self, 'two_sources', False):
                counts += '; /clock from two sources, its log times jumping between them'
            print(f'bag_recorder: wrote {total} messages to {self.bag.path} '
                  f'({counts})', flush=True)
        if self.error:
            raise self.error


def _merge(old, new):
    """Offered profiles seen so far, each distinct one once."""
    out = list(old)
    for p in new:
        if p not in out:
            out.append(p)
    return out


def main(args=None):
    sys.exit(run_node(BagRecorder, args, __doc__))


if __name__ == '__main__':
    main()
