"""Other objects contradict a false positive (`pipelines.evidence.model`'s ``contradict``): the
ground-truth and noisy detectors report the frame's other objects as themselves (`detect_others`);
a hypothesis localised from depth at another object is contradicted by that object's other views,
and its posterior falls. Where detections are missed, a certain hypothesis' silent destination
stops the agent (a miss is then the likelier explanation), as the paper's rule stops at it."""

from __future__ import annotations

from mapping.avd import load_scene
from mapping.avd_files import Box
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors.base import BACKGROUND_ID, Detection
from pipelines.episode.detectors.ground_truth import GroundTruthDetector
from pipelines.episode.detectors.noisy import NoisyDetector
from pipelines.episode.runner import play_episode
from pipelines.episode.spec import EpisodeSpec
from pipelines.evidence.policy import EvidenceSearchThenDock

TARGET = "tapatio_hot_sauce"


def _keys(dets):
    return sorted((d.box.xmin, d.box.ymin, d.box.xmax, d.box.ymax, d.instance_id) for d in dets)


def test_detectors_report_the_other_objects_as_themselves(tiny_scene):
    scene = load_scene(tiny_scene)
    tid = frozenset({scene.instance_ids[TARGET]})
    gt = GroundTruthDetector(scene)
    noisy = NoisyDetector(scene, miss=0.0, fp=0.8, seed=1)
    relabelled_frames = 0
    for im in scene.images:
        others = [b for b in im.boxes if b.instance_id not in tid and b.instance_id != BACKGROUND_ID]
        assert _keys(gt.detect_others(im.name, tid)) == _keys([Detection(b) for b in others])
        # a relabelled box is reported once, as the target: never also as itself
        as_target = [d for d in noisy.detect(im.name, tid) if d.relabelled_from is not None]
        reported = noisy.detect_others(im.name, tid)
        assert len(reported) + len(as_target) == len(others)
        relabelled_frames += bool(as_target)
    assert relabelled_frames  # the check met relabelled boxes


def _other_object_view(ctx, tid):
    """([(pose, box), ...], instance): frames of one other object, the box large in each, the first
    from one position and the others from other positions."""
    g = ctx.bundle.pose_graph
    views: dict[int, list[tuple[int, object]]] = {}
    for pose in range(g.n_poses):
        for b in ctx.scene.image(g.image_names[pose]).boxes:
            if b.instance_id not in tid and b.instance_id != BACKGROUND_ID and b.area_px > 60:
                views.setdefault(b.instance_id, []).append((pose, b))
    position = g.position_id
    for inst, seen in sorted(views.items()):
        first = position[seen[0][0]]
        others = [(p, b) for p, b in seen if position[p] != first]  # a position counts once: views from elsewhere
        if others:
            return [seen[0], *others], inst
    raise AssertionError("no other object is seen from two positions")


def _planted(ctx, pol, seen, inst):
    pose_a, box_a = seen[0]
    fp = Detection(Box(box_a.xmin, box_a.ymin, box_a.xmax, box_a.ymax, min(ctx.target_ids), 0), 1.0, relabelled_from=inst)
    pol.perceive(1, pose_a, ctx.image_of(pose_a), [fp])
    (h,) = pol.hypotheses.items
    return h, pose_a


def test_a_false_positive_is_contradicted_by_the_objects_other_views(tiny_scene, tiny_bundle):
    spec = EpisodeSpec(str(tiny_bundle), TARGET, load_scene(tiny_scene).images[0].name, "pomp", "gt", 60, 0)
    ctx = EpisodeContext.load(spec)
    pol = EvidenceSearchThenDock(ctx, replan=True)
    seen, inst = _other_object_view(ctx, ctx.target_ids)
    h, pose_a = _planted(ctx, pol, seen, inst)
    assert h.checkable
    before = pol.hypotheses.posteriors()[0][0]
    for step, (pose_b, _) in enumerate(seen[1:], start=2):
        if pose_b != pose_a:
            pol.perceive(step, pose_b, ctx.image_of(pose_b), [])
    assert "contradict" in h.outcomes.values()  # the object named itself from another view
    assert pol.hypotheses.posteriors()[0][0] < before


def test_a_detector_without_other_objects_contradicts_nothing(tiny_scene, tiny_bundle, tmp_path):
    """A ``file:`` detector reports the target only: its hypotheses are never checkable."""
    scene = load_scene(tiny_scene)
    path = tmp_path / "none.json"
    path.write_text("{}")
    ctx = EpisodeContext.load(EpisodeSpec(str(tiny_bundle), TARGET, scene.images[0].name, "pomp", f"file:{path}", 60, 0))
    pol = EvidenceSearchThenDock(ctx, replan=True)
    seen, inst = _other_object_view(ctx, ctx.target_ids)
    h, pose_a = _planted(ctx, pol, seen, inst)
    for step, (pose_b, _) in enumerate(seen[1:], start=2):
        pol.perceive(step, pose_b, ctx.image_of(pose_b), [])
    assert not h.checkable and "contradict" not in h.outcomes.values()


def test_a_silent_destination_stops_the_agent_where_detections_are_missed(tiny_scene, tiny_bundle):
    """With most of the target's boxes missed (and no false positives: a detection is certain), some
    episode reaches its destination with that frame silent and stops there at once."""
    scene = load_scene(tiny_scene)
    starts = [im.name for im in scene.images][::12][:8]
    silent_stops = 0
    for start in starts:
        ep = play_episode(EpisodeSpec(str(tiny_bundle), TARGET, start, "pomp", "noisy:miss=0.8,fp=0,seed=0", 60, 0))
        last = ep.steps[-1]
        assert ep.result.metrics.path_length <= 60
        if last.evidence["event"] and last.evidence["event"].startswith("stopped at") and last.observation == 0:
            silent_stops += 1
    assert silent_stops
