"""Writing files so that an interruption never leaves a partial one."""

import os
import secrets
from typing import Any, BinaryIO, Callable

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
