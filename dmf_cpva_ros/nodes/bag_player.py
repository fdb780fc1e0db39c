"""``bag_player``: replay a rosbag2 bag like ``ros2 bag play``.

Any bag ``dmf-cpva bag info`` reads (a bag directory of metadata versions 4 to 9, a bare
``.mcap``, a directory without metadata.yaml, file-compressed bags).  Each topic is published
with its recorded QoS adapted as rosbag2 does (a topic recorded from a transient_local
publisher is offered transient_local), the raw CDR bytes as recorded, in log-time order,
streamed from the file (constant memory whatever the bag's size), paced against the log
times.  Topics whose type is not installed are skipped with one warning line; with ``clock``
the player publishes ``/clock`` itself and does not replay the recorded one.  At the end it
prints the replay timing error (publish wall time against the schedule).
"""
import importlib
import sys
import time

import numpy as np
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import InvalidTopicNameException
from rclpy.qos import QoSPolicyKind
from rclpy.validate_full_topic_name import validate_full_topic_name
from rosgraph_msgs.msg import Clock

from .. import topics as tp
from ..bag.qos import adapt_offer_to_recorded_offers
from ..bag.reader import BagReader, ties_in_sample_order
from ..errors import DmfCpvaError
from .bag_qos import describe, profile
from .common import ParamNode, _qos_override_errors, run_node, wait_acked

PARAMETERS = {
    'bag': ('', 'bag directory or file (.mcap, .db3, a directory without metadata.yaml)',
            None, True),
    'topics': ([''], 'topic names to replay (empty: every topic)', None, True),
    'rate': (1.0, 'replay rate: 1 the recorded pace, 2 twice as fast, 0 as fast as possible',
             (0.0, 1000.0)),
    'loop': (False, 'play again from the start at the end, until stopped'),
    'start_offset': (0.0, 'seconds of the bag to skip at the start', (0.0, 1.0e9), True),
    'clock': (False, 'publish /clock (100 Hz) from the bag time line instead of replaying the '
                     'recorded /clock', None, True),
    'wait_for': (0, 'subscribers to wait for on every replayed topic (and /clock with '
                    'clock:=true) before starting',
                 (0, 100), True),
    'wait_timeout': (120.0, 'how long to wait for them [s]; then exit with an error',
                     (0.0, 3600.0), True),
    'start_delay': (0.5, 'seconds to wait before the first message (discovery)',
                    (0.0, 3600.0), True),
}
CHECKS = {
    'rate': (lambda v: v >= 0, 'a rate >= 0 (1 = recorded pace, 0 = as fast as possible)'),
    'start_offset': (lambda v: v >= 0, 'an offset >= 0 s'),
    'wait_for': (lambda v: 0 <= v <= 100, 'a subscriber count in [0, 100]'),
    'wait_timeout': (lambda v: 0 <= v <= 3600, 'seconds in [0, 3600]'),
    'start_delay': (lambda v: 0 <= v <= 3600, 'seconds in [0, 3600]'),
}
CLOCK_HZ = 100.0
# Timing-error histogram: 10 us bins up to 1 s (constant memory whatever the bag's length).
_BIN_S = 1e-5
_NBINS = 100_000


def message_class(type_name):
    """'pkg/msg/Type', 'pkg/srv/Type_Event' (service events) -> the installed class, or None."""
    parts = type_name.split('/')
    if len(parts) != 3:
        return None
    pkg, kind, name = parts
    try:
        module = importlib.import_module(f'{pkg}.{kind}')
    except ImportError:
        return None
    cls = getattr(module, name, None)
    if cls is None and kind == 'srv' and name.endswith('_Event'):
        cls = getattr(getattr(module, name[:-len('_Event')], None), 'Event', None)
    return cls


class BagPlayer(ParamNode):
    label = 'bag_player'

    PARAMETERS = PARAMETERS

    def __init__(self):
        super().__init__('bag_player')
        self.declare_all(CHECKS)
        self.add_on_set_parameters_callback(self._on_params)
        g = self.param
        self._rate = g('rate')
        if not g('bag'):
            raise DmfCpvaError('parameter bag: expected a bag directory or file')
        self.reader = BagReader(g('bag'))
        log = self.get_logger()
        # the bag holds fully qualified names: a relative one ('dmf/speeds') is the topic of
        # that name in the root namespace, as the recorder expands it (it was refused)
        wanted = [t if t.startswith(('/', '~')) else '/' + t
                  for t in g('topics') if t] or sorted(self.reader.topic_info)
        self.reader.check_topics(wanted)
        if not g('topics'):
            for name, why in sorted(self.reader.unreadable.items()):
                log.info(f'not replaying {name}: it uses {why}')
        self.pub_clock = None
        if g('clock'):
            self.pub_clock = self.create_publisher(Clock, tp.CLOCK, 10)
        self.pubs = {}
        self.incompatible = {}      # topic -> the policy a subscription asked for in vain
        for topic in wanted:
            info = self.reader.topic_info[topic]
            if topic == tp.CLOCK and self.pub_clock is not None:
                log.info('not replaying the recorded /clock: the player publishes its own '
                         '(clock:=true)')
                continue
            cls = message_class(info.type)
            if cls is None:
                log.warning(f'Ignoring topic {topic}: its type {info.type} is not installed')
                continue
            offer, warnings = adapt_offer_to_recorded_offers(topic, info.qos)
            for w in warnings:
                log.warning(w)
            # history, depth and reliability overridable as in any ROS 2 node (-p
            # qos_overrides./dmf/speeds.publisher.reliability:=reliable; rosbag2's player
            # takes a QoS override file): replay offers reliable for a best-effort recording
            qos, options = self.overridable(profile(offer))
            events = PublisherEventCallbacks(
                incompatible_qos=lambda event, t=topic, q=qos: self._on_incompatible(t, q, event))
            try:
                validate_full_topic_name(topic)
                with _qos_override_errors(topic):
                    self.pubs[topic] = self.create_publisher(
                        cls, topic, qos, event_callbacks=events, qos_overriding_options=options)
            except InvalidTopicNameException as err:
                # another tool's bag may hold names ROS 2 does not allow ('/bad-name'): rosbag2
                # ignores such a topic with a line and plays the rest; so does this player
                why = str(err).splitlines()[0].split(': ', 1)[-1].rstrip(':')
                log.warning(f'Ignoring topic {topic}: not a valid ROS 2 topic name ({why})')
                continue
            log.info(f'{topic} ({info.type}, {info.count} messages): offered {describe(qos)}')
        self.start_ns = self.reader.start_ns + int(round(g('start_offset') * 1e9))
        if self.reader.end_ns is not None and self.start_ns > self.reader.end_ns:
            span = (self.reader.end_ns - self.reader.start_ns) * 1e-9
            raise DmfCpvaError(f'parameter start_offset = {g("start_offset"):g} s: the bag '
                               f'lasts {span:.3f} s; expected an offset in [0, {span:.3f}] s')
        self.hist = np.zeros(_NBINS + 1, dtype=np.int64)
        self.err_max = 0.0
        self.err_sum = 0.0
        self.sent = 0
        self.per_topic = {}         # topic -> messages published
        self.unheard = {}           # topic -> of them, published with no subscriber matched
        self._stalled = set()       # topics whose subscribers stopped acknowledging (rate 0)
        self.passes = []            # messages published in each pass through the bag (loop)
        self.wall_first = self.wall_last = self.log_first = self.log_last = None
        self.done = False
        if not self.pubs:
            log.warning(f'{self.reader.path}: nothing to replay (no topic with an installed '
                        f'type among {", ".join(wanted) or "none"})')
        elif next(iter(self.reader.messages(list(self.pubs), start_ns=self.start_ns)),
                  None) is None:
            # an empty recording (or topics recorded without messages): the player said
            # 'replaying ...' and ended without a word, and with loop:=true it spun a core
            # at 100 % for ever, each pass publishing nothing
            after = f' from start_offset {g("start_offset"):g} s on' if g('start_offset') else ''
            log.warning(f'{self.reader.path}: nothing to replay ({", ".join(self.pubs)} '
                        f'{"holds" if len(self.pubs) == 1 else "hold"} no messages{after})')
            self.pubs = {}
        else:
            rate = g('rate')
            log.info(f'replaying {", ".join(self.pubs)} from {self.reader.path} at '
                     f'{"full speed" if rate == 0 else f"{rate:g} x"}'
                     f'{", in a loop" if g("loop") else ""}')

    def _on_params(self, params):
        """Validated like the overrides; a new ``rate`` paces from the next message on (as
        ``ros2 bag play``'s set_rate does; it acted only from the next pass of a loop)."""
        from rcl_interfaces.msg import SetParametersResult
        try:
            values = self.validate_change(params)
        except DmfCpvaError as err:
            return SetParametersResult(successful=False, reason=str(err))
        if 'rate' in values:
            self._rate = values['rate']
        return SetParametersResult(successful=True)

    def _on_incompatible(self, topic, qos, event):
        """A subscription whose requested QoS the recorded offer cannot serve: name the topic,
        the policy and the offer (rclpy's default line names neither the offer nor why)."""
        policy = QoSPolicyKind(event.last_policy_kind).name
        self.incompatible[topic] = policy
        self.get_logger().warning(
            f'{topic}: a subscription requests QoS incompatible with the offer ({describe(qos)}, '
            f'as recorded), policy {policy}; it receives nothing from this player')

    # -- timing ---------------------------------------------------------------------------------
    def _wait_until(self, deadline, stop=None):
        """Serve the node (discovery, parameter services) while waiting; block in the wait set
        or in sleep, never spin on the CPU.  Returns early once ``stop()`` is true."""
        import rclpy
        while rclpy.ok():
            left = deadline - time.monotonic()
            if left <= 0 or (stop is not None and stop()):
                return
            if left > 0.003:
                self.spin_once(timeout_sec=min(left - 0.002, 0.05))
            else:
                time.sleep(left)

    def _wait_for_subscribers(self):
        import rclpy
        n = self.param('wait_for')
        if not n:
            return
        pubs = dict(self.pubs)
        if self.pub_clock is not None:      # its own /clock goes out too: not into the void
            pubs[tp.CLOCK] = self.pub_clock
        self.get_logger().info(f'waiting for {n} subscriber(s) on every replayed topic ...')
        deadline = time.monotonic() + self.param('wait_timeout')
        while rclpy.ok():
            short = [t for t, p in pubs.items() if p.get_subscription_count() < n]
            if not short:
                return
            if time.monotonic() > deadline:
                why = [f'{t} offers {describe(self.pubs[t].qos_profile)} and a subscription '
                       f'requested an incompatible {self.incompatible[t]}'
                       for t in short if t in self.incompatible]
                seen = ', '.join(f'{t} ({pubs[t].get_subscription_count()} of {n})'
                                 for t in short)
                raise DmfCpvaError(f'waited {self.param("wait_timeout"):g} s for {n} '
                                   f'subscriber(s); fewer matched on {seen}'
                                   + ''.join(f'; {w}' for w in why))
            self.spin_once(timeout_sec=0.05)

    def spin(self):
        import rclpy
        if not self.pubs:
            self.done = True
            return
        self._wait_for_subscribers()
        self._wait_until(time.monotonic() + self.param('start_delay'))
        names = list(self.pubs)
        while rclpy.ok():
            self._play_once(names)
            if not self.param('loop') or not self.passes[-1]:    # a pass of nothing: done
                break
        self._drain()
        self.done = True

    def _play_once(self, names):
        import rclpy
        rate = self._rate

        def changed():
            return self._rate != rate
        period_bag = int(1e9 / CLOCK_HZ * (rate if rate > 0 else 1.0))
        wall0 = None
        log0 = self.start_ns
        next_clock = log0
        self.passes.append(0)
        last_ns = None                       # the log time of the last message published
        # the batches of a topic that share one log time in the order of their samples, as
        # track reads them (a rewritten bag may store such ties either way)
        timed = [t for t in names if self.reader.topic_info[t].type == tp.FLOAT_ARRAY]
        for topic, _, raw, log_ns, _ in ties_in_sample_order(
                self.reader.messages(names, start_ns=self.start_ns), timed):
            if not rclpy.ok():
                return
            if wall0 is None:
                wall0 = time.monotonic()
                self._next_progress = wall0 + self.PROGRESS_S
            while True:
                if changed():                # ros2 param set rate: paced anew from here,
                    rate = self._rate        # the last message published as the anchor
                    period_bag = int(1e9 / CLOCK_HZ * (rate if rate > 0 else 1.0))
                    wall0, log0 = time.monotonic(), last_ns if last_ns is not None else log_ns
                if self.pub_clock is not None and next_clock <= log_ns:
                    if rate > 0:
                        self._wait_until(wall0 + (next_clock - log0) * 1e-9 / rate, changed)
                        if changed():
                            continue
                    self._publish_clock(next_clock)
                    next_clock += period_bag
                    continue
                due = wall0 + (log_ns - log0) * 1e-9 / rate if rate > 0 else time.monotonic()
                self._wait_until(due, changed)
                if not changed():
                    break
            pub = self.pubs[topic]
            if not pub.get_subscription_count():     # nobody can receive it (volatile)
                self.unheard[topic] = self.unheard.get(topic, 0) + 1
            pub.publish(raw)
            self.per_topic[topic] = self.per_topic.get(topic, 0) + 1
            last_ns = log_ns
            now = time.monotonic()
            if self.wall_first is None:
                self.wall_first, self.log_first = now, log_ns
            self.wall_last, self.log_last = now, log_ns
            err = abs(now - due)
            self.hist[min(int(err / _BIN_S), _NBINS)] += 1
            self.err_max = max(self.err_max, err)
            self.err_sum += err
            self.sent += 1
            self.passes[-1] += 1
            if now >= self._next_progress:
                self._next_progress = now + self.PROGRESS_S
                self._progress(log_ns)
            if rate == 0 and self.sent % self.WINDOW == 0:
                self._window()
                self.spin_once(timeout_sec=0.0)

    PROGRESS_S = 5.0           # [s] of wall between the lines saying where the play is

    def _progress(self, log_ns):
        """Where the play is, in the bag's log time (as ``ros2 bag play`` shows it)."""
        end = self.reader.end_ns
        total = '' if end is None else f' of {(end - self.start_ns) * 1e-9:.1f} s'
        passes = f' (pass {len(self.passes)})' if len(self.passes) > 1 else ''
        self.get_logger().info(f'played {(log_ns - self.start_ns) * 1e-9:.1f} s{total} of '
                               f'the bag{passes}, {self.sent} messages')

    # At rate 0, every WINDOW messages the player waits until its reliable subscribers have
    # acknowledged what went out, so that its publishers' keep-last histories (1000) never
    # overwrite a message a subscriber has not received yet: a 300 s bag (6000 batches) went
    # out in 0.3 s and half of it never reached the tracker.  Subscribers then hold what they
    # have not taken yet (the suite's keep all; one of keep-last N may still lose a burst
    # longer than N that it is slower than).
    WINDOW = 250
    ACK_TIMEOUT = 5.0          # [s] a subscriber stalled longer is not waited for

    def _window(self):
        import rclpy
        for topic, pub in self.pubs.items():
            if topic in self._stalled:
                continue
            if not wait_acked(pub, self.ACK_TIMEOUT) and rclpy.ok():
                self._stalled.add(topic)
                self.get_logger().warn(
                    f'{topic}: a subscriber did not acknowledge within {self.ACK_TIMEOUT:g} s '
                    f'at rate 0 (stalled?); playing on without waiting for it: it may lose '
                    f'messages')

    def _drain(self):
        """Let reliable subscribers acknowledge everything before the publishers go away (5 s
        at most per topic; a signal ends the wait, :func:`common.wait_acked`); what was not
        acknowledged is said.  Not after a signal ended the play: nothing to wait for."""
        import rclpy
        if not rclpy.ok():
            return
        for topic, pub in self.pubs.items():
            matched = pub.get_subscription_count()       # asked before a shutdown can come
            if not wait_acked(pub, self.ACK_TIMEOUT):
                print(f'bag_player: warning: {topic}: {matched} '
                      f'subscriber(s) matched, not all acknowledged the last messages (a '
                      f'stalled subscriber?): they may miss the end of the bag',
                      file=sys.stderr, flush=True)

    def _publish_clock(self, ns):
        c = Clock()
        c.clock.sec, c.clock.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        self.pub_clock.publish(c)

    def close(self):
        reader = getattr(self, 'reader', None)
        if reader is not None:
            reader.close()
        if getattr(self, 'sent', 0):
            cum = np.cumsum(self.hist)
            p99 = np.searchsorted(cum, 0.99 * cum[-1]) * _BIN_S
            passes = [n for n in self.passes if n]
            if len(passes) > 1:           # a loop: the passes, not the last - first log time
                full = passes[0]
                cut = passes[-1] < full
                span = (f'{len(passes)} passes of {full} messages'
                        + (f', the last cut short after {passes[-1]}' if cut else ''))
            else:
                span = f'log time spanned {(self.log_last - self.log_first) * 1e-9:.3f} s'
            print(f'bag_player: {self.sent} messages replayed in '
                  f'{self.wall_last - self.wall_first:.3f} s ({span}); timing error max '
                  f'{self.err_max * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms, mean '
                  f'{self.err_sum / self.sent * 1e3:.3f} ms', flush=True)
            unheard = getattr(self, 'unheard', {})
            if unheard:
                parts = ', '.join(f'{n} of {self.per_topic[t]} on {t}'
                                  for t, n in sorted(unheard.items()))
                print(f'bag_player: warning: {parts} went out while no subscriber was '
                      f'matched (nobody received them); wait_for:=N waits for N '
                      f'subscribers on every replayed topic first', file=sys.stderr,
                      flush=True)


def main(args=None):
    sys.exit(run_node(BagPlayer, args, __doc__))


if __name__ == '__main__':
    main()
