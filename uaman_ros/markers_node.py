"""The markers node: the arm as RViz and Foxglove draw it, without a URDF.

Subscribes to ``state`` and ``reference`` (sensor_msgs/JointState) and
publishes ``markers`` (visualization_msgs/MarkerArray) on a wall-clock
(steady) timer at ``display_rate`` Hz, whenever a state has arrived since the
last array: the two links and the joints of the arm at the latest state,
and a translucent "ghost" of the reference configuration q_r of the same
sample (the reference is streamed up to ``lookahead`` samples ahead of the
state, stamped with its sample time; the node keeps the samples from the
latest state's stamp on and takes the one whose stamp equals it).

Geometry: uaman_sim.kinematics (the same function ``uaman animate`` draws
with). The frame ``frame_id`` (default ``world``) has the base joint at its
origin; the Acrobot hangs in the x-z plane (z up, gravity -z, q1 from +z
towards +x), the planar arm lies in the x-y plane (q_a from +x towards +y).
Link lengths: ``link_lengths``, or 1 m each (lumped parameters hold none).

The array always holds five markers (ns, id): (arm, 0) LINE_STRIP base ->
elbow -> tip, (arm, 1) SPHERE_LIST of base, elbow and tip, (reference, 2)
and (reference, 3) the same for q_r with alpha ``ghost_alpha`` (action
DELETE while no reference sample matches the state), (label, 4)
TEXT_VIEW_FACING "t = ... s, u = ... N m" (the state's sample time and the
torque applied on the actuated joint over the last step). Header stamp: the
node's clock (sim time with use_sim_time); lifetime 0 (until replaced).
QoS: RELIABLE, KEEP_LAST 1, TRANSIENT_LOCAL, so a viewer that joins late
(or after the run) still gets the last picture.
"""

from __future__ import annotations

import math
import sys
from collections import Counter
from collections.abc import Sequence
from typing import Any

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from uaman_sim.kinematics import link_lengths
from uaman_sim.model import MODELS
from uaman_ros.messages import Diagnostics, ReferenceWindow
from uaman_config.params import MARKERS, SHARED
from uaman_ros.ros_common import JOINT_NAMES, QOS_REFERENCE, run_nodes, stamp_ns
from uaman_ros.node import UamanNode
from uaman_ros.ros_params import ParameterSet
from uaman_ros.view import scene_points

QOS_DISPLAY = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)

__all__ = ['MARKERS', 'MARKER_IDS', 'QOS_MARKERS', 'MarkersNode', 'arm_markers', 'main']


TABLE = SHARED + MARKERS

MARKER_IDS = {'arm_links': 0, 'arm_joints': 1, 'reference_links': 2, 'reference_joints': 3, 'label': 4}
"""id of each marker in the array (ids are unique across namespaces)."""

QOS_MARKERS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""markers: the latest picture, also for a viewer that subscribes later."""

_ARM = (0.12, 0.47, 0.71)
_JOINTS = (0.15, 0.15, 0.15)
_GHOST = (1.0, 0.5, 0.05)
_TEXT = (0.95, 0.95, 0.95)


def _color(rgb: tuple[float, float, float], alpha: float) -> ColorRGBA:
    return ColorRGBA(r=rgb[0], g=rgb[1], b=rgb[2], a=float(alpha))


def _marker(*, ns: str, name: str, kind: int, frame_id: str, stamp: Time) -> Marker:
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.ns = ns
    m.id = MARKER_IDS[name]
    m.type = kind
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    return m


def _pair(q: Sequence[float], *, ns: str, model: str, lengths: tuple[float, float], frame_id: str,
          stamp: Time, colour: tuple[float, float, float], alpha: float) -> list[Marker]:
    """LINE_STRIP of the links and SPHERE_LIST of the joints and tip at q."""
    pts = scene_points(q, model=model, lengths=lengths)
    points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts]
    width = 0.03 * (lengths[0] + lengths[1])
    links = _marker(ns=ns, name=f'{ns}_links', kind=Marker.LINE_STRIP, frame_id=frame_id, stamp=stamp)
    links.points = points
    links.scale.x = width
    links.color = _color(colour, alpha)
    joints = _marker(ns=ns, name=f'{ns}_joints', kind=Marker.SPHERE_LIST, frame_id=frame_id, stamp=stamp)
    joints.points = list(points)
    joints.scale.x = joints.scale.y = joints.scale.z = 2.5 * width
    joints.color = _color(_JOINTS if ns == 'arm' else colour, alpha)
    return [links, joints]


def arm_markers(q: Sequence[float], *, model: str, lengths: tuple[float, float], frame_id: str = 'world',
                stamp: Time | None = None, q_ref: Sequence[float] | None = None, t: float | None = None,
                u: float | None = None, ghost_alpha: float = 0.35) -> MarkerArray:
    """Build the five markers of the arm at q and of the reference ghost at q_ref.

    Args:
        q: joint angles (rad), shape (2,).
        model: ``acrobot`` or ``planar`` (the plane and angle conventions).
        lengths: drawn (l1, l2) (m).
        frame_id, stamp: header of every marker (stamp None: zero, "latest").
        q_ref: reference angles (rad), shape (2,); None: the ghost markers are
            sent with action DELETE.
        t: sample time for the label (s); u: torque for the label (N m).
        ghost_alpha: opacity of the ghost.
    """
    stamp = Time() if stamp is None else stamp
    out = MarkerArray()
    out.markers = _pair(q, ns='arm', model=model, lengths=lengths, frame_id=frame_id, stamp=stamp,
                        colour=_ARM, alpha=1.0)
    if q_ref is not None:
        out.markers += _pair(q_ref, ns='reference', model=model, lengths=lengths, frame_id=frame_id,
                             stamp=stamp, colour=_GHOST, alpha=ghost_alpha)
    else:
        for name, kind in (('reference_links', Marker.LINE_STRIP), ('reference_joints', Marker.SPHERE_LIST)):
            m = _marker(ns='reference', name=name, kind=kind, frame_id=frame_id, stamp=stamp)
            m.action = Marker.DELETE
            out.markers.append(m)
    reach = lengths[0] + lengths[1]
    label = _marker(ns='label', name='label', kind=Marker.TEXT_VIEW_FACING, frame_id=frame_id, stamp=stamp)
    label.pose.position.z = 1.15 * reach if model == 'acrobot' else 0.3 * reach
    label.scale.z = 0.08 * reach
    label.color = _color(_TEXT, 1.0)
    parts = [] if t is None else [f't = {t:.3f} s']
    if u is not None and math.isfinite(u):
        parts.append(f'u = {u:+.3f} N m')
    label.text = ', '.join(parts)
    out.markers.append(label)
    return out


def _check(values: dict[str, Any]) -> None:
    link_lengths(values['model'], lengths=values['link_lengths'])
    if not values['frame_id']:
        raise ValueError('frame_id must not be empty')


class MarkersNode(UamanNode):
    """See the module docstring.

    ``counts``: states, references, published arrays and arrays sent without a matching
    reference sample; ``rejected``: malformed messages (the checks of every node,
    uaman_ros.messages), both on /diagnostics.
    """

    diagnostics: Diagnostics  # set in __init__

    def __init__(self, **kwargs) -> None:
        super().__init__('markers', **kwargs)
        self.params = ParameterSet(self, TABLE, check=_check)
        p = self.params.values
        self.model = p['model']
        self.names = JOINT_NAMES[self.model]
        self.actuated = MODELS[self.model].actuated
        self.lengths = link_lengths(self.model, lengths=p['link_lengths'])
        self.frame_id = p['frame_id']
        self.ghost_alpha = p['ghost_alpha']
        self.latest: tuple[int, list[float], float] | None = None  # stamp (ns), q, u
        self.references = ReferenceWindow()  # stamp (ns) -> q_r
        self.fresh = False
        self.counts: Counter[str] = Counter()
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.last_k = {'state': -1, 'reference': -1}
        self.diagnostics = Diagnostics(self, values=lambda: dict(self.counts))
        self.pub = self.create_publisher(MarkerArray, 'markers', QOS_MARKERS)
        self.create_subscription(JointState, 'reference', self.on_reference, QOS_REFERENCE)
        # a display needs the latest state only: best effort, so that a stalled viewer
        # never holds up the plant's reliable publisher (nor fills its history)
        self.create_subscription(JointState, 'state', self.on_state, QOS_DISPLAY)
        self.timer = self.create_timer(1.0 / p['display_rate'], self.on_timer,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'{self.model} in frame {self.frame_id!r}, links {self.lengths[0]:g} m and '
            f"{self.lengths[1]:g} m, markers at {p['display_rate']:g} Hz")

    def _take(self, stream: str, msg: JointState) -> list[float] | None:
        """Return the joint angles of a well-formed message.

        A display outlives runs: a stamp that goes backwards starts a new run (logged), it is
        not refused.
        """
        got = self.rejected.take(stream, msg, names=self.names, dt_ns=self.dt_ns, last=-1)
        if got is None:
            return None
        k = got[0]
        if k < self.last_k[stream]:
            self.counts[f'{stream}_restarts'] += 1
            self.get_logger().info(f'{stream} stamps went back from step {self.last_k[stream]} to {k}: '
                                   'a new run')
            if stream == 'reference':
                self.references.clear()
        self.last_k[stream] = k
        return got[1][:2]

    def on_reference(self, msg: JointState) -> None:
        """Keep a reference sample (from the trajectory node only) for the ghost."""
        q = self._take('reference', msg)
        if q is None:
            return
        self.counts['references'] += 1
        self.references.keep(stamp_ns(msg), q)

    def on_state(self, msg: JointState) -> None:
        """Take a state (from the plant only); the arm is drawn at the next timer."""
        q = self._take('state', msg)
        if q is None:
            return
        self.counts['states'] += 1
        t = stamp_ns(msg)
        u = float(msg.effort[self.actuated])
        self.latest = (t, q, u)
        self.fresh = True
        self.references.drop_before(t)  # no longer needed

    def build(self) -> MarkerArray | None:
        """Build the array for the latest state (None before the first one)."""
        if self.latest is None:
            return None
        t, q, u = self.latest
        q_ref = self.references.get(t)
        if q_ref is None:
            self.counts['without_reference'] += 1
        return arm_markers(q, model=self.model, lengths=self.lengths, frame_id=self.frame_id,
                           stamp=self.get_clock().now().to_msg(), q_ref=q_ref, t=t * 1e-9, u=u,
                           ghost_alpha=self.ghost_alpha)

    def on_timer(self) -> None:
        """Publish the markers of the latest state, if a new one came."""
        if not self.fresh:
            return
        self.fresh = False
        self.pub.publish(self.build())
        self.counts['published'] += 1

    def close(self) -> None:
        """Publish the final diagnostics and log the counts."""
        self.diagnostics.publish()
        counts = sorted({**self.counts, **self.rejected.counts}.items())
        self.get_logger().info('; '.join(f'{k} {v}' for k, v in counts) or 'no messages')


def main(args: list[str] | None = None) -> int:
    """Run the markers node until Ctrl-C or SIGTERM; the exit code."""
    return run_nodes([MarkersNode], args)


if __name__ == '__main__':
    sys.exit(main())
