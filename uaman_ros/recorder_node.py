"""The recorder node: writes a run's topics to a rosbag2 bag, every message.

Subscribes, as raw CDR bytes (no decoding in the loop), to ``state``,
``reference``, ``torque``, ``switch_torque``, ``/clock`` and
``/parameter_events`` with RELIABLE, KEEP_ALL subscriptions (durability
TRANSIENT_LOCAL for ``reference``, so the window streamed before the
recorder matched is delivered too; VOLATILE for the others), and writes each
message with its receive time (ns since the epoch) as log time through
uaman_bags (rosbags; MCAP or sqlite3). A topic enters the bag with the
QoS its publishers offer when its first message arrives, as rosbag2 does.

Before it subscribes to ``state`` it fetches the parameters of the nodes in
``nodes`` through their parameter services (a request unanswered after 0.5 s is
sent again, the wait doubling up to 4 s; at most ``config_timeout``
seconds), and writes the run's configuration, JSON in a std_msgs/String, to
``/uaman/config`` (also published, TRANSIENT_LOCAL) and, at close, to the
bag's metadata ``custom_data`` (``uaman.config``, ``uaman.version``). A plant
with ``wait_for: [recorder]`` starts only once this node subscribes to
``state``, so no sample is missed.

It writes every message, also a stray's, but knows whose it may be: each of
``state``, ``reference``, ``torque`` and ``switch_torque`` is pinned to its
owner's endpoint (plant, trajectory, the plant's torque_source or controller;
uaman_ros.messages.StreamPin: pinned when the configuration is written, before
the plant starts, and the graph read every 0.2 s from the timer, so that the
endpoints' order is known on a silent stream too), and the receive times of the messages that came
while another endpoint published there go, as spans per role, into the bag's
metadata ``custom_data`` (``uaman.strays``, JSON {role: [[first_ns, last_ns],
...]}) and their count into the statistics; ``uaman analyze`` leaves them out
(and every state or reference stamp whose messages differ: uaman_bags.analyze.owners_only).

SIGINT and SIGTERM stop it cleanly: it keeps taking messages until none has
come for 0.3 s (at most 5 s; a second signal cuts that short), then closes
the bag (summary, footer, metadata.yaml). See uaman_bags for SIGKILL.
"""

from __future__ import annotations

import functools
import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, cast

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterEvent, ParameterType
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from uaman_config.files import os_cause
from uaman_bags import CONFIG_TOPIC, STRAYS_KEY, TOPICS, BagWriter
from uaman_config.params import NODES, RECORDER
from uaman_ros.messages import StreamPin
from uaman_ros.node import UamanNode
from uaman_ros.ros_params import ParameterSet
from uaman_ros.ros_common import cannot_match, check_sections, run_nodes

__all__ = ['CONFIG_QOS', 'OWNERS', 'RecorderNode', 'main', 'subscription_qos', 'versions']

OWNERS: dict[str, tuple[str, ...]] = {
    'state': ('plant',), 'reference': ('trajectory',), 'torque': ('controller',),
    'switch_torque': ('controller',),
    '/diagnostics': ('plant', 'trajectory', 'controller', 'markers', 'view')}
"""Role -> the node(s) whose endpoints own it (controller: the plant's torque_source when set)."""
_CLASSES = {'sensor_msgs/msg/JointState': JointState, 'std_msgs/msg/Float64': Float64,
            'rosgraph_msgs/msg/Clock': Clock, 'rcl_interfaces/msg/ParameterEvent': ParameterEvent,
            'diagnostic_msgs/msg/DiagnosticArray': DiagnosticArray}

CONFIG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""/uaman/config: one latched message."""


def subscription_qos(topic: str) -> QoSProfile:
    """Return the recorder's QoS for ``topic``: RELIABLE and KEEP_ALL.

    The recorder's own queue never drops a sample; when it is full (the
    middleware's limit, 5000 here) the publishers resend from their
    histories (QOS_STREAM: the last 5000) once it has room.
    """
    durability = DurabilityPolicy.TRANSIENT_LOCAL if topic == 'reference' else DurabilityPolicy.VOLATILE
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=durability)


def versions() -> dict[str, str]:
    """Versions of uaman and of what wrote the bag."""
    out = {'python': sys.version.split()[0]}
    for dist in ('uaman', 'rosbags', 'ros-jazzy-rclpy'):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            pass
    return out


def _duration(d) -> QosTime:
    return QosTime(*divmod(int(d.nanoseconds), 1_000_000_000))


def _offered(profile) -> Qos:
    """Convert a publisher's QoS (rclpy) to what rosbags writes into offered_qos_profiles."""
    return Qos(QosHistory(int(profile.history)), int(profile.depth),
               QosReliability(int(profile.reliability)), QosDurability(int(profile.durability)),
               _duration(profile.deadline), _duration(profile.lifespan),
               QosLiveliness(int(profile.liveliness)), _duration(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def _section(docs: Mapping[str, Any], name: str) -> dict[str, Any]:
    """Return the values the run's parameter files give node ``name`` in its own section."""
    out: dict[str, Any] = {}
    for doc in docs.values():
        for section, body in doc.items() if isinstance(doc, dict) else ():
            if str(section).lstrip('/') == name and isinstance(body, dict):
                out.update(body.get('ros__parameters') or {})
    return out


class _Parameters:
    """Fetches all parameters of one node through its parameter services.

    A request not answered within ``retry`` seconds is sent again (the wait
    doubles, at most 4 s): Fast DDS drops a service's response when the
    client's response reader has not matched within 100 ms of the request
    (rmw_fastrtps' send_response timeout), which a busy machine's discovery
    can take. The three requests only read, so a repeat is harmless.

    Only the run's node is believed: with ``started`` (the values the run's
    parameter file gives this node) an answer that lacks one of those
    parameters, or holds another value of a read-only one, is another node's
    of the same name (a stray: every server of a service name may answer) and
    is refused, counted and asked again; after MAX_REFUSED refusals the file's
    values are taken (``source`` says so).
    """

    RETRY_MAX = 4.0  # s
    MAX_REFUSED = 3

    def __init__(self, node: Node, name: str, *, retry: float = 0.5,
                 clock: Callable[[], float] = time.monotonic, started: dict[str, Any] | None = None) -> None:
        self.name = name
        self.client = AsyncParameterClient(node, name)
        self._log = node.get_logger()
        self.started = started or {}
        table = {p.name: p for p in NODES.get(name, ())}
        self._fixed = {k: v for k, v in self.started.items() if k in table and table[k].read_only}
        self.refused = 0
        self.source = 'its parameter services'
        self.values: dict | None = None
        self.resent = 0
        self._step = 0
        self._future = None
        self._names: list[str] = []
        self._set: list[str] = []
        self._retry = self._wait = retry
        self._clock = clock
        self._sent_at = 0.0

    def _refuse(self, why: str) -> bool:
        """Refuse an answer that is not the run's node's; the file's values after MAX_REFUSED."""
        self.refused += 1
        self._step, self._future, self._wait = 0, None, self._retry
        if self.refused < self.MAX_REFUSED:
            self._log.warn(f'an answer for {self.name!r} is not the run\'s {self.name} ({why}): another node '
                           'of that name? asking again')
            return False
        self.values = dict(self.started)
        self.source = 'the run\'s parameter file'
        self._log.warn(f'{self.refused} answers for {self.name!r} were not the run\'s {self.name} ({why}): '
                       'the configuration takes the values the run started it with, from the parameter file')
        return True

    def _request(self):
        if self._step == 0:
            return self.client.list_parameters()
        if self._step == 1:
            return self.client.get_parameter_types(self._names)
        return self.client.get_parameters(self._set)

    def _send(self) -> None:
        self._future = self._request()
        self._sent_at = self._clock()

    def poll(self) -> bool:
        """Advance the requests (list, types, values); True once the values are in."""
        if self.values is not None:
            return True
        if self._future is None:
            if self.client.services_are_ready():
                self._send()
            return False
        if not self._future.done():
            if self._clock() - self._sent_at >= self._wait:
                self._future.cancel()
                self._wait = min(2.0 * self._wait, self.RETRY_MAX)
                self.resent += 1
                self._send()
            return False
        res = self._future.result()
        if self._step == 0:
            self._names = sorted(res.result.names)
            lacks = sorted(set(self.started) - set(self._names))
            if lacks:
                return self._refuse(f'it has no parameter {", ".join(lacks[:4])}')
        elif self._step == 1:
            # the service answers nothing at all for a request that holds a
            # declared but unset parameter (such as an empty array): leave those out
            self._set = [n for n, t in zip(self._names, res.types) if t != ParameterType.PARAMETER_NOT_SET]
        else:
            got = dict(zip(self._set, (parameter_value_to_python(v) for v in res.values)))
            other = sorted(k for k, v in self._fixed.items() if got.get(k) != v)
            if other:
                return self._refuse(f'read-only {", ".join(other[:4])} not as the run started it')
            self.values = {n: got.get(n) for n in self._names}
            return True
        self._step += 1
        self._wait = self._retry
        self._send()
        return False


class RecorderNode(UamanNode):
    """See the module docstring."""

    DELIVERS = False  # it is the reader the others wait for

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder', **kwargs)
        p = ParameterSet(self, RECORDER).values
        check_sections(self, self.param_docs)  # before the bag is created
        try:
            self.run_section = json.loads(p['run']) if p['run'] else {}
        except json.JSONDecodeError as exc:
            raise ValueError(f'run must be JSON: {exc}') from None
        self.p = p
        path = Path(p['bag'] or time.strftime('bag_%Y%m%d-%H%M%S'))
        self.writer = BagWriter(path, storage=p['storage'], flush_period=p['flush_period'], keep_going=True)
        self.names = {role: self.resolve_topic_name(role) for role in TOPICS}
        self.t_start = time.monotonic()
        self.cpu_start = time.process_time()
        self.last_message = self.t_start
        self.config: dict | None = None
        self.controller = p['controller'] or 'controller'
        skip = ('controller', self.controller) if p['external'] else ()
        nodes = [n for n in (v.strip() for v in p['nodes'].split(',')) if n and n not in skip]
        self._fetch = [_Parameters(self, n, started=_section(self.param_docs, n)) for n in nodes]
        # an external controller's parameters: taken when it offers them, never waited for
        self._external = _Parameters(self, self.controller) if p['external'] else None
        self._config_pub = self.create_publisher(String, CONFIG_TOPIC, CONFIG_QOS)
        self._subs: dict[str, Any] = {}
        self._pins: dict[str, StreamPin] = {}
        self.stray_spans: dict[str, list[list[int]]] = {}
        self.stray_counts: dict[str, int] = {}
        # spans taken while the only other endpoint was not named yet: the owner's or a stray's,
        # decided once the graph names it (settle_pending)
        self.pending_spans: dict[str, list[list[int]]] = {}
        self.pending_counts: dict[str, int] = {}
        self._in_span: dict[str, bool | None] = {}  # role -> in a pending (True) or stray (False) span
        for role in TOPICS:
            if role != 'state':
                self._subscribe(role)
        self._timer = self.create_timer(0.05, self._on_timer)
        self.get_logger().info(f"recording to {path} ({p['storage']}); fetching the parameters of "
                               f"{[f.name for f in self._fetch]}")

    def _subscribe(self, role: str) -> None:
        topic = self.names[role]
        self._subs[role] = self.create_subscription(
            _CLASSES[TOPICS[role]], role, functools.partial(self._on_message, role, topic),
            subscription_qos(role), raw=True)

    def _unmatchable_torque(self) -> str:
        """Why the controller's torque publishers cannot match the recorder ('' if one may or none is).

        A publisher of another type, or with a QoS incompatible with the
        recorder's (BEST_EFFORT against RELIABLE), never matches: waiting for it
        only delays the run. Only the controller's count (a stray's does not
        end the wait for the controller's), once the graph names them.
        """
        why = []
        for info in self.get_publishers_info_by_topic(self.names['torque']):
            if info.node_name != self.controller:
                continue
            cannot = cannot_match(info, type_name=TOPICS['torque'], reader=subscription_qos('torque'))
            if not cannot:
                return ''
            why.append(f"{info.node_name}: type {cannot['type']}" if 'type' in cannot
                       else f"{info.node_name}: {cannot['qos']}")
        return '; '.join(why)

    # -- messages -------------------------------------------------------------------
    def _on_message(self, role: str, topic: str, raw: bytes) -> None:
        now = time.time_ns()
        if not self.writer.has_topic(topic):
            offered = [_offered(i.qos_profile) for i in self.get_publishers_info_by_topic(topic)]
            self.writer.add_topic(topic, TOPICS[role], offered_qos=offered)
        self.writer.write(topic, now, raw)
        self.last_message = time.monotonic()
        if role in OWNERS:
            self._mark(role, topic, now)

    def _pin(self, role: str) -> StreamPin:
        """Return the pin of ``role``, made at its subscription (torque: once the torque_source is known)."""
        pin = self._pins.get(role)
        if pin is None:
            plant = (self.config or {}).get('nodes', {}).get('plant') or {}
            controller = plant.get('torque_source') or self.controller
            owner = tuple(controller if n == 'controller' else n for n in OWNERS[role])
            pin = self._pins[role] = StreamPin(self, self._subs[role], owner=owner)
            pin.check()
        return pin

    def _mark(self, role: str, topic: str, now: int) -> None:
        """Extend the span of stray-time messages of ``role`` (receive time ``now``, ns) or close it."""
        pin = self._pin(role)
        if pin.admit(self.last_message) or pin.owner_left(self.last_message):
            # taken, or the owner's queued last messages after it left (no stray there)
            self._in_span[role] = None
            return
        pending = pin.unidentified()  # refused only for a node name not known yet
        spans = (self.pending_spans if pending else self.stray_spans).setdefault(role, [])
        if self._in_span.get(role) is pending:
            spans[-1][1] = now
        else:
            spans.append([now, now])
            self._in_span[role] = pending
        counts = self.pending_counts if pending else self.stray_counts
        counts[topic] = counts.get(topic, 0) + 1

    def settle_pending(self, *, closing: bool = False) -> None:
        """Decide the spans taken before an endpoint was named, once the graph names it.

        The owner's (its endpoint pinned, no stray left): they are the run's, dropped from the
        marks; a stray's (or still unnamed at ``closing``): marked as any stray's.
        """
        for role in list(self.pending_spans):
            pin = self._pins.get(role)
            if pin is not None and pin.unidentified() and not closing:
                continue
            spans = self.pending_spans.pop(role)
            topic = self.names[role]
            count = self.pending_counts.pop(topic, 0)
            if self._in_span.get(role) is True:
                self._in_span[role] = None
            if pin is not None and pin.pinned and not pin.strays:
                self.get_logger().info(f'{topic}: the {count} messages taken before its endpoint was named '
                                       f'are {pin.owner!r}\'s: the run\'s')
                continue
            self.stray_spans[role] = sorted(self.stray_spans.get(role, []) + spans)
            self.stray_counts[topic] = self.stray_counts.get(topic, 0) + count

    def _on_timer(self) -> None:
        if self.config is None:
            for f in self._fetch:
                if f.values is None and f.poll():
                    again = f' (asked again {f.resent} times: no answer within the wait)' if f.resent else ''
                    values = cast(dict, f.values)  # poll() filled them
                    self.get_logger().info(f'{len(values)} parameters of {f.name} after '
                                           f'{time.monotonic() - self.t_start:.2f} s{again}')
            # and the controller's torque writer matched: the plant starts once this takes state,
            # and a torque sent before the match would be missing from the bag (no wait for
            # writers that can never match)
            matched = self._subs['torque'].get_publisher_count() > 0
            unmatchable = '' if matched else self._unmatchable_torque()
            ready = all(f.values is not None for f in self._fetch) and (matched or bool(unmatchable))
            if ready or time.monotonic() - self.t_start > self.p['config_timeout']:
                if unmatchable:
                    self.get_logger().warn(f'no torque publisher can match the recorder ({unmatchable}): '
                                           f'their torques are not in the bag; taking state')
                elif not matched:
                    self.get_logger().warn(f"no torque publisher matched within config_timeout = "
                                           f"{self.p['config_timeout']:g} s; taking state all the same")
                self._write_config()
                self._subscribe('state')
                for role in OWNERS:  # before the plant starts: the owners are the endpoints seen first
                    self._pin(role)
                self.get_logger().info(f'configuration written after '
                                       f'{time.monotonic() - self.t_start:.2f} s; subscribed to state')
        ext = self._external
        if ext is not None and ext.values is None and ext.poll():
            values = cast(dict, ext.values)  # poll() filled them
            self.get_logger().info(f'{len(values)} parameters of the external controller {ext.name} '
                                   f'after {time.monotonic() - self.t_start:.2f} s')
            if self.config is not None:
                self._write_config()  # again, with them: the bag's last configuration is the one read
        for pin in self._pins.values():
            pin.poll()  # the order in which endpoints appear, also while a stream is silent
        if self.pending_spans:
            self.settle_pending()
        self.writer.maybe_flush(time.time_ns())
        if self.writer.error and not self.done:  # (disk full): say why, and end the recording
            self.get_logger().error(f'{self.writer.error}; the recording stops')
            self.done = True

    # -- the configuration ------------------------------------------------------------
    def _write_config(self) -> None:
        missing = [f.name for f in self._fetch if f.values is None]
        if missing:
            self.get_logger().warn(f'no parameters from {missing}; the bag will not hold them')
        self.config = {
            'uaman_version': versions().get('uaman'), 'versions': versions(),
            'created': time.strftime('%Y-%m-%dT%H:%M:%S%z'), 'source': self.p['source'],
            'run': self.run_section, 'topics': self.names,
            'nodes': {f.name: f.values for f in self._fetch if f.values is not None},
            'missing_nodes': missing,
            # where the values came from, when not the node's own services (a stray answered)
            'parameters_from': {f.name: f.source for f in self._fetch if f.refused},
            'controller': f'external {self.controller}' if self._external is not None else 'uaman',
            'recorder': {k: self.p[k] for k in ('bag', 'storage', 'flush_period', 'config_timeout')}}
        if self._external is not None:
            self.config['external_controller'] = {
                'node': self.controller, 'command': self.p['controller_command'],
                'parameters': self._external.values}  # None: none offered (yet)
        msg = String(data=json.dumps(self.config, sort_keys=True))
        self._config_pub.publish(msg)
        if not self.writer.has_topic(CONFIG_TOPIC):
            self.writer.add_topic(CONFIG_TOPIC, 'std_msgs/msg/String', offered_qos=[_offered(CONFIG_QOS)])
        self.writer.write(CONFIG_TOPIC, time.time_ns(), serialize_message(msg))
        self.writer.flush(time.time_ns())
        self.writer.set_custom_data('uaman.config', msg.data)
        self.writer.set_custom_data('uaman.version', str(self.config['uaman_version']))

    # -- shutdown -------------------------------------------------------------------
    def stats(self) -> dict:
        """Return the recorder's statistics: bag, storage, messages, CPU and strays."""
        wall = time.monotonic() - self.t_start
        return {'bag': str(self.writer.path), 'storage': self.writer.storage,
                'counts': dict(self.writer.counts), 'messages': sum(self.writer.counts.values()),
                'stray_messages': dict(self.stray_counts),
                'missing_nodes': (self.config or {}).get('missing_nodes'), 'wall_time_s': wall,
                'write_error': self.writer.error,
                'cpu_percent': 100.0 * (time.process_time() - self.cpu_start) / wall if wall > 0 else None}

    def drain(self, executor: Executor, stops: Sequence[int]) -> None:
        """Take messages until none came for 0.3 s (at most 5 s; a second signal cuts it short)."""
        deadline = time.monotonic() + 5.0
        while (rclpy.ok() and len(stops) < 2 and time.monotonic() < deadline
               and time.monotonic() - self.last_message < 0.3):
            executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        """Write what is missing (configuration, stray spans) and close the bag, once."""
        if self.writer.closed:
            return
        if self.config is None:
            self._write_config()
        self.settle_pending(closing=True)
        if self.stray_spans:
            self.writer.set_custom_data(STRAYS_KEY, json.dumps(self.stray_spans))
            self.get_logger().warn('messages taken while another endpoint published: ' + ', '.join(
                f'{t} {n}' for t, n in self.stray_counts.items()) + ' (uaman analyze leaves them out)')
        self.writer.close()
        if self.writer.error:
            self.get_logger().error(f'{self.writer.error} ({self.writer.dropped} messages not written)')
        s = self.stats()
        if self.p['stats_file']:
            try:
                Path(self.p['stats_file']).write_text(json.dumps(s, indent=2))
            except OSError as exc:
                self.get_logger().error(f"{self.p['stats_file']}: cannot write the statistics: "
                                        f'{os_cause(exc)}')
        self.get_logger().info(f"closed {s['bag']}: {s['messages']} messages "
                               + ', '.join(f'{t} {n}' for t, n in s['counts'].items()))


def main(args: list[str] | None = None) -> int:
    """Record until SIGINT or SIGTERM, drain, close the bag. Exit code 2 on a bad parameter."""
    return run_nodes([RecorderNode], args)


if __name__ == '__main__':
    sys.exit(main())
