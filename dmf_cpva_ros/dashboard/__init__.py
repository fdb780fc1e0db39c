"""The live order-tracking page: run state, HTTP server (standard library), static assets.

No rclpy here: the ``order_dashboard`` node (nodes/order_dashboard.py) and ``dmf-cpva view``
(view.py) feed the same :class:`state.State` and serve it with :class:`server.DashboardServer`.
"""


def add_view_parser(sub):
    """The ``dmf-cpva view`` sub-command (kept here so that cli.py needs two lines)."""
    s = sub.add_parser('view', help='replay a bag into the live order-tracking page')
    s.add_argument('bag', help='bag directory')
    how = s.add_mutually_exclusive_group()
    how.add_argument('--rate', type=float, default=1.0,
                     help='replay rate, 1 = real time (default 1)')
    how.add_argument('--all', action='store_true', help='draw the whole run at once')
    s.add_argument('--port', type=int, default=8080, help='HTTP port (0: any free one)')
    s.add_argument('--host', default='127.0.0.1', help='address to listen on')
    s.add_argument('--damper', choices=('dmf', 'bifilar', 'none'),
                   help="the paper's vehicle-test points to mark (default: the damper the "
                        "bag's metadata names, as replay, else its name: ..._dmf, ..._bifilar)")
    s.add_argument('--orders', nargs='+', metavar='K',
                   help='orders to track, in (0, 24]: --orders 2 4 or --orders 2,4 '
                        "(default: those the bag's /dmf/orders estimates are labelled with, "
                        'else 2)')
    s.add_argument('--topic', metavar='NAME',
                   help='the speeds topic to show, laid out as /dmf/speeds (default: '
                        '/dmf/speeds, or the one namespaced /car1/dmf/speeds); for a bag of '
                        'several cars, one of theirs (its /car2/dmf/orders with it)')
    s.set_defaults(func=_cmd_view)


def orders_arg(values):
    """``--orders 2 4`` and ``--orders 2,4`` (as ``track --order``) -> (2.0, 4.0)."""
    from ..errors import DmfCpvaError
    out = []
    for item in ','.join(values).split(','):
        try:
            k = float(item)
        except ValueError:
            raise DmfCpvaError(f'--orders {" ".join(values)}: {item!r} is not a number; '
                               f'expected orders in (0, 24]') from None
        if k in out:
            raise DmfCpvaError(f'--orders {" ".join(values)}: order {k:g} given twice; '
                               f'expected distinct orders')
        out.append(k)
    return tuple(out)


def _cmd_view(args):
    from .view import view
    damper = '' if args.damper == 'none' else args.damper
    view(args.bag, rate=0.0 if args.all else args.rate, port=args.port, host=args.host,
         damper=damper, orders=orders_arg(args.orders) if args.orders else None,
         topic=args.topic)
