"""Bundle reader: refuses missing, partial and other-version bundles; atomic writes leave no temp."""

from __future__ import annotations

import json

import pytest

from common.atomic import atomic_path, atomic_write_json
from mapping.bundle import SCHEMA_VERSION, load_bundle
from common.errors import BundleError


def test_missing_and_not_a_bundle(tmp_path) -> None:
    with pytest.raises(BundleError, match="not found"):
        load_bundle(tmp_path / "nope")
    with pytest.raises(BundleError, match="not a map bundle"):
        load_bundle(tmp_path)


def test_incomplete_and_other_version(tmp_path) -> None:
    atomic_write_json(tmp_path / "manifest.json", {"schema_version": SCHEMA_VERSION, "complete": False, "stages": {}}, sort_keys=True)
    with pytest.raises(BundleError, match="incomplete"):
        load_bundle(tmp_path)
    atomic_write_json(tmp_path / "manifest.json", {"schema_version": 99, "complete": True, "stages": {}}, sort_keys=True)
    with pytest.raises(BundleError, match="schema version"):
        load_bundle(tmp_path)
    (tmp_path / "manifest.json").write_text("{broken")
    with pytest.raises(BundleError, match="not valid JSON"):
        load_bundle(tmp_path)


def test_atomic_path_leaves_nothing_on_error(tmp_path) -> None:
    target = tmp_path / "x.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["x.json"]
    with atomic_path(target) as tmp:
        tmp.write_text(json.dumps(1))
    assert target.read_text() == "1"
