"""Turning user-input errors into one-line messages and non-zero exits for click commands."""

from __future__ import annotations

import functools
from typing import Any, Callable

import click

from common.errors import PompError


def one_line_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a click callback: a `PompError` becomes ``Error: <message>`` and exit code 1."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except PompError as exc:
            raise click.ClickException(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None

    return wrapper
