"""The MCAP records of a bag's file, read without the mcap library: checked, or salvaged when unclosed."""

from __future__ import annotations

import zlib
from pathlib import Path

from uaman_bags.layout import BagError

__all__ = ['check_mcap', 'salvage_mcap']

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


def salvage_mcap(file: Path):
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
