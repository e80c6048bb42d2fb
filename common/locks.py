"""One writer per output folder: the lock every writing command takes on its output folder
(`pomp-make-scene`, `pomp-build-map`, `pomp-run`, `pomp-eval`).

The lock is an exclusive, non-blocking ``fcntl.flock`` on the folder itself (a descriptor opened
read-only on the directory), held while the command writes there:

- a second writer fails at once with a one-line error naming the holder's pid (read from
  ``/proc/locks`` where the system has it);
- nothing is written to take it, so an up-to-date bundle on a read-only mount is still "not
  written to", and no lock file is left behind in the folder;
- the kernel drops it when its holder exits or is killed, so a lock left by a killed run is free
  again without any clean-up.

Locks are per open file description: two opens in one process exclude each other too.
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from common.errors import PompError


class FolderLockedError(PompError):
    """Another process holds the folder's lock (or the folder cannot be locked)."""


def lock_holder(path: str | Path) -> int | None:
    """The pid holding a ``flock`` on `path` according to ``/proc/locks``, None if unknown."""
    try:
        st = os.stat(path)
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.split()
        # "1: FLOCK  ADVISORY  WRITE 1234 08:02:5678 0 EOF"; a blocked waiter's line has "->" first.
        if len(parts) < 6 or parts[1] != "FLOCK" or "->" in parts:
            continue
        try:
            major, minor, inode = parts[5].split(":")
            if int(inode) == st.st_ino and os.makedev(int(major, 16), int(minor, 16)) == st.st_dev:
                return int(parts[4])
        except ValueError:
            continue
    return None


class FolderLock:
    """An exclusive lock on a directory, held until `release` (or the process's end).

    Raises `FolderLockedError` (one line: the folder, the command, the holder's pid) when another
    holder has it, and when the folder cannot be opened.
    """

    def __init__(self, folder: str | Path, command: str, what: str = "output folder") -> None:
        self.folder = Path(folder)
        try:
            self.fd: int | None = os.open(self.folder, os.O_RDONLY | os.O_DIRECTORY | getattr(os, "O_CLOEXEC", 0))
        except OSError as exc:
            raise FolderLockedError(f"{self.folder}: cannot open the {what} to lock it ({exc.strerror or exc})") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(self.fd)
            self.fd = None
            if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                holder = lock_holder(self.folder)
                pid = f" (pid {holder})" if holder is not None else ""
                raise FolderLockedError(
                    f"{self.folder}: another {command}{pid} is running on this {what}; wait for it or choose another -o"
                ) from None
            raise FolderLockedError(f"{self.folder}: cannot lock the {what} ({exc.strerror or exc})") from None

    def release(self) -> None:
        """Give the lock back (closing the descriptor releases it); idempotent."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> "FolderLock":
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
