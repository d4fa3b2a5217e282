"""The Foxglove view of a run, free of ROS: channels, scene, decimation, parameters, server.

What the ``view`` node (uaman_ros.view_node) and ``uaman view BAG``
(uaman_tools.view_bag) serve over the Foxglove WebSocket protocol
(foxglove-sdk). Channels (topic: schema, encoding), each message logged with
the sample's time (the state's stamp, ns of the run's clock: sim time in
lockstep):

- ``/uaman/scene``: foxglove.SceneUpdate (protobuf): entity ``arm`` (links,
  joints), ``reference`` (the ghost at q_r of the same stamp; deleted while
  none matches), ``torque`` (an arrow along the actuated joint's rotation
  axis, length ``TORQUE_SCALE`` m per N m, red when negative) and ``label``;
  at most ``scene_rate`` per simulated second.
- ``/uaman/tf``: foxglove.FrameTransforms (protobuf): ``world`` -> ``link1``
  -> ``link2`` for the arm and ``world`` -> ``reference_link1`` ->
  ``reference_link2`` for the ghost, with the scene.
- ``/uaman/state`` {t, q, dq}, ``/uaman/reference`` {t, q_r, dq_r},
  ``/uaman/error`` {t, e, de} (e = q - q_r), ``/uaman/torque`` {t, u,
  switching}: JSON with a JSON schema, at most ``plot_rate`` per simulated
  second. t in s; angles in rad, rates in rad/s, torques in N m; u is the
  torque applied on the actuated joint over the step that ended at t (the
  state's effort), switching the first switching term the view received after
  that state and before the next one (in lockstep the controller's answer to
  it; null when the answer reached the view before its state did).
- ``/uaman/diagnostics`` {t, name, level, message, values}: every
  /diagnostics status of the run's nodes (level OK, WARN, ERROR or STALE).

Logging never waits for a client: ``Sink`` hands the messages to a thread of
its own through a bounded queue (the oldest dropped and counted when it is
full), and the server keeps at most ``backlog`` messages per client,
dropping the oldest for a client that does not read.
"""

from __future__ import annotations

import difflib
import math
import threading
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from uaman_config.params import NODES, Param
from uaman_sim.kinematics import chain, to_world
from uaman_sim.model import MODELS

__all__ = ['CHANNELS', 'TORQUE_SCALE', 'Channels', 'Decimator', 'Frame', 'ParameterGate', 'Sink',
           'arm_transforms', 'run_time_parameters', 'scene_points', 'start_server', 'torque_arrow']

TORQUE_SCALE = 0.25
"""Length of the torque arrow per N m of torque (m)."""

CHANNELS = ('/uaman/scene', '/uaman/tf', '/uaman/state', '/uaman/reference', '/uaman/error',
            '/uaman/torque', '/uaman/diagnostics')
"""Every topic the view advertises."""


def _vector_schema(title: str, fields: dict[str, str]) -> dict:
    props: dict[str, Any] = {'t': {'type': 'number', 'description': 'sample time (s)'}}
    for name, what in fields.items():
        if name in ('u', 'switching'):
            props[name] = {'type': ['number', 'null'], 'description': what}
        else:
            props[name] = {'type': 'array', 'items': {'type': 'number'}, 'minItems': 2, 'maxItems': 2,
                           'description': what}
    return {'title': title, 'type': 'object', 'properties': props, 'required': list(props)}


SCHEMAS: dict[str, dict] = {
    '/uaman/state': _vector_schema('uaman.State', {'q': 'joint angles (rad)', 'dq': 'joint rates (rad/s)'}),
    '/uaman/reference': _vector_schema('uaman.Reference', {'q_r': 'reference angles (rad)',
                                                           'dq_r': 'reference rates (rad/s)'}),
    '/uaman/error': _vector_schema('uaman.Error', {'e': 'q - q_r (rad)', 'de': 'dq - dq_r (rad/s)'}),
    '/uaman/torque': _vector_schema('uaman.Torque', {
        'u': 'torque applied on the actuated joint over the step that ended at t (N m)',
        'switching': "the controller's switching term answering this state (N m)"}),
    '/uaman/diagnostics': {
        'title': 'uaman.Diagnostics', 'type': 'object',
        'properties': {'t': {'type': 'number'}, 'name': {'type': 'string'},
                       'level': {'type': 'string', 'enum': ['OK', 'WARN', 'ERROR', 'STALE']},
                       'message': {'type': 'string'},
                       'values': {'type': 'object', 'additionalProperties': {'type': 'string'}}},
        'required': ['t', 'name', 'level', 'message', 'values']},
}
"""The JSON schema of each JSON channel."""


@dataclass(frozen=True)
class Frame:
    """One sample of the run as the view shows it.

    Attributes:
        t_ns: the state's stamp (ns of the run's clock).
        x: the state (q1, q2, dq1, dq2) (rad, rad/s), shape (4,).
        r: the reference of the same stamp (rad, rad/s), shape (4,), or None.
        u: torque applied on the actuated joint over the step that ended at t (N m).
        switching: the controller's switching term answering this state (N m), or None.
        scene: whether this frame also draws the scene.
        plot: whether this frame goes to the plot channels.
    """

    t_ns: int
    x: tuple[float, ...]
    r: tuple[float, ...] | None
    u: float
    switching: float | None
    scene: bool
    plot: bool


class Decimator:
    """Passes at most one sample per ``period_ns`` of the samples' own clock.

    A sample is due when its stamp reaches the next multiple of the period
    after the last due one; a stamp that goes back (the next run) starts over.
    """

    def __init__(self, rate_hz: float) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f'a decimation rate must be > 0 Hz, got {rate_hz}')
        self.period_ns = max(int(round(1e9 / rate_hz)), 1)
        self._next: int | None = None

    def due(self, t_ns: int) -> bool:
        """Whether the sample at ``t_ns`` is passed (and, if so, advance)."""
        if self._next is not None and t_ns < self._next - self.period_ns:
            self._next = None  # stamps went back: a new run
        if self._next is None or t_ns >= self._next:
            self._next = (t_ns // self.period_ns + 1) * self.period_ns
            return True
        return False


def scene_points(q: Sequence[float], *, model: str, lengths: tuple[float, float]) -> np.ndarray:
    """Return base, elbow and tip of the arm at ``q`` in the world frame (m), shape (3, 3)."""
    return to_world(chain(np.asarray(q[:2], dtype=float), model=model, lengths=lengths), model=model)


_AXES = {'acrobot': np.array([0.0, 1.0, 0.0]), 'planar': np.array([0.0, 0.0, 1.0])}
"""The world axis about which the joint angles turn positively, per model."""


def _about(axis: np.ndarray, angle: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation by ``angle`` (rad) about a unit ``axis``."""
    s = math.sin(angle / 2.0)
    return (float(axis[0] * s), float(axis[1] * s), float(axis[2] * s), math.cos(angle / 2.0))


def arm_transforms(q: Sequence[float], *, model: str, lengths: tuple[float, float],
                   prefix: str = '') -> list[tuple[str, str, tuple[float, float, float],
                                                   tuple[float, float, float, float]]]:
    """Return the joint frames at ``q``: (parent, child, translation (m), rotation (x, y, z, w)).

    ``world`` -> ``{prefix}link1`` at the base turned by q1 about the joint
    axis, -> ``{prefix}link2`` at the elbow (l1 along link 1) turned by q2.
    Link 1 lies along the frame's +z (Acrobot) or +x (planar); link 2 along
    -z (Acrobot: q2 = pi is the straight arm) or +x (planar).
    """
    axis = _AXES[model]
    along = (0.0, 0.0, lengths[0]) if model == 'acrobot' else (lengths[0], 0.0, 0.0)
    return [('world', f'{prefix}link1', (0.0, 0.0, 0.0), _about(axis, float(q[0]))),
            (f'{prefix}link1', f'{prefix}link2', along, _about(axis, float(q[1])))]


def torque_arrow(x: Sequence[float], u: float, *, model: str, lengths: tuple[float, float]
                 ) -> tuple[np.ndarray, np.ndarray, float, tuple[float, float, float, float]]:
    """Return the torque arrow at state ``x``: origin (m), direction, length (m), orientation.

    The arrow starts at the actuated joint and points along its rotation axis
    (the right-hand rule: +axis for u >= 0, -axis for u < 0), ``TORQUE_SCALE``
    m per N m long; the orientation (x, y, z, w) turns the arrow's own +x onto
    that direction.
    """
    origin = scene_points(x, model=model, lengths=lengths)[MODELS[model].actuated]
    direction = _AXES[model] * (1.0 if u >= 0.0 else -1.0)
    return origin, direction, abs(u) * TORQUE_SCALE, _rotation_x_to(direction)


def run_time_parameters(table: Sequence[Param] = NODES['controller']) -> dict[str, Param]:
    """Return the parameters a node accepts at run time (not read-only), by name."""
    return {p.name: p for p in table if not p.read_only}


NOT_SERVED = ('use_sim_time', 'start_type_description_service')
"""Parameters every rclpy node declares, never served (use_sim_time is refused at run time)."""


class ParameterGate:
    """Which parameters the view serves, and what it refuses before asking the node.

    Names are ``/<node>.<parameter>`` (as foxglove_bridge names ROS 2
    parameters). Served: ``node``'s run-time parameters of the table that it
    declares, and any other parameter it declares (an external controller's
    own gains), except NOT_SERVED, ``qos_overrides.*`` and the table's
    read-only ones. A set of anything else, or of a value of the wrong kind,
    is refused here with the reason; ranges, choices and combinations are the
    node's own validation (its on-set callback, as for ``ros2 param set``).
    """

    def __init__(self, node: str = 'controller', table: Sequence[Param] = NODES['controller']) -> None:
        self.node = node.lstrip('/')
        self.params = run_time_parameters(table)
        self._all = {p.name: p for p in table}

    def full_name(self, name: str) -> str:
        """``/<node>.<name>``."""
        return f'/{self.node}.{name}'

    def split(self, full: str) -> tuple[str, str]:
        """(node, parameter) of ``/node.parameter`` (node '' when there is no dot)."""
        head, dot, tail = full.lstrip('/').partition('.')
        return (head, tail) if dot else ('', head)

    def serves(self, name: str) -> bool:
        """Whether a parameter of this name, when the node declares it, is served."""
        return not (name in NOT_SERVED or name.startswith('qos_overrides.')
                    or (name in self._all and name not in self.params))

    def check(self, full: str, value: Any, *, declared: Mapping[str, Any] | None = None
              ) -> tuple[str, Any] | str:
        """Return (parameter, value as the node declares it), or the refusal's reason (a str).

        ``declared``: the served parameters the node declares, with their values (None: not
        known yet, then the table's run-time parameters only); a parameter outside the table
        takes the kind of its value there.
        """
        node, name = self.split(full)
        if node != self.node:
            other = f'/{node}' if node else 'a name without a node'
            return (f'{full}: only /{self.node} parameters can be set from the view '
                    f'(names /{self.node}.<parameter>), not {other}')
        if value is None:
            return f'{full}: no value given'
        p = self.params.get(name)
        if p is not None and declared is not None and name not in declared:
            return f'{full}: /{self.node} does not declare {name!r}'
        if p is None and not (declared is not None and name in declared and self.serves(name)):
            if name in self._all:
                return f'{full}: read-only at run time (set it in the config file before the run)'
            close = difflib.get_close_matches(name, sorted({*self.params, *(declared or ())}), n=1)
            return (f'{full}: /{self.node} has no run-time parameter {name!r}'
                    + (f" (did you mean {close[0]!r}?)" if close else ''))
        try:
            return name, (_as_kind(p, value) if p is not None else _as_held(value, (declared or {})[name]))
        except ValueError as exc:
            return f'{full}: {exc}'


def _as_kind(p: Param, value: Any) -> Any:
    """Return the value as the parameter's kind (an integer for a double made that double).

    Ranges and choices are the node's to check (its reason goes back to the client).
    """
    kind = p.kind
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    elif kind is list and isinstance(value, (list, tuple)):
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ValueError(f'{p.name} must be a list of numbers, got {value!r}')
        value = [float(v) for v in value]
    if kind is not list and not isinstance(value, kind) or (kind is float and isinstance(value, bool)):
        raise ValueError(f'{p.name} must be a {kind.__name__}, got {type(value).__name__} {value!r}')
    return value


def _as_held(value: Any, held: Any) -> Any:
    """Return the value as the kind of the one the node holds (a parameter outside the table).

    JSON has no 2.0: an integer for a double, or in a list of doubles, becomes that double.
    Any other mismatch is the node's to refuse (rclpy refuses another type, with its reason).
    """
    def number(v: Any) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    if isinstance(held, float) and number(value):
        return float(value)
    if isinstance(held, (list, tuple)) and held and all(isinstance(v, float) for v in held) \
            and isinstance(value, (list, tuple)) and all(number(v) for v in value):
        return [float(v) for v in value]
    return value


def to_foxglove(name: str, value: Any):
    """Return a foxglove.Parameter of a ROS parameter's value (floats keep their type on the wire)."""
    from foxglove import Parameter, ParameterType
    if isinstance(value, float):
        return Parameter(name, value=value, type=ParameterType.Float64)
    if isinstance(value, (list, tuple)) and all(isinstance(v, float) for v in value):
        return Parameter(name, value=list(value), type=ParameterType.Float64Array)
    return Parameter(name, value=value)


class Channels:
    """The view's channels on a foxglove Context, and how a Frame or a diagnostics status is logged.

    ``model``, ``lengths`` (m), ``frame_id`` and ``ghost_alpha`` say how the
    arm is drawn (as the markers node draws it).
    """

    def __init__(self, context, *, model: str, lengths: tuple[float, float], frame_id: str = 'world',
                 ghost_alpha: float = 0.35) -> None:
        from foxglove import Channel
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

        self.model = model
        self.lengths = lengths
        self.frame_id = frame_id
        self.ghost_alpha = ghost_alpha
        self.scene = SceneUpdateChannel('/uaman/scene', context=context)
        self.tf = FrameTransformsChannel('/uaman/tf', context=context)
        self.json = {topic: Channel(topic, schema=schema, context=context)
                     for topic, schema in SCHEMAS.items()}
        self.logged = 0

    def log_frame(self, f: Frame) -> None:
        """Log one frame on its channels (scene and/or plots), stamped f.t_ns."""
        t = f.t_ns * 1e-9
        if f.plot:
            x, r = f.x, f.r
            self.json['/uaman/state'].log({'t': t, 'q': list(x[:2]), 'dq': list(x[2:4])}, log_time=f.t_ns)
            if r is not None:
                self.json['/uaman/reference'].log({'t': t, 'q_r': list(r[:2]), 'dq_r': list(r[2:4])},
                                                  log_time=f.t_ns)
                self.json['/uaman/error'].log({'t': t, 'e': [x[0] - r[0], x[1] - r[1]],
                                               'de': [x[2] - r[2], x[3] - r[3]]}, log_time=f.t_ns)
            self.json['/uaman/torque'].log({'t': t, 'u': _finite(f.u), 'switching': _finite(f.switching)},
                                           log_time=f.t_ns)
        if f.scene:
            self.scene.log(self._scene(f), log_time=f.t_ns)
            self.tf.log(self._transforms(f), log_time=f.t_ns)
        self.logged += 1

    def log_diagnostics(self, t_ns: int, statuses: Sequence[dict]) -> None:
        """Log /diagnostics statuses ({name, level, message, values}) at the run's time t_ns."""
        for st in statuses:
            self.json['/uaman/diagnostics'].log({'t': t_ns * 1e-9, **st}, log_time=t_ns)

    def _scene(self, f: Frame):
        from foxglove.messages import (ArrowPrimitive, Color, LinePrimitive, Point3, Pose, Quaternion,
                                       SceneEntity, SceneEntityDeletion, SceneUpdate, SpherePrimitive,
                                       TextPrimitive, Timestamp, Vector3)
        stamp = Timestamp(sec=f.t_ns // 1_000_000_000, nsec=f.t_ns % 1_000_000_000)
        reach = self.lengths[0] + self.lengths[1]
        width = 0.03 * reach

        def entity(id_: str, q: Sequence[float], rgb: tuple[float, float, float], alpha: float):
            pts = scene_points(q, model=self.model, lengths=self.lengths)
            colour = Color(r=rgb[0], g=rgb[1], b=rgb[2], a=alpha)
            line = LinePrimitive(points=[Point3(x=p[0], y=p[1], z=p[2]) for p in pts], thickness=width,
                                 color=colour)
            joints = [SpherePrimitive(pose=Pose(position=Vector3(x=p[0], y=p[1], z=p[2]),
                                                orientation=Quaternion(w=1.0)),
                                      size=Vector3(x=2.5 * width, y=2.5 * width, z=2.5 * width),
                                      color=(Color(r=0.15, g=0.15, b=0.15, a=alpha) if id_ == 'arm'
                                             else colour))
                      for p in pts]
            return SceneEntity(timestamp=stamp, frame_id=self.frame_id, id=id_, lines=[line], spheres=joints)

        entities = [entity('arm', f.x, (0.12, 0.47, 0.71), 1.0)]
        deletions = []
        if f.r is not None:
            entities.append(entity('reference', f.r, (1.0, 0.5, 0.05), self.ghost_alpha))
        else:
            deletions.append(SceneEntityDeletion(timestamp=stamp, id='reference'))
        u = f.u if math.isfinite(f.u) else 0.0
        joint, _, length, x_to = torque_arrow(f.x, u, model=self.model, lengths=self.lengths)
        red = u < 0.0
        arrow = ArrowPrimitive(pose=Pose(position=Vector3(x=joint[0], y=joint[1], z=joint[2]),
                                         orientation=Quaternion(x=x_to[0], y=x_to[1], z=x_to[2],
                                                                w=x_to[3])),
                               shaft_length=length, shaft_diameter=0.5 * width,
                               head_length=1.5 * width if u else 0.0, head_diameter=1.2 * width,
                               color=Color(r=0.85 if red else 0.2, g=0.2 if red else 0.7, b=0.2, a=1.0))
        entities.append(SceneEntity(timestamp=stamp, frame_id=self.frame_id, id='torque', arrows=[arrow]))
        high = (0.0, 0.0, 1.15 * reach) if self.model == 'acrobot' else (0.0, 0.3 * reach, 0.3 * reach)
        text = TextPrimitive(pose=Pose(position=Vector3(x=high[0], y=high[1], z=high[2]),
                                       orientation=Quaternion(w=1.0)),
                             billboard=True, font_size=0.08 * reach,
                             color=Color(r=0.95, g=0.95, b=0.95, a=1.0),
                             text=f't = {f.t_ns * 1e-9:.3f} s, u = {u:+.3f} N m')
        entities.append(SceneEntity(timestamp=stamp, frame_id=self.frame_id, id='label', texts=[text]))
        return SceneUpdate(deletions=deletions, entities=entities)

    def _transforms(self, f: Frame):
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3
        stamp = Timestamp(sec=f.t_ns // 1_000_000_000, nsec=f.t_ns % 1_000_000_000)
        rows = arm_transforms(f.x, model=self.model, lengths=self.lengths)
        if f.r is not None:
            rows += arm_transforms(f.r, model=self.model, lengths=self.lengths, prefix='reference_')
        return FrameTransforms(transforms=[
            FrameTransform(timestamp=stamp, parent_frame_id=self.frame_id if p == 'world' else p,
                           child_frame_id=c, translation=Vector3(x=t[0], y=t[1], z=t[2]),
                           rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
            for p, c, t, q in rows])


def _rotation_x_to(axis: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) turning +x onto the unit ``axis`` (one of +-y, +-z)."""
    x = np.array([1.0, 0.0, 0.0])
    turn = np.cross(x, axis)
    return _about(turn / np.linalg.norm(turn), math.acos(float(np.clip(x @ axis, -1.0, 1.0))))


def _finite(v: float | None) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


class Sink:
    """Runs ``log(item)`` on a thread of its own, so that the caller never waits for it.

    ``put`` appends to a queue of at most ``limit`` items and returns at once;
    when the queue is full the oldest item is dropped (counted in ``dropped``).
    ``log`` raising is counted in ``errors`` (the first message kept in
    ``error``) and the thread goes on.
    """

    def __init__(self, log: Callable[[Any], None], *, limit: int = 1000) -> None:
        self._log = log
        self._queue: deque = deque()
        self._limit = limit
        self._wake = threading.Condition()
        self._closed = False
        self.dropped = 0
        self.done = 0
        self.errors = 0
        self.error = ''
        self._thread = threading.Thread(target=self._run, name='uaman-view-sink', daemon=True)
        self._thread.start()

    def put(self, item: Any) -> None:
        """Queue ``item`` (dropping the oldest when full); never blocks on the logging."""
        with self._wake:
            if len(self._queue) >= self._limit:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(item)
            self._wake.notify()

    def _run(self) -> None:
        while True:
            with self._wake:
                while not self._queue and not self._closed:
                    self._wake.wait()
                if not self._queue:
                    return
                item = self._queue.popleft()
            try:
                self._log(item)
                self.done += 1
            except Exception as exc:  # a broken message must not end the view
                self.errors += 1
                self.error = self.error or f'{type(exc).__name__}: {exc}'

    def close(self, timeout: float = 2.0) -> None:
        """Log what is queued (at most ``timeout`` s), then end the thread."""
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._thread.join(timeout)


def start_server(*, host: str, port: int, listener=None, parameters: bool = True, time: bool = False,
                 backlog: int = 1024, context=None, playback_range: tuple[int, int] | None = None,
                 name: str = 'uaman'):
    """Start the Foxglove WebSocket server; RuntimeError with one line when it cannot (a port in use).

    ``parameters``: offer the Parameters capability; ``time``: the Time capability (the run's
    clock broadcast); ``playback_range`` (ns): a bag's time range (PlaybackControl).
    """
    import foxglove
    from foxglove import Capability
    caps = ([Capability.Parameters] if parameters else []) + ([Capability.Time] if time else [])
    try:
        return foxglove.start_server(name=name, host=host, port=port, capabilities=caps,
                                     server_listener=listener, context=context, message_backlog_size=backlog,
                                     playback_time_range=playback_range)
    except Exception as exc:  # the SDK raises its own error type; its text names the cause
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if 'in use' in text.lower() or 'address' in text.lower():
            raise RuntimeError(f'cannot serve the view on {host}:{port}: the port is in use ({text}); '
                               'give another port (--view PORT) or stop what listens there') from None
        raise RuntimeError(f'cannot serve the view on {host}:{port}: {text}') from None


LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
"""diagnostic_msgs levels by number, as the bag's reader names them."""


def statuses_json(statuses) -> list[dict]:
    """diagnostic_msgs DiagnosticStatus objects (or the bag's dicts) as the /uaman/diagnostics fields."""
    out = []
    for st in statuses:
        if isinstance(st, dict):
            out.append({'name': str(st.get('name', '')), 'level': str(st.get('level', 'OK')),
                        'message': str(st.get('message', '')),
                        'values': {str(k): str(v) for k, v in (st.get('values') or {}).items()}})
        else:
            level = int.from_bytes(st.level, 'little') if isinstance(st.level, bytes) else int(st.level)
            out.append({'name': st.name, 'level': LEVELS.get(level, str(level)),
                        'message': st.message, 'values': {kv.key: kv.value for kv in st.values}})
    return out
