"""/dmf/orders estimates say which orders their values are of: ``layout.dim[0].label`` lists
the fields (topics.order_label).  Without it a reader could only count the orders: `view` of
a bag whose tracker ran on order 2 drew its values as order 4 when asked for 4 (session 19's
audit), and the live page did the same with a dashboard set to other orders than the
tracker's."""
import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from dmf_cpva_ros import topics as tp
from dmf_cpva_ros.bag.reader import BagReader
from dmf_cpva_ros.bag.writer import BagWriter
from dmf_cpva_ros.dashboard.feed import Feeder
from dmf_cpva_ros.dashboard.state import State
from dmf_cpva_ros.dashboard.view import check_recorded_orders, replay_into
from dmf_cpva_ros.errors import DmfCpvaError, SignalError


@pytest.mark.parametrize('orders', [(2.0,), (2.0, 4.0), (0.5, 1.5, 12.0, 24.0), (2.25,)])
def test_an_estimate_is_labelled_with_its_orders_as_rclpy_reads_it(orders):
    values = np.arange(len(tp.order_fields(orders)), dtype=float) + 0.5
    raw = tp.pack_order_estimate(values, orders)
    msg = deserialize_message(raw, Float64MultiArray)          # an independent reader
    assert len(msg.layout.dim) == 1 and msg.layout.dim[0].size == values.size
    assert msg.layout.dim[0].label.split(',') == tp.order_fields(orders)
    assert tp.orders_of_label(msg.layout.dim[0].label) == orders
    np.testing.assert_array_equal(msg.data, values)
    with pytest.raises(SignalError, match='values, expected'):
        tp.pack_order_estimate(values[:-1], orders)           # a row of other orders


@pytest.mark.parametrize('label', ['field', '', 'a,b,c,d,e,f,g,h',
                                   't_s,rpm,flags,overall_J8_rad_s2,overall_J10_rad_s2,'
                                   'o2_J8_rad_s2,o2_J10_rad_s2,o4_attenuation_pct',
                                   't_s,rpm,flags,overall_J8_rad_s2,overall_J10_rad_s2,'
                                   'ox_J8_rad_s2,ox_J10_rad_s2,ox_attenuation_pct'])
def test_labels_that_do_not_list_the_contracts_fields_name_no_orders(label):
    assert tp.orders_of_label(label) is None
    tp.check_estimate_orders([(label, 8, 8)], (4.0,))          # cannot tell: passes


def orders_bag(path, orders, labelled=True, later=None):
    """A bag of 20 /dmf/orders estimates of ``orders`` (then 20 of ``later``, if given)."""
    with BagWriter(path) as w:
        w.add_topic(tp.ORDERS, tp.FLOAT_ARRAY)
        for k, ks in enumerate([orders] * 20 + [later] * (20 if later else 0)):
            est = [0.05 * k, 1500.0, 0, 9.0, 3.0] + [100.0, 20.0, 80.0] * len(ks)
            w.write(tp.ORDERS, tp.pack_order_estimate(est, ks if labelled else None),
                    int((k + 1) * 5e7))
    return path


def test_view_takes_the_orders_a_bag_is_labelled_with_and_refuses_others(tmp_path):
    bag = orders_bag(str(tmp_path / 'o2'), (2.0,))
    assert check_recorded_orders(BagReader(bag)) == (2.0,)
    assert check_recorded_orders(BagReader(bag), (2.0,)) == (2.0,)
    with pytest.raises(DmfCpvaError, match=r'--orders 4: .* holds estimates of order 2'):
        check_recorded_orders(BagReader(bag), (4.0,))          # same count, other order
    bag = orders_bag(str(tmp_path / 'o46'), (4.0, 6.0))
    assert check_recorded_orders(BagReader(bag)) == (4.0, 6.0)
    # unlabelled estimates (bags recorded before the labels): only the count is checked
    bag = orders_bag(str(tmp_path / 'old'), (2.0,), labelled=False)
    assert check_recorded_orders(BagReader(bag)) == (2.0,)
    assert check_recorded_orders(BagReader(bag), (4.0,)) == (4.0,)


def test_estimates_of_other_orders_later_in_a_bag_are_not_drawn_as_these(tmp_path):
    """A bag of two tracker runs, order 2 then order 4: the page shows order 2's estimates
    and says the others are of order 4, instead of drawing them as order 2."""
    bag = orders_bag(str(tmp_path / 'two_runs'), (2.0,), later=(4.0,))
    state = State(orders=(2.0,))
    feeder = Feeder(state, threaded=False)
    counters = replay_into(state, feeder, bag, rate=0.0, orders=(2.0,))
    assert counters.bad == 20
    assert state.counts['malformed'] == 20
    assert any('order 4' in e and 'expected order 2' in e for e in state.errors), state.errors
    assert sum(len(r.est) for r in state.runs) == 20


def test_the_live_page_refuses_estimates_of_other_orders():
    state = State(orders=(2.0,))
    feeder = Feeder(state, threaded=False)
    est = [0.05, 1500.0, 0, 9.0, 3.0, 100.0, 20.0, 80.0]
    feeder.orders_raw(tp.pack_order_estimate(est, (4.0,)))
    assert state.counts['malformed'] == 1 and 'order 4' in state.errors[-1], state.errors
    feeder.orders_raw(tp.pack_order_estimate(est, (2.0,)))
    feeder.orders_raw(tp.pack_order_estimate(est))               # unlabelled: taken
    assert state.counts['malformed'] == 1
    assert sum(len(r.est) for r in state.runs) == 2


def test_a_live_dashboard_of_other_orders_than_the_tracker_says_the_fix():
    """A tracker of orders 2 and 4 against a default dashboard (order 2): the page's header
    said 'estimates: no data' while they came at 50 Hz, and the warning named the orders but
    not what to do.  It names the parameter to set, with the tracker's orders."""
    state = State(orders=(2.0,))
    feeder = Feeder(state, threaded=False)
    row = [0.1, 1500.0, 0, 2.0, 1.0, 1000.0, 100.0, 90.0, 500.0, 50.0, 90.0]
    feeder.orders_raw(tp.pack_order_estimate(row, (2.0, 4.0)))
    assert state.counts['malformed'] == 1 and not any(len(r.est) for r in state.runs)
    assert state.errors[-1] == (
        "/dmf/orders: an estimate of order 2, 4 (its layout's labels), expected order 2; "
        "start the dashboard with the tracker's orders (order_dashboard -p "
        "orders:=[2.0, 4.0])"), state.errors
