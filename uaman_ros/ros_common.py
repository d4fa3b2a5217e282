"""What the three nodes share: topic names, QoS, message helpers, the spin loop."""

from __future__ import annotations

import difflib
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSCompatibility, QoSProfile, ReliabilityPolicy,
                       qos_check_compatible)
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from sensor_msgs.msg import JointState

from uaman_ros import realtime

if TYPE_CHECKING:
    from uaman_ros.node import UamanNode

__all__ = ['JOINT_NAMES', 'QOS_CLOCK', 'QOS_REFERENCE', 'QOS_STREAM', 'STREAM_DEPTH', 'cannot_match',
           'deliver', 'go_realtime', 'graph_probe', 'joint_state', 'make_executor', 'rt_priority',
           'run_nodes', 'spin_until', 'stamp_ns', 'stop_signals']

JOINT_NAMES = {'acrobot': ('q1', 'q2'), 'planar': ('q_a', 'q_u')}

STREAM_DEPTH = 5000
"""Samples a publisher keeps for a reader that has not acknowledged them yet (5 s at 1 kHz)."""

QOS_STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
                        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
"""state, torque, switch_torque: reliable, KEEP_LAST 5000, volatile. A reader that falls
behind (the recorder during a stall of the machine) gets the missed samples late from the
publisher's history instead of never, up to 5000 behind; KEEP_LAST 100 lost samples to the
recorder in floods. Not KEEP_ALL: a KEEP_ALL publisher whose reader lags by its resource
limit (5000 samples) blocks and then fails to publish, which would stop the control loop
for the sake of a recorder (bench/bench_bag.py). Volatile: no history for late joiners."""

QOS_REFERENCE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""reference: streamed ahead of the clock; a late joiner gets the last 1000 samples."""

QOS_CLOCK = QOS_STREAM
"""/clock (lockstep): as QOS_STREAM, so the recorder gets every tick."""


def stamp_ns(msg) -> int:
    """header.stamp of a message in integer nanoseconds."""
    s = msg.header.stamp
    return s.sec * 1_000_000_000 + s.nanosec


def cannot_match(info, *, type_name: str, reader: QoSProfile) -> dict[str, str]:
    """Why a publisher of the graph (a TopicEndpointInfo) can never match a reader; {} if it may.

    ``{'type': its type}`` when it is not ``type_name``, ``{'qos': the reason}`` when its QoS
    is incompatible with ``reader`` (BEST_EFFORT against RELIABLE, ...); both when both hold.
    """
    why = {}
    if info.topic_type != type_name:
        why['type'] = info.topic_type
    compat, reason = qos_check_compatible(info.qos_profile, reader)
    if compat == QoSCompatibility.ERROR:
        why['qos'] = reason
    return why


def joint_state(names: Sequence[str], t_ns: int, position: Sequence[float],
                velocity: Sequence[float], effort: Sequence[float]) -> JointState:
    """Build a JointState stamped t_ns (ns of simulated time) with the given joints (rad, rad/s, N m)."""
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


def make_executor():
    """Make the EventsExecutor (lower latency and CPU here than the default one).

    UAMAN_EXECUTOR=single selects the SingleThreadedExecutor (benchmarks).
    """
    if os.environ.get('UAMAN_EXECUTOR', 'events') == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor
    return EventsExecutor()


def run_nodes(factories: Sequence[Callable[..., UamanNode]], args: list[str] | None = None) -> int:
    """Start nodes on one executor and spin until Ctrl-C, SIGTERM or a node is done.

    Each factory is called with ``param_docs`` (the parameter files'
    sections). A node that sets ``node.done = True`` ends the spin. SIGINT
    and SIGTERM end it too, with the context still valid: every node then
    ``drain``s (the recorder takes what is in flight), is ``close``d, and its
    published samples reach the readers that still lack them (``deliver``: a
    recorder behind by a stall; nodes with DELIVERS). Returns the exit code:
    0, 2 when a node refused its parameters at start, else the largest of the
    nodes' ``exit_code`` (1: a node gave up, such as a plant whose controller
    never came).
    """
    files = params_files(args)
    try:
        docs = init(args, files)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    stops = stop_signals()
    nodes: list[UamanNode] = []
    try:
        try:
            for f in factories:
                nodes.append(f(param_docs=docs))
                check_sections(nodes[-1], docs)
        except (ValueError, RuntimeError, ParameterException) as exc:
            for n in nodes:  # refused at start: nothing to close or report
                n.destroy_node()
            nodes = []
            print(f'error: {exc}' + (f" (parameters from {', '.join(files)})" if files else ''),
                  file=sys.stderr)
            return 2
        executor = make_executor()
        for n in nodes:
            executor.add_node(n)
        go_realtime(nodes[0], max(rt_priority(n) for n in nodes))
        spin_until(executor, nodes[0], lambda: bool(stops) or any(n.done for n in nodes))
        for n in nodes:
            n.drain(executor, stops)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in nodes:
            try:
                n.close()
            except Exception as exc:  # report, and still shut the others down
                print(f'error while closing {n.get_name()}: {exc}', file=sys.stderr)
        if rclpy.ok():
            deliver([n for n in nodes if n.DELIVERS])
        for n in nodes:
            n.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return max((n.exit_code for n in nodes), default=0)


def spin_until(executor, node: Node, stop: Callable[[], bool], *, period: float = 0.02) -> None:
    """Spin until ``stop()`` (checked every ``period`` s by a timer of ``node``) or shutdown.

    One call into the executor for the whole run: a Python loop around
    ``spin_once`` cost a fifth of the plant's CPU at 1 kHz (an iteration per event).
    """
    end = Future()
    timer = node.create_timer(period, lambda: stop() and not end.done() and end.set_result(True))
    try:
        while rclpy.ok() and not end.done() and not stop():
            executor.spin_until_future_complete(end, timeout_sec=1.0)
    finally:
        node.destroy_timer(timer)


def rt_priority(node: Node) -> int:
    """Return the node's ``priority`` parameter, 0 in lockstep (mode lockstep or use_sim_time)."""
    if not node.has_parameter('priority'):
        return 0
    lockstep = ((node.has_parameter('mode') and node.get_parameter('mode').value == 'lockstep')
                or node.get_parameter('use_sim_time').value)
    return 0 if lockstep else int(node.get_parameter('priority').value)


def go_realtime(node: Node, priority: int) -> realtime.Result:
    """Set SCHED_FIFO at ``priority`` for every thread and lock memory (uaman_ros.realtime).

    Call once the nodes exist (their middleware threads started). Logged by ``node``, one
    warning where not permitted; then the start-up objects are frozen out of the collector.
    """
    res = realtime.enable(priority)
    if res.warning:
        node.get_logger().warn(res.warning)
    elif priority > 0:
        node.get_logger().info(f'real time: SCHED_FIFO priority {priority} for {res.threads} threads, '
                               'memory locked')
    realtime.keep_gc_out_of_the_loop()
    return res


def params_files(args: list[str] | None) -> list[str]:
    """Return the files given with --params-file in the ROS arguments (sys.argv without args)."""
    argv = list(sys.argv if args is None else args)
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == '--params-file']


def init(args: list[str] | None, files: Sequence[str]) -> dict[str, Any]:
    """Read every parameter file, then rclpy.init; the parsed files by name.

    rcl's own message for a file it cannot parse names no key and comes as a
    traceback: the files are read first with PyYAML, which names the line.
    Raises ValueError with the reason.
    """
    import yaml

    from uaman_config.files import read_text_file
    docs = {}
    for f in files:
        try:  # a FIFO, a device, a directory, over 1 MB, NUL bytes: refused before rcl reads it (FileRefused)
            docs[f] = yaml.safe_load(read_text_file(f, what='parameter')) or {}
        except yaml.YAMLError as exc:
            raise ValueError(f'the parameter file {f} is not valid YAML: {exc}'.replace('\n', ' ')) from None
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rclpy's RCLError: arguments rcl refuses
        raise ValueError(f'{exc}'.split(', at ')[0]) from None
    return docs


def check_sections(node: Node, docs: Mapping[str, Any]) -> None:
    """Refuse (ValueError) a key in a node's own section of a parameter file that it does not declare.

    ROS 2 ignores such keys silently, so a typo (``gama``) would leave the
    default in place. Wildcard sections (``/**``) may hold keys for other
    nodes and are not checked.
    """
    names = {node.get_name(), node.get_fully_qualified_name(), node.get_fully_qualified_name().lstrip('/')}
    for f, doc in docs.items():
        for section, body in doc.items() if isinstance(doc, dict) else ():
            if str(section) not in names or not isinstance(body, dict):
                continue
            for key in _flat(body.get('ros__parameters') or {}):
                if not node.has_parameter(key):
                    declared = [p for p in node.get_parameters_by_prefix('') if p != 'use_sim_time']
                    close = difflib.get_close_matches(key, declared, n=1)
                    raise ValueError(f'{f}: section {section}: {node.get_name()} has no parameter {key!r}'
                                     + (f' (did you mean {close[0]!r}?)' if close else ''))


def _flat(params: dict, prefix: str = '') -> list[str]:
    """Parameter names of a ros__parameters mapping (nested mappings are dotted names)."""
    out = []
    for k, v in params.items():
        name = f'{prefix}{k}'
        out += _flat(v, name + '.') if isinstance(v, dict) else [name]
    return out


def stop_signals() -> list[int]:
    """Make SIGINT and SIGTERM append to the returned list instead of stopping the process.

    Main thread only; elsewhere the list stays empty.
    """
    stops: list[int] = []
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda signum, _frame: stops.append(signum))
    return stops


def deliver(nodes: Sequence[Node], *, timeout: float = 5.0) -> bool:
    """Wait until every reliable reader acknowledged what the nodes' reliable publishers sent.

    At most ``timeout`` s in all; True if all were acknowledged.

    A reader that fell behind (the recorder) gets the rest from the publisher's
    history, which is gone once the process exits: so a node waits for it
    before it shuts down. /rosout and /parameter_events are left out. (A reader
    of a process killed moments before still counts until discovery drops it:
    then this waits the whole timeout.)
    """
    deadline = time.monotonic() + timeout
    ok = True
    for n in nodes:
        for pub in list(n.publishers):
            if (pub.topic_name in ('/rosout', '/parameter_events') or not pub.get_subscription_count()
                    or pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE):
                continue
            left = deadline - time.monotonic()
            try:
                ok = left > 0 and pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
            except Exception:  # a publisher already destroyed or a context shut down
                ok = False
    return ok


@contextmanager
def graph_probe(domain: int, *, discovery: str, name: str) -> Iterator[Node]:
    """Yield a node of its own context on ``domain`` that only reads the graph; shut down after.

    For the runner's and the tools' looks at a domain (other runs, the external controller, a
    conformance run's watch): no rosout, no parameter services; ``discovery`` is the
    ROS_AUTOMATIC_DISCOVERY_RANGE it joins with (the environment is as before afterwards).
    """
    from rclpy.context import Context

    saved = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery
    ctx = Context()
    try:
        rclpy.init(context=ctx, domain_id=domain)
        node = rclpy.create_node(f'{name}_{os.getpid()}', context=ctx, enable_rosout=False,
                                 start_parameter_services=False)
        try:
            yield node
        finally:
            node.destroy_node()
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)
        if saved is None:
            os.environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
        else:
            os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = saved
