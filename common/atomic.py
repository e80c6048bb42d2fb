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
from pathlib import Path
from typing import Any, Iterator

#: Prefix of every temporary name; nothing else the project writes starts with it.
TMP_PREFIX = ".tmp-"


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it onto `path`, on error delete it.

    The temporary name keeps `path`'s suffix (some writers choose the format by it). The writer
    must have closed the file when the block ends.
    """
    path = Path(path)
    tmp = path.with_name(f"{TMP_PREFIX}{os.getpid()}-{path.name}")
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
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
