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

A run-time change never stalls the loop: a change of a gain law's key is
checked at once (refused with a reason, or accepted), its gains are computed
in a worker process (off the executor and off the interpreter lock; in real
time at nice WORKER_NICE) while the old law keeps running, and the new law takes over at a step
boundary, logged with that step. With use_sim_time (lockstep) the controller
holds the state that arrives meanwhile until the new law is ready (simulated
time waits), so the step at which a change takes effect is the first state
after it and the run stays deterministic. Each change that took effect is
listed on /diagnostics (``law_changes``: ``step:name=value,...`` items), which
the bag keeps and ``uaman analyze`` reports.

Each stream is taken from its owner's endpoint only (``state``: the plant's,
``reference``: the trajectory node's; messages.StreamPin): while another
endpoint publishes on it, every message is refused and counted (``unpinned``).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import sys
import tempfile
import time
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor

from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from uaman_control.registry import LAW_KEYS, gains_reusable
from uaman_config.config import GAIN_LAWS, GAIN_REFERENCE_KEYS, gain_reference_from, law_from
from uaman_control.tvlqr import CACHE_ENV
from uaman_traj.reference import Reference
from uaman_ros.messages import MAX_JUMP, Diagnostics, StreamPin, Throttle
from uaman_config.params import check_combinations
from uaman_config.params import NODES
from uaman_ros.ros_common import (JOINT_NAMES, LOCKSTEP_RESEND, QOS_REFERENCE, QOS_STREAM, run_nodes,
                                  stamp_ns)
from uaman_ros.node import UamanNode
from uaman_ros.realtime import die_with_parent
from uaman_ros.ros_params import ParameterSet
from uaman_ros.wire import JointStateWire, float64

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


WORKER_NICE = 10
"""Niceness of the gains' worker in real time (about a tenth of the CPU share of a normal
process beside it; nice 19 starved it for tens of seconds on a loaded machine). In lockstep
it runs at normal priority: the run waits for it."""


def _yield_cpu(pid: int, nice: int) -> None:
    """Give process ``pid`` the normal policy (not a node's SCHED_FIFO) and niceness ``nice``."""
    try:
        os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, pid, nice)
    except OSError:
        pass


def _worker_init(nice: int, parent: int) -> None:
    """Make the gains' worker yield the CPU to the loop (again, from inside) and die with the node."""
    _yield_cpu(0, nice)
    die_with_parent(parent, signal.SIGTERM)  # also when the controller dies by SIGKILL


def _compute_gains(p: dict) -> float:
    """Worker process: build the law of ``p`` (its gains land in the gain cache); seconds taken."""
    t0 = time.monotonic()
    law_from(p, gain_reference_from(p), plant_integrator=p['integrator'])
    return time.monotonic() - t0


class ControllerNode(UamanNode):
    """Closes the loop: one torque per state; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('controller', **kwargs)
        self._references: dict[tuple, object] = {}
        self._candidate = None
        self._workers: ProcessPoolExecutor | None = None
        self._builder: ThreadPoolExecutor | None = None
        self._job: tuple[Future, dict, list[str], float] | None = None  # gains being computed
        self._poll = None  # timer that takes the job's law over once it is ready
        self._queued: list[str] = []  # accepted changes whose gains are still to be computed
        self._took_over: list[str] | None = None  # changes whose law starts at the next step
        self._took_over_note = ''
        self._answered_at = -math.inf  # lockstep: wall time of the last state's answer
        self.law = None
        self.law_changes: list[str] = []  # 'step:name=value,...' of every change that took effect
        self.params = ParameterSet(self, NODES['controller'], on_change=self._on_change,
                                   check=self._check)
        p = self.params.values
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.law = self._candidate
        self.lockstep = bool(self.get_parameter('use_sim_time').value)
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
        self.diagnostics = Diagnostics(self, values=lambda: {'law': self.params.values['law'],
                                                             **self.counts,
                                                             'law_changes': ' '.join(self.law_changes),
                                                             'computing_gains': self.computing},
                                       rejections=self.rejected, warn=lambda: self.standing_warning)
        self.pub = self.create_publisher(Float64, 'torque', QOS_STREAM)
        self.pub_switch = self.create_publisher(Float64, 'switch_torque', QOS_STREAM)
        self._ref_sub = self.create_subscription(JointState, 'reference', self.on_reference, QOS_REFERENCE,
                                                 raw=True)
        self.pins = {'reference': StreamPin(self, self._ref_sub, owner='trajectory')}
        self._unidentified: list = []  # reference messages of an endpoint not identified yet
        self._identify = None
        # subscribed once the first reference sample is in: the plant starts the
        # run when it sees a node that publishes torque and subscribes to state
        self._state_sub = None
        self._waiting_since = time.monotonic()
        self._wait_log = self.create_timer(WAIT_REPORT, self._say_what_is_missing,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"law {p['law']}: " + ', '.join(
            f'{k} = {p[k]}' for k in LAW_KEYS[p['law']]))
        self._say_coverage()
        if p['law'] in GAIN_LAWS and not self.lockstep:
            self._start_workers()  # before the loop (and the memory lock): a change only hands it a job

    # -- parameters ---------------------------------------------------------------
    def _make_law(self, p: dict):
        """Build the law of the parameters; for gain laws, gains along the reference (seconds)."""
        t0 = time.monotonic()
        reference = self._gain_reference(p) if p['law'] in GAIN_LAWS else None
        law = law_from(p, reference, plant_integrator=p['integrator'])
        if reference is not None:
            self.get_logger().info(f"{p['law']}: gains along {reference.description} "
                                   f'({len(reference)} samples) in {time.monotonic() - t0:.2f} s')
        return law

    def _check(self, values: dict) -> None:
        check_combinations('controller', values)  # these raise ValueError with the reason
        same_gains = (self.law is not None and not self.computing
                      and gains_reusable(self.params.values, values))
        if self.law is None or values['law'] not in GAIN_LAWS or same_gains:
            # at start, a law without gains, or the gains in use (kept in memory): milliseconds
            self._candidate = self._make_law(values)
            return
        # a gain law at run time: every check of the law on a two-sample copy of its reference
        # (instant); the gains themselves are computed off the loop (_on_change)
        ref = self._gain_reference(values)
        law_from(values | {'horizon_extension': 0.0},
                 Reference(model=ref.model, dt=ref.dt, q=ref.q[:2], dq=ref.dq[:2], ddq=ref.ddq[:2]),
                 plant_integrator=values['integrator'])
        self._candidate = None

    def _gain_reference(self, p: dict) -> Reference:
        key = tuple(repr(p[k]) for k in GAIN_REFERENCE_KEYS)
        if key not in self._references:
            self._references = {key: gain_reference_from(p)}
        return self._references[key]

    @property
    def computing(self) -> bool:
        """An accepted change waits for its gains (the old law runs; in lockstep the state waits)."""
        return self._job is not None or bool(self._queued)

    def _on_change(self, name: str, value) -> None:
        if self._candidate is not None:  # built already: it takes over at the next step
            self._job, self._queued = None, []  # a computation still running is outdated
            self._take_over(self._candidate, [f'{name}={value}'])
            return
        # started from the timer, once the whole request (maybe several keys) is in
        self._queued.append(f'{name}={value}')
        if self._poll is None:
            # on the wall clock: with use_sim_time, /clock waits for this very law
            self._poll = self.create_timer(0.005, self._poll_job,
                                           clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _start_workers(self) -> None:
        """Start the gains' worker process (once): at start-up for a gain law in real time.

        Spawning it takes the executor's thread for about 100 ms (a process with
        locked memory and a dozen threads): done before the loop runs, a
        change of gains during the run only hands it a job.
        """
        if self._workers is not None:
            return
        if not os.environ.get(CACHE_ENV):  # the worker hands the gains over through this cache
            os.environ[CACHE_ENV] = tempfile.mkdtemp(prefix='uaman-gains-')
        nice = 0 if self.lockstep else WORKER_NICE
        self._workers = ProcessPoolExecutor(max_workers=1, initializer=_worker_init,
                                            initargs=(nice, os.getpid()),
                                            mp_context=multiprocessing.get_context('spawn'))
        self._builder = ThreadPoolExecutor(max_workers=1)
        self._workers.submit(os.getpid)  # starts the worker process now: yield its CPU from the
        for proc in list(self._workers._processes.values()):  # start, before its imports
            _yield_cpu(proc.pid, nice)

    def _stop_workers(self) -> None:
        """End the gains' worker process now, whatever it does: the node stops on the first signal.

        A shutdown alone leaves the exit waiting for the worker to read its sentinel, which a
        worker at WORKER_NICE beside busy processes (or stopped) did not do for tens of seconds:
        the runner then killed the controller (-9), its semaphores leaked and a good run failed.
        The gains it may be computing are not needed any more (the cache is written atomically).
        """
        if self._workers is None:
            return
        procs = list((self._workers._processes or {}).values())
        self._workers.shutdown(wait=False, cancel_futures=True)
        self._builder.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.kill()  # SIGKILL: also a stopped or starved worker
        for proc in procs:
            proc.join(timeout=2.0)
        self._workers = None

    def _start_job(self, p: dict, changed: list[str]) -> None:
        """Compute the gains of ``p`` in the worker process; the old law runs meanwhile."""
        self._start_workers()
        self._job = (self._builder.submit(self._build_law, p), p, changed, time.monotonic())
        self.get_logger().info(f"{', '.join(changed)}: computing the new gains off the loop; law "
                               f"{self.law.name} with the old values runs until they are ready"
                               + (' (use_sim_time: the next state waits for them)' if self.lockstep else ''))

    def _build_law(self, p: dict):
        """Return (law, s): the gains from the worker process, then the law from its gain cache.

        Runs in a thread: building the law from the cache the worker filled
        takes tens of ms of Python, interleaved with the executor instead of
        blocking it.
        """
        seconds = self._workers.submit(_compute_gains, p).result()
        return self._make_law(p), seconds

    def _poll_job(self) -> None:
        if self._job is not None:
            fut, p, changed, t0 = self._job
            if not fut.done():
                return
            self._job = None
            if self._queued:  # changed again meanwhile: compute the latest values instead
                self._queued = changed + self._queued
            else:
                try:
                    law, seconds = fut.result()
                except Exception as exc:  # say so, keep the old law
                    self.get_logger().error(f"{', '.join(changed)}: the new gains failed ({exc}); "
                                            f'law {self.law.name} keeps its old values')
                else:
                    self._take_over(law, changed, f'; gains computed off the loop in {seconds:.2f} s '
                                    f'({time.monotonic() - t0:.2f} s after the change)')
        if self._queued:
            self._start_job(dict(self.params.values), self._queued)
            self._queued = []
        elif self._job is None:
            self._poll.cancel()
            self._poll = None
            if self.pending is not None and self.pending[0] in self.refs:
                self._control(*self.pending)  # lockstep: the state held meanwhile

    def _take_over(self, law, changed: list[str], note: str = '') -> None:
        self.law = law
        self._took_over = changed
        self._took_over_note = note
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

    def _identify_reference(self) -> None:
        """Take the held reference messages once their endpoint is the owner's; drop them for a stray's."""
        pin = self.pins['reference']
        pin.check()
        if pin.unidentified() and not pin.ok:
            return
        self._identify.cancel()
        self.destroy_timer(self._identify)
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
            self._log_take_over(k)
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

    def _log_take_over(self, k: int) -> None:
        changed, self._took_over = self._took_over, None
        self.law_changes.append(f"{k}:{','.join(changed)}")
        self.get_logger().info(f"{', '.join(changed)}: law {self.law.name} in use from step {k} "
                               f'(t = {k * self.dt_ns / 1e9:.3f} s){self._took_over_note}')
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
        self._stop_workers()
        self.diagnostics.publish()
        counts = {**self.counts, 'rejected': self.rejected.total(), **self.rejected.counts}
        self.get_logger().info(', '.join(f'{k} {v}' for k, v in counts.items()))


def main(args: list[str] | None = None) -> int:
    """Run the controller node until Ctrl-C or SIGTERM; the exit code."""
    return run_nodes([ControllerNode], args)


if __name__ == '__main__':
    sys.exit(main())
