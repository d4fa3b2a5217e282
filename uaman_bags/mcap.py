"""The MCAP records of a bag's file, by rosbags' record readers: checked, or salvaged when unclosed.

rosbags' McapReader refuses a file without footer; its record readers (``read_exact``,
``read_sized``, ``read_bytes``, ``read_string`` of rosbags.rosbag2.storage_mcap) read the
records one by one here.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from io import BytesIO
from pathlib import Path

from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.storage_mcap import read_bytes, read_exact, read_sized, read_string

from uaman_bags.layout import BagError

__all__ = ['check_mcap', 'salvage_mcap']

_MAGIC = b'\x89MCAP0\r\n'
_CHUNK_HEAD = struct.Struct('<QQQI')
"""A Chunk record's start and end time, uncompressed size and CRC; compression and records follow."""
_SHORT = (ReaderError, OverflowError)
"""What rosbags' record readers raise on a record cut short (or a length beyond any file)."""


def _records(bio: BytesIO) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of every complete record from bio's position; stops at a truncated one."""
    while op := bio.read(1):
        try:
            body = read_sized(bio)
        except _SHORT:
            return
        yield op[0], body


def check_mcap(file: Path, *, repairable: bool) -> None:
    """Check that an MCAP file is whole and that every chunk with a CRC matches it.

    Whole: it starts and ends with the magic. BagError names the damaged byte range.
    """
    data = file.read_bytes()
    if not data.startswith(_MAGIC):
        raise BagError(f'{file}: not an MCAP file ({len(data)} bytes, no MCAP magic at the start)')
    if len(data) < 2 * len(_MAGIC) or not data.endswith(_MAGIC):
        hint = f'; `uaman repair {file.parent}` rewrites what it holds' if repairable else ''
        raise BagError(f'{file}: the MCAP file is truncated ({len(data)} bytes, no footer){hint}')
    bio = BytesIO(data)
    pos = bio.seek(len(_MAGIC))
    for op, body in _records(bio):
        start, pos = pos, bio.tell()
        if op != 0x06:
            continue
        try:
            chunk = BytesIO(body)
            crc = _CHUNK_HEAD.unpack(read_exact(chunk, _CHUNK_HEAD.size))[3]
            compression = read_string(chunk)
            records = read_sized(chunk)
        except (*_SHORT, UnicodeDecodeError):
            raise BagError(f'{file}: damaged: the chunk at bytes {start}..{pos} is malformed') from None
        if crc and not compression and zlib.crc32(records) != crc:
            raise BagError(f'{file}: damaged: the chunk at bytes {start}..{pos} fails its CRC '
                           f'(stored {crc:08x}, computed {zlib.crc32(records):08x})')


def salvage_mcap(file: Path):
    """Schemas, channels and messages of an MCAP file without summary or footer."""
    data = file.read_bytes()
    if not data.startswith(_MAGIC):
        raise BagError(f'{file}: not an MCAP file')
    schemas: dict[int, tuple[str, str]] = {}
    channels: dict[int, tuple[int, str, dict[str, str]]] = {}
    messages: list[tuple[int, int, bytes]] = []

    def visit(op: int, body: bytes) -> None:
        b = BytesIO(body)
        if op == 0x03:
            (sid,) = struct.unpack('<H', read_exact(b, 2))
            name = read_string(b)
            read_string(b)  # encoding: ros2msg
            schemas[sid] = (name, read_string(b))
        elif op == 0x04:
            cid, sid = struct.unpack('<HH', read_exact(b, 4))
            topic = read_string(b)
            read_string(b)  # message encoding: cdr
            meta = BytesIO(read_bytes(b))
            metadata = {}
            while meta.tell() < len(meta.getbuffer()):
                key = read_string(meta)
                metadata[key] = read_string(meta)
            channels[cid] = (sid, topic, metadata)
        elif op == 0x05:
            cid, _, log_time, _ = struct.unpack('<HIQQ', read_exact(b, 22))  # sequence, publish time
            messages.append((cid, log_time, b.read()))
        elif op == 0x06:
            read_exact(b, _CHUNK_HEAD.size)
            compression = read_string(b)
            records = read_sized(b)
            if compression:
                raise BagError(f'{file}: compressed chunks ({compression}) cannot be repaired')
            for op2, body2 in _records(BytesIO(records)):
                visit(op2, body2)

    bio = BytesIO(data)
    bio.seek(len(_MAGIC))
    for op, body in _records(bio):
        try:
            visit(op, body)
        except (*_SHORT, UnicodeDecodeError):
            break
    # a channel whose schema record was lost is left out
    topics = [(cid, topic, *schemas[sid], meta.get('topic_type_hash', ''),
               meta.get('offered_qos_profiles', ''))
              for cid, (sid, topic, meta) in sorted(channels.items()) if sid in schemas]
    return topics, messages
