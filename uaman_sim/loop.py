"""The plant's loop without ROS: what a torque is worth, when a step is due, the run's counts.

As ros2_control splits the hardware interface, the controller and the manager
that owns the loop, the plant node (uaman_ros/plant_node.py) is wiring:
parameters, topics, timers and the graph. ``PlantLoop`` is the loop: it steps
the Rig (watchdog, actuator, plant, sensor, bounds), accepts or refuses each
torque, integrates the real-time slots due, decides when a lockstep state is
sent again and when the run has stalled, and keeps the timing samples and
counts of the ``stats_file`` and /diagnostics. It reads no clock: each call is
given ``now`` (monotonic s), so tests drive time. It logs through
``say(level, text)`` (level 'info', 'warn' or 'error').
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

from uaman_sim.imperfections import Actuator, Sensor
from uaman_sim.plant import Plant
from uaman_sim.rig import Rig
from uaman_sim.safety import StateBounds, Watchdog
from uaman_sim.timing import Samples, Throttle, capacity_for

__all__ = ['LOCKSTEP_RESEND', 'LOG_PERIOD', 'PlantLoop']

LOG_PERIOD = 1.0
"""Seconds between two log lines of one kind (saturation, late torques)."""

LOCKSTEP_RESEND = 2.0
"""Lockstep: wall seconds without a torque after which the plant sends its latest state again."""


class PlantLoop:
    """The plant's run: torques in, steps taken, states to send, statistics out.

    Args:
        plant: the integrated dynamics; its ``dt`` is the step.
        mode: 'lockstep' (one step per torque) or 'realtime' (a step per ``dt`` of ``now``).
        duration: the run's length (s); 0: until stopped.
        sensor, actuator: the rig's imperfections (None: off).
        torque_timeout: real time: the watchdog's longest torque age (s); 0: off (always off in lockstep).
        safe_torque: applied while the watchdog has tripped (N m).
        position_bound, velocity_bound: the state's bounds (0: none).
        extra_torque_window: lockstep: how long (s) a step waits for a second torque to refuse.
        stall_timeout: lockstep: the run ends as stalled after this long without a torque (0: never).
        resend_after: lockstep: the latest state is sent again after this long without a torque (s).
        say: logs a line, ``say(level, text)``.
        refuse: counts a refused torque, ``refuse(reason, detail)`` (``rejected_torque_<reason>``).
        holding: why no torque comes, from the graph ('; the graph holds ...', or '').
        admit: why a torque received at ``now`` is refused for its sender, ``admit(now)`` ('' if not).
    """

    def __init__(self, plant: Plant, *, mode: str, duration: float, sensor: Sensor | None = None,
                 actuator: Actuator | None = None, torque_timeout: float = 0.0, safe_torque: float = 0.0,
                 position_bound: float = 0.0, velocity_bound: float = 0.0, extra_torque_window: float = 0.0,
                 stall_timeout: float = 0.0, resend_after: float = LOCKSTEP_RESEND,
                 say: Callable[[str, str], None], refuse: Callable[[str, str], None],
                 holding: Callable[[], str], admit: Callable[[float], str]) -> None:
        self.lockstep = mode == 'lockstep'
        self.watchdog = Watchdog(timeout=0.0 if self.lockstep else torque_timeout, safe_torque=safe_torque)
        self.rig = Rig(plant, sensor=sensor, actuator=actuator, watchdog=self.watchdog,
                       bounds=StateBounds(position=position_bound, velocity=velocity_bound))
        self.dt = plant.dt
        self.max_steps = int(round(duration / self.dt)) if duration > 0 else None
        self.extra_window = extra_torque_window if self.lockstep else 0.0
        self.stall_timeout = stall_timeout
        self.resend_after = resend_after
        self._say, self._refuse, self._holding, self._admit = say, refuse, holding, admit
        self.u = 0.0  # latest commanded torque
        self.started = False
        self.finished = False
        self.t_start = 0.0
        self.t_end: float | None = None
        self.cpu_start = 0.0
        self.cpu_end = 0.0
        self.window: int | None = None  # lockstep with extra_window: the step whose window is open
        self.last_torque_wall: float | None = None  # when the latest torque came (s)
        self._progress = 0.0  # lockstep: when the latest torque was taken
        self._resent = 0.0  # lockstep: when the latest state was sent again
        self._last_tick: float | None = None
        # when the states not answered yet were sent, oldest first (the i-th torque answers the i-th state)
        self._sent: deque[float] = deque(maxlen=max(1, int(round(1.0 / self.dt))))
        # preallocated for the run's length (uaman_sim.timing): nothing grows per step
        capacity = capacity_for(duration=duration, dt=self.dt)
        self.ticks = Samples(capacity)  # real time: periods between the ticks (s)
        self.torque_ages = Samples(capacity)
        self.latencies = Samples(capacity)  # from a state's sending to the torque that answers it
        self.torque_count = 0
        self.unexpected_torques = 0  # before the start or after the end
        self.early_torques = 0  # before the first state
        self.over_limit_torques = 0  # taken with |u| above actuator_torque_limit
        self.late_torques = 0  # real time: arrived more than torque_timeout after their state
        self.late_steps = 0
        self.gaps = 0  # real time: the loop stopped for more than torque_timeout (a stopped process)
        self.gap_steps = 0
        self.longest_gap = 0.0  # s
        self.resent_states = 0
        self.states_published = 0  # by state_sent; the resent ones are counted apart
        self.first_steps: dict[str, int] = {}  # event -> the step at which it first happened
        self.diverged: dict[str, Any] | None = None
        self.stalled: dict[str, Any] | None = None  # lockstep: no torque answered the state for stall_timeout
        self.held_by = ''  # the strays in the graph at the last watchdog trip (``holding``)
        self._reported = {'saturated': 0, 'late': 0}  # counts in the last warning
        self._log = Throttle(LOG_PERIOD)  # one line of a kind per LOG_PERIOD

    @property
    def k(self) -> int:
        """Steps taken."""
        return self.rig.k

    @property
    def saturated_steps(self) -> int:
        """Steps whose torque the actuator saturated."""
        return self.rig.actuator.saturated_steps if self.rig.actuator is not None else 0

    @property
    def ended(self) -> bool:
        """Whether the run is over: diverged, stalled or at max_steps."""
        return (self.diverged is not None or self.stalled is not None
                or (self.max_steps is not None and self.k >= self.max_steps))

    # -- the run ----------------------------------------------------------------
    def start(self, now: float, *, cpu: float = 0.0) -> None:
        """Start the run at ``now`` (CPU time ``cpu``)."""
        self.started = True
        self.t_start = self._progress = self._resent = now
        self.cpu_start = cpu

    def state_sent(self, now: float) -> None:
        """Note that the state of step k goes out at ``now`` (the torque that answers it gives a latency)."""
        self._sent.append(now)
        self.states_published += 1

    def finish(self, now: float, *, cpu: float = 0.0) -> bool:
        """End the run at ``now`` (CPU time ``cpu``); True the first time only."""
        if self.finished:
            return False
        self.finished = True
        self.t_end = now  # the run's wall time ends here, not when the node closes
        self.cpu_end = cpu
        if not (self.diverged or self.stalled):
            self._say('info', f'run complete: {self.k} steps, t = {self.k * self.dt:.3f} s')
        return True

    def take(self, u: float, now: float) -> str:
        """Take torque ``u`` received at ``now`` for the next step; return what the caller does now.

        'step': ``advance`` and send the state (lockstep); 'wait': the same once the
        extra_torque_window of this step is over (``window_over``); '': nothing (refused,
        real time, or outside the run).
        """
        sent = self._answered()  # refused or not, a torque answers a state
        if not math.isfinite(u):
            return self._refused('non_finite', f'{u}; keeping {self.u}')
        why = self._admit(now)
        if why:
            return self._refused('unpinned', why)
        if self.window is not None:  # a second torque for the state of this step
            return self._refused('extra', f'{u} for the state at step {self.k}, answered already')
        if sent is not None:
            self._latency(now - sent, now)
        self.torque_count += 1
        self.last_torque_wall = now
        if not self.started or self.finished:
            self.unexpected_torques += 1
            if not self.started:
                self.early_torques += 1
                self._first('early')
            return ''
        actuator = self.rig.actuator
        if actuator is not None and 0.0 < actuator.torque_limit < abs(u):
            self.over_limit_torques += 1  # (saturated when applied: saturated_steps)
            self._first('over_limit')
        self.u = u
        if not self.lockstep:
            return ''
        self._progress = now
        if self.extra_window > 0.0:
            self.window = self.k
            return 'wait'
        return 'step'

    def window_over(self, step: int) -> bool:
        """Close the extra_torque_window of ``step``: True once, if it was open (a timer may fire twice)."""
        if self.window is None or self.window != step:
            return False
        self.window = None
        return True

    def advance(self, now: float) -> bool:
        """Take one step at ``now`` with the latest torque; True when the run ends with it."""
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
            held = self._holding()  # a graph read, once per trip
            self.held_by = held.removeprefix('; ') or self.held_by
            self._say('warn', f'no torque for {self.watchdog.timeout * 1e3:.0f} ms at t = {t:.3f} s: '
                              f'applying the safe torque {self.watchdog.safe_torque} N m{held}')
        elif rig.event == 'recovered':
            self._say('info', f'torque resumed at t = {t:.3f} s')
        if rig.saturated and self._log.due('saturated', now):
            self._say('warn', f'torque saturated at t = {t:.3f} s: {rig.applied:+g} N m applied '
                              f'(actuator_torque_limit); {self.saturated_steps} steps so far')
        if rig.violation:
            self.diverged = {'t': self.k * self.dt, 'step': self.k, 'reason': rig.violation}
            self._say('error', f'diverged at t = {self.k * self.dt:.3f} s: {rig.violation}; stopping')
        return self.ended

    def tick(self, now: float) -> int:
        """Real time: integrate every ``dt`` slot due at ``now`` since the start; return the steps taken."""
        if self._last_tick is not None:
            self.ticks.add(now - self._last_tick)
        self._last_tick = now
        due = int((now - self.t_start) / self.dt)
        if self.max_steps is not None:
            due = min(due, self.max_steps)
        n = due - self.k
        if n <= 0:
            return 0
        self.late_steps += n - 1
        gap = (n - 1) * self.dt
        if 0.0 < self.watchdog.timeout < gap:
            # the loop did not run for longer than torque_timeout (a stopped or starved process):
            # the slots are integrated now (the watchdog's safe torque), the states go on from here
            self.gaps += 1
            self.gap_steps += n - 1
            self.longest_gap = max(self.longest_gap, gap)
            self._say('warn', f'the loop stopped for {gap:.3f} s at t = {self.k * self.dt:.3f} s (more than '
                              f'torque_timeout): {n - 1} steps integrated at once; {self.gaps} gaps so far')
        for _ in range(n):
            if self.advance(now):
                break
        return n

    def check_progress(self, now: float) -> str:
        """Lockstep, without a torque since the last: 'stalled', 'resend' (send the state again) or ''.

        A state may be lost by a node whose endpoints matched late (the trajectory node then
        stops streaming ahead): after ``resend_after`` s without a torque the latest state is sent
        again (the controller ignores repeats); after ``stall_timeout`` s the run ends as stalled.
        """
        waited = now - self._progress
        if self.stall_timeout > 0 and waited >= self.stall_timeout:
            why = (f'no torque for the state at step {self.k} for {waited:.1f} s (stall_timeout)'
                   + self._holding())
            self.stalled = {'t': self.k * self.dt, 'step': self.k, 'reason': why}
            self._say('error', f'stalled at t = {self.k * self.dt:.3f} s: {why}; stopping')
            return 'stalled'
        if now - max(self._progress, self._resent) >= self.resend_after:
            self._resent = now
            self.resent_states += 1
            self._say('warn', f'no torque for the state at step {self.k} for {waited:.0f} s; sending it again'
                      + self._holding())
            self._sent.clear()  # the resent state is the one the next torque answers
            self._sent.append(now)
            return 'resend'
        return ''

    def _answered(self) -> float | None:
        """Return when the state the torque just received answers was sent (None: none sent).

        The i-th torque answers the i-th state; but when torques stopped and resumed (a
        restarted controller), the states sent meanwhile stay unanswered and it answers the newest.
        """
        if self.watchdog.tripped and self.torque_count and self._sent:
            sent = self._sent[-1]
            self._sent.clear()
            return sent
        return self._sent.popleft() if self._sent else None

    def _latency(self, latency: float, now: float) -> None:
        """Note a state-to-torque latency; in real time one over torque_timeout is late."""
        self.latencies.add(latency)
        if not self.lockstep and 0.0 < self.watchdog.timeout < latency:
            # applied all the same (it is the latest torque), but the loop is too slow
            self.late_torques += 1
            self._first('late')
            if self._log.due('late', now):
                self._say('warn', f'a torque arrived {latency * 1e3:.0f} ms after its state (torque_timeout '
                                  f'{self.watchdog.timeout * 1e3:.0f} ms); {self.late_torques} late so far')

    def _refused(self, reason: str, detail: str) -> str:
        """Refuse a torque (``refuse``), noting the step of the first of its reason; return ''."""
        self._refuse(reason, detail)
        self._first(f'rejected_torque_{reason}')
        return ''

    def _first(self, event: str) -> None:
        self.first_steps.setdefault(event, self.k)

    # -- report -----------------------------------------------------------------
    def error(self) -> str:
        """Why the run ended early (the ERROR of the diagnostics), '' while it has not."""
        return str((self.diverged or self.stalled or {}).get('reason', ''))

    def warning(self) -> str:
        """WARN of the diagnostics: the watchdog's safe torque, saturation and late torques since the last."""
        parts = []
        if self.watchdog.tripped:
            parts.append(f'no torque for {self.watchdog.timeout:g} s: '
                         f'safe torque {self.watchdog.safe_torque:g} N m')
        now = {'saturated': self.saturated_steps, 'late': self.late_torques}
        new = {k: now[k] - self._reported[k] for k in now}
        self._reported = now
        if new['saturated'] and self.rig.actuator is not None:
            parts.append(f"torque saturated at +-{self.rig.actuator.torque_limit:g} N m "
                         f"in {new['saturated']} steps")
        if new['late']:
            parts.append(f"{new['late']} torques arrived more than {self.watchdog.timeout:g} s "
                         'after their state')
        return '; '.join(parts)

    def values(self) -> dict[str, Any]:
        """Return the loop's values of the diagnostics."""
        return {'steps': self.k, 'late_steps': self.late_steps, 'torques': self.torque_count,
                'watchdog_tripped': self.watchdog.tripped, 'watchdog_trips': self.watchdog.trips,
                'late_torques': self.late_torques, 'gaps': self.gaps, 'gap_steps': self.gap_steps,
                'watchdog_steps': self.watchdog.tripped_steps, 'saturated_steps': self.saturated_steps}

    def stats(self, now: float, *, cpu: float = 0.0) -> dict[str, Any]:
        """Return the run's statistics at ``now`` (CPU time ``cpu``): steps, timing, watchdog, counts."""
        end = self.t_end if self.t_end is not None else now
        wall = end - self.t_start if self.started else 0.0
        sim = self.k * self.dt
        cpu_used = (self.cpu_end if self.t_end is not None else cpu) - self.cpu_start
        return {
            'mode': 'lockstep' if self.lockstep else 'realtime',
            'steps': self.k, 'sim_time_s': sim, 'wall_time_s': wall,
            'step_rate_hz': self.k / wall if wall > 0 else None,
            'real_time_factor': sim / wall if wall > 0 else None,
            'late_steps': self.late_steps,
            'cpu_percent': 100.0 * cpu_used / wall if wall > 0 else None,
            # the loop's window on CLOCK_MONOTONIC (shared by the run's processes): the runner
            # measures every node's CPU over it
            'loop_monotonic_s': [self.t_start, end] if self.started else None,
            'tick_period_ms': self.ticks.summary(1e3),
            'torque_age_ms': self.torque_ages.summary(1e3),
            'state_to_torque_latency_ms': self.latencies.summary(1e3),
            'torques_received': self.torque_count,
            'unexpected_torques': self.unexpected_torques, 'early_torques': self.early_torques,
            'over_limit_torques': self.over_limit_torques,
            'first_steps': dict(self.first_steps), 'resent_states': self.resent_states,
            'late_torques': self.late_torques,
            'states_published': self.states_published + self.resent_states,
            'final_state': list(self.rig.state),
            'diverged': self.diverged, 'stalled': self.stalled,
            'held_by': self.held_by or None,
            'watchdog': {'timeout_s': self.watchdog.timeout, 'trips': self.watchdog.trips,
                         'steps': self.watchdog.tripped_steps},
            'gaps': {'count': self.gaps, 'steps': self.gap_steps, 'longest_s': self.longest_gap},
            'saturated_steps': self.saturated_steps,
        }
