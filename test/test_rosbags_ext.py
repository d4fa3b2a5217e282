"""What uaman_bags.rosbags_ext relies on in rosbags: fails when a rosbags release changes it."""

import inspect
from importlib.metadata import version

import pytest

rosbags_ext = pytest.importorskip('uaman_bags.rosbags_ext')
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.rosbag2 import storage_mcap, storage_sqlite3  # noqa: E402


def test_the_rosbags_release_is_the_one_the_extensions_were_written_for():
    """The rosbags release is the one the extensions were written for."""
    major_minor = tuple(int(v) for v in version('rosbags').split('.')[:2])
    assert major_minor == tuple(int(v) for v in rosbags_ext.WRITTEN_FOR.split('.')[:2]), (
        f"rosbags {version('rosbags')}: uaman_bags.rosbags_ext was written for {rosbags_ext.WRITTEN_FOR}; "
        'check the internals below and update WRITTEN_FOR and requirements.txt')


def test_the_internals_the_writers_override_are_there(tmp_path):
    """The internals the writers override are there."""
    assert set(Writer.STORAGE_PLUGINS) == {StoragePlugin.SQLITE3, StoragePlugin.MCAP}
    for cls, names in ((storage_mcap.McapWriter, ('add_connection', 'close_chunk', 'close')),
                       (storage_sqlite3.Sqlite3Writer, ('__init__', 'close'))):
        for name in names:
            assert callable(getattr(cls, name, None)), f'{cls.__name__}.{name}'
    close = inspect.signature(storage_mcap.McapWriter.close)
    assert list(close.parameters) == ['self', 'version', 'metadata']
    assert list(inspect.signature(storage_sqlite3.Sqlite3Writer.__init__).parameters)[:3] == [
        'self', 'path', 'compression']
    for name in ('Channel', 'write_channel', 'write_string'):
        assert callable(getattr(storage_mcap, name, None)), name
    assert list(inspect.signature(storage_mcap.Channel).parameters) == [
        'id', 'schema', 'topic', 'message_encoding', 'metadata']


def test_a_written_bag_carries_what_rosbag2_writes(tmp_path):
    """A written bag carries what rosbag2 writes."""
    from uaman_bags import BagWriter, typestore
    from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__Float64 as Float64

    w = BagWriter(tmp_path / 'bag', storage='mcap')
    w.add_topic('torque', 'std_msgs/msg/Float64')
    for i in range(3):
        raw = typestore().serialize_cdr(Float64(data=float(i)), 'std_msgs/msg/Float64')
        w.write('torque', 1_000 + i, raw)
    w.close()
    meta = (tmp_path / 'bag' / 'metadata.yaml').read_text()
    assert 'ros_distro: jazzy' in meta and 'ros_distro: rosbags' not in meta
    data = next((tmp_path / 'bag').glob('*.mcap')).read_bytes()
    assert b'topic_type_hash' in data and b'RIHS01_' in data
    from mcap.reader import make_reader
    with next((tmp_path / 'bag').glob('*.mcap')).open('rb') as f:  # the mcap library checks chunk CRCs
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == 3


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_the_fast_write_writes_the_bytes_of_rosbags_own(tmp_path, storage):
    """Rosbag2Writer.write and _McapStorage.write (one pack per record) against rosbags' writes."""
    from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__Float64 as Float64

    from uaman_bags import BagWriter, typestore

    def bag(name, fast):
        w = BagWriter(tmp_path / name, storage=storage, flush_period=0.0)
        if not fast:  # rosbags' own Writer.write and McapWriter.write on the same objects
            w._writer.write = Writer.write.__get__(w._writer)
            if storage == 'mcap':
                w._writer.storage.write = storage_mcap.McapWriter.write.__get__(w._writer.storage)
        w.add_topic('/torque', 'std_msgs/msg/Float64')
        w.add_topic('/switch_torque', 'std_msgs/msg/Float64')
        # out-of-order and equal stamps, and enough data for more than one chunk (1 MiB)
        stamps = [5_000, 4_000, 4_000, 9_000] + [10_000 + 3 * i for i in range(40_000)]
        for i, t in enumerate(stamps):
            raw = typestore().serialize_cdr(Float64(data=float(i)), 'std_msgs/msg/Float64')
            w.write('/torque' if i % 3 else '/switch_torque', t, raw)
        w.close()
        return {p.suffix: p.read_bytes().replace(name.encode(), b'BAG') for p in (tmp_path / name).iterdir()}

    fast, slow = bag('fast', True), bag('slow', False)
    assert fast.keys() == slow.keys() == {'.yaml', '.mcap' if storage == 'mcap' else '.db3'}
    assert fast['.yaml'] == slow['.yaml']  # counts, start time and duration
    if storage == 'mcap':
        assert fast['.mcap'] == slow['.mcap']
    else:  # sqlite3 files differ in their page layout: compared by content
        import sqlite3
        rows = [sqlite3.connect(next((tmp_path / n).glob('*.db3')))
                .execute('SELECT topic_id, timestamp, data FROM messages ORDER BY id').fetchall()
                for n in ('fast', 'slow')]
        assert rows[0] == rows[1] and len(rows[0]) == 40_004
