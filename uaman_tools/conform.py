"""``uaman conform``: run the user's controller through the nodes and report each breach of the contract.

A conformance run is ``uaman run --controller-cmd`` with two watchers: the
plant counts a second torque for one state (``extra_torque_window``: in
lockstep it waits EXTRA_WINDOW s before each step; a stall ends the run
after STALL s), and a graph watch (its own
rclpy context on the run's domain, every 0.1 s) sees what no message shows:
the torque publisher's type and QoS against the plant's subscription, nodes of
the controller's name, a controller that publishes on the plant's or the
trajectory's topics, and a restart (a new endpoint after the first left).
Everything else comes from the plant's statistics and the bag. One run in
lockstep (the protocol) and one in real time (the timing), by default.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from uaman_config.config import Config
from uaman_tools.external import UAMAN_NODES, split_command
from uaman_tools.domains import pick_domain
from uaman_tools.options import columns
from uaman_tools.runner import run
from uaman_tools.verdict import RunReport

__all__ = ['EXTRA_WINDOW', 'Breach', 'Conformance', 'GraphWatch', 'breaches_of', 'conform', 'table']

EXTRA_WINDOW = 0.002
"""s the lockstep plant waits after a torque for a second one to the same state."""

RESTART_GAP = 1.0
"""s by which a newer endpoint of the controller must outlast one that left, to be a restart."""

STALL = 10.0
"""s without a torque after which a lockstep conformance run ends as stalled (at most)."""

TORQUE_TYPE = 'std_msgs/msg/Float64'
PLANT_TOPICS = ('/state', '/reference', '/clock')


@dataclass
class Breach:
    """One rule of docs/contract.md broken: how often, from which step, and what was seen."""

    rule: str
    count: int
    first_step: int | None
    detail: str


@dataclass
class GraphSeen:
    """What the graph watch saw of the controller's node during a run."""

    name: str | None = None
    wrong_type: dict[str, str] = field(default_factory=dict)  # endpoint -> its type
    incompatible_qos: dict[str, str] = field(default_factory=dict)  # endpoint -> the reason
    endpoints: dict[str, list[float]] = field(default_factory=dict)  # torque endpoint: first, last seen (s)
    restarts: int = 0
    most_nodes: int = 0  # nodes of its name at once, at most
    plant_topics: dict[str, str] = field(default_factory=dict)  # topic -> its type


class GraphWatch(threading.Thread):
    """Reads the domain's graph every ``period`` s until ``stop()``: see the module docstring."""

    def __init__(self, domain: int, *, discovery: str = 'LOCALHOST', name: str | None = None,
                 period: float = 0.1) -> None:
        """Watch ``domain`` for the controller ``name`` (None: the first non-uaman node publishing torque)."""
        super().__init__(daemon=True, name='uaman-graph-watch')
        self.domain, self.discovery, self.period = domain, discovery, period
        self.seen = GraphSeen(name=name)
        self._done = threading.Event()
        self._ready = threading.Event()
        self.error: str | None = None

    def stop(self) -> GraphSeen:
        """End the watch; return what it saw."""
        self._done.set()
        self.join(10.0)
        return self.seen

    def start(self) -> None:
        """Start, and return once the watch's node exists (so nothing early is missed)."""
        super().start()
        self._ready.wait(30.0)

    def run(self) -> None:
        """Watch (the thread's body)."""
        from uaman_ros.ros_common import QOS_STREAM, graph_probe

        try:
            with graph_probe(self.domain, discovery=self.discovery, name='uaman_conform') as node:
                self._ready.set()
                while not self._done.wait(self.period):
                    self._look(node, QOS_STREAM)
        except Exception as exc:  # the watch must never take the run down with it
            self.error = f'{type(exc).__name__}: {exc}'
        finally:
            self._ready.set()

    def _look(self, node, plant_qos) -> None:
        from uaman_ros.ros_common import cannot_match

        s = self.seen
        pubs = [i for i in node.get_publishers_info_by_topic('/torque')
                if 'UNKNOWN' not in i.node_name and i.node_name not in UAMAN_NODES]
        if s.name is None and pubs:
            s.name = pubs[0].node_name
        if s.name is None:
            return
        now = time.monotonic()
        for info in (i for i in pubs if i.node_name == s.name):
            gid = bytes(info.endpoint_gid).hex()  # (one participant per process: the whole GID)
            s.endpoints.setdefault(gid, [now, now])[1] = now
            cannot = cannot_match(info, type_name=TORQUE_TYPE, reader=plant_qos)
            if 'type' in cannot:
                s.wrong_type[gid] = cannot['type']
            if 'qos' in cannot:
                s.incompatible_qos[gid] = cannot['qos']
        # a restart: an endpoint that left while one seen after it stayed on (by a second or more;
        # at the end of the run all leave together)
        spans = list(s.endpoints.values())
        s.restarts = sum(any(b[0] > a[0] and b[1] > a[1] + RESTART_GAP for b in spans) for a in spans)
        names = [n for n, _ in node.get_node_names_and_namespaces()]
        s.most_nodes = max(s.most_nodes, names.count(s.name))
        for topic in PLANT_TOPICS:
            for info in node.get_publishers_info_by_topic(topic):
                if info.node_name == s.name:
                    s.plant_topics[topic] = info.topic_type


@dataclass
class Conformance:
    """One conformance run: its mode, the breaches, the timing figures and where its files are."""

    mode: str
    controller: str | None
    breaches: list[Breach]
    figures: dict
    out: Path
    ok: bool = False
    notes: list[str] = field(default_factory=list)


def _rejected(stats: dict, reason: str) -> int:
    return int((stats.get('rejected') or {}).get(f'rejected_torque_{reason}', 0))


def breaches_of(report: RunReport, seen: GraphSeen, *, cfg: Config,
                mode: str) -> tuple[list[Breach], list[str]]:
    """Return the contract's breaches in one run (its report and the graph watch), and notes."""
    s, first = report.stats or {}, (report.stats or {}).get('first_steps') or {}
    out: list[Breach] = []
    notes: list[str] = []

    def add(rule: str, count: int, step: int | None, detail: str) -> None:
        if count:
            out.append(Breach(rule, int(count), step, detail))
    add('torque type', len(seen.wrong_type), 0,
        f"torque published as {', '.join(sorted(set(seen.wrong_type.values())))}, not {TORQUE_TYPE}")
    add('torque QoS', len(seen.incompatible_qos), 0,
        'incompatible with the plant\'s subscription (RELIABLE, VOLATILE): '
        + '; '.join(sorted(set(seen.incompatible_qos.values()))))
    if not s.get('steps'):
        why = '; '.join(report.messages) or 'the plant never started'
        add('no torque', 1, 0, f'no step was taken: {why}')
    elif s.get('stalled'):
        add('no torque', 1, s['stalled']['step'], s['stalled']['reason'])
    trips = (s.get('watchdog') or {}).get('trips', 0)
    add('no torque', trips, first.get('watchdog'),
        f"real time: no torque for torque_timeout ({(s.get('watchdog') or {}).get('timeout_s')} s) "
        f'{trips} times, the safe torque held')
    add('more than one torque per state', _rejected(s, 'extra'), first.get('rejected_torque_extra'),
        'a second torque came for a state already answered (lockstep: it would move the next step)')
    add('non-finite torque', _rejected(s, 'non_finite'), first.get('rejected_torque_non_finite'),
        'NaN or infinite torque, rejected')
    limit = float(cfg.plant['actuator_torque_limit'])
    if limit > 0:  # the plant's count: the bag may miss torques sent before its reader matched
        add('out-of-limit torque', s.get('over_limit_torques', 0), first.get('over_limit'),
            f'|u| above actuator_torque_limit {limit:g} N m')
    else:
        notes.append('out-of-limit torques not checked: the config sets no plant actuator_torque_limit')
    add('torque before the first state', s.get('early_torques', 0), 0, 'published before any state came')
    add('publishes the plant\'s or the trajectory\'s topics', len(seen.plant_topics), 0,
        ', '.join(f'{t} ({ty})' for t, ty in sorted(seen.plant_topics.items())))
    died = [m for m in report.messages if 'died during the run' in m or 'before any node of it' in m]
    add('died', len(died), s.get('steps') if died else None, '; '.join(died))
    add('restarted', seen.restarts, None, f'{seen.restarts + 1} torque endpoints one after the other')
    add('two nodes of its name', int(seen.most_nodes > 1), 0,
        f'{seen.most_nodes} nodes named {seen.name!r} at once')
    add('torque refused while another endpoint published', _rejected(s, 'unpinned'),
        first.get('rejected_torque_unpinned'), ', '.join(s.get('stray_torque_publishers') or []))
    if mode == 'realtime':
        add('late answer', s.get('late_torques', 0), first.get('late'),
            'torques more than torque_timeout after their state')
    return out, notes


def conform(cfg: Config, command: Sequence[str], *, out: Path,
            modes: Sequence[str] = ('lockstep', 'realtime'), duration: float = 3.0,
            controller: str | None = None, domain: int | None = None, discovery: str = 'LOCALHOST',
            log=print) -> list[Conformance]:
    """Run ``command`` as the controller once per mode; write out/conform.json; return the results."""
    command = split_command(command)
    if not math.isfinite(duration) or duration <= 0:
        raise ValueError(f'duration must be a finite number of seconds > 0, got {duration}')
    results = []
    for mode in modes:
        d = domain if domain is not None else pick_domain()
        watch = GraphWatch(d, discovery=discovery, name=controller)
        watch.start()
        run_cfg = cfg.with_overrides('plant', extra_torque_window=EXTRA_WINDOW,
                                     stall_timeout=min(cfg.plant['stall_timeout'] or STALL, STALL)
                                     ) if mode == 'lockstep' else cfg
        try:
            report = run(run_cfg, out=out / mode, mode=mode, duration=duration, domain=d,
                         discovery=discovery, controller=controller, controller_cmd=command, log=log)
        finally:
            seen = watch.stop()
        breaches, notes = breaches_of(report, seen, cfg=cfg, mode=mode)
        if watch.error:
            notes.append(f'the graph watch failed ({watch.error}): type, QoS, restarts not checked')
        s = report.stats or {}
        keys = ('steps', 'torques_received', 'torque_age_ms', 'state_to_torque_latency_ms', 'late_torques',
                'real_time_factor')
        figures = {k: s.get(k) for k in keys}
        results.append(Conformance(mode=mode, controller=seen.name or report.controller, breaches=breaches,
                                   figures=figures, out=out / mode, ok=not breaches, notes=notes))
        time.sleep(0.5)  # the run's participants gone before the next one picks a domain
    (out / 'conform.json').write_text(json.dumps(
        {'command': list(command), 'conforms': all(r.ok for r in results),
         'runs': [asdict(r) | {'out': str(r.out)} for r in results]}, indent=2, default=str))
    return results


def table(results: Sequence[Conformance]) -> str:
    """Make a table of every run's breaches, then the timing figures and the verdict."""
    rows = [['mode', 'breach', 'count', 'first step', 'what was seen']]
    for r in results:
        for b in r.breaches:
            rows.append([r.mode, b.rule, str(b.count), '-' if b.first_step is None else str(b.first_step),
                         b.detail[:100]])
    lines = columns(rows) if len(rows) > 1 else []
    for r in results:
        f = r.figures
        lat, age = f.get('state_to_torque_latency_ms') or {}, f.get('torque_age_ms') or {}
        timing = (f", state-to-torque latency p50 {lat['p50']:.3f} / p99 {lat['p99']:.3f} ms" if lat else '')
        timing += (f", torque age p50 {age['p50']:.3f} / p99 {age['p99']:.3f} ms" if age else '')
        lines.append(f"{r.mode}: {f.get('steps') or 0} steps, {f.get('torques_received') or 0} torques"
                     f"{timing}, late answers {f.get('late_torques') or 0}: "
                     + ('conforms' if r.ok else f'{len(r.breaches)} breaches'))
        lines += [f'{r.mode}: note: {n}' for n in r.notes]
    name = next((r.controller for r in results if r.controller), None)
    verdict = all(r.ok for r in results)
    lines.append(f"controller {name or '(none found)'}: "
                 + ('conforms to docs/contract.md' if verdict else 'does NOT conform to docs/contract.md'))
    return '\n'.join(lines)
