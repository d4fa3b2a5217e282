"""Checks of incoming messages and the diagnostics that report them (every node).

A message is taken only if it is well formed: a JointState with exactly the
model's two joint names, two positions, two velocities and the expected
efforts, all finite, and a stamp that does not go backwards; a torque that is
finite. Anything else is rejected with a reason, counted and logged
(throttled), and the node keeps running on the last good data. The counts go
out as diagnostic_msgs/DiagnosticArray on /diagnostics once a second.

A stream is taken only from the endpoint that owns it (``StreamPin``): while
any other endpoint publishes on it every message is refused. A stamp far
ahead of the last one is refused without moving the receiver's notion of the
latest, unless the next message continues from it (the sender really jumped:
a stopped plant that resumed), which resynchronises on the sender's clock.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Collection, Sequence
from typing import TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import JointState

from uaman_ros.ros_common import stamp_ns
from uaman_sim.timing import Throttle

if TYPE_CHECKING:
    from uaman_ros.node import UamanNode

__all__ = ['DIAGNOSTICS_TOPIC', 'MAX_JUMP', 'QUARANTINE', 'REASONS', 'Diagnostics', 'ReferenceWindow',
           'Rejections', 'StreamPin', 'joint_state_row']

REASONS = ('wrong_size', 'unknown_names', 'non_finite', 'stamp_backwards', 'stamp_jump', 'unpinned')
"""Why a message is rejected (keys of the counts)."""

DIAGNOSTICS_TOPIC = '/diagnostics'

MAX_JUMP = 1000
"""A stamp more than this many steps after the last one is refused unless the next continues from it."""

QUARANTINE = 0.5
"""A stream stays refused this long (s) after a stray publisher has gone (its last messages may
still be queued)."""

NAME_WAIT = 0.2
"""Longest wait (s), once per new endpoint, for the graph to learn its node's name."""


def joint_state_row(msg: JointState, names: Sequence[str], n_effort: int
                    ) -> tuple[list[float] | None, str]:
    """(position + velocity + effort, '') of a well-formed message, else (None, reason).

    ``names``: the two joint names the model expects; ``n_effort``: the
    number of effort entries (2 for state and reference).
    """
    if len(msg.position) != 2 or len(msg.velocity) != 2 or len(msg.effort) != n_effort:
        return None, 'wrong_size'
    if tuple(msg.name) != tuple(names):
        return None, 'unknown_names'
    row = [*msg.position, *msg.velocity, *msg.effort]
    if not all(math.isfinite(v) for v in row):
        return None, 'non_finite'
    return row, ''


class Rejections:
    """Counts of rejected messages per (stream, reason), logged at most once a second."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self.counts: Counter[str] = Counter()
        self.resynced: Counter[str] = Counter()  # stream -> jumps taken as the sender's real gap
        self._ahead: dict[str, int] = {}  # stream -> a refused step far ahead, kept until the next message
        # stream -> the latest step taken since a resync: the base of the jump check from then on, even
        # while the caller's ``last`` has not moved yet (a state held for its reference sample)
        self._since: dict[str, int] = {}
        self._log = Throttle()

    def __call__(self, stream: str, reason: str, detail: str = '') -> None:
        """Count one rejected message of ``stream`` for ``reason``; log it at most once a second."""
        key = f'rejected_{stream}_{reason}'
        self.counts[key] += 1
        if self._log.due('rejected'):
            self._node.get_logger().warn(
                f'rejected a {stream} message ({reason.replace("_", " ")}{": " + detail if detail else ""}); '
                f'{self.counts[key]} so far, keeping the last good data')

    def total(self, stream: str | None = None) -> int:
        """All rejections, or those of one stream."""
        if stream is None:
            return sum(self.counts.values())
        return sum(v for k, v in self.counts.items() if k.startswith(f'rejected_{stream}_'))

    def take(self, stream: str, msg: JointState, *, names: Sequence[str], dt_ns: int, last: int,
             max_jump: int | None = None) -> tuple[int, list[float]] | None:
        """Return (k, row) of a well-formed JointState at a step k not before ``last``; else count, None.

        k = stamp / dt, not before ``last`` nor more than ``max_jump`` steps
        after it (when given and last >= 0).

        A step far ahead is refused and never becomes ``last`` (the caller's notion of the
        latest); but when the next message is after that refused step (a repeat of it is not) and within
        ``max_jump`` of it, the sender's clock really jumped (a plant stopped for a while):
        that message is taken, counted in ``resynced`` and logged, and the jump check goes on
        from it (the latest step taken since), not from a ``last`` that may not move at once.
        """
        row, reason = joint_state_row(msg, names, 2)
        if row is None:
            self(stream, reason)
            return None
        k = stamp_ns(msg) // dt_ns
        if k < last:
            self(stream, 'stamp_backwards', f'step {k} after {last}')
            return None
        ahead = self._ahead.pop(stream, None)
        base = max(last, self._since.get(stream, -1))  # after a resync: the sender's new clock
        if max_jump is not None and last >= 0 and k - base > max_jump:
            if ahead is not None and ahead < k <= ahead + max_jump:
                self._since[stream] = k
                self.resynced[stream] += 1
                self._node.get_logger().warn(
                    f'{stream}: stamps jumped from step {last} to {k} '
                    f'({(k - last) * dt_ns * 1e-9:.3f} s) and went on from there: resynchronised on '
                    f"the sender's clock ({self.resynced[stream]} gaps so far)")
                return k, row
            self._ahead[stream] = k
            self(stream, 'stamp_jump', f'step {k} after {last}')
            return None
        if stream in self._since:
            self._since[stream] = max(self._since[stream], k)
        return k, row


class StreamPin:
    """Who may publish on the topic of ``sub``: the owner's publisher endpoint, pinned by GID.

    rclpy 7.1 here cannot say who sent a message: its MessageInfo (standard
    executors) holds no publisher GID, and the EventsExecutor the nodes use
    fails on a two-argument callback. The graph can: every endpoint has a GID.

    One rule: **the owner is the endpoint of the node named ``owner`` that this
    pin saw first in the graph, and it stays the owner while it is in the
    graph; only when every endpoint pinned before has left the graph is the
    next one of that name (the one seen first since) pinned.** So a stray under
    the owner's name that appears while the owner is there is never taken (it
    would be only if it outlived the owner), and a restarted owner is taken once
    the killed one's endpoint has left (at the end of its lease, about 20 s
    with Fast DDS). Two unpinned endpoints of the owner's name first seen in the
    same graph read are both refused until one has gone (which came first is
    not known).

    ``owner`` may be several names (a topic of several nodes, such as
    /diagnostics): the rule then holds for each name apart.

    Every endpoint not pinned, whatever its node name, is a stray: while one is
    in the graph or matched, and for ``quarantine`` s after the last has gone,
    ``admit`` is False for every message. A stray thus stops the stream, never
    drives it. Cost per message: one matched-publisher count (about 2 us); the
    graph (about 150 us) only when that count changes and every ``period`` s
    (``check`` may also be called from a timer, so that the order in which
    endpoints appear is known on a silent stream too).
    """

    def __init__(self, node: Node, sub, *, owner: str | Collection[str], quarantine: float = QUARANTINE,
                 period: float = 0.2) -> None:
        self._node = node
        self.sub = sub
        self.topic = sub.topic_name
        self.owners = {owner} if isinstance(owner, str) else set(owner)
        self.owner = ','.join(sorted(self.owners))
        self.quarantine = quarantine
        self.period = period
        self.pinned: set[bytes] = set()  # every endpoint ever pinned (GIDs)
        self.strays: dict[bytes, str] = {}  # GID -> node name, in the graph now
        self.live = 0  # pinned endpoints in the graph now
        self.ok = False
        self._order: dict[bytes, int] = {}  # GID -> the graph read that first saw it (in the graph now)
        self._reads = 0
        self._matched = -1
        self._last_msg = -math.inf
        self._next_check = 0.0
        self._quarantine_until = 0.0
        self._stray_seen = 0.0
        self._waited: set[bytes] = set()  # endpoints whose node name was waited for
        self._names: dict[bytes, str] = {}  # pinned GID -> its owner's name

    def _endpoints(self) -> dict[bytes, str]:
        infos = self._node.get_publishers_info_by_topic(self.topic)
        return {bytes(i.endpoint_gid): i.node_name for i in infos}

    @property
    def stray_names(self) -> set[str]:
        """Node names of the foreign endpoints in the graph now."""
        return set(self.strays.values())

    def _pin(self, seen: dict[bytes, str]) -> None:
        """Apply the rule of the class docstring to one graph read, for each owner's name."""
        for owner in self.owners:
            if any(g in self.pinned and n == owner for g, n in seen.items()):
                continue  # the owner (or one pinned before) is still there: nobody else is taken
            named = [g for g, n in seen.items() if n == owner and g not in self.pinned]
            if not named:
                continue
            first = min(self._order[g] for g in named)
            oldest = [g for g in named if self._order[g] == first]
            if len(oldest) == 1:
                if any(self._names.get(g) == owner for g in self.pinned):
                    self._node.get_logger().warn(
                        f'{self.topic}: every endpoint of {owner!r} pinned before has left the graph; '
                        f'its endpoint {oldest[0].hex()[:12]} is taken as the restarted owner')
                self.pinned.add(oldest[0])
                self._names[oldest[0]] = owner

    def check(self, now: float | None = None) -> None:
        """Read the graph: pin the owner's endpoint (the rule above), name the strays."""
        now = time.monotonic() if now is None else now
        self._next_check = now + self.period
        self._matched = self.sub.get_publisher_count()
        seen = self._endpoints()
        unknown = {g for g, n in seen.items() if 'UNKNOWN' in n} - self._waited
        if unknown:
            # an endpoint is discovered before its node's name (ros_discovery_info): wait for the
            # name once per endpoint (a few ms), else the owner's first messages (the reference's
            # TRANSIENT_LOCAL window, delivered once) would be refused as a stray's
            self._waited |= unknown
            deadline = time.monotonic() + NAME_WAIT
            while time.monotonic() < deadline and any('UNKNOWN' in n for n in seen.values()):
                time.sleep(0.002)
                seen = self._endpoints()
            now = time.monotonic()
        self._reads += 1
        for gid in seen.keys() - self._order.keys():
            self._order[gid] = self._reads
        for gid in self._order.keys() - seen.keys():
            del self._order[gid]
        self._pin(seen)
        strays = {g: n for g, n in seen.items() if g not in self.pinned}
        for g in strays.keys() - self.strays.keys():
            who = 'a node not identified yet' if 'UNKNOWN' in strays[g] else f'node {strays[g]!r}'
            self._node.get_logger().error(
                f'{who} (endpoint {g.hex()[:12]}) publishes on {self.topic} too: refusing every message '
                f'while its endpoint is in the graph (only the endpoint of {self.owner!r} seen first '
                'may; a process killed without closing stays in the graph until its DDS lease ends, '
                'about 20 s)')
        late = {g for g in self.strays if g in self.pinned}  # refused unnamed, now named the owner
        if late:
            self._node.get_logger().info(
                f'{self.topic}: the endpoint not identified before ({", ".join(g.hex()[:12] for g in late)}) '
                f'is {self.owner!r}: it is the owner')
        if strays:
            self._stray_seen = now
        elif self.strays.keys() - late:
            # its last messages may still be queued: refuse for quarantine s after it was last seen
            # or a message last came, not after now (a silent stream is checked only when one comes)
            self._quarantine_until = max(self._stray_seen, self._last_msg) + self.quarantine
            self._node.get_logger().info(f'{self.topic}: no stray publisher left; messages taken again in '
                                         f'{self.quarantine:g} s')
        self.strays = strays
        self.live = sum(g in self.pinned for g in seen)
        # a publisher matched but not in the graph yet is a stray too
        self.ok = self.live > 0 and not strays and self._matched <= self.live

    def poll(self, now: float | None = None) -> None:
        """Read the graph if ``period`` s have passed since the last read (from a timer)."""
        now = time.monotonic() if now is None else now
        if now >= self._next_check:
            self.check(now)

    def admit(self, now: float | None = None) -> bool:
        """Tell whether the message just received may be taken (call once per message)."""
        now = time.monotonic() if now is None else now
        if now >= self._next_check or self.sub.get_publisher_count() != self._matched:
            self.check(now)
        self._last_msg = now
        return self.ok and now >= self._quarantine_until

    def unidentified(self) -> bool:
        """Tell whether a refusal may be only a late node name.

        That is: nothing pinned yet, every endpoint not pinned is one whose node is not
        identified yet (or matched but not in the graph). A stream whose owner sends a
        window once (the reference, TRANSIENT_LOCAL) can hold such messages and take them
        if the endpoint turns out to be the owner's (``ok`` then).
        """
        return not self.pinned and all('UNKNOWN' in n for n in self.strays.values())

    def owner_left(self, now: float | None = None) -> bool:
        """Tell whether a refusal is only the owner having left: pinned before, nobody there now.

        Every pinned endpoint has left the graph, no other endpoint is in it or
        matched and no quarantine runs: the messages still arriving are the
        owner's queued last ones (a reader behind at the end of a run), not a stray's.
        """
        now = time.monotonic() if now is None else now
        return (bool(self.pinned) and self.live == 0 and not self.strays and self._matched <= 0
                and now >= self._quarantine_until)

    def describe(self) -> str:
        """Name the publishers for a refusal's log line."""
        return ', '.join(sorted({self.owner} | self.stray_names))


class Diagnostics:
    """Publishes one DiagnosticStatus ``uaman/<node>`` with the node's counts, once a second.

    ``values`` returns the key/value pairs to report, besides the node's rejection counts;
    the level is ERROR when ``error`` returns a message, else WARN while the node has a
    standing warning (``warn_once``), ``warn`` returns a message or any rejection has been
    counted, else OK. Each is called once per status.
    """

    def __init__(self, node: UamanNode, *, values: Callable[[], dict], error: Callable[[], str] | None = None,
                 warn: Callable[[], str] | None = None, period: float = 1.0) -> None:
        self._node = node
        self._values = values
        self._error = error
        self._warn = warn
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.timer = node.create_timer(period, self.publish)

    def status(self) -> DiagnosticStatus:
        """Return the node's DiagnosticStatus: level, message and values."""
        st = DiagnosticStatus()
        st.name = f'uaman/{self._node.get_name()}'
        st.hardware_id = 'uaman'
        rejected = self._node.rejected
        err = self._error() if self._error is not None else ''
        parts = [self._node.standing_warning, self._warn() if self._warn is not None else '']
        total, gaps = rejected.total(), sum(rejected.resynced.values())
        if total:
            parts.append(f'{total} messages rejected')
        if gaps:
            parts.append(f'{gaps} stamp gaps resynchronised')
        warn = '; '.join(w for w in parts if w)
        values = {**self._values(), **rejected.counts,
                  **{f'resynced_{k}': v for k, v in rejected.resynced.items()}}
        if err:
            st.level, st.message = DiagnosticStatus.ERROR, err
        elif warn:
            st.level, st.message = DiagnosticStatus.WARN, warn
        else:
            st.level, st.message = DiagnosticStatus.OK, 'ok'
        st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        return st

    def publish(self) -> None:
        """Send the status now (quietly nothing once the context is shut down, as on Ctrl-C)."""
        if not self._node.context.ok():
            return
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = [self.status()]
        self.pub.publish(msg)


class ReferenceWindow(dict):
    """Reference samples by stamp (ns), in arrival order, for the states still to come.

    A state at stamp t finds its sample at ``get(t)``; ``drop_before(t)`` lets the older
    ones go. At most ``limit`` are kept (the trajectory node streams 500 ahead).
    """

    def __init__(self, limit: int = 5000) -> None:
        super().__init__()
        self.limit = limit

    def keep(self, t_ns: int, row: list[float]) -> None:
        """Keep the sample of stamp ``t_ns``; the oldest goes when more than ``limit`` are held."""
        self[t_ns] = row
        if len(self) > self.limit:
            del self[next(iter(self))]

    def drop_before(self, t_ns: int) -> None:
        """Let the samples of stamps before ``t_ns`` go (in arrival order, up to the first at or after it)."""
        while self:
            first = next(iter(self))
            if first >= t_ns:
                break
            del self[first]
