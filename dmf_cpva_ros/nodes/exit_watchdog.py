"""A deadline on a node's teardown, kept by the kernel rather than by Python.

Once a node's outputs are complete, run_node destroys its ROS entities and shuts the context
down.  That teardown can hang: a clean clone's CI run had two node processes print their
last line and then never exit (120 s), and by hand 1 start-and-refuse of powertrain_sim in
about 1500 hung the same way, on the CPU inside rclpy's ``Node.destroy_node`` (the node
handle's rcl / Fast DDS fini, seen with py-spy), holding the GIL.  A Python timer thread
cannot run while the main thread holds the GIL in compiled code, so the deadline is a POSIX
timer whose expiry glibc delivers on a new native thread (``SIGEV_THREAD``) that calls
``_exit(code)`` directly: the process ends with the status it was going to end with,
whatever the main thread is doing.  Nothing is lost by it: it is armed only after the
outputs are complete and stdout / stderr flushed; what it cuts short is the goodbye to the
DDS peers, who then see the node's endpoints go at the end of its lease.

``DMF_CPVA_DEBUG=1`` also dumps every thread's Python stack to stderr a second before the
deadline (faulthandler's own native watchdog), to see where a teardown hangs.
"""
import ctypes
import ctypes.util
import os
import sys
import threading

TEARDOWN_LIMIT = 10.0        # s; a normal teardown takes well under 1 s, also under load

_CLOCK_MONOTONIC = 1
_SIGEV_THREAD = 2


class _Sigevent(ctypes.Structure):
    """glibc's struct sigevent (64 bytes): sigval, signo, notify, then the SIGEV_THREAD
    function and attributes, padded."""
    _fields_ = [('sigev_value', ctypes.c_void_p),
                ('sigev_signo', ctypes.c_int),
                ('sigev_notify', ctypes.c_int),
                ('sigev_notify_function', ctypes.c_void_p),
                ('sigev_notify_attributes', ctypes.c_void_p),
                ('_pad', ctypes.c_int * 8)]


class _Timespec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [('it_interval', _Timespec), ('it_value', _Timespec)]


_armed = []          # keeps each timer's structures alive with the process


def _native(seconds, code):
    """``_exit(code)`` on a native thread ``seconds`` from now; False where the C library
    has no SIGEV_THREAD timers (not glibc on Linux)."""
    if not sys.platform.startswith('linux'):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
        try:
            timer_create, timer_settime = libc.timer_create, libc.timer_settime
        except AttributeError:                       # glibc before 2.34: in librt
            rt = ctypes.CDLL(ctypes.util.find_library('rt') or 'librt.so.1', use_errno=True)
            timer_create, timer_settime = rt.timer_create, rt.timer_settime
        exit_now = ctypes.cast(libc._exit, ctypes.c_void_p).value
    except (OSError, AttributeError):
        return False
    # _exit(int) called with the sigval union (an int or a pointer, passed in the first
    # argument register on x86-64 and aarch64): the status is the union's low 32 bits
    event = _Sigevent(sigev_value=ctypes.c_void_p(code & 0xff), sigev_signo=0,
                      sigev_notify=_SIGEV_THREAD, sigev_notify_function=exit_now,
                      sigev_notify_attributes=None)
    timer = ctypes.c_void_p()
    if timer_create(_CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer)) != 0:
        return False
    whole = int(seconds)
    spec = _Itimerspec(it_value=_Timespec(whole, int((seconds - whole) * 1e9)))
    if timer_settime(timer, 0, ctypes.byref(spec), None) != 0:
        return False
    _armed.append((event, timer, spec))
    return True


def arm(code, seconds=None):
    """End the process with ``code`` if it is still alive ``seconds`` from now.  stdout and
    stderr are flushed first (what was printed is not lost to the cut).  Returns 'native'
    or, without SIGEV_THREAD timers, 'thread' (a Python timer: it cannot cut a hang that
    holds the GIL).  ``seconds`` defaults to TEARDOWN_LIMIT."""
    seconds = TEARDOWN_LIMIT if seconds is None else float(seconds)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    if os.environ.get('DMF_CPVA_DEBUG'):
        import faulthandler
        faulthandler.dump_traceback_later(max(seconds - 1.0, 0.1), exit=False)
    if _native(seconds, code):
        return 'native'
    timer = threading.Timer(seconds, os._exit, args=(code,))
    timer.daemon = True
    timer.start()
    return 'thread'
