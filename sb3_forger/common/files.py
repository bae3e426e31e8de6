"""Writing files and folders so that an interruption never leaves a partial one."""

import contextlib
import os
import pathlib
import re
import secrets
import shutil
import uuid
from typing import Any, BinaryIO, Callable, Iterator, Optional

from sb3_forger.common.type_aliases import PathType


def write_file_atomically(path: PathType, write: Callable[[BinaryIO], Any]) -> None:
    """
    Write a file so that readers see either the old file or the complete new one, never a partial one: ``write``
    fills a temporary file in the same folder, which is synced and then renamed over ``path``.

    Each call has its own temporary file (``.<name>.<random>.partial``, created exclusively), so processes or
    threads saving to the same path at once never write into one another's file: every save succeeds and ``path``
    ends up holding one of them, whole. The temporary file is removed if anything fails.

    :param path: The file to write (its folder is created if needed).
    :param write: Called with the temporary file, opened for binary writing.
    """
    path = os.fsdecode(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    while True:
        tmp_path = os.path.join(folder, f".{os.path.basename(path)}.{secrets.token_hex(8)}.partial")
        try:
            # 0o666 and the process umask give the permissions a plain open() would; tempfile.mkstemp would make the
            # file private (0600), and reading the umask to undo that means setting it, which races with other threads
            fd = os.open(tmp_path, flags, 0o666)
        except FileExistsError:  # another writer drew the same name: draw again
            continue
        break
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp_path, path)
    except BaseException:
        if os.path.exists(tmp_path):
            os.remove(tmp_path)
        raise


def _lock_folder(folder: PathType, blocking: bool) -> Optional[int]:
    """
    Take an exclusive ``flock`` on a folder: the open descriptor holding it (close it to release), or None where it
    is held by another descriptor (``blocking=False``) or cannot be had (no ``fcntl``, a file system without locks).
    The lock dies with its process, which is how :func:`folder_written_atomically` tells the temporary folder of a
    running write from the leftover of a killed one.

    :param folder: The folder.
    :param blocking: Wait for the lock rather than give up when it is held.
    :return: The descriptor, or None.
    """
    try:
        import fcntl
    except ImportError:  # not POSIX: no way to tell a running write's folders, so nothing is cleaned up
        return None
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except OSError:
        os.close(fd)
        return None
    return fd


def _unlock(fd: Optional[int]) -> None:
    if fd is not None:
        os.close(fd)


def _remove(path: PathType) -> None:
    """Remove a file, a link (not what it points to) or a folder tree."""
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path, ignore_errors=True)
    elif os.path.lexists(path):
        os.remove(path)


def _sync_tree(folder: PathType) -> None:
    """``fsync`` every file and folder of a tree, so that once it is renamed into place a power cut cannot empty it."""
    for root, _, names in os.walk(folder):
        for name in names:
            path = os.path.join(root, name)
            if os.path.islink(path) or not os.path.isfile(path):
                continue
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_BINARY", 0))
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        try:
            fd = os.open(root, os.O_RDONLY)
        except OSError:  # folders cannot be opened on Windows (nor need syncing there)
            continue
        try:
            os.fsync(fd)
        except OSError:  # some file systems refuse to sync a folder
            pass
        finally:
            os.close(fd)


def _partial_name(target: pathlib.Path) -> "re.Pattern[str]":
    return re.compile(rf"\.{re.escape(target.name)}\.[A-Za-z0-9_]+\.partial")


def _backup_name(target: pathlib.Path) -> "re.Pattern[str]":
    return re.compile(rf"\.{re.escape(target.name)}\.old-[0-9a-f]+")


def _remove_write_leftovers(target: PathType) -> None:
    """
    Remove what interrupted :func:`folder_written_atomically` writes to ``target`` left beside it: their temporary
    folders (``.<name>.<random>.partial``) that no running write holds a lock on, and their backups of a replaced
    target (``.<name>.old-<hex>``). Call it only under :func:`_lock_folder` of the parent folder: backups only exist
    during a swap, which runs under that lock, so any backup seen then is left over. Nothing else is touched.

    :param target: The path the writes were for.
    """
    target = pathlib.Path(os.path.abspath(os.fsdecode(target)))
    partial, backup = _partial_name(target), _backup_name(target)
    try:
        with os.scandir(target.parent) as scan:
            entries = [entry for entry in scan if partial.fullmatch(entry.name) or backup.fullmatch(entry.name)]
    except FileNotFoundError:
        return
    for entry in entries:
        if backup.fullmatch(entry.name):
            _remove(entry.path)
        elif entry.is_dir(follow_symlinks=False):
            fd = _lock_folder(entry.path, blocking=False)
            if fd is None:
                continue  # a write is still filling it (or there is no way to tell)
            try:
                shutil.rmtree(entry.path, ignore_errors=True)
            finally:
                os.close(fd)


def _make_partial_folder(target: pathlib.Path) -> pathlib.Path:
    while True:
        path = target.with_name(f".{target.name}.{secrets.token_hex(8)}.partial")
        try:
            # 0o777 and the umask give the folder a plain mkdir's permissions; tempfile.mkdtemp would make it private
            os.mkdir(path, 0o777)
        except FileExistsError:  # another writer drew the same name: draw again
            continue
        return path


def _exists_message(target: pathlib.Path) -> str:
    return f"{target} already exists: choose another path or pass overwrite=True to replace it"


def _move_into_place(built: pathlib.Path, target: pathlib.Path, overwrite: bool) -> None:
    if not os.path.lexists(target):
        os.rename(built, target)
        return
    if not overwrite:  # it appeared while the folder was being written
        raise FileExistsError(_exists_message(target))
    # two renames: at every moment the complete old or new version exists (at the target, or at the backup name)
    backup = target.with_name(f".{target.name}.old-{uuid.uuid4().hex}")
    os.rename(target, backup)
    try:
        os.rename(built, target)
    except BaseException:
        os.rename(backup, target)
        raise
    _remove(backup)


@contextlib.contextmanager
def folder_written_atomically(target: PathType, overwrite: bool = False) -> Iterator[pathlib.Path]:
    """
    Write a folder so that ``target`` only ever holds a complete one: the block fills the empty temporary folder
    this yields (``.<name>.<random>.partial`` beside ``target``), whose files are then synced and which is renamed
    to ``target`` when the block ends without an exception. If it raises, or the move fails, the temporary folder is
    removed and ``target`` is left as it was. The temporary folder's hidden name keeps it out of listings that skip
    dot files (Minari's, for one).

    An existing ``target`` (a folder, a file or a link) is replaced only with ``overwrite=True``, and only once the
    new folder is complete: it is renamed aside (``.<name>.old-<hex>``), the new one is renamed in, and the old one is
    deleted, or renamed back if the move failed. Writes running at the same time, in threads or processes, each fill
    their own temporary folder and swap one at a time under a lock on the parent folder; the last to finish wins.

    Where ``fcntl`` locks are available, each write also removes what interrupted writes to ``target`` left beside
    it (temporary folders that no running write holds a lock on, and backups of a replaced target), before it starts
    and once its folder is in place; a leftover never blocks a write either way, since every write draws a new name.

    :param target: The folder to write (its parent folders are created if needed).
    :param overwrite: Whether to replace an existing ``target``; without it, ``FileExistsError`` is raised before
        anything is written (or, should ``target`` appear meanwhile, instead of the move).
    :return: A context manager yielding the temporary folder (it no longer exists once the block has ended).
    """
    target = pathlib.Path(os.path.abspath(os.fsdecode(target)))
    if not target.name:
        raise ValueError(f"{target} cannot be written as a folder: it has no name")
    if os.path.lexists(target) and not overwrite:
        raise FileExistsError(_exists_message(target))
    target.parent.mkdir(parents=True, exist_ok=True)
    # the temporary folder is made and locked under the parent's lock, so that a write cleaning up (under the same
    # lock) never sees it unlocked; its own lock, held until this write ends, marks it as a running write's
    parent_lock = _lock_folder(target.parent, blocking=True)
    try:
        if parent_lock is not None:
            _remove_write_leftovers(target)
        built = _make_partial_folder(target)
        built_lock = _lock_folder(built, blocking=True)
    finally:
        _unlock(parent_lock)
    try:
        yield built
        _sync_tree(built)
        parent_lock = _lock_folder(target.parent, blocking=True)  # one swap at a time
        try:
            _move_into_place(built, target, overwrite)
            if parent_lock is not None:
                _remove_write_leftovers(target)
        finally:
            _unlock(parent_lock)
    finally:
        _unlock(built_lock)
        if os.path.lexists(built):
            _remove(built)
