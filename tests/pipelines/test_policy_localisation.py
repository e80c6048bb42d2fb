"""The evidence rule's hypotheses keep their depth reading: a later view that gives only
a bearing-only guess (the box in the depth camera's blind side strip, `docking.localiser`) does not
move a hypothesis whose point came from depth; a later depth reading does."""

from __future__ import annotations

import numpy as np

from docking.localiser import Localisation
from mapping.avd import load_scene
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection
from pipelines.evidence.policy import EvidenceSearchThenDock
from pipelines.episode.spec import EpisodeSpec

TARGET = "tapatio_hot_sauce"


class ScriptedLocaliser:
    """Stands in for `TargetLocaliser`: every call returns the next scripted localisation."""

    def __init__(self, script: list[Localisation]) -> None:
        self.script = script

    def localise(self, image, T_world_cam, box):
        return self.script.pop(0)


def test_a_bearing_only_guess_does_not_replace_a_depth_reading(tiny_scene, tiny_bundle):
    scene = load_scene(tiny_scene)
    target_id = scene.instance_ids[TARGET]
    frames = [im for im in scene.images if any(b.instance_id == target_id for b in im.boxes)][:3]
    ctx = EpisodeContext.load(EpisodeSpec(str(tiny_bundle), TARGET, frames[0].name, "pomp", "gt", 60, 0))
    policy = EvidenceSearchThenDock(ctx, replan=True)
    near = np.array([1.0, 1.0, 0.5])
    script = [
        Localisation(near, "depth", 0.9), Localisation(near, "depth", 0.9),  # frame 0: probe, then the hypothesis' own localiser
        Localisation(near + 0.05, "box-height"), Localisation(near + [1.5, 0.0, 0.0], "box-height"),  # frame 1: a far-off guess
        Localisation(near + 0.05, "depth"), Localisation(near + [0.1, 0.0, 0.0], "depth-sparse"),  # frame 2: a new reading
    ]
    policy.new_localiser = lambda fuse_depth=False: ScriptedLocaliser(script)
    seen = []
    for step, im in enumerate(frames):
        box = next(b for b in im.boxes if b.instance_id == target_id)
        pose = ctx.bundle.pose_graph.index_of(im.name)
        policy._assign(step, pose, im.name, im.T_world_cam, [Detection(box, 1.0)])
        seen.append(policy.hypotheses.items[0].xyz_m.copy())
    assert len(policy.hypotheses.items) == 1
    np.testing.assert_allclose(seen[0], near)
    np.testing.assert_allclose(seen[1], near)  # the box-height guess did not move it
    np.testing.assert_allclose(seen[2], near + [0.1, 0.0, 0.0])  # a depth reading does
