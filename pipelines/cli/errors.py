"""Turning user-input errors into one-line messages and non-zero exits for click commands.

Besides the project's `PompError`, an OSError of the storage (a full disk, a file-size limit, a
read-only file system, no permission, a name too long) that no command turned into its own message
is one line too: it is the machine's state, not a bug, and the user can act on it.
"""

from __future__ import annotations

import errno
import functools
from typing import Any, Callable

import click

from common.errors import PompError

#: OSErrors that are the storage's state, shown as one line (see the module docstring).
STORAGE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENAMETOOLONG, errno.EIO})


def storage_error_line(exc: OSError) -> str:
    """One line for an OSError of the storage: the file (where known) and the reason."""
    where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
    full = exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
    hint = "free space (or raise the file-size limit) and run the same command again" if full else "choose another path"
    return f"{where}{exc.strerror or exc}; {hint}"


def one_line_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a click callback: a `PompError` (and an OSError of the storage) becomes
    ``Error: <message>`` and exit code 1."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except PompError as exc:
            raise click.ClickException(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
        except OSError as exc:
            if exc.errno not in STORAGE_ERRNOS:
                raise
            raise click.ClickException(storage_error_line(exc)) from None

    return wrapper
