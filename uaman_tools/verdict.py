"""What a run did (RunReport), whether it passed (steps, control, recording), its run.json."""

from __future__ import annotations

import json
import os
import shlex
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from uaman_config.files import os_cause

__all__ = ['PACE_LATE', 'RUN_JSON_RESERVE', 'RunReport', 'check_control', 'check_recording', 'check_steps',
           'disk_full', 'read_stats', 'reserve_run_json', 'write_report']


@dataclass
class RunReport:
    """What a run did: success, output directory, messages, statistics, divergence."""

    ok: bool
    out: Path
    mode: str
    failed: list[str] = field(default_factory=list)
    messages: list[str] = field(default_factory=list)
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    cpu_percent: dict[str, float] = field(default_factory=dict)
    cpu_loop_percent: dict[str, float] = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    bag: Path | None = None
    recorder: dict = field(default_factory=dict)
    diverged: dict | None = None
    controller: str | None = None  # the external controller's node name (None: uaman's)

    def fail(self, who: str, message: str) -> None:
        """Count ``who`` as failed (once) and say why."""
        if who not in self.failed:
            self.failed.append(who)
        self.messages.append(message)


def read_stats(path: Path, who: str, report: RunReport, out: Path | None) -> dict | None:
    """Read a node's statistics file (JSON); None, the failure in ``report``, when it is empty or cut."""
    try:
        doc = json.loads(path.read_text())
        if isinstance(doc, dict):
            return doc
        why = 'not a JSON object'
    except (OSError, ValueError) as exc:
        why = os_cause(exc) if isinstance(exc, OSError) else f'empty or cut ({exc})'
    said = any('(ENOSPC:' in m for m in report.messages)
    report.fail(who, f"the {who}'s statistics {path} cannot be read: {why}"
                + ('' if said else disk_full(out)))
    return None


def disk_full(out: Path | None) -> str:
    """``'; the file system of OUT is full (ENOSPC)'`` when under 64 kB are free there, else ''."""
    if out is None:
        return ''
    try:
        st = os.statvfs(out)
    except OSError:
        return ''
    free = st.f_bavail * st.f_frsize
    return f'; the file system of {out} is full (ENOSPC: {free} bytes free)' if free < 65536 else ''


def check_recording(report: RunReport, stats_file: Path, *, lockstep: bool, out: Path | None = None) -> None:
    """Check that the bag holds every state (and, in lockstep, every /clock) the plant published."""
    if not stats_file.exists():
        if 'recorder' not in report.failed:
            report.fail('recorder', 'the recorder wrote no statistics (was the bag closed?)' + disk_full(out))
        return
    recorder = read_stats(stats_file, 'recorder', report, out)
    if recorder is None:
        return
    report.recorder = recorder
    if recorder.get('write_error'):
        report.fail('recorder', f"the recorder stopped: {recorder['write_error']}")
    if report.recorder.get('missing_nodes'):
        report.messages.append('the bag holds no parameters of ' + ', '.join(report.recorder['missing_nodes'])
                               + ' (they did not answer the recorder in time)')
    s = report.stats
    if not s or 'states_published' not in s:
        return
    counts = report.recorder.get('counts', {})
    expect = {'/state': s['states_published']}
    if lockstep:
        expect['/clock'] = s['states_published'] - s.get('resent_states', 0)
    lost = {t: n - counts.get(t, 0) for t, n in expect.items() if counts.get(t, 0) < n}
    extra = {t: counts.get(t, 0) - n for t, n in expect.items() if counts.get(t, 0) > n}
    report.recorder['expected'] = expect
    if extra:
        # another node published there too (the bag holds every message on the topic): the
        # count cannot tell the plant's from the others', so a loss could hide behind them
        marked = report.recorder.get('stray_messages') or {}
        report.messages.append('the bag holds more messages than the plant published (another node '
                               'published on the topic): ' + ', '.join(
                                   f'{n} more than {expect[t]} on {t}'
                                   + (f' ({marked[t]} taken while a stray published)'
                                      if marked.get(t) else '')
                                   for t, n in extra.items()))
    if lost and 'recorder' not in report.failed:
        report.fail('recorder', 'the bag misses ' + ', '.join(
            f'{n} of {expect[t]} {t} messages' for t, n in lost.items()))


PACE_LATE = 0.01
"""A realtime run whose arm diverged fails ("pace") when more than this fraction of the steps it
made were late (integrated after their slot), as when it did not keep pace (issue 14's 1 %)."""


def check_steps(report: RunReport, *, expected: int) -> None:
    """Judge the plant's statistics (``report.stats``).

    A run that did not make its ``expected`` steps failed, unless the arm
    diverged, which is a result of the law, not a failure: in lockstep always
    (the offline run's own result), in real time only while the loop kept pace
    up to the divergence (at most PACE_LATE of the steps late, no torque later
    than torque_timeout, no gap); otherwise the machine, not the law, may have
    made it fall ("pace").
    """
    s = report.stats
    steps = s.get('steps', 0)
    report.diverged = s.get('diverged')
    stalled = s.get('stalled')
    if report.diverged:
        d = report.diverged
        report.messages.append(f"diverged at t = {d['t']:.3f} s ({d['reason']}); the run ended there")
        late, late_torques = s.get('late_steps', 0), s.get('late_torques', 0)
        gaps = (s.get('gaps') or {}).get('count', 0)
        if s.get('mode') == 'realtime' and (late > PACE_LATE * steps or late_torques or gaps):
            report.fail('pace', f'the loop did not keep pace before the divergence ({steps} of {expected} '
                        f'steps made, {late} of them late, {late_torques} torques later than torque_timeout, '
                        f'{gaps} gaps): the machine, not the law, may have made the arm fall')
    elif stalled:
        refused = (s.get('rejected') or {}).get('rejected_torque_unpinned', 0)
        why = (f"; {refused} torques refused while another endpoint published torque "
               f"({', '.join(s.get('stray_torque_publishers') or []) or 'a stray'}: two nodes of the "
               "controller's name, or another node publishing torque)" if refused else '')
        report.fail('plant', f"stalled at t = {stalled['t']:.3f} s ({stalled['reason']}){why}; "
                    'the run ended there')
    elif steps != expected and not report.failed:
        report.fail('plant', f'the plant took {steps} steps, expected {expected}')


def check_control(report: RunReport, dt: float) -> None:
    """Fail the run ("control") if the plant's watchdog held the safe torque at any time.

    The arm was then not controlled for longer than torque_timeout. Also say why, where known:
    the plant's loop stopped (a gap), torque refused while a stray published (unpinned).
    """
    s = report.stats
    wd = s.get('watchdog') or {}
    if not wd.get('trips'):
        return
    why = []
    gaps = s.get('gaps') or {}
    if gaps.get('count'):
        why.append(f"the plant's loop stopped {gaps['count']} times (longest {gaps['longest_s']:.3f} s)")
    refused = (s.get('rejected') or {}).get('rejected_torque_unpinned', 0)
    if refused:
        strays = ', '.join(s.get('stray_torque_publishers') or []) or 'a stray'
        why.append(f'{refused} torques refused while another endpoint published torque ({strays})')
    if s.get('held_by'):  # the strays in the graph when the watchdog tripped (a state stray, too)
        why.append(s['held_by'])
    report.fail('control', f"the arm was not controlled for {wd['steps'] * dt:.3f} s in all: no torque for "
                f"more than torque_timeout ({wd['timeout_s']:g} s) {wd['trips']} times, the safe torque held "
                'meanwhile' + (f" ({'; '.join(why)})" if why else ''))


RUN_JSON_RESERVE = 64 * 1024
"""Bytes of run.json written (a placeholder) before the nodes start: the run's own run.json then
overwrites them in place, which needs no free space (a run.json holds a few kB)."""


def reserve_run_json(path: Path) -> None:
    """Write a placeholder run.json of RUN_JSON_RESERVE bytes (``{"ok": null, "running": true}``, spaces)."""
    head = json.dumps({'ok': None, 'running': True})
    try:
        with open(path, 'w') as f:
            f.write(head + ' ' * (RUN_JSON_RESERVE - len(head) - 1) + '\n')
    except OSError:
        path.unlink(missing_ok=True)  # too little room even for it: the end says why


def write_report(report: RunReport, *, domain: int, duration: float, only: list[str] | None,
                 command: Sequence[str]) -> None:
    """Write the run directory's run.json (what ``report`` holds, the run's options) over its placeholder.

    RuntimeError (the verdict, the messages) when it cannot be written.
    """
    path = report.out / 'run.json'
    text = json.dumps({
        'ok': report.ok, 'mode': report.mode, 'duration': duration, 'domain': domain,
        'failed': report.failed, 'messages': report.messages, 'exit_codes': report.exit_codes,
        'cpu_percent': report.cpu_percent, 'cpu_loop_percent': report.cpu_loop_percent,
        'plant': report.stats, 'diverged': report.diverged,
        'only': list(only) if only is not None else None,
        'controller': f'external {report.controller}' if report.controller else 'uaman',
        'controller_command': shlex.join(command) if command else None,
        'bag': str(report.bag) if report.bag else None, 'recorder': report.recorder}, indent=2)
    try:
        with open(path, 'r+' if path.is_file() else 'w') as f:
            f.write(text)
            f.truncate()
    except OSError as exc:
        path.unlink(missing_ok=True)  # no cut run.json that a reader would take for the run's
        verdict = 'ok' if report.ok else f"FAILED ({', '.join(report.failed)})"
        raise RuntimeError(f'{path}: cannot write run.json: {os_cause(exc)}; the run was {verdict}'
                           + (f": {'; '.join(report.messages)}" if report.messages else '')) from None
