"""False positives: a planted false detection on the tiny synthetic scene. Under the POMP paper's
rule (``evidence.enabled=false``) the first detection ends the search, so the agent docks at
the planted box and stops there; with the evidence rule (the default) and a detector model that
admits false positives, the detection is only evidence: the agent finds the target is not there,
and resumes the search. With the uncalibrated default (0 / 0: the detector taken at its word) the
rule is the paper's."""

from __future__ import annotations

import json

import pytest

from mapping.avd import load_scene
from pipelines.episode.detectors.model import DetectorModel
from pipelines.episode.detectors.model_file import write_model_file
from pipelines.episode.runner import play_episode
from pipelines.episode.settings import episode_settings
from pipelines.episode.spec import EpisodeSpec

TARGET = "tapatio_hot_sauce"
PAPER = ("evidence.enabled=false",)


@pytest.fixture(scope="module")
def planted(tiny_scene, tmp_path_factory):
    """(detections file, start image, planted box): the target's ground truth, plus one box of
    another instance relabelled as the target in the start frame (which does not show the target)."""
    scene = load_scene(tiny_scene)
    target_id = scene.instance_ids[TARGET]
    truth = {im.name: [[b.xmin, b.ymin, b.xmax, b.ymax, target_id, 1.0] for b in im.boxes if b.instance_id == target_id] for im in scene.images}
    candidates = [(max(b.area_px for b in im.boxes if b.instance_id not in (0, target_id)), im.name) for im in scene.images
                  if not truth[im.name] and any(b.instance_id not in (0, target_id) for b in im.boxes)]
    assert candidates, "the tiny scene has no frame with another object and without the target"
    _, start = max(candidates)
    other = max((b for b in scene.image(start).boxes if b.instance_id not in (0, target_id)), key=lambda b: b.area_px)
    truth[start] = [[other.xmin, other.ymin, other.xmax, other.ymax, target_id, 1.0]]
    folder = tmp_path_factory.mktemp("planted")
    path = folder / "detections.json"
    path.write_text(json.dumps(truth))
    # the model of a detector that fires falsely in one frame of fifty, and misses nothing
    write_model_file(folder / "model.json", DetectorModel(0.0, 0.02, None, "hand-written"))
    return path, start, other


def _episode(bundle, planted, method="pomp", overrides=(), model=True):
    path, start, _ = planted
    spec = f"file:{path},model={path.parent / 'model.json'}" if model else f"file:{path}"
    return play_episode(EpisodeSpec(str(bundle), TARGET, start, method, spec, 60, 0, episode_settings(overrides)))


def _shows_target(scene, image):
    return any(b.instance_id == scene.instance_ids[TARGET] for b in scene.image(image).boxes)


@pytest.mark.parametrize("method", ["pomp", "partial-pomp"])
def test_the_paper_rule_stops_at_the_planted_false_positive(tiny_scene, tiny_bundle, planted, method):
    ep = _episode(tiny_bundle, planted, method, PAPER)
    assert ep.steps[0].observation == 1  # the planted box is the first detection
    assert not ep.result.metrics.success
    assert not _shows_target(load_scene(tiny_scene), ep.result.final_image)
    assert len(ep.steps) < 15  # it went straight for the planted box and stopped


@pytest.mark.parametrize("method", ["pomp", "partial-pomp"])
def test_the_evidence_rule_does_not_stop_at_it_and_finds_the_target(tiny_scene, tiny_bundle, planted, method):
    scene = load_scene(tiny_scene)
    paper = _episode(tiny_bundle, planted, method, PAPER)
    ep = _episode(tiny_bundle, planted, method)
    events = [s.evidence["event"] for s in ep.steps if s.evidence["event"]]
    first = ep.steps[0].evidence
    assert first["n_hypotheses"] == 1
    planted_id = 0
    assert f"stopped at {planted_id}" not in events, events
    assert ep.result.final_image != paper.result.final_image
    assert ep.result.metrics.success, events
    assert _shows_target(scene, ep.result.final_image)


def test_an_uncalibrated_detector_is_taken_at_its_word(tiny_bundle, planted):
    """Without a model file the stated default (0 / 0) makes a detection certain: the paper's stop."""
    paper = _episode(tiny_bundle, planted, "pomp", PAPER, model=False)
    ep = _episode(tiny_bundle, planted, "pomp", model=False)
    assert ep.result.final_image == paper.result.final_image and not ep.result.metrics.success


def test_evidence_episodes_are_deterministic(tiny_bundle, planted):
    a, b = _episode(tiny_bundle, planted), _episode(tiny_bundle, planted)
    assert [s.pose for s in a.steps] == [s.pose for s in b.steps]
    assert [s.evidence for s in a.steps] == [s.evidence for s in b.steps]
