"""The plant node: integrates the arm at 1 kHz and applies the torque it receives.

Publishes ``state`` (sensor_msgs/JointState: position q, velocity q' as the
sensor measures them, exact unless the plant's noise or velocity filter is
on; effort = torque applied at each joint after the actuator's delay and
saturation; stamp = simulated time t_k = k dt) and, in lockstep, ``/clock``.
Subscribes ``torque`` (std_msgs/Float64, N m).

Safety, as on a lab rig: a non-finite torque is rejected; in real time a
torque watchdog applies ``safe_torque`` while the last torque is older than
``torque_timeout``; the actuator saturates at ``actuator_torque_limit``
(counted); a state out of ``position_bound``/``velocity_bound`` or not finite
stops the run as diverged. Only the torque of one endpoint is applied (that of
the ``torque_source`` node, pinned by its GID at the start; messages.StreamPin):
rclpy does not say which publisher sent a message, so while any other endpoint
publishes torque, whatever its node name, every torque is refused and the stray
is named. A real-time gap (the plant's process stopped or starved for more than
``torque_timeout``) is counted and reported; the states go on from the plant's
clock. Counts go out on /diagnostics.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import deque

from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from uaman_sim.rig import Rig
from uaman_sim.safety import StateBounds, Watchdog
from uaman_config.config import actuator_from, plant_from, sensor_from
from uaman_ros.messages import QUARANTINE, Diagnostics, StreamPin, Throttle
from uaman_config.params import NODES
from uaman_ros.ros_common import JOINT_NAMES, LOCKSTEP_RESEND, QOS_CLOCK, QOS_STREAM, run_nodes
from uaman_ros.node import UamanNode
from uaman_ros.ros_params import ParameterSet
from uaman_sim.timing import Samples, capacity_for
from uaman_ros.wire import JointStateWire, read_float64

__all__ = ['PlantNode', 'QUARANTINE', 'main']

WAIT_REPORT = 5.0  # s between the log lines that say what the plant still waits for


class PlantNode(UamanNode):
    """Stands in for the robot; see the module docstring for topics."""

    def __init__(self, **kwargs) -> None:
        super().__init__('plant', **kwargs)
        self.params = ParameterSet(self, NODES['plant'])
        p = self.params.values
        # safety
        self.watchdog = Watchdog(timeout=0.0 if p['mode'] == 'lockstep' else p['torque_timeout'],
                                 safe_torque=p['safe_torque'])
        self.bounds = StateBounds(position=p['position_bound'], velocity=p['velocity_bound'])
        self.rig = Rig(plant_from(p), sensor=sensor_from(p), actuator=actuator_from(p),
                       watchdog=self.watchdog, bounds=self.bounds)  # the step chain uaman simulate runs
        self.plant, self.actuator = self.rig.plant, self.rig.actuator
        model = self.plant.model
        self.names = JOINT_NAMES[model.name]
        self.actuated = model.actuated
        self.dt = p['dt']
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.lockstep = p['mode'] == 'lockstep'
        self.max_steps = int(round(p['duration'] / p['dt'])) if p['duration'] > 0 else None
        self.u = 0.0  # latest commanded torque
        self._wire = JointStateWire(self.names)
        self._last_state: bytes | None = None  # the latest state, serialized (uaman_ros.wire)
        self.started = False
        self.not_started = ''  # why the plant gave up waiting for its controller (startup_timeout)
        self.held_by = ''  # the strays in the graph at the last watchdog trip (_who_holds_the_loop)
        self._waiting_since = time.monotonic()
        self._wait_reports = 0
        self.finished = False
        self.unexpected_torques = 0
        self.early_torques = 0  # before the first state
        self.over_limit_torques = 0  # taken with |u| above actuator_torque_limit
        self.first_steps: dict[str, int] = {}  # event -> the step at which it first happened
        self.extra_window = p['extra_torque_window'] if self.lockstep else 0.0
        self._step_timer = None  # lockstep with extra_window: the step waits for it
        self.resent_states = 0
        self.late_torques = 0  # real time: arrived more than torque_timeout after their state
        self._reported = {'saturated': 0, 'late': 0}  # counts in the last WARN of the diagnostics
        self._log = Throttle()
        self.states_published = 0  # by publish_state; the resent ones are counted apart
        # statistics
        self.t_start = 0.0
        self.t_end: float | None = None
        self.torque_count = 0
        self.last_torque_wall = None
        self.late_steps = 0
        # preallocated for the run's length (uaman_sim.timing): nothing grows per step
        capacity = capacity_for(duration=p['duration'], dt=p['dt'])
        self.ticks = Samples(capacity)  # real time: periods between the timer's calls (s)
        self._last_tick: float | None = None
        self.torque_ages = Samples(capacity)
        self.latencies = Samples(capacity)
        self._sent: deque[float] = deque(maxlen=max(1, int(round(1.0 / self.dt))))  # publish times
        self.diverged: dict | None = None
        self.stalled: dict | None = None  # lockstep: no torque answered the state for stall_timeout
        self.stall_timeout = p['stall_timeout']
        self.source = p['torque_source']  # its endpoint is pinned once the run starts
        self.pin: StreamPin | None = None
        self.gaps = 0  # real time: the loop stopped for more than torque_timeout (a stopped process)
        self.gap_steps = 0
        self.longest_gap = 0.0  # s
        self.diagnostics = Diagnostics(self, values=self._diagnostic_values, rejections=self.rejected,
                                       error=lambda: (self.diverged or self.stalled or {}).get('reason', ''),
                                       warn=self._warning)

        self.state_pub = self.create_publisher(JointState, 'state', QOS_STREAM)
        self.clock_pub = self.create_publisher(Clock, '/clock', QOS_CLOCK) if self.lockstep else None
        self.torque_sub = self.create_subscription(Float64, 'torque', self.on_torque, QOS_STREAM, raw=True)
        self._wait_timer = self.create_timer(0.02, self._wait_for_controller)
        self._graph_timer = self.create_timer(0.2, self._check_sources)
        self._tick_timer = None
        self._resend_timer = None
        self.get_logger().info(
            f"{model.label}, {p['integrator']} at dt = {p['dt']} s, mode {p['mode']}; waiting for a "
            'controller on the torque topic')

    # -- start-up ---------------------------------------------------------------
    def _controller_ready(self) -> bool:
        """Tell whether a node publishes torque and subscribes to state (graph, not just counts)."""
        torque = self.resolve_topic_name('torque')
        state = self.resolve_topic_name('state')

        def known(infos):
            # endpoints whose node is not discovered yet come as _NODE_NAME_UNKNOWN_
            return {(i.node_namespace, i.node_name) for i in infos if 'UNKNOWN' not in i.node_name}
        pubs = known(self.get_publishers_info_by_topic(torque))
        subs = known(self.get_subscriptions_info_by_topic(state))
        waiting = {n.strip() for n in self.params.values['wait_for'].split(',') if n.strip()}
        controllers = sorted(name for _, name in pubs & subs)
        if self.source:
            controllers = [c for c in controllers if c == self.source]
        if not controllers or not waiting <= {name for _, name in subs}:
            self._say_what_is_missing(torque, state, pubs, subs, waiting)
            return False
        self.source = controllers[0]
        return True

    def _say_what_is_missing(self, torque: str, state: str, pubs: set, subs: set, waiting: set) -> None:
        """Every WAIT_REPORT s of waiting, log what the graph holds (a node named late or never shows).

        After ``startup_timeout`` s the plant gives up: it logs who is missing as an error and
        ends (exit code 1), so that a config naming a node that never comes fails in bounded time.
        """
        now = time.monotonic()
        timeout = self.params.values['startup_timeout']
        late = timeout > 0 and now - self._waiting_since >= timeout
        if not late and now - self._waiting_since < self._wait_reports * WAIT_REPORT + WAIT_REPORT:
            return
        self._wait_reports += 1
        infos = [*self.get_publishers_info_by_topic(torque), *self.get_subscriptions_info_by_topic(state)]
        unknown = sum('UNKNOWN' in i.node_name for i in infos)
        needed = f' ({self.source!r})' if self.source else ''
        graph = (f'{torque} published by {sorted(n for _, n in pubs) or "nobody"}, {state} taken by '
                 f'{sorted(n for _, n in subs) or "nobody"}'
                 + (f', {unknown} endpoints of nodes not identified yet' if unknown else ''))
        missing = self._missing(pubs, subs, waiting, torque=torque, state=state)
        if late:
            self.not_started = (f'not started after {timeout:g} s (startup_timeout): missing {missing}; '
                                f'the graph: {graph}')
            self.get_logger().error(f'{self.not_started}; stopping')
            self.exit_code = 1
            self._wait_timer.cancel()
            self.done = True
            return
        self.get_logger().warn(
            f'still waiting after {now - self._waiting_since:.0f} s: {graph}'
            + f'; a node that does both is needed{needed}'
            + (f', and {sorted(waiting)} taking {state}' if waiting else '')
            + f' (missing {missing}; giving up after startup_timeout = {timeout:g} s)')

    def _missing(self, pubs: set, subs: set, waiting: set, *, torque: str, state: str) -> str:
        """Name who the start waits for and is not in the graph: the controller, the wait_for nodes."""
        both = {n for _, n in pubs & subs}
        half = sorted({n for _, n in pubs} - {n for _, n in subs})
        why = (f' ({", ".join(map(repr, half))} publishes {torque} but takes no {state}: a uaman controller '
               'takes it once it holds a reference sample; is the trajectory node there?)' if half else '')
        out = []
        if self.source and self.source not in both:
            out.append(f'{self.source!r} (torque_source) publishing {torque} and taking {state}'
                       + (why if self.source in half else ''))
        elif not self.source and not both:
            out.append(f'a controller publishing {torque} and taking {state}{why}')
        out += [f'{w!r} (wait_for) taking {state}' for w in sorted(waiting - {n for _, n in subs})]
        return ', '.join(out) or 'nothing (its endpoints were not matched yet)'

    def _check_sources(self) -> None:
        """Torque is taken only from the pinned endpoint (graph check, messages.StreamPin)."""
        if self.pin is not None:
            self.pin.check()

    @property
    def strays(self) -> set[str]:
        """Node names of the endpoints that publish torque besides the pinned one."""
        return self.pin.stray_names if self.pin is not None else set()

    def _wait_for_controller(self) -> None:
        if self.started or not self._controller_ready():
            return
        self._wait_timer.cancel()
        # let the endpoints match after discovery before the first sample
        self._wait_timer = self.create_timer(0.3, self._start)

    def _start(self) -> None:
        self._wait_timer.cancel()
        if self.started:
            return
        self.started = True
        self.pin = StreamPin(self, self.torque_sub, owner=self.source, quarantine=QUARANTINE)
        self.pin.check()
        self.t_start = time.monotonic()
        self.cpu_start = time.process_time()
        self.get_logger().info(f'controller {self.source!r} found; starting (its torque only)')
        self.publish_state()
        if self.lockstep:
            # a state may be lost by a node whose endpoints matched late (the
            # trajectory node then stops streaming ahead): after LOCKSTEP_RESEND without a
            # torque, send the latest state again (the controller ignores repeats); after
            # stall_timeout, end the run as stalled
            self._progress_wall = self._resent_wall = time.monotonic()
            self._resend_timer = self.create_timer(0.5, self._resend_stalled)
        else:
            self._tick_timer = self.create_timer(self.dt, self.on_tick)

    def _resend_stalled(self) -> None:
        now = time.monotonic()
        waited = now - self._progress_wall
        if self.finished:
            self._resend_timer.cancel()
        elif self.stall_timeout > 0 and waited >= self.stall_timeout:
            why = (f'no torque for the state at step {self.k} for {waited:.1f} s (stall_timeout)'
                   + self._who_holds_the_loop())
            self.stalled = {'t': self.k * self.dt, 'step': self.k, 'reason': why}
            self.get_logger().error(f'stalled at t = {self.k * self.dt:.3f} s: {why}; stopping')
            self.finish()
        elif now - max(self._progress_wall, self._resent_wall) >= LOCKSTEP_RESEND:
            self._resent_wall = now
            self.resent_states += 1
            self.get_logger().warn(f'no torque for the state at step {self.k} for {waited:.0f} s; '
                                   'sending it again' + self._who_holds_the_loop())
            self._sent.clear()
            self._sent.append(now)
            self.state_pub.publish(self._last_state)

    def _who_holds_the_loop(self) -> str:
        """Name the strays that make the loop's streams refused ('' if none): why no torque comes.

        Another endpoint on ``state`` makes the controller refuse every state, one on ``torque``
        makes this plant refuse every torque (messages.StreamPin), while it is in the graph,
        also one that never sends a message, and one of a process killed without closing until
        its DDS lease ends (about 20 s with Fast DDS).
        """
        state = self.resolve_topic_name('state')
        me = (self.get_namespace(), self.get_name())
        infos = self.get_publishers_info_by_topic(state)
        own = [i for i in infos if (i.node_namespace, i.node_name) == me]
        others = sorted({i.node_name for i in infos if (i.node_namespace, i.node_name) != me}
                        | ({me[1]} if len(own) > 1 else set()))
        parts = []
        if others:
            parts.append(f'{", ".join(map(repr, others))} also publishing on {state} (the controller refuses '
                         'every state while another endpoint is there)')
        if self.strays:
            parts.append(f'{", ".join(map(repr, sorted(self.strays)))} also publishing on '
                         f'{self.pin.topic} (every torque refused meanwhile)')
        if not parts:
            return ''
        return ('; the graph holds ' + ' and '.join(parts) + ': a stray stops the loop while its endpoint '
                'is in the graph, also when it sends nothing, and after a kill -9 until its DDS lease ends '
                '(about 20 s)')

    # -- the loop ---------------------------------------------------------------
    @property
    def k(self) -> int:
        """Steps taken."""
        return self.rig.k

    @property
    def applied(self) -> float:
        """Torque applied over the last step, after watchdog and actuator (N m)."""
        return self.rig.applied

    def publish_state(self) -> None:
        """Publish the measured state of step k (and /clock in lockstep)."""
        x = self.rig.measured
        t_ns = self.k * self.dt_ns
        effort = [0.0, 0.0]
        effort[self.actuated] = self.applied
        if self.clock_pub is not None:
            c = Clock()
            c.clock.sec, c.clock.nanosec = divmod(t_ns, 1_000_000_000)
            self.clock_pub.publish(c)
        self._sent.append(time.monotonic())
        self._last_state = self._wire.pack(t_ns, x[:2], x[2:], effort)
        self.state_pub.publish(self._last_state)
        self.states_published += 1

    def _advance(self, now: float) -> None:
        if self.last_torque_wall is not None:
            age = now - self.last_torque_wall
            self.torque_ages.add(age)
        else:
            age = now - self.t_start  # the first torque has the same time to arrive
        rig = self.rig
        rig.step(self.u, age=age)
        t = (rig.k - 1) * self.dt  # the step just taken
        if rig.event == 'tripped':
            self._first('watchdog')
            held = self._who_holds_the_loop()  # a graph read, once per trip
            self.held_by = held.removeprefix('; ') or self.held_by
            self.get_logger().warn(f'no torque for {self.watchdog.timeout * 1e3:.0f} ms at t = '
                                   f'{t:.3f} s: applying the safe torque '
                                   f'{self.watchdog.safe_torque} N m{held}')
        elif rig.event == 'recovered':
            self.get_logger().info(f'torque resumed at t = {t:.3f} s')
        if rig.saturated and self._log.due('saturated'):
            self.get_logger().warn(
                f'torque saturated at t = {t:.3f} s: {rig.applied:+g} N m applied '
                f'(actuator_torque_limit); {self.actuator.saturated_steps} steps so far')
        why = rig.violation
        if why:
            self.diverged = {'t': self.k * self.dt, 'step': self.k, 'reason': why}
            self.get_logger().error(f'diverged at t = {self.k * self.dt:.3f} s: {why}; stopping')
            self.finish()
        elif self.max_steps is not None and self.k >= self.max_steps:
            self.finish()

    def finish(self) -> None:
        """End the run once: stop the timer, note the wall and CPU time, publish the diagnostics."""
        if not self.finished:
            self.finished = True
            self.t_end = time.monotonic()  # the run's wall time ends here, not when the node closes
            self.cpu_end = time.process_time()
            if self._tick_timer is not None:
                self._tick_timer.cancel()
            if not (self.diverged or self.stalled):
                self.get_logger().info(f'run complete: {self.k} steps, t = {self.k * self.dt:.3f} s')
            self.diagnostics.publish()  # the final word, also on divergence
            self.done = True

    def on_torque(self, msg: Float64 | bytes) -> None:
        """Take a torque (from the torque source only) for the next step; note its latency."""
        now = time.monotonic()
        # the state this torque answers (the i-th torque the i-th state), refused or not
        if self.watchdog.tripped and self.torque_count and self._sent:
            # torques stopped and resumed (a restarted controller): the states sent meanwhile stay
            # unanswered, this torque answers the newest (from the start every state is answered)
            sent = self._sent[-1]
            self._sent.clear()
        else:
            sent = self._sent.popleft() if self._sent else None
        u = read_float64(msg)  # raw bytes (the subscription) or a Float64
        if not math.isfinite(u):
            self._refuse('non_finite', f'{u}; keeping {self.u}')
            return
        if self.pin is not None and not self.pin.admit(now):
            # a message cannot be traced to its publisher: refuse all while a stray exists
            self._refuse('unpinned', f'publishers {self.pin.describe()}')
            return
        if self._step_timer is not None:  # a second torque for the state of this step
            self._refuse('extra', f'{u} for the state at step {self.k}, answered already')
            return
        if sent is not None:
            latency = now - sent
            self.latencies.add(latency)
            if not self.lockstep and 0.0 < self.watchdog.timeout < latency:
                # applied all the same (it is the latest torque), but the loop is too slow
                self.late_torques += 1
                self._first('late')
                if self._log.due('late'):
                    self.get_logger().warn(
                        f'a torque arrived {latency * 1e3:.0f} ms after its state (torque_timeout '
                        f'{self.watchdog.timeout * 1e3:.0f} ms); {self.late_torques} late so far')
        self.torque_count += 1
        self.last_torque_wall = now
        if not self.started or self.finished:
            self.unexpected_torques += 1
            if not self.started:
                self.early_torques += 1
                self._first('early')
            return
        if self.actuator is not None and 0.0 < self.actuator.torque_limit < abs(u):
            self.over_limit_torques += 1  # (saturated when applied: saturated_steps)
            self._first('over_limit')
        self.u = u
        if self.lockstep:
            self._progress_wall = now
            if self.extra_window > 0.0:
                step = self.k
                self._step_timer = self.create_timer(self.extra_window, lambda: self._step_after_window(step))
                return
            self._advance(now)
            self.publish_state()

    def _step_after_window(self, step: int) -> None:
        """Lockstep with extra_torque_window: the window of ``step`` is over, take that step.

        Once only: a timer that fires again before it is destroyed (a late executor) finds its
        step taken.
        """
        if self._step_timer is None or step != self.k:
            return
        self._step_timer.cancel()
        self.destroy_timer(self._step_timer)
        self._step_timer = None
        if not self.finished:
            self._advance(time.monotonic())
            self.publish_state()

    def _first(self, event: str) -> None:
        self.first_steps.setdefault(event, self.k)

    def _refuse(self, reason: str, detail: str) -> None:
        """Reject a torque (counted, ``rejected_torque_<reason>``), noting the step of the first."""
        self.rejected('torque', reason, detail)
        self._first(f'rejected_torque_{reason}')

    def on_tick(self) -> None:
        """Real time: integrate every 1 ms slot due, publish the latest state."""
        now = time.monotonic()
        if self._last_tick is not None:
            self.ticks.add(now - self._last_tick)
        self._last_tick = now
        due = int((now - self.t_start) / self.dt)
        if self.max_steps is not None:
            due = min(due, self.max_steps)
        n = due - self.k
        if n <= 0:
            return
        self.late_steps += n - 1
        if 0.0 < self.watchdog.timeout < (n - 1) * self.dt:
            # the loop did not run for longer than torque_timeout (a stopped or starved process):
            # the slots are integrated now (the watchdog's safe torque), the states go on from here
            self.gaps += 1
            self.gap_steps += n - 1
            self.longest_gap = max(self.longest_gap, (n - 1) * self.dt)
            self.get_logger().warn(f'the loop stopped for {(n - 1) * self.dt:.3f} s at t = '
                                   f'{self.k * self.dt:.3f} s (more than torque_timeout): {n - 1} steps '
                                   f'integrated at once; {self.gaps} gaps so far')
        for _ in range(n):
            self._advance(now)
            if self.finished:
                break
        self.publish_state()

    # -- report -----------------------------------------------------------------
    def _warning(self) -> str:
        """WARN of the diagnostics: the watchdog's safe torque, saturation since the last report."""
        parts = []
        if self.watchdog.tripped:
            parts.append(f'no torque for {self.watchdog.timeout:g} s: '
                         f'safe torque {self.watchdog.safe_torque:g} N m')
        now = {'saturated': self.actuator.saturated_steps if self.actuator else 0, 'late': self.late_torques}
        new = {k: now[k] - self._reported[k] for k in now}
        self._reported = now
        if new['saturated']:
            parts.append(f"torque saturated at +-{self.actuator.torque_limit:g} N m "
                         f"in {new['saturated']} steps")
        if new['late']:
            parts.append(f"{new['late']} torques arrived more than {self.watchdog.timeout:g} s "
                         'after their state')
        return '; '.join(parts)

    def _diagnostic_values(self) -> dict:
        return {'steps': self.k, 'late_steps': self.late_steps, 'torques': self.torque_count,
                'torque_source': self.source, 'stray_torque_publishers': ','.join(sorted(self.strays)),
                'watchdog_tripped': self.watchdog.tripped, 'watchdog_trips': self.watchdog.trips,
                'late_torques': self.late_torques, 'gaps': self.gaps, 'gap_steps': self.gap_steps,
                'watchdog_steps': self.watchdog.tripped_steps,
                'saturated_steps': self.actuator.saturated_steps if self.actuator else 0}

    @property
    def rejected_torques(self) -> int:
        """Torque messages refused so far."""
        return self.rejected.total('torque')

    def stats(self) -> dict:
        """Return the run's statistics (the ``stats_file``): steps, timing, watchdog, rejections."""
        wall = ((self.t_end or time.monotonic()) - self.t_start) if self.started else 0.0
        sim = self.k * self.dt
        return {
            'mode': 'lockstep' if self.lockstep else 'realtime',
            'steps': self.k, 'sim_time_s': sim, 'wall_time_s': wall,
            'step_rate_hz': self.k / wall if wall > 0 else None,
            'real_time_factor': sim / wall if wall > 0 else None,
            'late_steps': self.late_steps,
            'cpu_percent': (100.0 * ((self.cpu_end if self.t_end else time.process_time()) - self.cpu_start)
                            / wall) if wall > 0 else None,
            # the loop's window on CLOCK_MONOTONIC (shared by the run's processes): the runner
            # measures every node's CPU over it
            'loop_monotonic_s': [self.t_start, self.t_end or time.monotonic()] if self.started else None,
            'tick_period_ms': self.ticks.summary(1e3),
            'torque_age_ms': self.torque_ages.summary(1e3),
            'state_to_torque_latency_ms': self.latencies.summary(1e3),
            'torques_received': self.torque_count,
            'rejected_torques': self.rejected_torques,
            'unexpected_torques': self.unexpected_torques, 'early_torques': self.early_torques,
            'over_limit_torques': self.over_limit_torques,
            'first_steps': dict(self.first_steps), 'resent_states': self.resent_states,
            'late_torques': self.late_torques,
            'states_published': self.states_published + self.resent_states,
            'final_state': list(self.plant.state),
            'diverged': self.diverged, 'stalled': self.stalled, 'not_started': self.not_started or None,
            'held_by': self.held_by or None,
            'watchdog': {'timeout_s': self.watchdog.timeout, 'trips': self.watchdog.trips,
                         'steps': self.watchdog.tripped_steps},
            'gaps': {'count': self.gaps, 'steps': self.gap_steps, 'longest_s': self.longest_gap},
            'saturated_steps': self.actuator.saturated_steps if self.actuator else 0,
            'torque_source': self.source, 'stray_torque_publishers': sorted(self.strays),
            'rejected': dict(self.rejected.counts),
        }

    def close(self) -> None:
        """Write the statistics to ``stats_file`` and log the run in one line."""
        s = self.stats()
        path = self.params.values['stats_file']
        if path:
            with open(path, 'w') as f:
                json.dump(s, f, indent=2)
        self.get_logger().info(
            f"{s['steps']} steps in {s['wall_time_s']:.2f} s wall, "
            f"real-time factor {s['real_time_factor'] or 0:.3f}, late steps {s['late_steps']}")


def main(args: list[str] | None = None) -> int:
    """Run the plant node until its duration, Ctrl-C or SIGTERM; the exit code."""
    return run_nodes([PlantNode], args)


if __name__ == '__main__':
    sys.exit(main())
