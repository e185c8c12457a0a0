"""File-system helpers of the whole project: atomic writes, stale temporary files, an exclusive
lock, output checks.

The one home of these helpers: vpc is the lowest package that writes files (robots and
kinematics write none), and executor and bench import them from here.

Atomic writes: write ``<name>.<pid>.tmp`` next to the target, ``fsync`` it, then ``os.replace``
(and ``fsync`` the directory), so that a crash or a power cut leaves the old file or the new one.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from .errors import LockedError, VPCError


def _fsync_path(path: Path, directory: bool = False) -> None:
    """``fsync`` a file (or a directory, where the platform allows it)."""
    try:
        fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    except OSError:
        if directory:
            return
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not directory:
            raise
    finally:
        os.close(fd)


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` and move the result onto ``path`` in one ``os.replace``.

    The temporary file is ``fsync``-ed before the rename, and the directory after it. A crash at
    any point leaves either the old file or the new one, never half of one; the temporary file
    is removed if ``write`` raises (one left by a killed process is removed by
    :func:`remove_stale_tmp`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        _fsync_path(tmp)
        os.replace(tmp, path)
        _fsync_path(path.parent, directory=True)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return pid <= 0x7FFFFFFF  # someone else's process (or no such pid at all)
    return True


_TMP_NAME = re.compile(r"^(?P<name>.+)\.(?P<pid>\d+)\.tmp$")


def remove_stale_tmp(directory: str | Path) -> list[Path]:
    """Remove the ``<name>.<pid>.tmp`` files of :func:`atomic_write` in ``directory`` whose
    process is gone (left by a kill during a write); returns the removed paths."""
    directory = Path(directory)
    removed = []
    if not directory.is_dir():
        return removed
    for p in directory.iterdir():
        m = _TMP_NAME.match(p.name)
        if m and p.is_file() and not _pid_alive(int(m["pid"])):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                removed.append(p)
    return removed


@contextlib.contextmanager
def exclusive_lock(lock_path: str | Path, busy: str) -> Iterator[Path]:
    """Hold an exclusive, non-blocking ``fcntl.flock`` on ``lock_path`` for the ``with`` block.

    ``flock`` is released by the kernel when its holder dies (even by ``kill -9``), so a lock
    file left behind by a killed process is never stale: the next holder simply takes it. The
    holder's pid is written into the file for the message, and the file is removed on release.

    Raises:
        LockedError: another process holds it; the message is ``busy`` plus the holder's pid.
    """
    import fcntl

    lock_path = Path(lock_path)
    while True:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            try:
                holder = lock_path.read_text().strip() or "?"
            except OSError:
                holder = "?"
            raise LockedError(f"{busy} (pid {holder} holds {lock_path})") from None
        # the file we locked may have been removed by its previous holder meanwhile: retry then
        try:
            same = os.fstat(fd).st_ino == os.stat(lock_path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield lock_path
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lock_path)
        os.close(fd)


def check_writable(path: str | Path, flag: str, kind: str = "file") -> bool:
    """Check, before any work, that ``path`` can be written as a ``kind`` ('file' or 'dir').

    Returns whether it exists already (so that the caller can say it will be replaced).

    Raises:
        VPCError: a file where a directory is wanted or the reverse, a parent that is a file,
            or a directory that is not writable; one line that names ``flag`` and the fix.
    """
    path = Path(path)
    if kind == "file" and path.is_dir():
        raise VPCError(f"{flag} {path} is a directory; give a file path")
    if kind == "dir" and path.exists() and not path.is_dir():
        raise VPCError(f"{flag} {path} exists and is not a directory; remove it or choose another {flag}")
    parent = path.parent if str(path.parent) else Path(".")
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise VPCError(f"cannot write {flag} {path}: {parent} is not a directory")
    where = path if kind == "dir" and path.exists() else parent
    if not os.access(where, os.W_OK):
        raise VPCError(f"cannot write {flag} {path}: {where} is not writable")
    return path.exists()
