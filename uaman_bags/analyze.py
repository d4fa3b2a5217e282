"""``uaman analyze``: metrics, loop timing and figures of recorded runs, from their bags.

A bag becomes the same Trace as an offline run (uaman_sim.trace) and goes
through the same metrics (uaman_sim.metrics) and figures
(uaman_bags.figures), so a lockstep run and ``uaman simulate`` of its config
give the same numbers:

- samples: the ``state`` messages, one per stamp (a repeated stamp, such as a
  state the plant sent again, counts once: the first received), t_k = k dt;
  x_k = the measured state; the reference row of the same stamp;
- u_k = the torque applied over step k: the ``effort`` of state k + 1 on the
  actuated joint (after the plant's actuator, as offline), NaN at the end;
- the switching term: the ``switch_torque`` message that answered state k
  (paired by step as the torque is, ``by_step``; None when the bag has no such
  topic);
- the divergence rule of the offline simulator on the configuration stored
  in the bag (run.divergence_bound): the trace ends at the first sample whose
  error exceeds it or whose state is not finite, or at a non-finite torque.
  A node run keeps going after that point; the metrics, as offline, do not.
  (The bag holds the measured state: with sensor noise or filtering on, the
  errors are those of the measurement, offline those of the exact state.)

Loop timing comes from the recorder's receive times: steps, rate and
real-time factor, gaps in the stamps (missing samples), repeated states, the
receive period and the state-to-torque latency (receive time of a torque minus
that of the state message it answered, paired by step (``answered``), so it
includes the recorder's own delivery jitter). Parameter changes (``/parameter_events``) are listed with
the sample time from which they apply (for the controller the step at which
the new law took effect, from its /diagnostics ``law_changes``; else the first
state received after the event) and marked on the figures.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from uaman_control import LAW_KEYS
from uaman_bags.layout import BagError
from uaman_bags.reader import Recording, Stream, in_spans, parse_stray_spans, read_bag
from uaman_config.config import Config, ConfigError, resolve
from uaman_sim.metrics import DivergenceRule, metrics, percentiles
from uaman_config.params import NODES
from uaman_sim.trace import Trace

__all__ = ['Analysis', 'Progress', 'analyze', 'analyze_bag', 'check_timestamps', 'config_of',
           'controller_label', 'external_controller', 'summary_table', 'trace_of']

_NODES = ('plant', 'trajectory', 'controller')


class Progress:
    """A one-line progress report on a stream (stderr), for long or several bags.

    On a terminal the line is rewritten in place; otherwise a line is printed
    at most every ``every`` seconds. Silent when ``enabled`` is false.
    """

    def __init__(self, *, stream: TextIO | None = None, enabled: bool = True, every: float = 2.0) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = enabled and getattr(self.stream, 'isatty', lambda: False)()
        self.every = every
        self._last = 0.0
        self._dirty = False

    def __call__(self, text: str, *, final: bool = False) -> None:
        """Show ``text`` (in place on a terminal, else at most every ``every`` s)."""
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            self.stream.write('\r\x1b[K' + text + ('\n' if final else ''))
            self._dirty = not final
        elif final or now - self._last >= self.every:
            self.stream.write(text + '\n')
            self._last = now
        self.stream.flush()

    def done(self) -> None:
        """End the line rewritten in place, if one is open."""
        if self._dirty:
            self.stream.write('\n')
            self._dirty = False


@dataclass
class Analysis:
    """One bag, analysed."""

    recording: Recording
    config: Config
    trace: Trace
    metrics: dict[str, Any]
    latency_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))


# -- configuration ----------------------------------------------------------------

def config_of(rec: Recording, *, fallback: Config | None = None) -> Config:
    """Return the run's Config from the parameters the recorder stored in the bag.

    Node-only parameters (use_sim_time, wait_for, ...) are left out; the
    ``run`` section is the one the runner gave the recorder. ``fallback`` (a
    config file) is used for a bag without a configuration.
    """
    doc = rec.config or {}
    nodes = doc.get('nodes') or {}
    # an external controller's run: uaman's controller section is not the run's (defaults kept)
    need = _NODES[:2] if external_controller(doc) else _NODES
    missing = [n for n in need if not nodes.get(n)]
    if missing:
        if fallback is not None:
            return fallback
        raise BagError(f'{rec.path}: the bag holds no parameters of {", ".join(missing)} '
                       '(not recorded by uaman\'s recorder, or the node never answered); give the '
                       'config file with --config')
    raw: dict[str, Any] = {}
    for node in need:
        names = {p.name for p in NODES[node]}
        # duration: the run section's (older bags hold a plant duration and a longer reference)
        raw[node] = {'ros__parameters': {k: v for k, v in nodes[node].items()
                                         if k in names and v is not None and v != [] and k != 'duration'}}
    names = {p.name for p in NODES['run']}
    raw['run'] = {'ros__parameters': {k: v for k, v in (doc.get('run') or {}).items() if k in names}}
    try:
        return resolve(raw, doc.get('source') or str(rec.path))
    except ConfigError as exc:
        raise BagError(f'{rec.path}: the configuration in the bag is refused: {exc}') from None


def external_controller(doc: dict | None) -> str | None:
    """Return the node name of the run's external controller (docs/contract.md), None for uaman's."""
    text = str((doc or {}).get('controller') or '')
    return text.split(' ', 1)[1] if text.startswith('external ') else None


def controller_label(rec: Recording, cfg: Config) -> str:
    """Name what closed the loop: ``external (NAME)`` for an external controller, else uaman's law."""
    name = external_controller(rec.config)
    return f'external ({name})' if name else str(cfg.controller['law'])


# -- the trace --------------------------------------------------------------------

def trace_of(rec: Recording, cfg: Config, *, label: str | None = None) -> tuple[Trace, dict, np.ndarray]:
    """Return the run's Trace, its loop timing and the state-to-torque latencies (ms)."""
    st = rec.streams['state']
    dt = cfg.plant['dt']
    dt_ns = int(round(dt * 1e9))
    # sample indices k (sorted, unique) and the index of each one's first message
    ks, first = np.unique(st.stamp_ns // dt_ns, return_index=True)
    if ks.size == 0:
        raise BagError(f'{rec.path}: the bag holds no state message')
    x = st.values[first, :4]
    applied = st.values[first, 4 + cfg.model().actuated]
    recv = st.log_ns[first]
    n = ks.size
    r = np.full((n, 6), np.nan)
    ref = rec.streams.get('reference')
    ref_gaps = None
    if ref is not None and len(ref):
        rk, rfirst = np.unique(ref.stamp_ns // dt_ns, return_index=True)
        pos = np.clip(np.searchsorted(rk, ks), 0, rk.size - 1)
        hit = rk[pos] == ks
        r[hit] = ref.values[rfirst[pos[hit]]]
        ref_gaps = int(rk[-1] - rk[0] + 1 - rk.size)
    u = np.full(n, np.nan)
    # the torque applied over step k is in state k + 1's effort: unknown where k + 1 is missing
    u[:-1] = np.where(np.diff(ks) == 1, applied[1:], np.nan)
    cmd = rec.streams.get('torque')
    commanded = np.full(n, 0.0)
    latency = np.zeros(0)
    if cmd is not None:
        at, latency, value = by_step(rec, cmd, ks, dt_ns)
        commanded[at] = value
    switch = None
    if 'switch_torque' in rec.streams:
        switch = np.full(n, np.nan)
        at, _, value = by_step(rec, rec.streams['switch_torque'], ks, dt_ns)
        switch[at] = value
    # the offline divergence rule; the last sample's torque is not the run's
    end, reason = DivergenceRule(cfg.run['divergence_bound']).first(x, r, commanded[:-1])
    end = n if end is None else end
    keep = min(end + 1, n)
    u[keep - 1] = np.nan
    if switch is not None:
        switch[keep - 1] = np.nan
    t = ks[:keep].astype(float) * dt
    diverged = end < n
    tr = Trace(t=t, x=x[:keep], r=r[:keep], u=u[:keep], switch=None if switch is None else switch[:keep],
               diverged=diverged,
               divergence_time=float(t[end]) if diverged else None, divergence_reason=reason,
               label=label or rec.name)
    # loop timing, over the whole bag (not only up to a divergence)
    wall = (recv[-1] - recv[0]) / 1e9 if n > 1 else 0.0
    span = int(ks[-1] - ks[0])
    gaps = np.diff(ks) - 1
    timing = {
        'steps': span, 'first_step': int(ks[0]), 'last_step': int(ks[-1]), 'wall_time_s': wall,
        'step_rate_hz': span / wall if wall > 0 else None,
        'real_time_factor': span * dt / wall if wall > 0 else None,
        'missing_samples': int(gaps.sum()) if gaps.size else 0,
        'largest_gap_steps': int(gaps.max()) if gaps.size else 0,
        'repeated_states': int(len(st) - n),
        'missing_reference_samples': ref_gaps,
        'receive_period_ms': percentiles(np.diff(recv) / 1e6),
        'state_to_torque_latency_ms': percentiles(latency),
        'torques': len(cmd) if cmd is not None else 0,
        'ended_early': ended_early(int(ks[-1]), dt, cfg.run['duration']),
    }
    changes = law_changes(rec.diagnostics, dt)
    for ev in rec.parameter_events:
        i = int(np.searchsorted(recv, ev['log_ns']))
        ev['t'] = float(ks[min(i, n - 1)] * dt)
        # a controller change: the step at which it took effect (the controller's diagnostics)
        for ch in changes:
            if ev['node'].lstrip('/') == 'controller' and f"{ev['name']}={ev['value']}" in ch['changed']:
                ev['t'] = ch['t']
        tr.events.append((ev['t'], f"{ev['node'].lstrip('/')} {ev['name']} = {ev['value']}"))
    return tr, timing, latency


def ended_early(last_step: int, dt: float, duration: float) -> dict | None:
    """Return {t_s, duration_s} when the bag's last state (step ``last_step``) is before the run's end.

    A run of ``duration`` s ends with the state of step duration / dt; a bag whose last state
    is earlier holds a run that ended early (killed, stalled, diverged, or a recorder stopped
    first). None for a run that reached its end, or of duration 0 (until stopped).
    """
    end = int(round(duration / dt))
    if duration <= 0 or last_step >= end:
        return None
    return {'t_s': last_step * dt, 'duration_s': duration}


def answered(state_ns: np.ndarray, answer_ns: np.ndarray) -> np.ndarray:
    """Index of the state message each answer (torque) answers, -1 where none can be.

    ``state_ns``: (N,) receive times of every recorded state message, sorted; ``answer_ns``: (M,)
    those of the answers, sorted. The controller answers states in order, each message at most
    once, after it arrived: answer j answers the newest state message received before it that
    is older than the one answer j + 1 answers (from the last answer back). So a burst of
    answers after a stall goes to the burst of states before it, one each; a state refused
    (while a stray published) or never answered is skipped, never shifts the pairs after it.
    Shape (M,), into ``state_ns``.
    """
    newest = np.searchsorted(state_ns, answer_ns, side='right') - 1  # received at or before
    j = np.arange(answer_ns.size)
    # out[j] = min(newest[j], out[j + 1] - 1) = j + min over j' >= j of (newest[j'] - j')
    out = np.minimum.accumulate((newest - j)[::-1])[::-1] + j
    return np.where(out >= 0, out, -1)


def by_step(rec: Recording, answers: Stream, ks: np.ndarray, dt_ns: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pair a stream of answers (torque, switch_torque: no stamp) with the states by step.

    Returns (at, latency_ms, values), each of shape (P,): the index into ``ks`` (the trace's
    steps) of each answer whose state message is kept, the receive time of the answer minus
    that of its state message (ms, >= 0) and the answer's value. An answer of a state left out
    (a stray's span) or of a step the trace does not hold is not paired. Several answers of one
    step (a resend the controller answered again): the last one, which the plant took.
    """
    full, kept = rec.received.get('state', (rec.streams['state'], None))
    i = answered(full.log_ns, answers.log_ns)
    ok = i >= 0
    if kept is not None:
        ok[ok] = kept[i[ok]]
    j, i = np.flatnonzero(ok), i[ok]
    steps = full.stamp_ns[i] // dt_ns
    pos = np.clip(np.searchsorted(ks, steps), 0, ks.size - 1)
    hit = ks[pos] == steps
    j, i, pos = j[hit], i[hit], pos[hit]
    return pos, (answers.log_ns[j] - full.log_ns[i]) / 1e6, answers.values[j]


# -- a bag, several bags ----------------------------------------------------------

_REFERENCE_INFO: dict[str, Any] = {}


def _reference_info(cfg: Config) -> dict:
    """Return the reference's info as offline metrics give it (solved once per trajectory)."""
    key = json.dumps([cfg.trajectory, cfg.plant['model'], cfg.plant['model_parameters'],
                      cfg.run['duration'], cfg.controller['law']], sort_keys=True, default=str)
    if key not in _REFERENCE_INFO:
        _REFERENCE_INFO[key] = cfg.make_reference().info
    return _REFERENCE_INFO[key]


def analyze_bag(path: str | Path, *, label: str | None = None, fallback: Config | None = None,
                progress: Progress | None = None, prefix: str = '') -> Analysis:
    """Read one bag and compute its metrics (offline fields, plus timing and bag facts)."""
    path = Path(path)
    report = progress or Progress(enabled=False)

    def on_read(done: int, total: int) -> None:
        if total >= 100_000 or prefix:
            report(f'{prefix}{path}: read {done}/{total} messages ({100 * done // max(total, 1)} %)',
                   final=done == total)
    rec = read_bag(path, progress=on_read)
    left_out = owners_only(rec)
    if left_out.get('state') and not len(rec.streams['state']):
        raise BagError(f"{path}: every one of the bag's {left_out['state']} state messages was taken while "
                       'another endpoint published on state (uaman.strays) and is left out: no sample '
                       "of the run can be told from the stray's")
    check_timestamps(rec)
    cfg = config_of(rec, fallback=fallback)
    tr, timing, latency = trace_of(rec, cfg, label=label)
    m = metrics(tr)
    m['config'] = cfg.source
    m['controller'] = controller_label(rec, cfg)
    m['parameters'] = cfg.as_dict()
    ext = (rec.config or {}).get('external_controller')
    if ext is not None:  # never the config's law: what the external node offered, if anything
        m['parameters']['controller'] = ext
    m['reference'] = _reference_info(cfg)
    m['timing'] = timing
    m['parameter_changes'] = [{k: ev[k] for k in ('t', 'node', 'name', 'value')}
                              for ev in rec.parameter_events]
    m['law_changes'] = law_changes(rec.diagnostics, cfg.plant['dt'])
    m['diagnostics'] = rec.diagnostics  # each node's last status: level, message, counts
    m['rejected_messages'] = rejected_messages(rec.diagnostics)
    m['stray_messages'] = left_out | ({'/diagnostics': rec.diagnostics_left_out}
                                      if rec.diagnostics_left_out else {})
    doc = rec.config or {}
    m['bag'] = {'path': str(path), 'storage': rec.storage, 'ros_distro': rec.ros_distro,
                'message_counts': rec.counts, 'samples': int(len(np.unique(rec.streams['state'].stamp_ns))),
                'mode': cfg.plant.get('mode'), 'uaman_version': doc.get('uaman_version'),
                'created': doc.get('created')}
    return Analysis(recording=rec, config=cfg, trace=tr, metrics=m, latency_ms=latency)


def owners_only(rec: Recording) -> dict[str, int]:
    """Keep in ``rec.streams`` only the messages the analysis can take as their owner's.

    So that a stray's messages never become the run's numbers; returns the
    count left out per role.

    Two rules (docs/faults.md, "A stray's messages in the bag"):

    - the messages the recorder took while another endpoint published on their topic
      (custom_data ``uaman.strays``: spans of receive times per role) are left out; the
      owner's own messages of such a span go too: rclpy gives no publisher per message;
    - a JointState stream (state, reference) is one sample per stamp, sent again only as
      an exact copy (the plant resends its unanswered state; the trajectory node its
      window): every stamp whose remaining messages differ is left out whole, whichever of
      them came first (a stray that copied the owner's stamps, also one the recorder's
      spans missed: a span is what the recorder's graph showed when it took the message,
      which can lag the message).
    """
    spans = parse_stray_spans(rec.custom_data, rec.path)
    left_out = {}
    for role, stream in list(rec.streams.items()):
        keep = np.ones(len(stream), dtype=bool)
        if role in spans:
            keep &= ~in_spans(spans[role], stream.log_ns)
        if role in ('state', 'reference') and stream.stamp_ns is not None and stream.values is not None:
            keep &= ~_conflicting(stream.stamp_ns, stream.values, keep)
        if keep.all():
            continue
        left_out[role] = int((~keep).sum())
        rec.received[role] = (stream, keep)
        rec.streams[role] = Stream(log_ns=stream.log_ns[keep],
                                   stamp_ns=None if stream.stamp_ns is None else stream.stamp_ns[keep],
                                   values=None if stream.values is None else stream.values[keep])
    return left_out


SPAN_SLACK_NS = 1_000_000_000
"""A receive time may lie this far (ns) outside the bag's metadata span before it is refused."""


def _listed(idx: np.ndarray, what: np.ndarray, unit: str) -> str:
    shown = ', '.join(f'{int(i)} ({int(w)} {unit})' for i, w in zip(idx[:5], what[:5]))
    return shown + (f' and {len(idx) - 5} more' if len(idx) > 5 else '')


def check_timestamps(rec: Recording) -> None:
    """Refuse (BagError, naming the messages) a bag whose timestamps cannot be a run's.

    Two checks, after ``owners_only``:

    - every receive (log) time lies within the bag's metadata span (``rec.span_ns``, plus
      SPAN_SLACK_NS either side): a time changed after the bag was closed falls outside;
    - the state stream's header stamps never go back in receive order (the plant publishes
      its steps in order and resends only the same stamp): a message whose receive time was
      changed lands elsewhere in the order.

    Messages are named by their index in the topic's receive order (from 0) with the time
    that fails, so that a row can be found in the file by its timestamp.
    """
    problems = []
    if rec.span_ns is not None and rec.span_ns[0] <= rec.span_ns[1]:
        lo, hi = rec.span_ns[0] - SPAN_SLACK_NS, rec.span_ns[1] + SPAN_SLACK_NS
        for role, stream in rec.streams.items():
            bad = np.flatnonzero((stream.log_ns < lo) | (stream.log_ns > hi))
            if bad.size:
                problems.append(f'{len(bad)} of {len(stream)} {role} messages received outside the bag\'s '
                                f'span {rec.span_ns[0]}..{rec.span_ns[1]} ns: '
                                + _listed(bad, stream.log_ns[bad], 'ns'))
    st = rec.streams.get('state')
    if st is not None and st.stamp_ns is not None and len(st) > 1:
        back = np.flatnonzero(np.diff(st.stamp_ns) < 0) + 1
        if back.size:
            problems.append(f'{len(back)} of {len(st)} state messages stamped before the state received '
                            'ahead of them: ' + _listed(back, st.log_ns[back], 'ns received'))
    if problems:
        raise BagError(f'{rec.path}: the bag\'s timestamps are not those of a run (changed after it was '
                       'recorded?): ' + '; '.join(problems) + '; its latency and timing cannot be trusted')


def _conflicting(stamp_ns: np.ndarray, values: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Messages (shape (N,) bool) whose stamp is shared by a kept message with other values.

    ``stamp_ns``: (N,) ns; ``values``: (N, 6) rows (NaN equal to NaN); ``keep``: (N,) the
    messages still taken.
    """
    out = np.zeros(stamp_ns.shape, dtype=bool)
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        return out
    _, first, inverse = np.unique(stamp_ns[idx], return_index=True, return_inverse=True)
    rows, ref = values[idx], values[idx][first][inverse]
    differ = ~np.all((rows == ref) | (np.isnan(rows) & np.isnan(ref)), axis=1)
    bad = np.isin(inverse, np.unique(inverse[differ]))
    out[idx[bad]] = True
    return out


def _labels(recs: Sequence[Analysis]) -> list[str]:
    """Bag names, made distinct, with the controller keys in which the bags differ."""
    names = [a.recording.name + (f' (external {ext})' if (ext := external_controller(a.recording.config))
                                 else '') for a in recs]
    if len(recs) > 1:
        keys = sorted({k for a in recs if not external_controller(a.recording.config)
                       for k in a.config.controller} - {'reference_duration'})
        differ = [k for k in keys if len({json.dumps(a.config.controller.get(k)) for a in recs}) > 1]
        names = [n + ('' if external_controller(a.recording.config)
                      else _differing(a.config.controller, differ)) for n, a in zip(names, recs)]
        seen: dict[str, int] = {}
        for i, n in enumerate(names):
            seen[n] = seen.get(n, 0) + 1
            if names.count(n) > 1:
                names[i] = f'{n} #{seen[n]}'
    return names


def _differing(controller: dict, differ: list[str]) -> str:
    """Label a run as ' (law=tvlqr, beta=2.0)': the law first, then up to three differing keys.

    Keys of other laws are left out (a paper run's beta means nothing).
    """
    law = controller.get('law')
    others = {k for name, keys in LAW_KEYS.items() if name != law for k in keys} - set(LAW_KEYS.get(law, ()))
    own = [k for k in differ if k != 'law' and k not in others][:3]
    items = (['law=' + str(law)] if 'law' in differ else []) + [f'{k}={controller.get(k)}' for k in own]
    return ' (' + ', '.join(items) + ')' if items else ''


def analyze(paths: Sequence[str | Path], *, out: str | Path, fallback: Config | None = None,
            progress: Progress | None = None) -> list[Analysis]:
    """Analyse bags; write out/metrics.json and the figures (overlaid for several bags).

    metrics.json holds one run's metrics (the fields of ``uaman simulate``'s,
    plus timing, parameter_changes and bag) or, for several bags,
    ``{"runs": [...]}`` in the order given.
    """
    from uaman_bags.figures import plot_timing, plot_traces

    if not paths:
        raise BagError('no bag given')
    report = progress or Progress(enabled=False)
    several = len(paths) > 1
    results = []
    for i, p in enumerate(paths):
        prefix = f'[{i + 1}/{len(paths)}] ' if several else ''
        results.append(analyze_bag(p, fallback=fallback, progress=report, prefix=prefix))
    for a, label in zip(results, _labels(results)):
        a.trace.label = label
        a.metrics['label'] = label
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc: Any = {'runs': [a.metrics for a in results]} if several else results[0].metrics
    (out / 'metrics.json').write_text(json.dumps(doc, indent=2, default=_json) + '\n')
    if several or results[0].trace.t.size > 100_000:
        report('writing figures', final=True)
    files = plot_traces([a.trace for a in results], out, model=results[0].config.plant['model'])
    files.append(plot_timing([(a.trace.label, a.latency_ms) for a in results], out))
    report.done()
    for a in results:
        a.metrics['files'] = [str(f) for f in files]
    return results


def _json(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return None if not math.isfinite(v) else float(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def law_changes(diagnostics: dict[str, dict], dt: float) -> list[dict]:
    """Return the controller's run-time changes as they took effect: [{step, t, changed}].

    From its last diagnostics (``law_changes``: ``step:name=value,...`` items).
    """
    text = (diagnostics.get('uaman/controller') or {}).get('values', {}).get('law_changes', '')
    out = []
    for item in text.split():
        step, _, changed = item.partition(':')
        out.append({'step': int(step), 't': int(step) * dt, 'changed': changed.split(',')})
    return out


def rejected_messages(diagnostics: dict[str, dict]) -> dict[str, int]:
    """node/stream/reason -> count of messages a node rejected, from its last diagnostics."""
    out = {}
    for name, st in diagnostics.items():
        for key, value in st.get('values', {}).items():
            if key.startswith('rejected_') and value.isdigit() and int(value):
                out[f"{name.removeprefix('uaman/')}/{key.removeprefix('rejected_')}"] = int(value)
    return out


# -- the summary ------------------------------------------------------------------

def _fmt(v, fmt: str = '{:.3f}') -> str:
    if v is None:
        return '-'
    if isinstance(v, list):
        return ' / '.join(_fmt(x, '{:.4f}') for x in v)
    return fmt.format(v)


def summary_table(results: Sequence[Analysis]) -> str:
    """Make a short table of the runs: tracking, torque, switching, loop timing."""
    head = ['run', 'law', 'max|e| t>0.5 s (rad)', 'settle 0.01 (s)', 'diverged', 'peak |u| (N m)',
            'switches/s', 'steps', 'rate (Hz)', 'missing', 'latency p50/p99 (ms)', 'changes', 'rejected']
    rows = [head]
    for a in results:
        m, tm = a.metrics, a.metrics['timing']
        lat = tm['state_to_torque_latency_ms']
        rows.append([
            m['label'], m['controller'], _fmt(m['max_abs_error_after_0_5s']),
            _fmt(m['settling_time_0_01']),
            f"yes, t = {m['divergence_time']:.3f} s" if m['diverged'] else 'no',
            _fmt(m['peak_torque']), _fmt(m['switches_per_second'], '{:.0f}'), str(tm['steps']),
            _fmt(tm['step_rate_hz'], '{:.0f}'), str(tm['missing_samples']),
            f"{lat['p50']:.2f} / {lat['p99']:.2f}" if lat else '-', str(len(m['parameter_changes'])),
            str(sum(m.get('rejected_messages', {}).values()))])
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ['  '.join(v.ljust(w) for v, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, '  '.join('-' * w for w in widths))
    return '\n'.join(lines)
