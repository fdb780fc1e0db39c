"""A QoS override whose value rclpy names but DDS cannot take (``unknown``, rclpy's enum
member for an unset policy) or no policy has (``bogus``) is refused in one line, status 2,
before the node's work (a first run compiles the model for a minute): ``reliability:=unknown``
printed rcutils' multi-line error-state dump ("This error state is being overwritten ...
Unknown QoS reliability policy") and ``bogus`` came only after the model was built."""
import pytest

import procs

CASES = [
    ('powertrain_sim', 'qos_overrides./dmf/speeds.publisher.reliability:=unknown',
     "reliability = 'unknown': expected reliable, best_effort"),
    ('powertrain_sim', 'qos_overrides./dmf/speeds.publisher.history:=unknown',
     "history = 'unknown': expected keep_last, keep_all"),
    ('powertrain_sim', 'qos_overrides./dmf/true_accel.publisher.reliability:=bogus',
     "reliability = 'bogus': expected reliable, best_effort"),
    ('powertrain_sim', 'qos_overrides./dmf/speeds.publisher.reliability:=3',
     'reliability = 3: expected reliable, best_effort'),
    ('order_tracker', 'qos_overrides./dmf/speeds.subscription.reliability:=unknown',
     "reliability = 'unknown': expected reliable, best_effort"),
    ('order_tracker', 'qos_overrides./dmf/orders.publisher.history:=unknown',
     "history = 'unknown': expected keep_last, keep_all"),
]


@pytest.mark.parametrize('node,override,needle', CASES)
def test_a_qos_override_dds_cannot_take_is_one_line_before_the_work(ros_env, node, override,
                                                                    needle):
    proc = procs.Node(node, ['--ros-args', '-p', override, '-p', 'exit_on_idle:=1.0']
                      if node == 'order_tracker' else
                      ['--ros-args', '-p', override, '-p', 'duration:=0.2'], ros_env)
    code, out = proc.finish(timeout=300)
    errors = [ln for ln in out.splitlines() if 'error' in ln]
    assert code == 2 and len(errors) == 1 and needle in errors[0], out
    assert 'rcutils' not in out and 'Traceback' not in out, out
    assert 'model ready' not in out and 'tracker ready' not in out, out


@pytest.mark.parametrize('value', ['system_default', 'best_available', 'BEST_EFFORT'])
def test_every_reliability_rclpy_applies_is_still_taken(ros_env, value):
    """What rclpy maps to a policy DDS takes, in any case, still runs."""
    proc = procs.Node('powertrain_sim', ['--ros-args', '-p', 'duration:=0.2', '-p',
                                         f'qos_overrides./dmf/speeds.publisher.reliability:='
                                         f'{value}'], ros_env)
    code, out = proc.finish(timeout=300)
    assert code == 0 and 'profile finished' in out, out
