"""``powertrain_sim``: the live powertrain + measurement-chain simulator.

Publishes, in batches of ``batch`` samples (default 100 = 50 ms at 2 kHz):
``/dmf/speeds`` (pickup-derived speeds of the primary flywheel and the gearbox input shaft,
every sample's time exact), ``/dmf/true_accel`` (the model's J8 / J10 accelerations),
optionally the raw tooth edges, and ``/clock``.  ``rate`` 1 is real time, 10 ten times faster,
0 as fast as possible.  Parameters (validated at start and on every change; a refused change
leaves the running simulation untouched)::

    config  chain YAML (default: the installed driving_bifilar.yaml)
    profile idle | runup | steady | command      rpm   steady / commanded speed [rpm]
    duration [s] (0: the profile's own; endless for steady / command)
    rate, batch, teeth_primary, teeth_gearbox, clock_hz, spacing_error_rms [rad],
    missing_probability, publish_edges, exit_at_end
    wait_for  start only once this many subscribers listen on /dmf/speeds (30 s at most)
    repeat    run the profile this many times back to back, time running on (0: forever)
"""
import math
import sys
import time

from rcl_interfaces.msg import SetParametersResult
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from .. import topics
from ..bag.cdr import encode_rows
from ..config import load_config
from ..errors import DmfCpvaError
from ..live import LiveSimulator
from ..measure.pickup import WheelSpec
from .common import STREAM_QOS, ParamNode, coerce, default_config, run_node

CHECKS = {
    'rate': (lambda v: v >= 0 and math.isfinite(v),
             'a real-time factor >= 0 (0: fast as possible)'),
    'rpm': (lambda v: 300.0 <= v <= 7000.0, 'a speed in [300, 7000] rpm'),
    'batch': (lambda v: 10 <= v <= 2000, 'an integer in [10, 2000] samples'),
    'teeth_primary': (lambda v: 2 <= v <= 1000, 'an integer in [2, 1000]'),
    'teeth_gearbox': (lambda v: 2 <= v <= 1000, 'an integer in [2, 1000]'),
    'clock_hz': (lambda v: v >= 0, 'a counter clock >= 0 Hz'),
    'spacing_error_rms': (lambda v: 0 <= v < 0.01, 'a tooth error in [0, 0.01) rad'),
    'missing_probability': (lambda v: 0 <= v < 0.5, 'a probability in [0, 0.5)'),
    'duration': (lambda v: v >= 0, 'a duration >= 0 s'),
    'profile': (lambda v: v in ('idle', 'runup', 'steady', 'command'),
                'one of idle, runup, steady, command'),
    'repeat': (lambda v: v >= 0, 'a count >= 0 (0: repeat the profile forever)'),
}
RESTART = ('config', 'profile', 'duration', 'batch', 'teeth_primary', 'teeth_gearbox',
           'clock_hz', 'spacing_error_rms', 'missing_probability')


class PowertrainSim(ParamNode):
    label = 'powertrain_sim'

    def __init__(self):
        super().__init__('powertrain_sim')
        self.declare('config', default_config())
        self.declare('profile', 'runup')
        self.declare('rpm', 2000.0)
        self.declare('duration', 0.0)
        self.declare('rate', 1.0)
        self.declare('batch', 100)
        self.declare('teeth_primary', 133)
        self.declare('teeth_gearbox', 60)
        self.declare('clock_hz', 20.0e6)
        self.declare('spacing_error_rms', 0.0)
        self.declare('missing_probability', 0.0)
        self.declare('publish_edges', False)
        self.declare('exit_at_end', True)
        self.declare('wait_for', 0)
        self.declare('repeat', 1)
        for name in CHECKS:
            self._check(name, self.param(name))
        self.pub_speeds = self.create_publisher(Float64MultiArray, topics.SPEEDS, STREAM_QOS)
        self.pub_accel = self.create_publisher(Float64MultiArray, topics.TRUE_ACCEL, STREAM_QOS)
        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, 10)
        self.pub_edges = None
        if self.param('publish_edges'):
            self.pub_edges = [self.create_publisher(Float64MultiArray, topics.EDGES[c],
                                                    STREAM_QOS) for c in ('primary', 'gearbox')]
        self.sim = self._build()
        self.done = False
        self.batches = 0
        self.samples = 0
        self._wall0 = None
        self._sim0 = 0.0
        self._waiting = self.param('wait_for') > 0
        self._wait_until = time.monotonic() + 30.0
        self.add_on_set_parameters_callback(self._on_params)
        self.timer = self.create_timer(0.005, self._tick)
        p = self.sim
        self.get_logger().info(
            f'{p.config.name}: profile {p.profile}, {self.param("rate"):g} x real '
            f'time, {self.batch} samples per batch at {p.fs:g} Hz')

    # -- parameters ------------------------------------------------------------------------
    def _check(self, name, value):
        ok, expect = CHECKS[name]
        if isinstance(value, bool) or not ok(value):
            raise DmfCpvaError(f'parameter {name} = {value!r}: expected {expect}')

    def _on_params(self, params):
        values = {}
        for p in params:
            try:
                values[p.name] = coerce(p.name, p.value, self._defaults.get(p.name, p.value))
                if p.name in CHECKS:
                    self._check(p.name, values[p.name])
            except DmfCpvaError as err:
                return SetParametersResult(successful=False, reason=str(err))
            if p.name in RESTART:
                return SetParametersResult(
                    successful=False, reason=f'{p.name} is fixed while running; restart the node')
        for p in params:
            if p.name == 'rpm':
                if self.sim.profile != 'command':
                    return SetParametersResult(successful=False,
                                               reason='rpm is commanded only with profile command')
                self.sim.command(values['rpm'])
                self.get_logger().info(f'commanded {values["rpm"]:g} rpm')
            if p.name == 'rate':
                self._wall0 = None                 # re-anchor the pacing
        return SetParametersResult(successful=True)

    def _build(self):
        g = lambda n: self.param(n)  # noqa: E731
        cfg = load_config(g('config'))
        self.batch = int(g('batch'))
        wheels = (WheelSpec(teeth=int(g('teeth_primary')), clock_hz=g('clock_hz'),
                            spacing_error_rms=g('spacing_error_rms'),
                            missing_probability=g('missing_probability'), seed=1),
                  WheelSpec(teeth=int(g('teeth_gearbox')), clock_hz=g('clock_hz'),
                            spacing_error_rms=g('spacing_error_rms'),
                            missing_probability=g('missing_probability'), seed=2))
        return LiveSimulator(cfg, g('profile'), rpm=g('rpm'), duration=g('duration') or None,
                             wheels=wheels)

    # -- publishing ----------------------------------------------------------------------------
    def _tick(self):
        rate = self.param('rate')
        wall = time.monotonic()
        if self._waiting:
            want = self.param('wait_for')
            if self.pub_speeds.get_subscription_count() < want and wall < self._wait_until:
                return
            self._waiting = False
        if self._wall0 is None:
            self._wall0, self._sim0 = wall, self.samples / self.sim.fs
        budget = wall + 0.02
        while time.monotonic() < budget:
            sim_t = self.samples / self.sim.fs
            if rate > 0 and sim_t > self._sim0 + (time.monotonic() - self._wall0) * rate:
                return
            b = self.sim.next_batch(self.batch)
            if b is None:
                b = self._again()
            if b is None:
                self._finish()
                return
            self.pub_speeds.publish(topics.pack_speeds(b.t, b.omega[0], b.omega[1],
                                                       b.flags[0], b.flags[1]))
            if len(b.accel_t):
                self.pub_accel.publish(topics.pack_accel(b.accel_t, b.accel[0], b.accel[1]))
            if self.pub_edges:
                for pub, e in zip(self.pub_edges, b.edges):
                    pub.publish(encode_rows(e.reshape(1, -1)))
            clock = Clock()
            ns = int(round(b.t[-1] * 1e9))
            clock.clock.sec, clock.clock.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
            self.pub_clock.publish(clock)
            self.batches += 1
            self.samples += len(b.t)

    def _again(self):
        """Start the next repetition of the profile: a new model run from the profile's start,
        its time axis continuing where the last one ended (the tracker sees one stream)."""
        repeat = self.param('repeat')
        self.runs = getattr(self, 'runs', 1)
        if repeat and self.runs >= repeat:
            return None
        self.runs += 1
        last = self.sim.last_time
        self.sim = self._build()
        b = self.sim.next_batch(self.batch)
        if b is None or last is None:
            return b
        # continue the time line with the next 2 kHz sample (no gap in the stream)
        shift = last + 1.0 / self.sim.fs - b.t[0]
        self.sim.time_offset = shift
        b.t, b.accel_t = b.t + shift, b.accel_t + shift
        b.edges = tuple(e + shift for e in b.edges)
        return b

    def _finish(self):
        if self.done:
            return
        self.get_logger().info(f'profile finished: {self.samples} samples in {self.batches} '
                               f'batches ({self.samples / self.sim.fs:.2f} s simulated)')
        if self.param('exit_at_end'):
            self.done = True
        else:
            self.timer.cancel()

    def spin(self):
        import rclpy
        while rclpy.ok() and not self.done:
            rclpy.spin_once(self, timeout_sec=0.05)
        # let the last batches drain to reliable subscribers
        end = time.monotonic() + 0.5
        while rclpy.ok() and time.monotonic() < end:
            rclpy.spin_once(self, timeout_sec=0.05)

    def close(self):
        pass


def main(args=None):
    sys.exit(run_node(PowertrainSim, args, __doc__))


if __name__ == '__main__':
    main()
