"""The ``-o`` path every writing command takes: never the empty string (which names the current
folder, so a run's or a report's files would land among whatever is there); what else an output
folder may be is `common.output_dir.check_output_dir`'s."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click


class OutputPath(click.Path):
    """A `click.Path` (as `pathlib.Path`) that refuses ``''`` and a NUL byte as usage errors."""

    def __init__(self) -> None:
        super().__init__(path_type=Path)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, str):
            if not value.strip():
                self.fail("an empty path names the current folder; give the folder to write into", param, ctx)
            if "\0" in value:
                self.fail("a path cannot hold a NUL byte", param, ctx)
        return super().convert(value, param, ctx)
