"""The controller node: closes the loop with a control law at the plant's rate.

Subscribes ``state`` and ``reference`` (sensor_msgs/JointState), looks the
reference up by the state's stamp and publishes ``torque`` (std_msgs/Float64,
N m), one per state, then ``switch_torque`` (std_msgs/Float64, N m), the
law's switching term in that torque (0 for laws without one). Gains are ROS
parameters, changeable at run time.

Laws with precomputed gains (tvlqr, tvlqr_smc) build their own copy of the
streamed reference from the reference keys (kind, q1_0, ..., integrator,
duration) before the run and compute the gains along it, never in the loop;
every streamed sample is checked against that copy. The gains cover the run's
``duration`` and 1 s more (orbit: plus horizon_extension); the controller says
at start what it does past them (the last gain and feedforward are held) and,
once, when a run outlasts them.

A run-time change never stalls the loop: a change is checked at once (refused
with a reason, or accepted; the check builds nothing), then the gain worker
(uaman_config.gain_worker, ROS-free) builds its law: a law without new gains
at once, new gains in a worker process (off the executor and off the
interpreter lock; in real time at nice WORKER_NICE) while the old law keeps
running. The new law takes over at a step boundary, logged with that step.
With use_sim_time (lockstep) the controller holds the state that arrives
meanwhile until the new law is ready (simulated time waits), so the step at
which a change takes effect is the first state after it and the run stays
deterministic. Each change that took effect is listed on /diagnostics
(``law_changes``: ``step:name=value,...`` items), which the bag keeps and
``uaman analyze`` reports; a change whose law could not be built (its
reference, say) is logged as an error and the old law runs on.

Each stream is taken from its owner's endpoint only (``state``: the plant's,
``reference``: the trajectory node's; messages.StreamPin): while another
endpoint publishes on it, every message is refused and counted (``unpinned``).
"""

from __future__ import annotations

import math
import sys
import time

from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from uaman_config.config import GAIN_LAWS
from uaman_config.gain_worker import WORKER_NICE, GainWorker, LawChange, check_law
from uaman_config.params import NODES
from uaman_control.registry import LAW_KEYS
from uaman_ros.messages import MAX_JUMP, Diagnostics, StreamPin
from uaman_ros.ros_common import JOINT_NAMES, QOS_REFERENCE, QOS_STREAM, run_nodes, stamp_ns
from uaman_ros.node import UamanNode
from uaman_ros.ros_params import ParameterSet
from uaman_ros.wire import JointStateWire, float64
from uaman_sim.loop import LOCKSTEP_RESEND
from uaman_sim.timing import Throttle

__all__ = ['ControllerNode', 'main']

HELD_COPIES = 0.5 * LOCKSTEP_RESEND
"""Lockstep: a copy of the state just answered that arrives less than this (wall s) after the
answer is a resend of the plant (after LOCKSTEP_RESEND without a torque) that crossed it: not
answered again (the torque carries no step, so the plant would apply the second answer to the
next step). A resend of a state whose answer was lost comes later and is answered."""

UNIDENTIFIED_HELD = 20_000
"""Most reference messages held while their endpoint's node is not identified yet (a window is
the trajectory node's lookahead, 500 by default)."""

WAIT_REPORT = 5.0
"""Seconds between the log lines that say the controller still waits for a reference sample."""

REFERENCE_TOLERANCE = 1e-6
"""Largest difference (rad, rad/s) between a streamed sample and the gains' reference."""


class ControllerNode(UamanNode):
    """Closes the loop: one torque per state; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('controller', **kwargs)
        self._poll: Timer | None = None  # takes the job's law over once it is ready
        self._took_over: LawChange | None = None  # the change whose law starts at the next step
        self._answered_at = -math.inf  # lockstep: wall time of the last state's answer
        self.law_changes: list[str] = []  # 'step:name=value,...' of every change that took effect
        self.params = ParameterSet(self, NODES['controller'], check=check_law)  # validates only
        p = self.params.values
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.lockstep = bool(self.get_parameter('use_sim_time').value)
        self.gains = GainWorker(p, nice=0 if self.lockstep else WORKER_NICE)  # builds the start-up law
        if self.gains.along:
            self.get_logger().info(self.gains.along)
        self.add_post_set_parameters_callback(self._changed)  # builds, once a change is accepted
        self.refs: dict[int, list[float]] = {}
        self.pending: tuple[int, list[float]] | None = None
        self.names = JOINT_NAMES[p['model']]
        self._wire = JointStateWire(self.names)  # reads the raw messages (no rclpy message built)
        self.last_k = -1
        self.last_ref_k = -1
        self._last_out: tuple[float, float] | None = None
        self._low = 0
        self.counts = {'torques': 0, 'repeated_states': 0, 'repeated_references': 0,
                       'waited_for_reference': 0, 'reference_mismatches': 0, 'non_finite_torques': 0,
                       'held_copies': 0, 'references_identified_late': 0}
        self._log = Throttle()
        self.diagnostics: Diagnostics = Diagnostics(self, values=lambda: {
            'law': self.params.values['law'], **self.counts, 'law_changes': ' '.join(self.law_changes),
            'computing_gains': self.computing})
        self.pub = self.create_publisher(Float64, 'torque', QOS_STREAM)
        self.pub_switch = self.create_publisher(Float64, 'switch_torque', QOS_STREAM)
        self._ref_sub = self.create_subscription(JointState, 'reference', self.on_reference, QOS_REFERENCE,
                                                 raw=True)
        self.pins = {'reference': StreamPin(self, self._ref_sub, owner='trajectory')}
        self._unidentified: list = []  # reference messages of an endpoint not identified yet
        self._identify: Timer | None = None
        # subscribed once the first reference sample is in: the plant starts the
        # run when it sees a node that publishes torque and subscribes to state
        self._state_sub: Subscription | None = None
        self._waiting_since = time.monotonic()
        self._wait_log = self.create_timer(WAIT_REPORT, self._say_what_is_missing,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"law {p['law']}: " + ', '.join(
            f'{k} = {p[k]}' for k in LAW_KEYS[p['law']]))
        self._say_coverage()
        if p['law'] in GAIN_LAWS and not self.lockstep:
            self.gains.start()  # before the loop (and the memory lock): a change only hands it a job

    # -- parameters ---------------------------------------------------------------
    @property
    def law(self):
        """The law in use (the gain worker's)."""
        return self.gains.law

    @property
    def computing(self) -> bool:
        """An accepted change waits for its gains (the old law runs; in lockstep the state waits)."""
        return self.gains.busy

    def _changed(self, _params: list[Parameter]) -> None:
        """Post-set: hand the accepted values to the gain worker (checked by check_law before)."""
        self._report(self.gains.change(dict(self.params.values)))
        if self.gains.busy and self._poll is None:
            # on the wall clock: with use_sim_time, /clock waits for this very law
            self._poll = self.create_timer(0.005, self._poll_gains,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _poll_gains(self) -> None:
        """Take the job's law over once it is ready; then, in lockstep, answer the state held meanwhile."""
        self._report(self.gains.poll())
        if self.gains.busy:
            return
        self._end(self._poll)
        self._poll = None
        if self.pending is not None and self.pending[0] in self.refs:
            self._control(*self.pending)  # lockstep: the state held meanwhile

    def _report(self, change: LawChange | None) -> None:
        """Log what became of a change; a new law takes over at the next step."""
        if change is None:
            return
        items = ', '.join(change.changed)
        if change.state == 'started':
            waits = ' (use_sim_time: the next state waits for them)' if self.lockstep else ''
            self.get_logger().info(f'{items}: computing the new gains off the loop; law {self.law.name} '
                                   f'with the old values runs until they are ready{waits}')
        elif change.state == 'failed':
            self.get_logger().error(f'{items}: the new gains failed ({change.error}); '
                                    f'law {self.law.name} keeps its old values')
        else:
            if change.gains:
                self.get_logger().info(change.gains)
            self._took_over = change
            self._say_coverage()

    # -- messages -------------------------------------------------------------------
    def _pinned(self, stream: str) -> bool:
        """Tell whether the message just received on ``stream`` may be taken (no stray publishes there)."""
        pin = self.pins.get(stream)
        if pin is not None and pin.admit():
            return True
        self.rejected(stream, 'unpinned', f'publishers {pin.describe() if pin else "none"}')
        return False

    def on_reference(self, msg: JointState | bytes) -> None:
        """Keep a reference sample (from the trajectory node only)."""
        pin = self.pins['reference']
        if not pin.admit():
            if pin.unidentified() and len(self._unidentified) < UNIDENTIFIED_HELD:
                # maybe the trajectory's window from an endpoint whose node name is not known yet
                # (a busy machine's discovery): held until the graph says whose it is
                self._unidentified.append(msg)
                if self._identify is None:
                    self._identify = self.create_timer(0.05, self._identify_reference)
                return
            self.rejected('reference', 'unpinned', f'publishers {pin.describe()}')
            return
        self._take_reference(msg)

    def _end(self, timer: Timer | None) -> None:
        """Cancel and destroy ``timer``: its work is done."""
        if timer is not None:
            timer.cancel()
            self.destroy_timer(timer)

    def _identify_reference(self) -> None:
        """Take the held reference messages once their endpoint is the owner's; drop them for a stray's."""
        pin = self.pins['reference']
        pin.check()
        if pin.unidentified() and not pin.ok:
            return
        self._end(self._identify)
        self._identify = None
        held, self._unidentified = self._unidentified, []
        if pin.ok:
            self.counts['references_identified_late'] += len(held)
            for m in held:
                self._take_reference(m)
        else:
            for _ in held:
                self.rejected('reference', 'unpinned', f'publishers {pin.describe()}')

    def _take_reference(self, msg: JointState | bytes) -> None:
        msg = self._wire.read(msg)  # raw bytes (the subscription) or a JointState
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
            self._state_sub = self.create_subscription(JointState, 'state', self.on_state, QOS_STREAM,
                                                       raw=True)
            self.pins['state'] = StreamPin(self, self._state_sub, owner='plant')
        if self.pending is not None and self.pending[0] == k and not (self.lockstep and self.computing):
            self._control(*self.pending)

    def _say_what_is_missing(self) -> None:
        """Every WAIT_REPORT s without a reference sample, log who publishes the reference (or nobody).

        The controller takes states only once it holds a reference sample, so the plant waits too
        (bounded by its startup_timeout); this says which node is missing.
        """
        if self._state_sub is not None:
            self._wait_log.cancel()
            return
        topic = self.resolve_topic_name('reference')
        pubs = sorted({i.node_name for i in self.get_publishers_info_by_topic(topic)})
        self.get_logger().warn(
            f'no reference sample after {time.monotonic() - self._waiting_since:.0f} s: {topic} published '
            f'by {pubs or "nobody"}; waiting for \'trajectory\' (states are taken once a sample is in)')

    def _say_coverage(self) -> None:
        """Log what a gain law covers and what it does past it."""
        own = getattr(self.law, 'reference', None)
        if own is None:
            return
        d = self.params.values['duration']
        run = f'the run\'s duration {d:g} s' if d > 0 else 'duration 0 (a run until stopped)'
        self.get_logger().info(f'{self.law.name}: gains cover t <= {own.duration:.3f} s ({run}); past '
                               'that the last gain and feedforward are held (tracking then degrades: '
                               'give the run\'s duration under /** for every node)')

    def on_state(self, msg: JointState | bytes) -> None:
        """Answer a state (from the plant only) with a torque and its switching term."""
        if not self._pinned('state'):
            return
        msg = self._wire.read(msg)  # raw bytes (the subscription) or a JointState
        got = self.rejected.take('state', msg, names=self.names, dt_ns=self.dt_ns, last=self.last_k,
                                 max_jump=MAX_JUMP)
        if got is None:
            return
        k, row = got
        if k == self.last_k and self.lockstep and time.monotonic() - self._answered_at < HELD_COPIES:
            # a copy the plant resent while the state was held (for gains or a reference, or a
            # slow answer), delivered after the answer: the plant took that answer already, a
            # second one would step it twice
            self.counts['held_copies'] += 1
            return
        if k == self.last_k:
            # the plant resends a state whose torque it did not take (refused, or lost to a late
            # match): answer with the same torque again, without stepping the law twice
            self.counts['repeated_states'] += 1
            if self._last_out is not None:
                self._publish(*self._last_out)
            return
        x = row[:4]
        if k in self.refs and not (self.lockstep and self.computing):
            self._control(k, x)
        else:
            self.counts['waited_for_reference'] += 1
            self.pending = (k, x)

    def _control(self, k: int, x: list[float]) -> None:
        self.pending = None
        if self._took_over is not None:
            self._log_take_over(k, self._took_over)
        own = getattr(self.law, 'reference', None)
        if own is not None and not self.standing_warning and k >= len(own):
            self._outlasted(k, own)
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
        if self.lockstep:
            self._answered_at = time.monotonic()
        self.counts['torques'] += 1

    def _log_take_over(self, k: int, change: LawChange) -> None:
        self._took_over = None
        self.law_changes.append(f"{k}:{','.join(change.changed)}")
        self.get_logger().info(f"{', '.join(change.changed)}: law {self.law.name} in use from step {k} "
                               f'(t = {k * self.dt_ns / 1e9:.3f} s){change.note}')
        self.diagnostics.publish()  # the bag keeps the step

    def _outlasted(self, k: int, own) -> None:
        self.warn_once(f'the run (a state at t = {k * self.dt_ns / 1e9:.3f} s) outlasts the '
                       f'gains, which cover t <= {own.duration:.3f} s (duration '
                       f"{self.params.values['duration']:g} s): holding the last gain and "
                       "feedforward; give the run's duration under /** for every node")

    def _publish(self, u: float, switch: float) -> None:
        self.pub.publish(float64(u))  # serialized directly (uaman_ros.wire)
        self.pub_switch.publish(float64(switch))

    def close(self) -> None:
        """Stop the gains' worker and publish the final diagnostics and counts."""
        self.gains.stop()
        self.diagnostics.publish()
        counts = {**self.counts, 'rejected': self.rejected.total(), **self.rejected.counts}
        self.get_logger().info(', '.join(f'{k} {v}' for k, v in counts.items()))


def main(args: list[str] | None = None) -> int:
    """Run the controller node until Ctrl-C or SIGTERM; the exit code."""
    return run_nodes([ControllerNode], args)


if __name__ == '__main__':
    sys.exit(main())
