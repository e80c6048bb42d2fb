"""Reading a JSON object that may be absent (a bundle's manifest, a report's config.json, AVD's
optional AVDB/ files): one reader, so each says the same things the same way."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from common.errors import PompError


def read_json_object(path: str | Path, error: type[PompError], what: str) -> dict[str, Any] | None:
    """The JSON object in `path`, None if there is no such file.

    Raises `error` (one line naming the path and `what` the file is) when the file cannot be read,
    is not valid JSON, or holds something other than an object.
    """
    p = Path(path)
    if not p.is_file():
        return None
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{p}: {what} is not valid JSON ({exc})".splitlines()[0]) from None
    if not isinstance(data, dict):
        raise error(f"{p}: {what} is not a JSON object (got {type(data).__name__})")
    return data
