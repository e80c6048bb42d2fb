"""Atomic file writes: the one helper every writer of the project uses.

A file is written to a temporary name in its own directory (same file system, so the rename is
atomic), fsynced, then renamed onto its final name; on any error the temporary file is removed.
A reader therefore sees either the old file or the whole new one, never a torn one, and a process
killed mid-write leaves at most a ``.tmp-*`` file, which `remove_stale_temporaries` clears.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
from pathlib import Path
from typing import Any, Iterator, Sequence

#: Prefix of every temporary name; nothing else the project writes starts with it.
TMP_PREFIX = ".tmp-"


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it onto `path`, on error delete it.

    The temporary name keeps `path`'s suffix (some writers choose the format by it). The writer
    must have closed the file when the block ends.
    """
    path = Path(path)
    tmp = temporary_name(path)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


#: Signals held back while `atomic_paths` renames its files (SIGKILL cannot be).
COMMIT_SIGNALS = {signal.SIGTERM, signal.SIGINT, signal.SIGHUP}


def temporary_name(path: str | Path) -> Path:
    """The temporary name `atomic_path` writes `path` under: ``.tmp-<pid>-<name>`` beside it."""
    path = Path(path)
    return path.with_name(f"{TMP_PREFIX}{os.getpid()}-{path.name}")


@contextlib.contextmanager
def atomic_paths(paths: Sequence[str | Path]) -> Iterator[dict[Path, Path]]:
    """Temporary paths for several files that belong together (a run's outputs); yields
    {final path: temporary path}. On success each is fsynced and all are renamed in the order
    given (put the file that marks the set complete last), with SIGTERM, SIGINT and SIGHUP held
    back during the renames, so a signal never leaves part of the set; on error every temporary is
    deleted and no final file is touched."""
    tmps = {Path(p): temporary_name(p) for p in paths}
    try:
        yield tmps
        for tmp in tmps.values():
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        main = threading.current_thread() is threading.main_thread()
        old = signal.pthread_sigmask(signal.SIG_BLOCK, COMMIT_SIGNALS) if main else None
        try:
            for path, tmp in tmps.items():
                os.replace(tmp, path)
        finally:
            if old is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, old)
    except BaseException:
        for tmp in tmps.values():
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write `text` (UTF-8, newlines as given) to `path` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)


def atomic_write_json(path: str | Path, data: Any, *, sort_keys: bool = False, allow_nan: bool = True) -> None:
    """JSON with a two-space indent and a final newline, written atomically."""
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=sort_keys, allow_nan=allow_nan) + "\n")


def remove_stale_temporaries(directory: str | Path) -> int:
    """Delete the ``.tmp-*`` files an interrupted writer left in `directory`; how many. A file that
    cannot be deleted (a read-only directory) is left, harmlessly: readers never look at them."""
    d = Path(directory)
    n = 0
    if d.is_dir():
        for p in d.iterdir():
            if p.name.startswith(TMP_PREFIX) and p.is_file():
                try:
                    p.unlink(missing_ok=True)
                except OSError:
                    continue
                n += 1
    return n
