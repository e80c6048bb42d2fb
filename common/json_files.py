"""Reading the files a user hands over (AVD's scene files, AVDB/ files, detections and AOS paths
files, settings files, a bundle's manifest, a report's config.json): one safe reader path, so none
of them can hang, exhaust memory or end in a traceback, and each says the same things the same way.

- **Only regular files.** The path is checked with `os.stat` (``stat.S_ISREG``) before it is
  opened, and opened non-blocking then checked again on the open descriptor (a file swapped in
  between): a FIFO would block the reader for ever and ``/dev/zero`` never ends, so both, and any
  other device, socket or directory, are a one-line error at once.
- **A size cap**, `MAX_FILE_BYTES` (64 MiB) unless the caller gives another: the largest file of
  the real AVD download this project reads is ``annotations.json`` at ~2 MB, and a detections file
  of 100 boxes a frame over AVD's largest scene is ~15 MB; 64 MiB of JSON still parses in seconds
  into well under 2 GB of Python objects, where an unbounded read of a huge file would not.
- **Bounded JSON**: nesting at most `MAX_JSON_DEPTH` (64) levels deep (the deepest file we read
  has 5; Python's parser would raise RecursionError at ~1000) and integers within int64 (every
  integer we read is an id, a pixel, a count or a time stamp in ns; Python refuses to parse
  integers of more than 4300 digits with a ValueError). Both are one-line errors naming the file.

Every error is the caller's `PompError` subclass with one line naming the file and what it is.
"""

from __future__ import annotations

import json
import os
import stat
from itertools import chain
from pathlib import Path
from typing import Any

from common.json_keys import unique_keys
from common.errors import PompError

#: Largest user file read whole, bytes (see the module docstring for why 64 MiB).
MAX_FILE_BYTES = 64 << 20
#: Deepest nesting of lists and objects a JSON file may have.
MAX_JSON_DEPTH = 64
#: Integers in JSON files must lie in int64: [-2**63, 2**63).
MAX_JSON_INT = 1 << 63

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def file_kind(mode: int) -> str:
    """What a non-regular file is, in words (``a FIFO``, ``a directory``, ...)."""
    return next((what for test, what in _KINDS if test(mode)), "not a regular file")


def check_regular_file(path: str | Path, error: type[PompError], what: str) -> os.stat_result | None:
    """`os.stat` of `path`, None if there is no such file; `error` (one line) if it is a directory,
    a FIFO, a device or a socket, or cannot be looked at (too long a name, no permission, ...)."""
    p = Path(path)
    try:
        st = os.stat(p)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except (OSError, ValueError) as exc:  # ValueError: a NUL in the path
        reason = _reason(exc) if isinstance(exc, OSError) else str(exc)
        raise error(f"{p}: cannot read the {what} ({reason})") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{p}: the {what} is {file_kind(st.st_mode)}, not a regular file")
    return st


def read_user_bytes(path: str | Path, error: type[PompError], what: str, max_bytes: int = MAX_FILE_BYTES) -> bytes | None:
    """The bytes of the regular file `path` (at most `max_bytes`), None if there is no such file.

    `error` (one line naming the path and `what` it is) for anything that is not a regular file,
    a file over the cap, and a file that cannot be read.
    """
    p = Path(path)
    if check_regular_file(p, error, what) is None:
        return None
    try:
        # O_NONBLOCK: had a FIFO been swapped in since the stat, the open returns instead of waiting.
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({_reason(exc)})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{p}: the {what} is {file_kind(st.st_mode)}, not a regular file")
        if st.st_size > max_bytes:
            raise error(f"{p}: the {what} is {st.st_size / 2**20:.1f} MiB, over the {max_bytes / 2**20:.0f} MiB a file read whole may be")
        chunks, n = [], 0
        while n <= max_bytes:
            block = os.read(fd, min(1 << 20, max_bytes + 1 - n))
            if not block:
                break
            chunks.append(block)
            n += len(block)
        if n > max_bytes:  # grew while being read
            raise error(f"{p}: the {what} is over the {max_bytes / 2**20:.0f} MiB a file read whole may be")
        return b"".join(chunks)
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({_reason(exc)})") from None
    finally:
        os.close(fd)


def read_user_text(path: str | Path, error: type[PompError], what: str, max_bytes: int = MAX_FILE_BYTES) -> str | None:
    """`read_user_bytes` decoded as UTF-8 (a one-line `error` for bytes that are not), None if absent."""
    data = read_user_bytes(path, error, what, max_bytes)
    if data is None:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: the {what} is not UTF-8 text (byte {exc.start})") from None


_NUMBERS = frozenset({int, float, bool})
_CONTAINERS = frozenset({dict, list})


def check_json_bounds(data: Any, where: str, error: type[PompError]) -> None:
    """`error` if `data` nests deeper than `MAX_JSON_DEPTH` or holds an integer outside int64.

    Walks the value level by level, each level's items in one list, so the type and range checks
    run at C speed (``set(map(type, ...))``, ``min``/``max``): a fraction of the parse's time."""
    level: list[Any] = [data]
    depth = 1
    while level:
        if depth > MAX_JSON_DEPTH:
            raise error(f"{where}: nested more than {MAX_JSON_DEPTH} levels deep")
        values = list(chain.from_iterable(n.values() if type(n) is dict else n for n in level))
        kinds = set(map(type, values))
        if int in kinds:
            numbers = values if kinds <= _NUMBERS else [v for v in values if type(v) in _NUMBERS]
            if not (-MAX_JSON_INT <= min(numbers) and max(numbers) < MAX_JSON_INT):
                big = next((v for v in numbers if type(v) is int and not -MAX_JSON_INT <= v < MAX_JSON_INT), None)
                if big is not None:  # else only floats were that large, which JSON allows
                    raise error(f"{where}: an integer of {len(str(abs(big)))} digits, outside int64")
        level = [v for v in values if type(v) in _CONTAINERS] if kinds & _CONTAINERS else []
        depth += 1


def parse_json(text: str, where: str, error: type[PompError]) -> Any:
    """JSON text → value, bounded (`check_json_bounds`); a one-line `error` naming `where` otherwise."""
    try:
        data = json.loads(text, object_pairs_hook=unique_keys(error, where))  # a key given twice is refused
    except json.JSONDecodeError as exc:
        raise error(f"{where}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    except RecursionError:
        raise error(f"{where}: nested more than {MAX_JSON_DEPTH} levels deep") from None
    except ValueError as exc:  # Python's limit on the digits of an integer
        raise error(f"{where}: an integer outside int64 ({str(exc).splitlines()[0]})") from None
    if isinstance(data, (dict, list)):
        check_json_bounds(data, where, error)
    return data


def read_json_file(path: str | Path, error: type[PompError], what: str, max_bytes: int = MAX_FILE_BYTES) -> Any:
    """The JSON value in the regular file `path` (`read_user_text`, `parse_json`); `error` if absent."""
    text = read_user_text(path, error, what, max_bytes)
    if text is None:
        raise error(f"{path}: {what} not found")
    return parse_json(text, str(path), error)


def read_json_object(path: str | Path, error: type[PompError], what: str) -> dict[str, Any] | None:
    """The JSON object in `path`, None if there is no such file.

    Raises `error` (one line naming the path and `what` the file is) when the file is no regular
    file, cannot be read, is too large, is not valid (or too deeply nested) JSON, or holds something
    other than an object.
    """
    p = Path(path)
    text = read_user_text(p, error, what)
    if text is None:
        return None
    data = parse_json(text, str(p), error)
    if not isinstance(data, dict):
        raise error(f"{p}: {what} is not a JSON object (got {type(data).__name__})")
    return data
