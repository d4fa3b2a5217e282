"""Reading a run's bag back: its streams, configuration, parameter changes and diagnostics."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader

from uaman_bags.layout import CONFIG_TOPIC, STRAYS_KEY, TOPICS, BagError, bag_files, storage_of, typestore
from uaman_bags.mcap import check_mcap

__all__ = ['Recording', 'Stream', 'in_spans', 'parse_stray_spans', 'read_bag']

_LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
_CDR_LE = b'\x00\x01\x00\x00'
"""The encapsulation header of little-endian CDR, as the nodes publish."""


@dataclass
class Stream:
    """One topic's messages in receive order.

    Attributes:
        log_ns: receive (log) times, ns since the epoch, shape (N,).
        stamp_ns: header stamps (ns), shape (N,), for JointState; else None.
        values: per-message numbers: (N, 6) position, velocity, effort for
            JointState (NaN where a field does not hold 2 values), (N,) data
            for Float64.
    """

    log_ns: np.ndarray
    stamp_ns: np.ndarray | None = None
    values: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.log_ns)


@dataclass
class Recording:
    """What a bag holds of a run."""

    path: Path
    storage: str
    counts: dict[str, int]
    config: dict | None
    streams: dict[str, Stream]
    parameter_events: list[dict] = field(default_factory=list)
    diagnostics: dict[str, dict] = field(default_factory=dict)
    """The last /diagnostics status of each node: name -> {level, message, values}."""
    custom_data: dict[str, str] = field(default_factory=dict)
    ros_distro: str | None = None
    closed: bool = True
    span_ns: tuple[int, int] | None = None
    """(first, after the last) receive time of the bag's messages by its metadata (ns), or None."""
    diagnostics_left_out: int = 0
    """/diagnostics messages taken while a stray published there (uaman.strays): not read."""
    received: dict[str, tuple[Stream, np.ndarray]] = field(default_factory=dict)
    """Role -> (the stream as recorded, (N,) bool: its messages kept in ``streams``), for the roles
    whose messages the analysis thinned (uaman_bags.analyze.owners_only)."""

    @property
    def name(self) -> str:
        """A short label: the bag directory's name, or its parent's for ``.../bag``."""
        p = self.path.parent if self.path.is_file() else self.path
        return p.parent.name if p.name == 'bag' and p.parent.name else p.name


def _check(path: Path) -> None:
    if not path.exists():
        raise BagError(f'{path}: no such bag (the path does not exist)')
    if path.is_dir():
        files = bag_files(path)
        if (path / 'metadata.yaml').exists():
            return
        if files:
            raise BagError(f'{path}: the bag was not closed (no metadata.yaml; was the recorder '
                           f'killed?); `uaman repair {path}` rewrites what it holds into a closed bag')
        raise BagError(f'{path}: not a rosbag2 bag (no metadata.yaml and no .mcap or .db3 file)')
    if storage_of(path) is None or not path.is_file():
        raise BagError(f'{path}: not a bag (a rosbag2 directory, .mcap or .db3 file)')


def _topic_names(config: dict | None) -> dict[str, str]:
    """Role -> absolute topic name, from the recorder's config or the defaults."""
    names = {k: (k if k.startswith('/') else '/' + k) for k in TOPICS}
    if config and isinstance(config.get('topics'), dict):
        names.update({k: v for k, v in config['topics'].items() if k in names})
    return names


def _joint_rows(msg) -> list[float]:
    row: list[float] = []
    for arr in (msg.position, msg.velocity, msg.effort):
        row.extend(arr if len(arr) == 2 else (np.nan, np.nan))
    return row


def read_bag(path: str | Path, *, progress: Callable[[int, int], None] | None = None) -> Recording:
    """Read a run's bag (directory, .mcap or .db3); BagError says why one cannot be used.

    ``progress(done, total)`` is called every 20000 messages and at the end.
    """
    path = Path(path)
    _check(path)
    files = [path] if path.is_file() else bag_files(path)
    for file in files:
        if storage_of(file) == 'mcap':
            check_mcap(file, repairable=path.is_dir())
    ts = typestore()
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises several kinds
        raise BagError(f'{path}: cannot read the bag: {exc}') from None
    try:
        storage = (storage_of(files[0]) if files else None) or 'mcap'
        counts = {c.topic: c.msgcount for c in reader.connections}
        if reader.message_count == 0:
            raise BagError(f'{path}: the bag is empty (no messages)')
        custom = dict(reader.storage.metadata.custom or {})
        diagnostics_strays = parse_stray_spans(custom, path).get('/diagnostics')
        left_out = 0
        span = (int(reader.start_time), int(reader.end_time))
        distro = reader.ros_distro
        config = None
        cfg_conns = [c for c in reader.connections if c.topic == CONFIG_TOPIC
                     and c.msgtype == 'std_msgs/msg/String']
        try:
            if cfg_conns:  # (no connections would mean all of them)
                for _, _, raw in reader.messages(connections=cfg_conns):
                    config = json.loads(ts.deserialize_cdr(raw, 'std_msgs/msg/String').data)
            if config is None and 'uaman.config' in custom:
                config = json.loads(custom['uaman.config'])
        except (ValueError, TypeError) as exc:
            raise BagError(f'{path}: the configuration in {CONFIG_TOPIC} is not JSON: {exc}') from None
        except Exception as exc:  # rosbags' ReaderError, SerdeError: damage
            raise BagError(f'{path}: the bag is damaged: its configuration cannot be read '
                           f'({type(exc).__name__}: {str(exc)[:200]})') from None
        if config is not None and not isinstance(config, dict):
            raise BagError(f'{path}: the configuration in {CONFIG_TOPIC} is not a JSON object')
        names = _topic_names(config)
        by_name = {v: k for k, v in names.items()}
        conns = [c for c in reader.connections if c.topic in by_name
                 and c.msgtype == TOPICS[by_name[c.topic]]]
        if not any(by_name[c.topic] == 'state' and c.msgcount for c in conns):
            raise BagError(f"{path}: not a uaman run: no {names['state']} topic of type "
                           f"{TOPICS['state']} (the bag holds {sorted(counts) or 'nothing'})")
        total = sum(c.msgcount for c in conns)
        log: dict[str, list[int]] = {k: [] for k in TOPICS}
        stamps: dict[str, list[int]] = {'state': [], 'reference': []}
        values: dict[str, list] = {k: [] for k in ('state', 'reference', 'torque', 'switch_torque')}
        events: list[dict] = []
        diagnostics: dict[str, dict] = {}
        role_of = {c.id: by_name[c.topic] for c in conns}
        f64 = struct.Struct('<d')
        done = 0
        read = {c.id: 0 for c in conns}
        messages = reader.messages(connections=conns)
        while True:
            try:
                item = next(messages, None)
                if item is None:
                    break
                conn, t, raw = item
                role = role_of[conn.id]
                if type(t) is not int or not 0 <= t < 2**63:  # a sqlite3 row's text, real or NULL
                    raise ValueError(f'its receive time {str(t)[:24]!r} is not ns since the epoch')
                if bytes(raw[:4]) != _CDR_LE:
                    raise ValueError(f'not a CDR message (header {bytes(raw[:4]).hex()})')
                if role in ('torque', 'switch_torque') and len(raw) != 12:
                    raise ValueError(f'a Float64 of {len(raw)} bytes')
                log[role].append(t)
                if role in ('state', 'reference'):
                    msg = ts.deserialize_cdr(raw, TOPICS[role])
                    stamps[role].append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
                    values[role].append(_joint_rows(msg))
                elif role in ('torque', 'switch_torque'):
                    values[role].append(f64.unpack_from(raw, 4)[0])  # CDR header, then the double
                elif role == '/parameter_events':
                    events.extend(_changes(ts.deserialize_cdr(raw, TOPICS[role]), t))
                elif role == '/diagnostics' and diagnostics_strays is not None and \
                        in_spans(diagnostics_strays, np.asarray([t]))[0]:
                    left_out += 1  # taken while another endpoint published there: not the run's word
                elif role == '/diagnostics':
                    for st in ts.deserialize_cdr(raw, TOPICS[role]).status:
                        diagnostics[st.name] = {'level': _LEVELS.get(int(st.level), str(st.level)),
                                                'message': st.message,
                                                'values': {kv.key: kv.value for kv in st.values}}
            except Exception as exc:  # rosbags' ReaderError, SerdeError, struct.error ...: damage
                raise BagError(f'{path}: the bag is damaged: message {done + 1} cannot be read '
                               f'({type(exc).__name__}: {str(exc)[:200]}); its numbers cannot be trusted'
                               ) from None
            read[conn.id] += 1
            done += 1
            if progress is not None and done % 20000 == 0:
                progress(done, total)
        short = [f'{c.topic} {read[c.id]} of {c.msgcount}' for c in conns if read[c.id] < c.msgcount]
        if short:
            raise BagError(f'{path}: the bag does not hold the messages its metadata counts ('
                           + ', '.join(short) + '): rows are missing or the bag is damaged')
        more = [f'{c.topic} {read[c.id]} for {c.msgcount}' for c in conns if read[c.id] > c.msgcount]
        if more:
            raise BagError(f'{path}: the bag holds more messages than its metadata counts ('
                           + ', '.join(more) + '): rows were added after it was closed, or its '
                           'metadata.yaml belongs to another bag; its numbers cannot be trusted')
        if progress is not None:
            progress(done, total)
    finally:
        reader.close()
    streams = {}
    for role in TOPICS:
        if role in ('/parameter_events', '/diagnostics') or names[role] not in counts:
            continue
        v = values.get(role)
        streams[role] = Stream(
            log_ns=np.asarray(log[role], dtype=np.int64),
            stamp_ns=np.asarray(stamps[role], dtype=np.int64) if role in stamps else None,
            values=None if v is None else (np.asarray(v, dtype=float).reshape(len(v), 6) if role in stamps
                                           else np.asarray(v, dtype=float)))
    return Recording(path=path, storage=storage, counts=counts, config=config, streams=streams,
                     parameter_events=events, diagnostics=diagnostics, custom_data=custom,
                     ros_distro=distro, span_ns=span, diagnostics_left_out=left_out)


def parse_stray_spans(custom: Mapping[str, str], path: Path | str) -> dict[str, np.ndarray]:
    """Return the recorder's stray spans (custom_data ``uaman.strays``) per role, shape (K, 2) int64 ns.

    BagError names the key when it is not JSON of {role: [[first_ns, last_ns], ...]} with
    0 <= first <= last < 2^63.
    """
    try:
        spans = json.loads(custom.get(STRAYS_KEY, '{}'))
    except ValueError:
        raise BagError(f'{path}: {STRAYS_KEY} in the metadata is not JSON') from None
    if not isinstance(spans, dict):
        raise BagError(f'{path}: {STRAYS_KEY} in the metadata is not a mapping of roles to spans')
    out = {}
    for role, items in spans.items():
        if not items:
            continue
        ok = isinstance(items, list) and all(
            isinstance(p, list) and len(p) == 2 and all(type(v) is int and 0 <= v < 2**63 for v in p)
            and p[0] <= p[1] for p in items)
        if not ok:
            raise BagError(f'{path}: {STRAYS_KEY} in the metadata holds an impossible span for {role} '
                           f'({str(items)[:120]}): spans are [first, last] receive times, ns since the '
                           'epoch in 0..2^63-1; the bag was changed, its stray messages cannot be told')
        out[role] = np.asarray(items, dtype=np.int64).reshape(-1, 2)
    return out


def in_spans(spans: np.ndarray, log_ns: np.ndarray) -> np.ndarray:
    """Mask (N,) of the receive times ``log_ns`` (N,) that lie in one of ``spans`` (K, 2), ns."""
    i = np.searchsorted(spans[:, 0], log_ns, side='right') - 1
    return (i >= 0) & (log_ns <= spans[np.clip(i, 0, None), 1])


_PARAM_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                 5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                 8: 'double_array_value', 9: 'string_array_value'}


def _changes(msg, log_ns: int) -> list[dict]:
    """Return the changed parameters of one rcl_interfaces/ParameterEvent."""
    out = []
    for p in msg.changed_parameters:
        name = _PARAM_FIELDS.get(p.value.type)
        value = getattr(p.value, name) if name else None
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif isinstance(value, (list, tuple)):
            value = list(value)
        out.append({'log_ns': int(log_ns), 'node': msg.node, 'name': p.name, 'value': value,
                    'stamp_ns': msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec})
    return out


# -- repair -----------------------------------------------------------------------
