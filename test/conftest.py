import atexit
import itertools
import math
import os
import shutil
import signal
import tempfile

import numpy as np
import pytest

from uaman_sim import make_model


@pytest.fixture(scope='session')
def acrobot():
    """Return the Acrobot with the spec's default parameters."""
    return make_model('acrobot')


@pytest.fixture(scope='session')
def planar():
    """Return the planar class-II arm with the spec's default parameters."""
    return make_model('planar')


def random_states(seed: int, n: int):
    """Return ``n`` random (q, dq), each shape (n, 2): q in [-pi, pi] rad, dq in [-3, 3] rad/s."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (n, 2))
    dq = rng.uniform(-3.0, 3.0, (n, 2))
    return q, dq


def assert_printed(actual, printed):
    """Assert ``actual`` equals the spec's printed values.

    To relative 1e-9, or to the printed digits where those carry less
    precision (half a unit in the last printed place).
    """
    from decimal import Decimal

    actual = np.ravel(np.asarray(actual, dtype=float))
    printed = list(np.ravel(np.asarray(printed, dtype=object)))
    assert len(actual) == len(printed)
    for a, p in zip(actual, printed):
        d = Decimal(str(p))
        half_ulp = 0.5 * 10.0 ** d.as_tuple().exponent
        tol = max(1e-9 * abs(float(d)), half_ulp * (1 + 1e-9))
        assert abs(a - float(d)) <= tol, f'{a!r} != printed {p} (tolerance {tol:.1e})'


# a harness that starts the suite in the background of a non-interactive shell (`cmd &`,
# nohup) hands it SIGINT ignored, and so every `uaman run` a test starts, which then ignores
# the Ctrl-C the test sends; a handler here makes the children start with the default
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# solved transfer plans: one cache for the session's processes, not the user's
os.environ['UAMAN_REFERENCE_CACHE'] = tempfile.mkdtemp(prefix='uaman-transfers-')
atexit.register(shutil.rmtree, os.environ['UAMAN_REFERENCE_CACHE'], True)

# every test that speaks ROS 2: localhost-only discovery and a domain of its own
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# UAMAN_TEST_DOMAINS=A-B keeps concurrent suites on one machine apart (each its own range)
_first, _, _last = os.environ.get('UAMAN_TEST_DOMAINS', '').partition('-')
_start = 1 + (os.getpid() * 7) % 40  # each test its own domain, taken again after 101 tests
_DOMAINS = (itertools.cycle(range(int(_first), int(_last) + 1)) if _last
            else itertools.cycle([*range(_start, 102), *range(1, _start)]))


@pytest.fixture
def domain():
    """Return a ROS_DOMAIN_ID used by this test only."""
    return next(_DOMAINS)


@pytest.fixture
def ros(domain):
    """Start rclpy on this test's own domain; shut down after the test.

    ``start(args, executor='single'|'events')`` initialises a context and
    returns (context, executor).
    """
    rclpy = pytest.importorskip('rclpy')
    ctx = rclpy.Context()

    def start(args=None, executor='single'):
        rclpy.init(args=args, context=ctx, domain_id=domain)
        if executor == 'events':
            from rclpy.experimental import EventsExecutor
            return ctx, EventsExecutor(context=ctx)
        return ctx, rclpy.executors.SingleThreadedExecutor(context=ctx)
    yield start
    if ctx.ok():
        rclpy.shutdown(context=ctx)
