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
import glob
import json
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from .errors import LockedError, VPCError


class DiskFullError(VPCError):
    """A write failed because the disk is full or a file-size limit was hit; the file written
    is as it was before (:func:`atomic_write`)."""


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


#: The longest file name (one path component) this project writes, in bytes: Linux's NAME_MAX.
NAME_MAX = 255
#: The room that ``.<pid>.tmp`` may take after a temporary file's stem (a pid has <= 10 digits).
_TMP_SUFFIX_ROOM = len(".4294967295.tmp")


def tmp_stem(name: str) -> str:
    """The stem of the temporary names of ``name``: ``name`` itself when ``<name>.<pid>.tmp``
    fits in :data:`NAME_MAX` bytes, else a prefix of it and a hash of the whole name, so that
    the temporary name of a valid name always fits (and is the same in every process)."""
    if len(name.encode()) + _TMP_SUFFIX_ROOM <= NAME_MAX:
        return name
    import hashlib

    digest = hashlib.sha256(name.encode()).hexdigest()[:12]
    keep = NAME_MAX - _TMP_SUFFIX_ROOM - len(digest) - 1
    prefix = name.encode()[:keep].decode(errors="ignore")
    return f"{prefix}~{digest}"


def tmp_path(path: str | Path, pid: int | None = None) -> Path:
    """The temporary sibling ``<name>.<pid>.tmp`` of ``path`` (the stem per :func:`tmp_stem`)."""
    path = Path(path)
    return path.with_name(f"{tmp_stem(path.name)}.{os.getpid() if pid is None else pid}.tmp")


def remove_stale_siblings(path: str | Path) -> list[Path]:
    """Remove the temporary siblings ``<name>.<pid>.tmp`` of ``path`` (files, or directories of
    :func:`replace_directory_set`) whose process is gone: those a kill during a write left
    behind. A live process's temporary file stays. Returns the removed paths."""
    import shutil

    path = Path(path)
    stem = tmp_stem(path.name)
    removed = []
    try:
        candidates = list(path.parent.glob(f"{glob.escape(stem)}.*.tmp"))
    except OSError:
        return removed
    for p in candidates:
        m = _TMP_NAME.match(p.name)
        if not m or m["name"] != stem or int(m["pid"]) == os.getpid() or _pid_alive(int(m["pid"])):
            continue
        with contextlib.suppress(FileNotFoundError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
    return removed


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` and move the result onto ``path`` in one ``os.replace``.

    The temporary file (:func:`tmp_path`: its name fits even when ``path``'s is near the
    limit) is ``fsync``-ed before the rename, and the directory after it. A crash at any point
    leaves either the old file or the new one, never half of one; the temporary file is
    removed if ``write`` raises, and the ones that killed processes left beside ``path`` are
    removed after a successful write (:func:`remove_stale_siblings`). A full disk (or a hit
    file-size limit) raises :class:`DiskFullError`, the old file kept.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path(path)
    try:
        try:
            write(tmp)
            _fsync_path(tmp)
        except Exception as e:
            if is_disk_full(e, tmp):
                raise DiskFullError(disk_full_message(path)) from e
            raise
        os.replace(tmp, path)
        _fsync_path(path.parent, directory=True)
    finally:
        if tmp.exists():
            tmp.unlink()
    remove_stale_siblings(path)
    return path


#: The errnos of a full disk, an exceeded quota and an exceeded file-size limit (``ulimit -f``).
DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)


def _no_room(written: Path) -> bool:
    """Whether the write of ``written`` that just failed ran out of room: its file system has
    (almost) no space left, or the file reached the process's file-size limit (``ulimit -f``;
    a write that would cross it fails whole, so the file may stop short of it)."""
    import resource

    with contextlib.suppress(OSError):
        st = os.statvfs(written.parent)
        if st.f_bavail * st.f_frsize < 2**20:
            return True
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if soft == resource.RLIM_INFINITY:
        return False
    try:
        size = written.stat().st_size
    except OSError:
        return False
    return size >= soft - min(soft // 2, 64 * 2**20)


def is_disk_full(e: BaseException, written: Path | None = None) -> bool:
    """Whether ``e`` (or an error it was raised from) says the disk is full or a file-size
    limit was hit: an ``OSError`` with one of :data:`DISK_FULL_ERRNOS`, or a library's error
    that only quotes it (HDF5's ``file write failed ... errno = 27``), or, given the file
    whose write failed, one that does not (torch's ``enforce fail at inline_container.cc``)
    while there is no room for it (:func:`_no_room`)."""
    if written is not None and _no_room(written):
        return True
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, DiskFullError):
            return True
        if isinstance(e, OSError) and e.errno in DISK_FULL_ERRNOS:
            return True
        text = str(e)
        if any(f"errno = {n}," in text or f"[Errno {n}]" in text for n in DISK_FULL_ERRNOS) or any(
                s in text for s in ("No space left on device", "File too large", "Disk quota exceeded")):
            return True
        e = e.__cause__ or e.__context__
    return False


def disk_full_message(path: str | Path) -> str:
    """One line: writing ``path`` failed on a full disk (or file-size limit), the old file kept."""
    why = "the disk is full or the file-size limit (ulimit -f) was hit"
    return (f"cannot write {path}: {why}; nothing was half-written ({Path(path).name} is as it was "
            "before); free some space and run the command again")


def replace_directory_set(out: str | Path, write: Callable[[Path], None], last: str) -> Path:
    """Replace the set of files and directories that ``write(tmp_dir)`` makes inside ``out``,
    so that no kill leaves a mixed set (new files beside an old ``last``).

    ``write`` fills a temporary sibling directory (:func:`tmp_path` of ``out``); a kill then
    leaves ``out`` as it was (and the temporary directory, removed by the next call). The
    commit: when ``out`` is absent, one rename; otherwise ``out/last`` (the file that makes the
    set a result, e.g. ``result.json``) is removed first and written last, each other entry
    renamed into place in between; a kill during the commit leaves ``out`` without ``last``,
    an incomplete set, never a mixed one. Files of ``out`` that ``write`` does not make stay.
    """
    import shutil

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_siblings(out)
    tmp = tmp_path(out)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        try:
            write(tmp)
        except Exception as e:
            if is_disk_full(e):
                raise DiskFullError(f"cannot write {out}: the disk is full or the file-size limit "
                                    f"(ulimit -f) was hit; {out} is as it was before; free some space "
                                    "and run the command again") from e
            raise
        if not (tmp / last).is_file():
            raise FileNotFoundError(f"{tmp / last} was not written")
        if not out.exists():
            os.rename(tmp, out)
            _fsync_path(out.parent, directory=True)
            return out
        with contextlib.suppress(FileNotFoundError):
            os.unlink(out / last)  # from here on, out is no result until last is back
        _fsync_path(out, directory=True)
        trash = tmp / f".old.{os.getpid()}"
        trash.mkdir()
        for entry in sorted(tmp.iterdir()):
            if entry.name == last or entry == trash:
                continue
            target = out / entry.name
            if (entry.is_dir() or target.is_dir()) and (target.exists() or target.is_symlink()):
                os.rename(target, trash / entry.name)  # os.replace cannot replace a directory
            os.replace(entry, target)
        os.replace(tmp / last, out / last)
        _fsync_path(out, directory=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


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


def check_name(path: str | Path, flag: str) -> Path:
    """Refuse a path one of whose names is longer than :data:`NAME_MAX` bytes (the system
    would raise ``[Errno 36] File name too long`` at the first use)."""
    path = Path(path)
    for part in path.parts:
        n = len(part.encode())
        if n > NAME_MAX:
            raise VPCError(f"{flag} {str(path)[:60]}...: the name {part[:24]}... is {n} bytes long, over the "
                           f"system's limit of {NAME_MAX}; choose a shorter name")
    return path


def probe_writable(directory: Path, flag: str, path: Path) -> None:
    """Create and remove a file in ``directory``: the one sure test that ``path`` can be
    written there (``os.access`` says yes to root on a read-only mount, under ``/proc``, in a
    directory of mode 500...)."""
    probe = directory / f".write-probe.{os.getpid()}.tmp"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return
    except OSError as e:
        raise VPCError(f"cannot write {flag} {path}: {directory} is not writable ({e.strerror}); "
                       f"choose another {flag}") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def check_writable(path: str | Path, flag: str, kind: str = "file") -> bool:
    """Check, before any work, that ``path`` can be written as a ``kind`` ('file' or 'dir').

    Returns whether it exists already (so that the caller can say it will be replaced).

    Raises:
        VPCError: a name over :data:`NAME_MAX` bytes, a file where a directory is wanted or the
            reverse, a parent that is a file, or a directory in which no file can be created
            (:func:`probe_writable`); one line that names ``flag`` and the fix.
    """
    path = check_name(path, flag)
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
    probe_writable(where, flag, path)
    return path.exists()
