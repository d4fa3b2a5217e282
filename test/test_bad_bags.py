"""Damaged bags: a clear refusal naming the damage, never a traceback nor silently wrong numbers."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from test_bag import write_offline_bag
from uaman_config.config import load_config
from uaman_tools.bag import BagError, read_bag, repair
from uaman_tools.cli import main as uaman
from uaman_tools.simulate import simulate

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
