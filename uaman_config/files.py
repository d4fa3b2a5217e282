"""Files a user names: YAML read with bounds, and OS errors said in one line.

A config or study file must be a regular file of at most MAX_FILE_BYTES: a FIFO, a device
(``/dev/zero``), a directory or a larger file is refused before a byte is parsed, since
reading it could block for ever or fill the memory. ``describe_os_error`` turns the errors
of writing results (disk full, read-only file system, a path below a regular file) into one
line naming the cause and its errno name.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from pathlib import Path

__all__ = ['MAX_FILE_BYTES', 'FileRefused', 'OutputRefused', 'describe_os_error', 'os_cause',
           'read_text_file', 'writable_dir']

MAX_FILE_BYTES = 1_000_000
"""Bytes a config or study file may hold (the largest shipped config: about 3 kB)."""

_CAUSES = {
    errno.ENOSPC: 'no space left on the device (ENOSPC): the disk is full',
    errno.EDQUOT: 'the disk quota is exhausted (EDQUOT)',
    errno.EROFS: 'read-only file system (EROFS)',
    errno.ENOTDIR: 'a part of the path is not a directory (ENOTDIR)',
    errno.EISDIR: 'it is a directory (EISDIR)',
    errno.EACCES: 'permission denied (EACCES)',
    errno.EPERM: 'operation not permitted (EPERM)',
    errno.ENOENT: 'no such file or directory (ENOENT)',
    errno.EEXIST: 'it exists already (EEXIST)',
    errno.ENAMETOOLONG: 'the name is too long (ENAMETOOLONG)',
    errno.EIO: 'input/output error (EIO)',
}


class FileRefused(ValueError):
    """A file a user named cannot be used; the message names it and why."""


class OutputRefused(ValueError):
    """An output directory cannot be written; the message names it and the cause (its errno name)."""


def os_cause(exc: OSError) -> str:
    """Return the cause of an OSError in words with its errno name, e.g. ``read-only file system (EROFS)``."""
    cause = _CAUSES.get(exc.errno or 0)
    if cause is None:
        name = errno.errorcode.get(exc.errno or 0, '')
        cause = f"{exc.strerror or exc}{f' ({name})' if name else ''}"
    return cause


def remedy(exc: OSError, *, option: str = '--out') -> str:
    """Return what to do about an OSError of writing results: ``free some space or give another --out``."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f'free some space or give another {option}'
    return f'give another {option}'


def describe_os_error(exc: OSError, *, action: str = 'cannot write') -> str:
    """Return one line for an OSError: ``<path>: <action>: <cause> (<ERRNO>)``.

    The cause names the errno (ENOSPC, EROFS, ENOTDIR ...), also for errors outside the table.
    """
    cause = os_cause(exc)
    where = exc.filename if exc.filename is not None else ''
    if exc.filename2 is not None:
        where = f'{where} -> {exc.filename2}'
    hint = ('; free some space and run it again' if exc.errno in (errno.ENOSPC, errno.EDQUOT)
            else '; write elsewhere' if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOTDIR)
            else '')
    return (f'{where}: {action}: {cause}' if where else f'{action}: {cause}') + hint


def _check_regular(path: Path, st: os.stat_result, what: str, limit: int) -> None:
    """Refuse (FileRefused) a file that is not regular or holds more than ``limit`` bytes."""
    if not stat.S_ISREG(st.st_mode):
        kind = ('a directory' if stat.S_ISDIR(st.st_mode)
                else 'a FIFO (named pipe)' if stat.S_ISFIFO(st.st_mode)
                else 'a device' if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                else 'a socket' if stat.S_ISSOCK(st.st_mode) else 'not a regular file')
        raise FileRefused(f'{path}: not a {what} file: it is {kind}; give a regular YAML file')
    if st.st_size > limit:
        raise FileRefused(f'{path}: refused: {st.st_size} bytes, more than a {what} file may hold '
                          f'({limit} bytes); is it the right file?')


def read_text_file(path: str | Path, *, what: str = 'config', limit: int = MAX_FILE_BYTES) -> str:
    """Read a YAML file a user named, refused (FileRefused naming it) unless it is usable text.

    Refused: not a regular file (a FIFO, a device, a directory, a socket), more than ``limit``
    bytes, not UTF-8, or holding a NUL byte (a binary file). The type and size are checked
    before the file is opened for reading, and at most ``limit`` + 1 bytes are ever read.
    """
    path = Path(path)
    try:
        _check_regular(path, os.stat(path), what, limit)
        # O_NONBLOCK: a FIFO put in its place since the stat does not block the open; fstat sees it
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        raise FileRefused(f'{path}: cannot read the {what} file: {os_cause(exc)}') from None
    try:
        with os.fdopen(fd, 'rb') as f:
            _check_regular(path, os.fstat(f.fileno()), what, limit)
            data = f.read(limit + 1)
    except OSError as exc:
        raise FileRefused(f'{path}: cannot read the {what} file: {os_cause(exc)}') from None
    if len(data) > limit:  # grew since the stat
        raise FileRefused(f'{path}: refused: more than a {what} file may hold ({limit} bytes)')
    try:
        text = data.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise FileRefused(f'{path}: not a {what} file: not UTF-8 text (byte {exc.start} is '
                          f'0x{data[exc.start]:02x}; a binary file?)') from None
    nul = text.find('\0')
    if nul >= 0:
        line = text.count('\n', 0, nul) + 1
        raise FileRefused(f'{path}: not a {what} file: it holds a NUL byte (line {line}, character {nul}); '
                          'a binary file?')
    return text


def writable_dir(path: str | Path, *, option: str = '--out', keep: bool = True) -> Path:
    """Create the output directory ``path`` (and its parents) and check that a file can be made in it.

    Refused (OutputRefused, one line naming the cause: EROFS, ENOTDIR, ENOSPC, EACCES ...) before
    any result is computed: a read-only file system, a path below a regular file, a regular file,
    ``/proc/self``. Leaves nothing in it; ``keep`` False: removes again the directories it made
    (the caller makes them when it writes).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputRefused(f'{option} {path}: it is a file, not a directory; give a directory')
    made = [p for p in (path, *path.parents) if not p.exists()]
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix='.uaman-probe-')
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputRefused(f'{option} {path}: cannot write there: {os_cause(exc)}; '
                            f'{remedy(exc, option=option)}') from None
    finally:
        if not keep:
            for p in made:  # deepest first
                try:
                    p.rmdir()
                except OSError:
                    break
    return path
