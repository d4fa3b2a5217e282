"""What uaman adds to rosbags' rosbag2 writers, in one place, with the version it was written for.

rosbags writes ``ros_distro: rosbags``, no ``topic_type_hash`` in MCAP channel
metadata, zero MCAP chunk CRCs and commits sqlite3 only at close. These
subclasses make the files what rosbag2 on ROS 2 Jazzy writes (``ros_distro:
jazzy``, channel metadata ``offered_qos_profiles`` and ``topic_type_hash``),
write each MCAP chunk's CRC-32, and flush (close the pending MCAP chunk,
commit sqlite3) on demand. They rely on rosbags internals (McapWriter's
``channels``, ``channel_stats``, ``chunk``, ``bio``, ``schemas``,
``close_chunk``; Sqlite3Writer's ``conn``; Writer's ``STORAGE_PLUGINS`` and
``metapath``); ``test/test_rosbags_ext.py`` fails when a rosbags release
changes any of them.
"""

from __future__ import annotations

import struct
import zlib
from io import BytesIO
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, write_channel, write_string
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

__all__ = ['ROS_DISTRO', 'Rosbag2Writer', 'WRITTEN_FOR']

WRITTEN_FOR = '0.11.9'
"""The rosbags version these extensions were written and tested for (requirements: <0.12)."""

ROS_DISTRO = 'jazzy'


_MESSAGE = struct.Struct('<BQHIQQ')
"""An MCAP Message record's head: opcode 0x05, record length, channel id, sequence, log and
publish time; the data follows (rosbags' McapWriter.write writes the same bytes field by field)."""


class _McapStorage(McapWriter):
    """rosbags' MCAP writer with rosbag2's channel metadata and ros_distro."""

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        """Write one message as McapWriter.write does, its record head in one pack."""
        if timestamp < self.message_start_time:
            self.message_start_time = timestamp
        if timestamp > self.message_end_time:
            self.message_end_time = timestamp
        cid = connection.id
        self.channel_stats[cid] += 1
        chunk = self.chunk
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
        bio = chunk.bio
        chunk.msgs[cid].append((timestamp, bio.tell()))
        bio.write(_MESSAGE.pack(0x05, 22 + len(data), cid, 0, timestamp, timestamp))
        bio.write(data)
        if bio.tell() > 2**20:
            self.close_chunk()

    def add_connection(self, connection: Any, offered_qos_profiles: str) -> None:
        meta = BytesIO()
        for key, value in (('offered_qos_profiles', offered_qos_profiles),
                           ('topic_type_hash', connection.digest)):
            write_string(meta, key)
            write_string(meta, value)
        self.channels.append(Channel(connection.id, connection.msgtype, connection.topic,
                                     connection.ext.serialization_format, meta.getvalue()))
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def close_chunk(self) -> None:
        """Close rosbags' chunk with its uncompressed CRC-32 (rosbags writes 0: no check)."""
        crc = zlib.crc32(self.chunk.bio.getvalue())
        start = self.bio.tell()
        super().close_chunk()
        end = self.bio.tell()
        self.bio.seek(start + 1 + 8 + 24)  # opcode, length, start/end time, uncompressed size
        self.bio.write(crc.to_bytes(4, 'little'))
        self.bio.seek(end)

    def flush(self) -> None:
        if self.chunk.msgs:
            self.close_chunk()
        self.bio.flush()

    def close(self, version: int, metadata: str) -> None:
        super().close(version, _distro(metadata))


class _Sqlite3Storage(Sqlite3Writer):
    """rosbags' sqlite3 writer with ros_distro and commits on flush."""

    def __init__(self, path: Path, compression: Any) -> None:
        super().__init__(path, compression)
        self.conn.execute('UPDATE schema SET ros_distro = ?', (ROS_DISTRO,))
        self.conn.commit()

    def flush(self) -> None:
        self.conn.commit()

    def close(self, version: int, metadata: str) -> None:
        super().close(version, _distro(metadata))


def _distro(text: str) -> str:
    return text.replace('ros_distro: rosbags', f'ros_distro: {ROS_DISTRO}')


class Rosbag2Writer(Writer):
    """rosbags' rosbag2 Writer with the storages above and ``ros_distro: jazzy`` in metadata.yaml."""

    STORAGE_PLUGINS = {StoragePlugin.SQLITE3: _Sqlite3Storage, StoragePlugin.MCAP: _McapStorage}

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        """Writer.write for an open bag and a connection of it (BagWriter checks both)."""
        if self.compression_mode != CompressionMode.NONE or self.storage is None:
            super().write(connection, timestamp, data)
            return
        self.storage.write(connection, timestamp, data)
        self.counts[connection.id] += 1
        if timestamp < self.min_timestamp:
            self.min_timestamp = timestamp
        if timestamp > self.max_timestamp:
            self.max_timestamp = timestamp

    def flush(self) -> None:
        """Put everything written so far into the file (the storages above)."""
        if isinstance(self.storage, (_McapStorage, _Sqlite3Storage)):
            self.storage.flush()

    def close(self) -> None:
        """Close the bag as rosbags does, then mark metadata.yaml's ``ros_distro``."""
        super().close()
        self.metapath.write_text(_distro(self.metapath.read_text()))
