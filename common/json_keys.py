"""Duplicate keys in a JSON object: Python's `json` keeps the last one silently, so a data file
with ``{"5": [...], "5": [...]}`` would lose an entry without a word. The readers of data files
(annotations, AVDB files, detections, AOS paths) parse with `unique_keys`, which refuses them."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from common.errors import PompError


def unique_keys(error: type[PompError], where: str | Path) -> Callable[[list[tuple[str, Any]]], dict[str, Any]]:
    """An ``object_pairs_hook`` for `json.loads` that raises `error` (one line naming `where` and
    the key) on a key given twice in one object."""

    def hook(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in pairs:
            if key in out:
                raise error(f"{where}: key {key!r} appears twice in one object (JSON keeps only the last)")
            out[key] = value
        return out

    return hook


def check_unique_keys(text: str, error: type[PompError], where: str | Path) -> None:
    """Raise `error` if the JSON `text` (already known to parse) has a key twice in one object."""
    json.loads(text, object_pairs_hook=unique_keys(error, where))
