"""The view node: the run on a Foxglove WebSocket server, with the controller's parameters.

Subscribes to ``state``, ``reference``, ``switch_torque``, ``/diagnostics``
and ``/clock`` and serves them, decimated on the samples' own
clock, on the channels of uaman_ros.view (foxglove-sdk; ``host``:``port``,
default 127.0.0.1:8765). Not ``torque``: the torque shown is the one applied,
the state's effort, and every reader of a 1 kHz stream costs its publisher,
the loop. QoS: ``state``, ``switch_torque`` and
``/clock`` BEST_EFFORT, KEEP_LAST 100 (a display must never hold up the
loop's reliable publishers); ``reference`` as every reader of it
(QOS_REFERENCE); ``/diagnostics`` RELIABLE, KEEP_LAST 10; ``/parameter_events``
as rclpy's.

A due state waits for the controller's answer to it (the next
``switch_torque``), then goes, as a uaman_ros.view.Frame, to a thread of its
own that logs it (uaman_ros.view.Sink): the callbacks never wait for the
server, whose clients each have ``backlog`` messages of buffer.

Parameters (the protocol's Parameters capability): those that
``controller_name`` declares and uaman_ros.view.ParameterGate serves (the
parameter table's run-time controller parameters, and an external
controller's own), named ``/<controller_name>.<name>``. A get answers the
values the view holds (listed and fetched from the controller's parameter
services at start, kept by ``/parameter_events``); a set is refused with its
reason when it names another node, an unknown, undeclared or read-only
parameter or a value of the wrong kind; otherwise it goes to the
controller's SetParameters service, so that its own validation applies, and
a refusal's reason comes back to the clients as an error status, the old
value staying. Accepted changes reach the bag as any other
(``/parameter_events``, the controller's ``law_changes``).
"""

from __future__ import annotations

import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from foxglove.websocket import ServerListener
from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from uaman_config.params import MARKERS, SHARED, VIEW
from uaman_ros.messages import Diagnostics, ReferenceWindow
from uaman_ros.node import UamanNode
from uaman_ros.ros_common import JOINT_NAMES, QOS_REFERENCE, run_nodes, stamp_ns
from uaman_ros.ros_params import ParameterSet
from uaman_ros.wire import JointStateWire, read_float64
from uaman_ros.view import Channels, Decimator, Frame, ParameterGate, Sink, start_server, statuses_json, \
    to_foxglove
from uaman_sim.kinematics import link_lengths
from uaman_sim.model import MODELS

__all__ = ['QOS_VIEW', 'TABLE', 'ViewNode', 'main']

TABLE = SHARED + tuple(p for p in MARKERS if p.name != 'display_rate') + VIEW

QOS_VIEW = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
"""state, switch_torque, /clock: best effort, so that the view never holds up a publisher."""

REQUEST_TIMEOUT = 10.0
"""Seconds a client's get or set waits for the controller's parameter services."""


class _Listener(ServerListener):
    """The server's callbacks (called on the server's threads): parameters and clients."""

    def __init__(self, node: 'ViewNode') -> None:
        self.node = node

    def on_get_parameters(self, client, param_names: list[str], request_id: str | None = None) -> list:
        return self.node.get_for_client(param_names)

    def on_set_parameters(self, client, parameters: list, request_id: str | None = None) -> list:
        return self.node.set_for_client(parameters)

    def on_subscribe(self, client, channel) -> None:
        self.node.counts['subscriptions'] += 1

    def on_unsubscribe(self, client, channel) -> None:
        self.node.counts['unsubscriptions'] += 1


class ViewNode(UamanNode):
    """See the module docstring. Refuses to start (RuntimeError, one line) when the port is in use."""

    DELIVERS = False

    def __init__(self, **kwargs) -> None:
        super().__init__('view', **kwargs)
        import foxglove

        self.params = ParameterSet(self, TABLE)
        p = self.params.values
        self.model = p['model']
        self.names = JOINT_NAMES[self.model]
        self.actuated = MODELS[self.model].actuated
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.gate = ParameterGate(p['controller_name'])
        self.counts: Counter[str] = Counter()
        self.values: dict[str, Any] = {}  # the controller's run-time parameters, as it holds them
        self._values_lock = threading.Lock()
        self.references = ReferenceWindow()  # stamp (ns) -> q, q'
        self.pending: Frame | None = None  # a due state waiting for the controller's answer
        self.clock_ns = 0
        self.scene = Decimator(p['scene_rate'])
        self.plot = Decimator(p['plot_rate'])
        self.fox = foxglove.Context()
        self.channels = Channels(self.fox, model=self.model,
                                 lengths=link_lengths(self.model, lengths=p['link_lengths']),
                                 frame_id=p['frame_id'], ghost_alpha=p['ghost_alpha'])
        self.client = AsyncParameterClient(self, p['controller_name'])
        self.server = start_server(host=p['host'], port=p['port'], listener=_Listener(self), time=True,
                                   backlog=p['backlog'], context=self.fox)
        self.sink = Sink(self._log)
        self.diagnostics = Diagnostics(self, values=lambda: {
            **self.counts, 'logged': self.sink.done, 'dropped_before_logging': self.sink.dropped,
            'log_errors': self.sink.errors, 'port': self.server.port}) if p['diagnostics'] else None
        # raw bytes, read by uaman_ros.wire as the controller reads them: no rclpy message built
        self._wire = JointStateWire(self.names)
        self.create_subscription(JointState, 'state', self.on_state, QOS_VIEW, raw=True)
        self.create_subscription(JointState, 'reference', self.on_reference, QOS_REFERENCE, raw=True)
        self.create_subscription(Float64, 'switch_torque', self.on_switch, QOS_VIEW, raw=True)
        self.create_subscription(Clock, '/clock', self.on_clock, QOS_VIEW)
        self.create_subscription(DiagnosticArray, '/diagnostics', self.on_diagnostics, 10)
        self.create_subscription(ParameterEvent, '/parameter_events', self.on_parameter_event, 100)
        self.declared: set[str] | None = None  # the served parameters the controller declares
        self._fetch: Any = None  # the pending list_parameters or get_parameters future
        self._unanswered = False  # a client's get found no parameter services: later ones do not wait
        self._fetch_timer = self.create_timer(0.5, self._fetch_values)
        self.get_logger().info(
            f"serving the run on ws://{p['host']}:{self.server.port} (Foxglove WebSocket, "
            f"scene {p['scene_rate']:g} Hz, plots {p['plot_rate']:g} Hz of the run's clock; "
            f"parameters of /{self.gate.node})")

    # -- samples ------------------------------------------------------------------

    def _take(self, stream: str, raw: bytes):
        """(message, row) of a well-formed JointState (raw bytes), else None (counted)."""
        msg = self._wire.read(raw)
        got = self.rejected.take(stream, msg, names=self.names, dt_ns=self.dt_ns, last=-1)
        return None if got is None else (msg, got[1])

    def on_reference(self, raw: bytes) -> None:
        """Keep a reference sample (raw CDR) for the ghost and the errors."""
        got = self._take('reference', raw)
        if got is None:
            return
        msg, row = got
        self.references.keep(stamp_ns(msg), row[:4])

    def on_state(self, raw: bytes) -> None:
        """Take a state (raw CDR): log the channels and the scene when due."""
        got = self._take('state', raw)
        if got is None:
            return
        msg, row = got
        self.counts['states'] += 1
        t = stamp_ns(msg)
        self._flush()
        refs = self.references
        refs.drop_before(t)  # no longer needed
        if t > self.clock_ns or t < self.clock_ns - 10 * self.scene.period_ns:
            self.clock_ns = t
        scene, plot = self.scene.due(t), self.plot.due(t)
        if scene or plot:
            self.pending = Frame(t_ns=t, x=tuple(row[:4]), r=tuple(refs[t]) if t in refs else None,
                                 u=float(row[4 + self.actuated]), switching=None, scene=scene, plot=plot)

    def on_switch(self, raw: bytes) -> None:
        """Keep the switching term (raw CDR) for the next state."""
        if self.pending is not None:
            self.pending = replace(self.pending, switching=float(read_float64(raw)))
            self._flush(complete=False)

    def _flush(self, *, complete: bool = True) -> None:
        """Hand the pending frame to the sink: now (``complete``) or once the controller answered it."""
        f = self.pending
        if f is None or (not complete and f.switching is None):
            return
        self.pending = None
        self.sink.put(f)
        self.counts['frames'] += 1

    def on_clock(self, msg: Clock) -> None:
        """Note the run's clock (lockstep)."""
        self.clock_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        """Log the run's diagnostics on their channel."""
        self.sink.put(('diagnostics', self.clock_ns, statuses_json(msg.status)))

    def _log(self, item) -> None:
        """On the sink's thread: log a frame or a diagnostics array, broadcast the run's time."""
        if isinstance(item, Frame):
            self.channels.log_frame(item)
            if item.scene:
                self.server.broadcast_time(item.t_ns)
        else:
            self.channels.log_diagnostics(item[1], item[2])

    # -- parameters -----------------------------------------------------------------

    def _known(self) -> bool:
        """Whether the view knows which served parameters the controller declares, and their values."""
        return self.declared is not None and not self._missing()

    def _missing(self) -> list[str]:
        """Return the served parameters the controller declares whose value the view lacks."""
        with self._values_lock:
            return sorted((self.declared or set()) - self.values.keys())

    def _fetch_values(self) -> None:
        """Timer: list the controller's parameters, then get the served ones it declares."""
        if self._known():
            self.destroy_timer(self._fetch_timer)
            with self._values_lock:
                n, left = len(self.values), sorted(set(self.gate.params) - self.values.keys())
            self.get_logger().info(f'parameters of /{self.gate.node}: {n} served'
                                   + (f'; of the run-time ones not declared there: {", ".join(left)}'
                                      if left else ''))
            return
        if (self._fetch is None or self._fetch.done()) and self.client.services_are_ready():
            request, take = self._next_request()
            self._fetch = request()
            self._fetch.add_done_callback(lambda f: take(f.result()))

    def _next_request(self) -> tuple[Callable[[], Any], Callable[[Any], None]]:
        """Return (send, take) of the next parameter request: the list first, then the missing values."""
        if self.declared is None:
            return self.client.list_parameters, self._listed
        names = self._missing()
        return (lambda: self.client.get_parameters(names)), (lambda res: self._answered(names, res))

    def _listed(self, res) -> None:
        """Keep which served parameters a ListParameters answer names (the controller declares)."""
        if res is not None:
            with self._values_lock:
                served = {n for n in res.result.names if self.gate.serves(n)}
                self.declared = (self.declared or set()) | served

    def _answered(self, names: list[str], res) -> None:
        """Keep a GetParameters answer's values for ``names`` (empty: one was undeclared meanwhile)."""
        if res is None or len(res.values) != len(names):
            return
        with self._values_lock:
            for name, v in zip(names, res.values):
                self._keep(name, parameter_value_to_python(v), newer=False)  # an event may be newer

    def _keep(self, name: str, value: Any, *, newer: bool) -> bool:
        """Keep a served parameter's value (the values lock held); False when it cannot be served.

        A value the protocol cannot carry (not set, a byte array) leaves the parameter unserved.
        """
        if value is None or (isinstance(value, list) and any(isinstance(v, bytes) for v in value)):
            self._drop(name)
            return False
        if newer:
            self.values[name] = value
        else:
            self.values.setdefault(name, value)
        if self.declared is not None:
            self.declared.add(name)
        return True

    def _drop(self, name: str) -> None:
        """Serve a parameter no more (the values lock held): deleted, or not carried by the protocol."""
        self.values.pop(name, None)
        if self.declared is not None:
            self.declared.discard(name)

    def on_parameter_event(self, msg: ParameterEvent) -> None:
        """Forward a controller's parameter change to the clients."""
        if msg.node.lstrip('/') != self.gate.node:
            return
        changed = []
        with self._values_lock:
            for prm in list(msg.changed_parameters) + list(msg.new_parameters):
                value = parameter_value_to_python(prm.value)
                if self.gate.serves(prm.name) and self._keep(prm.name, value, newer=True):
                    changed.append(prm.name)
            for prm in msg.deleted_parameters:
                self._drop(prm.name)
            values = {n: self.values[n] for n in changed}
        if changed:
            self.server.publish_parameter_values([to_foxglove(self.gate.full_name(n), v)
                                                  for n, v in values.items()])

    def _call(self, request: Callable[[], Any], *, timeout: float = REQUEST_TIMEOUT):
        """Call a parameter service from a server thread (the executor completes it); None on timeout.

        Waits for the services first, and sends again a request unanswered after 1 s (Fast DDS
        drops a response whose reader has not matched yet; gets and sets of a value are
        idempotent).
        """
        end = time.monotonic() + timeout
        while not self.client.services_are_ready():
            if time.monotonic() > end:
                return None
            time.sleep(0.05)
        while time.monotonic() < end:
            future = request()
            done = threading.Event()
            future.add_done_callback(lambda _f: done.set())
            if done.wait(min(1.0, max(end - time.monotonic(), 0.01))):
                return future.result()
            future.cancel()
        return None

    def get_for_client(self, names: list[str]) -> list:
        """Return the served parameters (all when ``names`` is empty) as foxglove Parameters.

        The first get waits (up to REQUEST_TIMEOUT) for the controller's parameter
        services; once they did not come, a get answers at once with what the view holds.
        """
        self.counts['parameter_gets'] += 1
        end = time.monotonic() + (0.0 if self._unanswered else REQUEST_TIMEOUT)
        while not self._known() and time.monotonic() < end:
            request, take = self._next_request()
            take(self._call(request, timeout=max(end - time.monotonic(), 0.05)))
        if not self._known() and not self._unanswered:
            self._unanswered = True
            self.get_logger().warn(f'/{self.gate.node} did not answer for its parameters within '
                                   f'{REQUEST_TIMEOUT:g} s: the clients get what the view holds')
        elif self._known():
            self._unanswered = False
        with self._values_lock:
            values = {self.gate.full_name(name): value for name, value in self.values.items()}
        return [to_foxglove(full, value) for full, value in values.items() if not names or full in names]

    def set_for_client(self, parameters: list) -> list:
        """Set through the controller's SetParameters service; refusals as one error status."""
        from foxglove import Parameter as FoxParameter, StatusLevel
        refusals: list[str] = []
        accepted: list[tuple[str, str, Any]] = []
        with self._values_lock:
            declared = None if self.declared is None else {n: self.values.get(n) for n in self.declared}
        for prm in parameters:
            checked = self.gate.check(prm.name, prm.get_value(), declared=declared)
            if isinstance(checked, str):
                refusals.append(checked)
            else:
                accepted.append((prm.name, *checked))
        if accepted:
            res = self._call(lambda: self.client.set_parameters([Parameter(n, value=v)
                                                                 for _, n, v in accepted]))
            if res is None:
                refusals += [f'{full}: /{self.gate.node} did not answer within {REQUEST_TIMEOUT:g} s'
                             for full, _, _ in accepted]
            else:
                for (full, name, value), result in zip(accepted, res.results):
                    if result.successful:
                        self.counts['parameter_sets'] += 1
                        with self._values_lock:
                            self.values[name] = value
                        self.get_logger().info(f'{full} = {value!r} set from the view')
                    else:
                        refusals.append(f'{full} = {value!r} refused by /{self.gate.node}: {result.reason}')
        if refusals:
            self.counts['parameter_refusals'] += len(refusals)
            text = '; '.join(refusals)
            self.get_logger().warn(f'from the view: {text}')
            self.server.publish_status(text, StatusLevel.Error, id='uaman-parameters')
        with self._values_lock:
            values = dict(self.values)
        out = []
        for prm in parameters:
            node, name = self.gate.split(prm.name)
            if node == self.gate.node and name in values:
                out.append(to_foxglove(prm.name, values[name]))
            else:
                out.append(FoxParameter(prm.name))  # no value: nothing is published for it
        return out

    def close(self) -> None:
        """Stop the server and its logging thread."""
        self._flush()
        self.sink.close()
        if self.diagnostics is not None:
            self.diagnostics.publish()
        self.server.stop()
        counts = sorted({**self.counts, 'logged': self.sink.done, 'dropped_before_logging': self.sink.dropped,
                         **self.rejected.counts}.items())
        self.get_logger().info('; '.join(f'{k} {v}' for k, v in counts))


def main(args: list[str] | None = None) -> int:
    """Run the view node until Ctrl-C or SIGTERM; the exit code (2: refused, such as a port in use)."""
    return run_nodes([ViewNode], args)


if __name__ == '__main__':
    sys.exit(main())
