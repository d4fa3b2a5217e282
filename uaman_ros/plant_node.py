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

The loop itself (torques taken or refused, steps, the real-time tick, resends,
stalls, statistics) is uaman_sim.loop.PlantLoop, free of ROS; this node wires
it to parameters, topics, timers and the graph.
"""

from __future__ import annotations

import json
import sys
import time
from functools import partial
from typing import Any

from rclpy.timer import Timer

from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from uaman_config.config import loop_from
from uaman_ros.messages import QUARANTINE, Diagnostics, StreamPin
from uaman_config.params import NODES
from uaman_ros.ros_common import JOINT_NAMES, QOS_CLOCK, QOS_STREAM, run_nodes
from uaman_ros.node import UamanNode
from uaman_ros.ros_params import ParameterSet
from uaman_ros.wire import JointStateWire, read_float64

__all__ = ['PlantNode', 'QUARANTINE', 'main']

WAIT_REPORT = 5.0  # s between the log lines that say what the plant still waits for


class PlantNode(UamanNode):
    """Stands in for the robot; see the module docstring for topics. Its loop: ``loop`` (uaman_sim.loop)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('plant', **kwargs)
        self.params = ParameterSet(self, NODES['plant'])
        p = self.params.values
        # the step chain uaman simulate runs, with the rig's safety and the counts
        self.loop = loop_from(p, say=self._say, refuse=partial(self.rejected, 'torque'),
                              holding=self._who_holds_the_loop, admit=self._unpinned)
        model = self.loop.rig.plant.model
        self.actuated = model.actuated
        self.dt_ns = int(round(self.loop.dt * 1e9))
        self._effort = [0.0, 0.0]  # the state's effort, reused every step
        self._wire = JointStateWire(JOINT_NAMES[model.name])
        self._last_state: bytes | None = None  # the latest state, serialized (uaman_ros.wire)
        self.not_started = ''  # why the plant gave up waiting for its controller (startup_timeout)
        self._waiting_since = time.monotonic()
        self._wait_reports = 0
        self.source = p['torque_source']  # its endpoint is pinned once the run starts
        self.pin: StreamPin | None = None
        self.diagnostics: Diagnostics = Diagnostics(self, values=self._diagnostic_values,
                                                    error=self.loop.error, warn=self.loop.warning)

        self.state_pub = self.create_publisher(JointState, 'state', QOS_STREAM)
        self.clock_pub = self.create_publisher(Clock, '/clock', QOS_CLOCK) if self.loop.lockstep else None
        self.torque_sub = self.create_subscription(Float64, 'torque', self.on_torque, QOS_STREAM, raw=True)
        self._wait_timer = self.create_timer(0.02, self._wait_for_controller)
        self._graph_timer = self.create_timer(0.2, self._check_sources)
        self._tick_timer: Timer | None = None
        self._resend_timer: Timer | None = None
        self.get_logger().info(
            f"{model.label}, {p['integrator']} at dt = {p['dt']} s, mode {p['mode']}; waiting for a "
            'controller on the torque topic')

    def _say(self, level: str, text: str) -> None:
        """Log a line of the loop (level 'info', 'warn' or 'error')."""
        log = self.get_logger()  # one call site per severity: rclpy refuses a site's change of severity
        if level == 'error':
            log.error(text)
        elif level == 'warn':
            log.warn(text)
        else:
            log.info(text)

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
        self.pin = StreamPin(self, self.torque_sub, owner=self.source, quarantine=QUARANTINE)
        self.pin.check()
        self.loop.start(time.monotonic(), cpu=time.process_time())
        self.get_logger().info(f'controller {self.source!r} found; starting (its torque only)')
        self.publish_state()
        if self.loop.lockstep:  # a lost state is sent again, a run without torques stalls
            self._resend_timer = self.create_timer(0.5, self._resend_stalled)
        else:
            self._tick_timer = self.create_timer(self.loop.dt, self.on_tick)

    def _unpinned(self, now: float) -> str:
        """Why a torque received at ``now`` is refused: sent while a stray publishes ('' if not)."""
        # a message cannot be traced to its publisher: refuse all while a stray exists
        if self.pin is None or self.pin.admit(now):
            return ''
        return f'publishers {self.pin.describe()}'

    def _resend_stalled(self) -> None:
        if self.finished:
            if self._resend_timer is not None:
                self._resend_timer.cancel()
            return
        what = self.loop.check_progress(time.monotonic())
        if what == 'stalled':
            self.finish()
        elif what == 'resend':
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
                         f'{self.torque_sub.topic_name} (every torque refused meanwhile)')
        if not parts:
            return ''
        return ('; the graph holds ' + ' and '.join(parts) + ': a stray stops the loop while its endpoint '
                'is in the graph, also when it sends nothing, and after a kill -9 until its DDS lease ends '
                '(about 20 s)')

    # -- the loop (uaman_sim.loop) -----------------------------------------------
    @property
    def k(self) -> int:
        """Steps taken."""
        return self.loop.rig.k

    @property
    def applied(self) -> float:
        """Torque applied over the last step, after watchdog and actuator (N m)."""
        return self.loop.rig.applied

    @property
    def started(self) -> bool:
        """Tell whether the run has started: its controller was found."""
        return self.loop.started

    @property
    def finished(self) -> bool:
        """Whether the run has ended (duration, divergence or stall)."""
        return self.loop.finished

    def publish_state(self) -> None:
        """Publish the measured state of step k (and /clock in lockstep)."""
        x = self.loop.rig.measured
        t_ns = self.k * self.dt_ns
        effort = self._effort
        effort[self.actuated] = self.applied
        if self.clock_pub is not None:
            c = Clock()
            c.clock.sec, c.clock.nanosec = divmod(t_ns, 1_000_000_000)
            self.clock_pub.publish(c)
        self.loop.state_sent(time.monotonic())
        self._last_state = self._wire.pack(t_ns, x[:2], x[2:], effort)
        self.state_pub.publish(self._last_state)

    def _step(self, now: float) -> None:
        """Take one step, end the run if it is over, publish the state."""
        if self.loop.advance(now):
            self.finish()
        self.publish_state()

    def finish(self) -> None:
        """End the run once: stop the timer, note the wall and CPU time, publish the diagnostics."""
        if self.loop.finish(time.monotonic(), cpu=time.process_time()):
            if self._tick_timer is not None:
                self._tick_timer.cancel()
            self.diagnostics.publish()  # the final word, also on divergence
            self.done = True

    def on_torque(self, msg: Float64 | bytes) -> None:
        """Take a torque (from the torque source only) for the next step; note its latency."""
        now = time.monotonic()
        what = self.loop.take(read_float64(msg), now)  # raw bytes (the subscription) or a Float64
        if what == 'step':
            self._step(now)
        elif what == 'wait':  # lockstep with extra_torque_window: a second torque is refused meanwhile
            step = self.k
            timer = self.create_timer(self.loop.extra_window, lambda: self._step_after_window(step, timer))

    def _step_after_window(self, step: int, timer: Timer) -> None:
        """Lockstep with extra_torque_window: the window of ``step`` is over, take that step.

        Once only: a timer that fires again before it is destroyed (a late executor) finds its
        window closed.
        """
        if not self.loop.window_over(step):
            return
        timer.cancel()
        self.destroy_timer(timer)
        if not self.finished:
            self._step(time.monotonic())

    def on_tick(self) -> None:
        """Real time: integrate every 1 ms slot due, publish the latest state."""
        if self.loop.tick(time.monotonic()):
            if self.loop.ended:
                self.finish()
            self.publish_state()

    # -- report -----------------------------------------------------------------
    def _diagnostic_values(self) -> dict[str, Any]:
        return {**self.loop.values(), 'torque_source': self.source,
                'stray_torque_publishers': ','.join(sorted(self.strays))}

    @property
    def rejected_torques(self) -> int:
        """Torque messages refused so far."""
        return self.rejected.total('torque')

    def stats(self) -> dict[str, Any]:
        """Return the run's statistics (the ``stats_file``): steps, timing, watchdog, rejections."""
        return {**self.loop.stats(time.monotonic(), cpu=time.process_time()),
                'rejected_torques': self.rejected_torques, 'not_started': self.not_started or None,
                'torque_source': self.source, 'stray_torque_publishers': sorted(self.strays),
                'rejected': dict(self.rejected.counts)}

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
