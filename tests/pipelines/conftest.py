"""Fixtures shared by the episode-policy tests."""

from __future__ import annotations

import json

import pytest

from mapping.avd import load_scene

#: The tiny scene's target of the one-sighting fixtures.
SEEN_ONCE_TARGET = "tapatio_hot_sauce"


@pytest.fixture(scope="module")
def seen_once(tiny_scene, tmp_path_factory):
    """(detections file, start image): only the start frame's box of `SEEN_ONCE_TARGET` is detected
    (a middling view of it), every other box of it missed."""
    scene = load_scene(tiny_scene)
    tid = scene.instance_ids[SEEN_ONCE_TARGET]
    shows = [(max(b.area_px for b in im.boxes if b.instance_id == tid), im.name) for im in scene.images if any(b.instance_id == tid for b in im.boxes)]
    _, start = sorted(shows)[len(shows) // 2]  # a middling view of it
    box = max((b for b in scene.image(start).boxes if b.instance_id == tid), key=lambda b: b.area_px)
    dets = {im.name: [] for im in scene.images}
    dets[start] = [[box.xmin, box.ymin, box.xmax, box.ymax, tid, 1.0]]
    path = tmp_path_factory.mktemp("seen_once") / "detections.json"
    path.write_text(json.dumps(dets))
    return path, start
