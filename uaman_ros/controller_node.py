"""The controller node: closes the loop with a control law at the plant's rate.

Subscribes ``state`` and ``reference`` (sensor_msgs/JointState), looks the
reference up by the state's stamp and publishes ``torque`` (std_msgs/Float64,
N m), one per state, then ``switch_torque`` (std_msgs/Float64, N m), the
law's switching term in that torque (0 for laws without one). Gains are ROS
parameters, changeable at run time.

Laws with precomputed gains (tvlqr, tvlqr_smc) build their own copy of the
streamed reference from the reference keys (kind, q1_0, ..., integrator,
reference_duration) before the run and compute the gains along it, never in
the loop; every streamed sample is checked against that copy.

Each stream is taken from its owner's endpoint only (``state``: the plant's,
``reference``: the trajectory node's; messages.StreamPin): while another
endpoint publishes on it, every message is refused and counted (``unpinned``).
"""

from __future__ import annotations

import math
import sys
import time

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from uaman_control import LAW_KEYS
from uaman_config.config import GAIN_LAWS, GAIN_REFERENCE_KEYS, gain_reference_from, law_from
from uaman_ros.messages import MAX_JUMP, Diagnostics, Rejections, StreamPin, Throttle
from uaman_config.params import check_combinations
from uaman_config.params import NODES
from uaman_ros.ros_common import JOINT_NAMES, QOS_REFERENCE, QOS_STREAM, run_nodes, stamp_ns
from uaman_ros.ros_params import ParameterSet

__all__ = ['ControllerNode', 'main']

REFERENCE_TOLERANCE = 1e-6
"""Largest difference (rad, rad/s) between a streamed sample and the gains' reference."""


class ControllerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__('controller', **kwargs)
        self._references: dict[tuple, object] = {}
        self._candidate = None
        self.params = ParameterSet(self, NODES['controller'], on_change=self._on_change,
                                   check=self._check)
        p = self.params.values
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.law = self._candidate
        self.refs: dict[int, list[float]] = {}
        self.pending: tuple[int, list[float]] | None = None
        self.names = JOINT_NAMES[p['model']]
        self.last_k = -1
        self.last_ref_k = -1
        self._last_out: tuple[float, float] | None = None
        self._low = 0
        self.counts = {'torques': 0, 'repeated_states': 0, 'repeated_references': 0,
                       'waited_for_reference': 0, 'reference_mismatches': 0, 'non_finite_torques': 0}
        self.rejected = Rejections(self)
        self._log = Throttle()
        self.diagnostics = Diagnostics(self, values=lambda: {'law': self.params.values['law'],
                                                             **self.counts},
                                       rejections=self.rejected)
        self.pub = self.create_publisher(Float64, 'torque', QOS_STREAM)
        self.pub_switch = self.create_publisher(Float64, 'switch_torque', QOS_STREAM)
        self._ref_sub = self.create_subscription(JointState, 'reference', self.on_reference, QOS_REFERENCE)
        self.pins = {'reference': StreamPin(self, self._ref_sub, owner='trajectory')}
        # subscribed once the first reference sample is in: the plant starts the
        # run when it sees a node that publishes torque and subscribes to state
        self._state_sub = None
        self.get_logger().info(f"law {p['law']}: " + ', '.join(
            f'{k} = {p[k]}' for k in LAW_KEYS[p['law']]))

    # -- parameters ---------------------------------------------------------------
    def _make_law(self, p: dict):
        """The law of the parameters; for gain laws, gains along the reference (seconds)."""
        t0 = time.monotonic()
        reference = None
        if p['law'] in GAIN_LAWS:
            key = tuple(repr(p[k]) for k in GAIN_REFERENCE_KEYS)
            if key not in self._references:
                self._references = {key: gain_reference_from(p)}
            reference = self._references[key]
        law = law_from(p, reference, plant_integrator=p['integrator'])
        if reference is not None:
            self.get_logger().info(f"{p['law']}: gains along {reference.description} "
                                   f'({len(reference)} samples) in {time.monotonic() - t0:.2f} s')
        return law

    def _check(self, values: dict) -> None:
        check_combinations('controller', values)  # these raise ValueError with the reason
        self._candidate = self._make_law(values)

    def _on_change(self, name: str, value) -> None:
        self.law = self._candidate
        self.get_logger().info(f'{name} = {value}: applies from the next control step')

    # -- messages -------------------------------------------------------------------
    def _pinned(self, stream: str) -> bool:
        """The message just received on ``stream`` may be taken (no stray publishes there)."""
        pin = self.pins.get(stream)
        if pin is not None and pin.admit():
            return True
        self.rejected(stream, 'unpinned', f'publishers {pin.describe() if pin else "none"}')
        return False

    def on_reference(self, msg: JointState) -> None:
        if not self._pinned('reference'):
            return
        held = stamp_ns(msg) // self.dt_ns
        if held in self.refs or 0 <= held <= self.last_k:
            # a sample held or for a step already controlled: sent again (the trajectory node sends
            # its window again when the plant resends a state; a late joiner's history holds that)
            self.counts['repeated_references'] += 1
            return
        # any sample after the last controlled step, in any order (a window sent again)
        # (before the first control step, a restarted controller's window: no jump check)
        got = self.rejected.take('reference', msg, names=self.names, dt_ns=self.dt_ns,
                                 last=self.last_k + 1 if self.last_k >= 0 else -1, max_jump=MAX_JUMP)
        if got is None:
            return
        k, row = got
        self.last_ref_k = max(self.last_ref_k, k)
        row.append(0.0)  # u_ff: laws that need it precompute their own
        own = getattr(self.law, 'reference', None)
        if own is not None and k < len(own):
            mine = own.sample(k)
            if max(abs(a - b) for a, b in zip(row[:4], mine[:4])) > REFERENCE_TOLERANCE:
                self.counts['reference_mismatches'] += 1
                if self._log.due('mismatch'):
                    self.get_logger().warn(
                        f'the streamed reference differs from the one the gains were computed along '
                        f'(sample {k}): check that trajectory and controller share the reference keys')
        self.refs[k] = row
        if self._state_sub is None:
            self._state_sub = self.create_subscription(JointState, 'state', self.on_state, QOS_STREAM)
            self.pins['state'] = StreamPin(self, self._state_sub, owner='plant')
        if self.pending is not None and self.pending[0] == k:
            self._control(*self.pending)

    def on_state(self, msg: JointState) -> None:
        if not self._pinned('state'):
            return
        got = self.rejected.take('state', msg, names=self.names, dt_ns=self.dt_ns, last=self.last_k,
                                 max_jump=MAX_JUMP)
        if got is None:
            return
        k, row = got
        if k == self.last_k:
            # the plant resends a state whose torque it did not take (refused, or lost to a late
            # match): answer with the same torque again, without stepping the law twice
            self.counts['repeated_states'] += 1
            if self._last_out is not None:
                self._publish(*self._last_out)
            return
        x = row[:4]
        if k in self.refs:
            self._control(k, x)
        else:
            self.counts['waited_for_reference'] += 1
            self.pending = (k, x)

    def _control(self, k: int, x: list[float]) -> None:
        self.pending = None
        u = self.law.torque(k, x, self.refs[k])
        self.last_k = k
        while self._low < k:
            self.refs.pop(self._low, None)
            self._low += 1
        if not math.isfinite(u):
            # a finite but absurd state can overflow the law: never send that to the arm, and
            # never answer this state again with the torque of an earlier one
            self.counts['non_finite_torques'] += 1
            self._last_out = None
            if self._log.due('non_finite'):
                self.get_logger().error(f'the law gave a non-finite torque at step {k}; not sent')
            return
        self._last_out = (u, float(self.law.switch_torque))
        self._publish(*self._last_out)
        self.counts['torques'] += 1

    def _publish(self, u: float, switch: float) -> None:
        msg = Float64()
        msg.data = u
        self.pub.publish(msg)
        msg = Float64()
        msg.data = switch
        self.pub_switch.publish(msg)

    def close(self) -> None:
        self.diagnostics.publish()
        counts = {**self.counts, 'rejected': self.rejected.total(), **self.rejected.counts}
        self.get_logger().info(', '.join(f'{k} {v}' for k, v in counts.items()))


def main(args: list[str] | None = None) -> int:
    return run_nodes([ControllerNode], args)


if __name__ == '__main__':
    sys.exit(main())
