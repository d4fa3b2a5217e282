"""Rewriting a bag that was not closed (SIGKILL, power cut) into a closed one."""

from __future__ import annotations

import os
import shutil
import sqlite3
from contextlib import closing
from pathlib import Path

from rosbags.rosbag2.metadata import parse_qos

from uaman_bags.layout import CONFIG_TOPIC, BagError, bag_files, storage_of, typestore
from uaman_bags.mcap import salvage_mcap
from uaman_bags.writer import BagWriter

__all__ = ['repair']

_BAD_TIME = "typeof(timestamp) != 'integer' OR timestamp < 0"
"""The messages rows whose timestamp is not ns since the epoch."""


def _salvage_sqlite(file: Path):
    """Topics and the committed messages of a .db3 file."""
    try:
        with closing(sqlite3.connect(str(file))) as con:  # rolls back an interrupted transaction
            defs = {row[0]: row[1] for row in con.execute(
                'SELECT topic_type, encoded_message_definition FROM message_definitions')}
            topics = [(tid, name, typ, defs.get(typ, ''), digest, qos_text)
                      for tid, name, typ, qos_text, digest in con.execute(
                          'SELECT id, name, type, offered_qos_profiles, type_description_hash '
                          'FROM topics ORDER BY id')]
            bad = list(con.execute(f'SELECT id, timestamp FROM messages WHERE {_BAD_TIME} '
                                   'ORDER BY id LIMIT 6'))
            if bad:
                count = con.execute(f'SELECT COUNT(*) FROM messages WHERE {_BAD_TIME}').fetchone()[0]
                rows = ', '.join(f'{i} ({str(t)[:20]!r})' for i, t in bad[:5])
                raise BagError(f'{file}: cannot be repaired: {count} rows of messages have a timestamp that '
                               f'is not ns since the epoch (rows {rows}{" ..." if count > 5 else ""}); '
                               'the file was changed, its times cannot be trusted')
            messages = list(con.execute('SELECT topic_id, timestamp, data FROM messages ORDER BY id'))
    except sqlite3.DatabaseError as exc:  # a corrupt file, a dropped table ...
        raise BagError(f'{file}: cannot be repaired: sqlite3 says "{exc}"') from None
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
    storage = storage_of(file) or 'mcap'  # bag_files holds .mcap and .db3 only
    topics, messages = _salvage_sqlite(file) if storage == 'sqlite3' else salvage_mcap(file)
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
