"""The trajectory node: streams a feasible reference ahead of the plant.

Publishes ``reference`` (sensor_msgs/JointState: position q_r, velocity q_r',
effort q_r'' in rad/s^2, stamp = the sample's time k dt), one message per
sample, ``lookahead`` samples ahead of the latest ``state`` it has seen.
A malformed state is rejected and counted (uaman_ros.messages); states are
taken from the plant's endpoint only (messages.StreamPin).

The reference covers the run's ``duration`` (the ``/**`` key every node reads)
and 1 s more. Should the run outlast it (a plant given a longer duration by
hand, or duration 0: until stopped), the reference stays feasible: the
Acrobot's periodic orbit is continued ahead of the plant, a transfer sequence
holds its last goal at rest; the node says so once, in the log and on
/diagnostics.
"""

from __future__ import annotations

import sys

from sensor_msgs.msg import JointState

from uaman_config.config import reference_from, reference_length
from uaman_traj.acrobot_orbit import continue_orbit
from uaman_ros.messages import MAX_JUMP, Diagnostics, StreamPin
from uaman_config.params import NODES
from uaman_ros.ros_common import JOINT_NAMES, QOS_REFERENCE, QOS_STREAM, run_nodes
from uaman_ros.node import UamanNode
from uaman_ros.ros_params import ParameterSet
from uaman_traj.transfer import transfer_report
from uaman_ros.wire import JointStateWire

__all__ = ['EXTEND', 'MAX_JUMP', 'TrajectoryNode', 'main']

EXTEND = 2.0
"""The orbit is continued by this many seconds (about 50 ms of work) once the samples left
ahead of the plant are fewer than lookahead + EXTEND / dt; the samples behind the latest
state are dropped then, so the node holds a bounded window however long the run."""


class TrajectoryNode(UamanNode):
    """Streams the feasible reference ahead of the plant; see the module docstring."""

    diagnostics: Diagnostics  # set in __init__

    def __init__(self, **kwargs) -> None:
        super().__init__('trajectory', **kwargs)
        self.params = ParameterSet(self, NODES['trajectory'])
        p = self.params.values
        length = reference_length(p['duration'])
        if p['kind'] == 'transfers':  # past the last transfer's end: its goal at rest, held
            length = max(length, p['times'][-1] + 1.0)
        self.reference = reference_from(p, duration=length)
        self.names = JOINT_NAMES[self.reference.model.name]
        self._wire = JointStateWire(self.names)  # messages serialized directly
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.lookahead = p['lookahead']
        self.next_k = 0
        self.last_state_k = -1
        self.offset = 0  # samples dropped from the front of a continued orbit (self.reference's k = 0)
        self.republished = 0  # windows sent again for a resent state
        self.diagnostics = Diagnostics(self, values=lambda: {'published': self.next_k,
                                                             'latest_state': self.last_state_k,
                                                             'duration': p['duration'],
                                                             'reference_length': self.reference_length,
                                                             'republished': self.republished})
        self.pub = self.create_publisher(JointState, 'reference', QOS_REFERENCE)
        sub = self.create_subscription(JointState, 'state', self.on_state, QOS_STREAM, raw=True)
        self.pin = StreamPin(self, sub, owner='plant')
        self.get_logger().info(f'{self.reference.description}, {len(self.reference)} samples; '
                               f'max feasibility residual {abs(self.reference.residual()).max():.1e} N m')
        for line in transfer_report(self.reference.info):
            self.get_logger().info(line)
        self.publish_until(self.lookahead)

    @property
    def reference_length(self) -> float:
        """Time covered by the reference so far, dropped samples included (s)."""
        return self.offset * self.reference.dt + self.reference.duration

    def publish_until(self, k_end: int) -> None:
        """Publish samples next_k..k_end - 1 (the orbit continued, a transfer's goal held at rest)."""
        ext = int(round(EXTEND / self.reference.dt))
        if (self.reference.info.get('kind') == 'acrobot_orbit'
                and k_end + ext > self.offset + len(self.reference)):
            # never sent again: the samples before the latest state (a resent state resends from it)
            drop = max(0, min(self.last_state_k, self.next_k) - self.offset)
            self.reference = continue_orbit(self.reference, EXTEND).after(drop)
            self.offset += drop
        while self.next_k < k_end:
            self._publish(self.next_k)
            self.next_k += 1

    def _publish(self, k: int) -> None:
        r = self.reference.sample(k - self.offset)
        self.pub.publish(self._wire.pack(k * self.dt_ns, r[0:2], r[2:4], r[4:6]))

    def on_state(self, msg: JointState | bytes) -> None:
        """Take a state (from the plant only) and stream the reference ahead of it."""
        if not self.pin.admit():
            self.rejected('state', 'unpinned', f'publishers {self.pin.describe()}')
            return
        msg = self._wire.read(msg)  # raw bytes (the subscription) or a JointState
        got = self.rejected.take('state', msg, names=self.names, dt_ns=self.dt_ns, last=self.last_state_k,
                                 max_jump=MAX_JUMP)
        if got is None:
            return
        k, _ = got
        if k == self.last_state_k and self.next_k > k:
            # the plant sent this state again (nothing answered it): a reader may have refused
            # samples (a stray on the stream): send the window ahead again
            self.republished += 1
            for j in range(k, self.next_k):
                self._publish(j)
        self.last_state_k = k
        duration = self.params.values['duration']
        if not self.standing_warning and duration > 0 and k * self.dt_ns > duration * 1e9 + 0.5 * self.dt_ns:
            info = self.reference.info
            what = ('the periodic orbit continues' if info.get('kind') == 'acrobot_orbit' else
                    f"the transfers end at t = {info['times'][-1]:g} s, then hold the last goal at rest")
            self.warn_once(f'the run (a state at t = {k * self.dt_ns / 1e9:.3f} s) outlasts this '
                           f'node\'s duration {duration:g} s: {what}; give the run\'s duration '
                           'under /** for every node')
        # a first state far ahead (a restarted trajectory node): stream from there
        self.next_k = max(self.next_k, k - self.lookahead)
        self.publish_until(k + 1 + self.lookahead)

    def close(self) -> None:
        """Publish the final diagnostics and log the rejected messages."""
        self.diagnostics.publish()
        if self.rejected.total():
            self.get_logger().info(', '.join(f'{k} {v}' for k, v in self.rejected.counts.items()))


def main(args: list[str] | None = None) -> int:
    """Run the trajectory node until Ctrl-C, SIGTERM or the end of the run; the exit code."""
    return run_nodes([TrajectoryNode], args)


if __name__ == '__main__':
    sys.exit(main())
