"""Fixtures the hostile-user probes share: a private copy of the session's tiny scene (the probes
edit it) and its pose-graph bundle (fast to build). A module that needs another scene name
overrides `scene`; `bundle` then builds from that one."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from pipelines.mapbuild.orchestrator import build_map


@pytest.fixture()
def scene(tiny_scene, tmp_path) -> Path:
    """A private copy of the session's tiny scene, at ``tmp_path/scene``."""
    out = tmp_path / "scene"
    shutil.copytree(tiny_scene, out)
    return out


@pytest.fixture()
def bundle(scene, tmp_path) -> Path:
    """The pose-graph bundle of `scene`, at ``tmp_path/bundle``."""
    build_map(scene, tmp_path / "bundle", source="posegraph", rrd=False)
    return tmp_path / "bundle"
