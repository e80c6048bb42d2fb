"""Output directories of the commands: created on demand, a one-line error when they cannot be,
and removed again when the command that created them fails before writing anything there."""

from __future__ import annotations

import contextlib
import shutil
from pathlib import Path
from typing import Iterator

from common.atomic import TMP_PREFIX
from common.errors import PompError


class OutputError(PompError):
    """An output path cannot be written (not a directory, read-only, no permission, ...)."""


def os_reason(exc: OSError) -> str:
    """The short reason of an OSError (``Permission denied``, ``Read-only file system``, ...)."""
    return exc.strerror or type(exc).__name__


def make_output_dir(path: str | Path, what: str = "output directory") -> bool:
    """Create `path` (and parents) if needed; whether it was created. `OutputError` if it is a
    file or cannot be created."""
    d = Path(path)
    if d.exists() and not d.is_dir():
        raise OutputError(f"{d}: exists and is not a directory; choose another -o")
    created = not d.exists()
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{d}: cannot create the {what} ({os_reason(exc)})") from None
    return created


def holds_nothing(path: Path, ignore: tuple[str, ...] = ()) -> bool:
    """Whether a directory holds only temporaries and the names in `ignore`."""
    return all(p.name in ignore or p.name.startswith(TMP_PREFIX) for p in path.iterdir())


@contextlib.contextmanager
def output_dir(path: str | Path, what: str = "output directory") -> Iterator[Path]:
    """`make_output_dir`, and on an error inside the block remove the directory again if this
    call created it and it holds nothing but temporaries (nothing half-made is left behind)."""
    d = Path(path)
    created = make_output_dir(d, what)
    try:
        yield d
    except BaseException:
        if created and d.is_dir() and holds_nothing(d):
            shutil.rmtree(d, ignore_errors=True)
        raise
