"""Data files describing datasets and scene presets (JSON), and one function to read them."""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any

MANIFEST_DIR = Path(__file__).resolve().parent


@lru_cache(maxsize=None)
def load_manifest(name: str) -> dict[str, Any]:
    """The parsed JSON manifest ``data_manifests/<name>.json``."""
    path = MANIFEST_DIR / f"{name}.json"
    return json.loads(path.read_text())
