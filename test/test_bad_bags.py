"""Damaged bags: a clear refusal naming the damage, never a traceback nor silently wrong numbers."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from test_bag import write_offline_bag
from uaman_config.config import load_config
from uaman_bags import BagError, read_bag, repair
from uaman_tools.cli import main as uaman
from uaman_studies.simulate import simulate

CONFIG = Path(__file__).resolve().parents[1] / 'config'


@pytest.fixture(scope='module')
def run():
    """Return a 0.5 s offline Acrobot run: (config, trace), shared by the module."""
    cfg = load_config(CONFIG / 'acrobot.yaml')
    return cfg, simulate(cfg, duration=0.5)


def _bag(tmp_path, run, storage='mcap') -> tuple[Path, Path]:
    cfg, tr = run
    bag = write_offline_bag(tmp_path / 'bag', cfg, tr, storage=storage)
    return bag, next(bag.glob('*.mcap' if storage == 'mcap' else '*.db3'))


def _one_line_error(capsys, argv) -> str:
    assert uaman(argv) != 0
    err = capsys.readouterr().err
    assert 'Traceback' not in err and len(err.strip().splitlines()) == 1, err
    return err


def test_mcap_chunks_carry_crcs_an_independent_reader_checks(tmp_path, run):
    """The MCAP chunks carry CRCs an independent reader checks."""
    from mcap.reader import make_reader
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    _, file = _bag(tmp_path, run)
    with open(file, 'rb') as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(c.uncompressed_crc != 0 for c in chunks)
    with open(file, 'rb') as f:  # mcap validates the CRCs it finds
        n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    assert n == sum(read_bag(tmp_path / 'bag').counts.values())


def test_flipped_bytes_in_an_mcap_chunk_name_the_damaged_range(tmp_path, run, capsys):
    """Flipped bytes in an MCAP chunk name the damaged range."""
    bag, file = _bag(tmp_path, run)
    data = bytearray(file.read_bytes())
    mid = len(data) // 3  # inside the first chunk's messages
    data[mid:mid + 16] = bytes(b ^ 0xFF for b in data[mid:mid + 16])
    file.write_bytes(bytes(data))
    with pytest.raises(BagError, match=r'damaged: the chunk at bytes \d+\.\.\d+ fails its CRC'):
        read_bag(bag)
    err = _one_line_error(capsys, ['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet'])
    assert 'fails its CRC' in err


def _execute(file, sql: str) -> None:
    """Damage a sqlite3 bag file with one SQL statement."""
    con = sqlite3.connect(file)
    con.execute(sql)
    con.commit()
    con.close()


def test_sqlite3_message_data_replaced_by_garbage_is_refused(tmp_path, run, capsys):
    """Sqlite3 message data replaced by garbage is refused."""
    bag, file = _bag(tmp_path, run, 'sqlite3')
    _execute(file, "UPDATE messages SET data = randomblob(length(data)) WHERE id % 7 = 3 AND topic_id = "
             "(SELECT id FROM topics WHERE name = '/state')")
    err = _one_line_error(capsys, ['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet'])
    assert 'the bag is damaged' in err and "numbers cannot be trusted" in err


def test_garbage_torques_that_would_decode_are_refused(tmp_path, run):
    """Garbage torques that would decode are refused."""
    # a Float64 row of the right length with a wrong CDR header: refused, not read as a number
    bag, file = _bag(tmp_path, run, 'sqlite3')
    _execute(file, "UPDATE messages SET data = X'FFFF0000000000000000F03F' WHERE id = (SELECT MIN(id) FROM "
             "messages WHERE topic_id = (SELECT id FROM topics WHERE name = '/torque'))")
    with pytest.raises(BagError, match='not a CDR message'):
        read_bag(bag)


def test_rows_missing_against_the_metadata_counts_are_reported(tmp_path, run, capsys):
    """Rows missing against the metadata counts are reported."""
    bag, file = _bag(tmp_path, run, 'sqlite3')
    _execute(file, "DELETE FROM messages WHERE id % 10 = 0 AND topic_id = (SELECT id FROM topics "
             "WHERE name = '/state')")
    err = _one_line_error(capsys, ['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet'])
    assert 'does not hold the messages its metadata counts (/state' in err


@pytest.mark.parametrize('damage', ['dropped-table', 'corrupt-file'])
def test_repair_of_a_damaged_sqlite3_bag_says_why(tmp_path, run, capsys, damage):
    """Repair of a damaged sqlite3 bag says why."""
    bag, file = _bag(tmp_path, run, 'sqlite3')
    (bag / 'metadata.yaml').unlink()  # as a killed recorder leaves it
    if damage == 'dropped-table':
        _execute(file, 'DROP TABLE messages')
    else:
        data = bytearray(file.read_bytes())
        data[0:100] = b'\xa5' * 100  # the sqlite3 header
        file.write_bytes(bytes(data))
    err = _one_line_error(capsys, ['repair', str(bag)])
    assert f'{file}: cannot be repaired: sqlite3 says' in err
    assert not (tmp_path / 'bag-repaired').exists()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_repair_of_a_file_truncated_to_a_few_bytes_is_not_a_success(tmp_path, run, capsys, storage):
    """Repair of a file truncated to a few bytes is not a success."""
    bag, file = _bag(tmp_path, run, storage)
    (bag / 'metadata.yaml').unlink()
    file.write_bytes(file.read_bytes()[:12])
    err = _one_line_error(capsys, ['repair', str(bag)])
    assert str(file) in err and 'wrote' not in err
    assert not (tmp_path / 'bag-repaired').exists()


def test_a_truncated_mcap_with_its_metadata_says_to_run_repair(tmp_path, run, capsys):
    """A truncated MCAP with its metadata says to run repair."""
    bag, file = _bag(tmp_path, run)
    whole = read_bag(bag).counts['/state']
    data = file.read_bytes()
    file.write_bytes(data[:int(len(data) * 0.8)])
    err = _one_line_error(capsys, ['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet'])
    assert 'the MCAP file is truncated' in err and f'uaman repair {bag}' in err
    new, counts = repair(bag)  # which then rewrites what it holds
    assert 0 < counts['/state'] <= whole
    assert read_bag(new).counts == counts


# -- issue 24: odd storage files, impossible stamps, changed timestamps, a full disk ----------------

@pytest.mark.parametrize('command', ['analyze', 'repair'])
def test_a_storage_file_that_is_a_directory_is_refused(tmp_path, capsys, command):
    """A storage file that is a directory is refused."""
    bag = tmp_path / 'bag'
    (bag / 'bag.mcap').mkdir(parents=True)
    argv = ['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet'] if command == 'analyze' \
        else ['repair', str(bag)]
    err = _one_line_error(capsys, argv)
    assert f"{bag / 'bag.mcap'}: the bag's storage file is a directory" in err
    assert not (tmp_path / 'an').exists() and not (tmp_path / 'bag-repaired').exists()


def _set_custom(bag: Path, key: str, value: str) -> None:
    import yaml

    meta = bag / 'metadata.yaml'
    doc = yaml.safe_load(meta.read_text())
    doc['rosbag2_bagfile_information'].setdefault('custom_data', {})
    doc['rosbag2_bagfile_information']['custom_data'] = dict(
        doc['rosbag2_bagfile_information']['custom_data'] or {}, **{key: value})
    meta.write_text(yaml.safe_dump(doc))


@pytest.mark.parametrize('spans', ['{"state": [[0, 9223372036854775808]]}', '{"state": [[5, 1]]}',
                                   '{"state": [["a", 1]]}', '{"state": 3}', '[1, 2]'])
def test_impossible_stray_spans_in_the_metadata_are_refused(tmp_path, run, capsys, spans):
    """Impossible stray spans in the metadata are refused."""
    bag, _ = _bag(tmp_path, run, 'sqlite3')
    _set_custom(bag, 'uaman.strays', spans)
    err = _one_line_error(capsys, ['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet'])
    assert 'uaman.strays in the metadata' in err and 'OverflowError' not in err


@pytest.mark.parametrize('value,says', [("'noon'", "its receive time 'noon' is not ns since the epoch"),
                                        ('-5', "its receive time '-5' is not ns since the epoch")])
def test_a_timestamp_that_is_not_an_integer_is_refused_by_analyze(tmp_path, run, capsys, value, says):
    """A timestamp that is not an integer is refused by analyze."""
    bag, file = _bag(tmp_path, run, 'sqlite3')
    _execute(file, f"UPDATE messages SET timestamp = {value} WHERE id = (SELECT MIN(id) FROM messages WHERE "
             "topic_id = (SELECT id FROM topics WHERE name = '/torque'))")
    err = _one_line_error(capsys, ['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet'])
    assert 'the bag is damaged' in err and says in err


def test_a_text_timestamp_in_a_sqlite3_bag_is_named_by_repair(tmp_path, run, capsys):
    """A text timestamp in a sqlite3 bag is named by repair."""
    bag, file = _bag(tmp_path, run, 'sqlite3')
    (bag / 'metadata.yaml').unlink()
    _execute(file, "UPDATE messages SET timestamp = 'noon' WHERE id IN (7, 9)")
    err = _one_line_error(capsys, ['repair', str(bag)])
    assert ("2 rows of messages have a timestamp that is not ns since the epoch (rows 7 ('noon'), "
            "9 ('noon'))") in err
    assert not (tmp_path / 'bag-repaired').exists()


@pytest.mark.parametrize('change,says', [
    # every third row of the whole bag (here: every torque, a third of the reference): a random
    # 63-bit number, years away from the run
    ('UPDATE messages SET timestamp = abs(random()) WHERE id % 3 = 0',
     "67 of 67 torque messages received outside the bag's span"),
    # every third state 0.2 s earlier: inside the bag's span and its slack, out of the plant's order
    ("UPDATE messages SET timestamp = timestamp - 200000000 WHERE id IN (SELECT id FROM (SELECT id, "
     "ROW_NUMBER() OVER (ORDER BY id) AS n FROM messages WHERE topic_id = (SELECT id FROM topics "
     "WHERE name = '/state')) WHERE n % 3 = 0)", 'state messages stamped before the state received ahead')])
def test_changed_receive_timestamps_are_refused_naming_the_messages(tmp_path, run, capsys, change, says):
    """Changed receive timestamps are refused naming the messages."""
    from uaman_bags.analyze import analyze_bag

    bag, file = _bag(tmp_path, run, 'sqlite3')
    clean = analyze_bag(bag).metrics  # the bag as written passes the checks
    assert clean['bag']['samples'] > 50
    _execute(file, change)
    err = _one_line_error(capsys, ['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet'])
    assert "the bag's timestamps are not those of a run" in err
    assert says in err and 'latency and timing cannot be trusted' in err
    assert not (tmp_path / 'an').exists()  # (the output directory is made when results are written)


def test_more_rows_than_the_metadata_counts_are_said_as_such(tmp_path, run, capsys):
    """More rows than the metadata counts are said as such."""
    bag, file = _bag(tmp_path, run, 'sqlite3')
    _execute(file, "INSERT INTO messages (topic_id, timestamp, data) SELECT topic_id, timestamp, data FROM "
             "messages WHERE topic_id = (SELECT id FROM topics WHERE name = '/torque') AND id % 10 = 0")
    err = _one_line_error(capsys, ['analyze', str(bag), '--out', str(tmp_path / 'an'), '--quiet'])
    assert 'the bag holds more messages than its metadata counts (/torque' in err
    assert 'rows are missing' not in err


def test_repair_into_a_full_disk_names_enospc_and_leaves_nothing(tmp_path, run, capsys):
    """Repair into a full disk names enospc and leaves nothing."""
    import subprocess

    bag, _ = _bag(tmp_path, run)
    (bag / 'metadata.yaml').unlink()
    full = tmp_path / 'full'
    full.mkdir()
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=8k', 'tmpfs', str(full)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs here ({done.stderr.strip()}): the disk-full case needs one')
    try:
        err = _one_line_error(capsys, ['repair', str(bag), '--out', str(full / 'repaired')])
        assert 'no space left on the device (ENOSPC)' in err and f"{full / 'repaired'}:" in err
        assert list(full.iterdir()) == []  # no half bag, no temporary sibling
        # room again: the same command now writes the bag
        subprocess.run(['mount', '-o', 'remount,size=16m', str(full)], check=True)
        assert uaman(['repair', str(bag), '--out', str(full / 'repaired')]) == 0
        assert read_bag(full / 'repaired').counts['/state'] > 50
    finally:
        subprocess.run(['umount', '-l', str(full)], capture_output=True)
