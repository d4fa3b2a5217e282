"""Bags of runs: the rosbag2 files the recorder writes, read back for analysis.

Only the rosbags library, no ROS import: `uaman analyze` and `uaman repair`
work without a ROS installation. A bag is a rosbag2 directory (metadata
version 9, as ROS 2 Jazzy writes it) holding one ``.mcap`` (default) or
``.db3`` file; the messages are the CDR bytes the nodes published, with the
recorder's receive time (ns since the epoch) as log time.

What rosbags writes differently from rosbag2, and what uaman fixes:
``ros_distro`` is ``jazzy`` (rosbags writes ``rosbags``) in metadata.yaml,
in the MCAP ``rosbag2`` metadata record and in the sqlite3 ``schema``
table; MCAP channels carry ``topic_type_hash`` next to
``offered_qos_profiles``, as rosbag2's MCAP plugin writes them. Left as
rosbags writes them: the MCAP header's library string, zero message
sequence numbers and publish time = log time.

While recording, the writer flushes every ``flush_period`` seconds (MCAP:
closes the pending chunk and writes it to the file; sqlite3: commits), so a
recorder killed with SIGKILL loses at most the last period: the file then
has no summary, footer or metadata.yaml, and ``repair`` rewrites what it
holds into a closed bag.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import struct
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from uaman_config.files import os_cause
from uaman_tools.rosbags_ext import ROS_DISTRO, Rosbag2Writer

__all__ = ['BagError', 'BagWriter', 'CONFIG_TOPIC', 'ROS_DISTRO', 'Recording', 'STORAGES', 'TOPICS',
           'STRAYS_KEY', 'Stream', 'bag_files', 'in_spans', 'parse_stray_spans', 'qos', 'read_bag', 'repair']

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
SUFFIX = {'mcap': '.mcap', 'sqlite3': '.db3'}
CONFIG_TOPIC = '/uaman/config'
"""std_msgs/String, one message: JSON of the run's configuration (see the recorder)."""
STRAYS_KEY = 'uaman.strays'
"""custom_data key: JSON {role: [[first_ns, last_ns], ...]}, the receive times of the spans of
messages the recorder took while another endpoint published on the role's topic."""

TOPICS: dict[str, str] = {
    'state': 'sensor_msgs/msg/JointState',
    'reference': 'sensor_msgs/msg/JointState',
    'torque': 'std_msgs/msg/Float64',
    'switch_torque': 'std_msgs/msg/Float64',
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/parameter_events': 'rcl_interfaces/msg/ParameterEvent',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
"""What the recorder subscribes to: topic (relative names as the nodes use them) -> type."""

_LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
_INFINITE = QosTime(9223372036, 854775807)  # RMW_DURATION_INFINITE, as rosbag2 writes it
_TYPESTORE = None


def typestore():
    """Return the ROS 2 Jazzy message definitions of rosbags (hashes equal rclpy's)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


class BagError(ValueError):
    """A bag cannot be read or analysed; the message says which and why."""


def qos(*, reliable: bool = True, transient_local: bool = False, depth: int = 0,
        keep_all: bool = False) -> Qos:
    """Build a QoS profile for offered_qos_profiles (durations infinite)."""
    return Qos(QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)


# -- writing ----------------------------------------------------------------------

class BagWriter:
    """A rosbag2 bag being written: topics added on first use, flushed periodically.

    Args:
        path: the bag directory to create (must not exist).
        storage: ``mcap`` or ``sqlite3``.
        flush_period: seconds of log time between flushes to the file (a
            SIGKILL loses at most this much); 0: only at close.
        keep_going: on an OSError while writing (disk full, ENOSPC), keep its one-line cause in
            ``error`` and drop what follows (``dropped`` counts the messages) instead of raising:
            the recorder then says why it stopped. False: raise BagError with the cause.
    """

    def __init__(self, path: str | Path, *, storage: str = 'mcap', flush_period: float = 1.0,
                 keep_going: bool = False) -> None:
        if storage not in STORAGES:
            raise BagError(f'storage must be one of {list(STORAGES)}, got {storage!r}')
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} exists already; a bag is never overwritten')
        self.storage = storage
        self._writer = Rosbag2Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        try:
            self._writer.open()
        except OSError as exc:
            raise BagError(f'{self.path}: cannot create the bag: {os_cause(exc)}') from None
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self._period_ns = int(flush_period * 1e9)
        self._last_flush = 0
        self.closed = False
        self.keep_going = keep_going
        self.error: str | None = None
        self.dropped = 0

    def _failed(self, exc: OSError, doing: str) -> None:
        """Keep (keep_going) or raise the cause of a failed write, in one line with its errno name."""
        message = f'{self.path}: cannot {doing} the bag: {os_cause(exc)}'
        if not self.keep_going:
            raise BagError(message) from None
        if self.error is None:
            self.error = message

    def add_topic(self, name: str, msgtype: str, *, offered_qos: Sequence[Qos] = (),
                  msgdef: str | None = None, rihs01: str | None = None) -> None:
        """Register a topic (absolute name); its type from the Jazzy typestore unless given."""
        if name in self._connections:
            return
        kw = {'msgdef': msgdef, 'rihs01': rihs01} if msgdef and rihs01 else {'typestore': typestore()}
        self._connections[name] = self._writer.add_connection(
            name, msgtype, offered_qos_profiles=list(offered_qos), **kw)
        self.counts[name] = 0

    def has_topic(self, name: str) -> bool:
        """Whether a connection for topic ``name`` exists."""
        return name in self._connections

    def write(self, name: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized (CDR) message of a registered topic (dropped after a failed write)."""
        if self.error is not None:
            self.dropped += 1
            return
        try:
            self._writer.write(self._connections[name], log_time_ns, data)
        except OSError as exc:
            self._failed(exc, 'write')
            self.dropped += 1
            return
        self.counts[name] += 1
        if self._period_ns and log_time_ns - self._last_flush >= self._period_ns:
            self.flush(log_time_ns)

    def flush(self, now_ns: int = 0) -> None:
        """Put everything written so far into the file (survives a SIGKILL)."""
        if self.error is not None:
            return
        try:
            self._writer.storage.flush()
        except OSError as exc:
            self._failed(exc, 'write')
        self._last_flush = now_ns

    def maybe_flush(self, now_ns: int) -> None:
        """Flush if the last flush is older than flush_period (call it when idle)."""
        if self._period_ns and not self.closed and now_ns - self._last_flush >= self._period_ns:
            self.flush(now_ns)

    def set_custom_data(self, key: str, value: str) -> None:
        """Store ``key: value`` in the bag (custom data, kept in its metadata)."""
        self._writer.set_custom_data(key, value)

    def close(self) -> None:
        """Write the summary, footer and metadata.yaml."""
        if not self.closed:
            self.closed = True
            try:
                self._writer.close()
            except OSError as exc:
                self._failed(exc, 'close')


# -- reading ----------------------------------------------------------------------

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
    whose messages the analysis thinned (uaman_tools.analyze.owners_only)."""

    @property
    def name(self) -> str:
        """A short label: the bag directory's name, or its parent's for ``.../bag``."""
        p = self.path.parent if self.path.is_file() else self.path
        return p.parent.name if p.name == 'bag' and p.parent.name else p.name


def bag_files(path: Path) -> list[Path]:
    """Return the storage files of a bag directory; BagError names one that is not a regular file."""
    files = sorted([*path.glob('*.mcap'), *path.glob('*.db3')])
    for f in files:
        if not f.is_file():
            kind = 'a directory' if f.is_dir() else 'not a regular file'
            raise BagError(f'{f}: the bag\'s storage file is {kind}; a bag holds one regular '
                           '.mcap or .db3 file')
    return files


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
    if path.suffix not in ('.mcap', '.db3') or not path.is_file():
        raise BagError(f'{path}: not a bag (a rosbag2 directory, .mcap or .db3 file)')


def _topic_names(config: dict | None) -> dict[str, str]:
    """Role -> absolute topic name, from the recorder's config or the defaults."""
    names = {k: (k if k.startswith('/') else '/' + k) for k in TOPICS}
    if config and isinstance(config.get('topics'), dict):
        names.update({k: v for k, v in config['topics'].items() if k in names})
    return names


def _joint_rows(msg) -> list[float]:
    row = []
    for arr in (msg.position, msg.velocity, msg.effort):
        row.extend(arr if len(arr) == 2 else (np.nan, np.nan))
    return row


def read_bag(path: str | Path, *, progress: Callable[[int, int], None] | None = None) -> Recording:
    """Read a run's bag (directory, .mcap or .db3); BagError says why one cannot be used.

    ``progress(done, total)`` is called every 20000 messages and at the end.
    """
    path = Path(path)
    _check(path)
    for file in [path] if path.is_file() else bag_files(path):
        if file.suffix == '.mcap':
            _check_mcap(file, repairable=path.is_dir())
    ts = typestore()
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises several kinds
        raise BagError(f'{path}: cannot read the bag: {exc}') from None
    try:
        storage = 'sqlite3' if any(f.suffix == '.db3' for f in ([path] if path.is_file() else
                                                                bag_files(path))) else 'mcap'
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


_CDR_LE = b'\x00\x01\x00\x00'
"""The encapsulation header of little-endian CDR, as the nodes publish."""


def _check_mcap(file: Path, *, repairable: bool) -> None:
    """Check that an MCAP file is whole and that every chunk with a CRC matches it.

    Whole: it starts and ends with the magic. BagError names the damaged byte range.
    """
    data = file.read_bytes()
    if not data.startswith(_MAGIC):
        raise BagError(f'{file}: not an MCAP file ({len(data)} bytes, no MCAP magic at the start)')
    if len(data) < 2 * len(_MAGIC) or not data.endswith(_MAGIC):
        hint = f'; `uaman repair {file.parent}` rewrites what it holds' if repairable else ''
        raise BagError(f'{file}: the MCAP file is truncated ({len(data)} bytes, no footer){hint}')
    pos = len(_MAGIC)
    for op, body in _mcap_records(memoryview(data)[len(_MAGIC):]):
        start, pos = pos, pos + 9 + len(body)
        if op != 0x06:
            continue
        try:
            b = _Buf(body)
            b.u64(), b.u64(), b.u64()
            crc = b.u32()
            compression = b.string()
            records = b.take(b.u64())
        except (EOFError, UnicodeDecodeError):
            raise BagError(f'{file}: damaged: the chunk at bytes {start}..{pos} is malformed') from None
        if crc and not compression and zlib.crc32(records) != crc:
            raise BagError(f'{file}: damaged: the chunk at bytes {start}..{pos} fails its CRC '
                           f'(stored {crc:08x}, computed {zlib.crc32(records):08x})')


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

_MAGIC = b'\x89MCAP0\r\n'


class _Buf:
    """Little-endian reader over bytes."""

    def __init__(self, data: bytes | memoryview) -> None:
        self.data = memoryview(data)
        self.pos = 0

    def take(self, n: int) -> memoryview:
        if self.pos + n > len(self.data):
            raise EOFError
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return int.from_bytes(self.take(2), 'little')

    def u32(self) -> int:
        return int.from_bytes(self.take(4), 'little')

    def u64(self) -> int:
        return int.from_bytes(self.take(8), 'little')

    def string(self) -> str:
        return bytes(self.take(self.u32())).decode()


def _mcap_records(data: memoryview):
    """(opcode, body) of every complete record; stops at a truncated one."""
    buf = _Buf(data)
    while True:
        try:
            op = buf.take(1)[0]
            body = buf.take(buf.u64())
        except EOFError:
            return
        yield op, body


def _salvage_mcap(file: Path):
    """Schemas, channels and messages of an MCAP file without summary or footer."""
    data = file.read_bytes()
    if not data.startswith(_MAGIC):
        raise BagError(f'{file}: not an MCAP file')
    schemas: dict[int, tuple[str, str]] = {}
    channels: dict[int, dict] = {}
    messages: list[tuple[int, int, bytes]] = []

    def visit(op: int, body: memoryview) -> None:
        b = _Buf(body)
        if op == 0x03:
            sid, name = b.u16(), b.string()
            b.string()  # encoding: ros2msg
            schemas[sid] = (name, b.string())
        elif op == 0x04:
            cid, sid, topic, enc = b.u16(), b.u16(), b.string(), b.string()
            meta_end = b.u32() + b.pos
            meta = {}
            while b.pos < meta_end:
                k = b.string()
                meta[k] = b.string()
            channels[cid] = {'schema': sid, 'topic': topic, 'encoding': enc, 'metadata': meta}
        elif op == 0x05:
            cid = b.u16()
            b.u32()  # sequence
            log_time = b.u64()
            b.u64()  # publish time
            messages.append((cid, log_time, bytes(body[b.pos:])))
        elif op == 0x06:
            b.u64(), b.u64(), b.u64(), b.u32()
            compression = b.string()
            records = b.take(b.u64())
            if compression:
                raise BagError(f'{file}: compressed chunks ({compression}) cannot be repaired')
            for op2, body2 in _mcap_records(records):
                visit(op2, body2)

    for op, body in _mcap_records(memoryview(data)[len(_MAGIC):]):
        try:
            visit(op, body)
        except (EOFError, UnicodeDecodeError):
            break
    topics = []
    for cid, ch in sorted(channels.items()):
        if ch['schema'] not in schemas:
            continue  # its schema record was lost
        name, msgdef = schemas[ch['schema']]
        topics.append((cid, ch['topic'], name, msgdef, ch['metadata'].get('topic_type_hash', ''),
                       ch['metadata'].get('offered_qos_profiles', '')))
    return topics, messages


def _salvage_sqlite(file: Path):
    """Topics and the committed messages of a .db3 file."""
    try:
        return _sqlite_rows(file)
    except sqlite3.DatabaseError as exc:  # a corrupt file, a dropped table ...
        raise BagError(f'{file}: cannot be repaired: sqlite3 says "{exc}"') from None


def _sqlite_rows(file: Path):
    con = sqlite3.connect(str(file))  # rolls back an interrupted transaction
    try:
        defs = {row[0]: row[1] for row in con.execute(
            'SELECT topic_type, encoded_message_definition FROM message_definitions')}
        topics = [(tid, name, typ, defs.get(typ, ''), digest, qos_text) for tid, name, typ, qos_text, digest
                  in con.execute('SELECT id, name, type, offered_qos_profiles, type_description_hash '
                                 'FROM topics ORDER BY id')]
        bad = list(con.execute('SELECT id, timestamp FROM messages WHERE typeof(timestamp) != \'integer\' '
                               'OR timestamp < 0 ORDER BY id LIMIT 6'))
        if bad:
            count = con.execute('SELECT COUNT(*) FROM messages WHERE typeof(timestamp) != \'integer\' '
                                'OR timestamp < 0').fetchone()[0]
            rows = ', '.join(f'{i} ({str(t)[:20]!r})' for i, t in bad[:5])
            raise BagError(f'{file}: cannot be repaired: {count} rows of messages have a timestamp that is '
                           f'not ns since the epoch (rows {rows}{" ..." if count > 5 else ""}); '
                           'the file was changed, its times cannot be trusted')
        messages = list(con.execute('SELECT topic_id, timestamp, data FROM messages ORDER BY id'))
    finally:
        con.close()
    return topics, messages


def repair(path: str | Path, *, out: str | Path | None = None) -> tuple[Path, dict[str, int]]:
    """Rewrite a bag that was not closed (SIGKILL, power cut) into a closed one.

    Reads every complete record of its MCAP file (or every committed row of
    its sqlite3 file) and writes them, same storage, to ``out`` (default
    ``<path>-repaired``). Returns the new bag and its message count per topic.
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f'{path}: no such bag directory')
    files = bag_files(path)
    if not files:
        raise BagError(f'{path}: no .mcap or .db3 file to repair')
    file = files[0]
    storage = 'sqlite3' if file.suffix == '.db3' else 'mcap'
    topics, messages = _salvage_sqlite(file) if storage == 'sqlite3' else _salvage_mcap(file)
    known = {t[0] for t in topics}
    if not any(tid in known for tid, _, _ in messages):
        raise BagError(f'{file}: nothing to repair: it holds no complete message '
                       f'({file.stat().st_size} bytes); no bag written')
    out = Path(out) if out is not None else path.with_name(path.name + '-repaired')
    if out.exists():
        raise BagError(f'{out} exists already; a bag is never overwritten: remove it or give --out')
    # written next to it under a temporary name, renamed when whole: never a half bag at ``out``
    partial = out.with_name(f'.{out.name}.partial-{os.getpid()}')
    try:
        counts = _write_repaired(partial, path, storage, topics, messages)
        partial.rename(out)
    except BagError as exc:
        shutil.rmtree(partial, ignore_errors=True)
        hint = 'free some space or give another --out' if '(ENOSPC)' in str(exc) else 'give another --out'
        raise BagError(str(exc).replace(str(partial), str(out))
                       + f'; no bag written, nothing left behind; {hint}') from None
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return out, counts


def _write_repaired(out: Path, path: Path, storage: str, topics: list, messages: list) -> dict[str, int]:
    """Write the salvaged topics and messages as a closed bag at ``out``."""
    writer = BagWriter(out, storage=storage, flush_period=0.0)
    try:
        names = {}
        ts = typestore()
        for tid, name, msgtype, msgdef, digest, qos_text in topics:
            writer.add_topic(name, msgtype, offered_qos=parse_qos(qos_text) if qos_text else (),
                             msgdef=msgdef or None, rihs01=digest or None)
            names[tid] = name
        for tid, t, data in messages:
            if tid in names:
                writer.write(names[tid], t, data)
                if names[tid] == CONFIG_TOPIC:
                    writer.set_custom_data('uaman.config', ts.deserialize_cdr(
                        data, 'std_msgs/msg/String').data)
        writer.set_custom_data('uaman.repaired_from', str(path))
    finally:
        writer.close()
    return dict(writer.counts)
