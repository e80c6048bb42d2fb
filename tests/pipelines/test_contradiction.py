"""Other objects contradict a false positive (``verification.other_objects_contradict``): the
ground-truth detectors report the frame's other objects as themselves (`detect_others`); a
hypothesis localised from depth at another object is contradicted by that object's other views and
dropped, and a lone hypothesis whose destination frame is silent there stops the agent (a missed
detection, the paper's behaviour) instead of resuming the search."""

from __future__ import annotations

from mapping.avd import load_scene
from mapping.avd_files import Box
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors.base import BACKGROUND_ID, Detection
from pipelines.episode.detectors.ground_truth import GroundTruthDetector
from pipelines.episode.detectors.noisy import NoisyDetector
from pipelines.episode.runner import play_episode
from pipelines.episode.spec import EpisodeSpec
from pipelines.methods.verified import VerifiedSearchThenDock
from tests.pipelines.scenes import planner_settings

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
    """(pose A, pose B, box at A): two frames of one other object, the box large in A and B."""
    g = ctx.bundle.pose_graph
    views: dict[int, list[tuple[int, object]]] = {}
    for pose in range(g.n_poses):
        for b in ctx.scene.image(g.image_names[pose]).boxes:
            if b.instance_id not in tid and b.instance_id != BACKGROUND_ID and b.area_px > 150:
                views.setdefault(b.instance_id, []).append((pose, b))
    for inst, seen in sorted(views.items()):
        if len(seen) >= 2:
            return seen, inst
    raise AssertionError("no other object is seen from two poses")


def test_a_false_positive_is_contradicted_by_the_objects_other_views(tiny_scene, tiny_bundle):
    ctx = EpisodeContext.load(EpisodeSpec(str(tiny_bundle), TARGET, load_scene(tiny_scene).images[0].name, "pomp", "gt", 60, 0))
    pol = VerifiedSearchThenDock(ctx, replan=True)
    seen, inst = _other_object_view(ctx, ctx.target_ids)
    (pose_a, box_a) = seen[0]
    label = min(ctx.target_ids)
    fp = Detection(Box(box_a.xmin, box_a.ymin, box_a.xmax, box_a.ymax, label, 0), 1.0, relabelled_from=inst)
    pol.perceive(1, pose_a, ctx.image_of(pose_a), [fp])
    (h,) = pol.hypotheses.items
    assert h.checkable and pol.hypotheses.live(h)
    step = 2
    for pose_b, _ in seen[1:]:
        if pose_b != pose_a:
            pol.perceive(step, pose_b, ctx.image_of(pose_b), [])
            step += 1
    assert h.contradicted and not pol.hypotheses.live(h)  # the object named itself from another view
    assert h.contradicted <= h.unseen


def test_without_the_rule_nothing_is_contradicted(tiny_scene, tiny_bundle):
    spec = EpisodeSpec(str(tiny_bundle), TARGET, load_scene(tiny_scene).images[0].name, "pomp", "gt", 60, 0,
                       planner_settings(("verification.other_objects_contradict=false",)))  # fmt: skip
    ctx = EpisodeContext.load(spec)
    pol = VerifiedSearchThenDock(ctx, replan=True)
    seen, inst = _other_object_view(ctx, ctx.target_ids)
    pose_a, box_a = seen[0]
    fp = Detection(Box(box_a.xmin, box_a.ymin, box_a.xmax, box_a.ymax, min(ctx.target_ids), 0), 1.0, relabelled_from=inst)
    pol.perceive(1, pose_a, ctx.image_of(pose_a), [fp])
    for k, (pose_b, _) in enumerate(seen[1:]):
        pol.perceive(2 + k, pose_b, ctx.image_of(pose_b), [])
    (h,) = pol.hypotheses.items
    assert not h.checkable and not h.contradicted


def test_a_silent_destination_stops_the_agent_where_detections_are_missed(tiny_scene, tiny_bundle):
    """With most of the target's boxes missed, some episode docks at a lone hypothesis whose
    destination frame is silent there and stops at once; without the rule the same episodes never do."""
    scene = load_scene(tiny_scene)
    starts = [im.name for im in scene.images][::12][:8]
    silent, stops_there = 0, 0
    for start in starts:
        for overrides in ((), ("verification.other_objects_contradict=false",)):
            ep = play_episode(EpisodeSpec(str(tiny_bundle), TARGET, start, "pomp", "noisy:miss=0.8,fp=0,seed=0", 60, 0, planner_settings(overrides)))
            events = [(s.step, s.evidence["event"]) for s in ep.steps if s.evidence and s.evidence["event"]]
            hits = [t for t, e in events if e.startswith("silent at")]
            if overrides:
                assert not hits
            elif hits:
                silent += 1
                stops_there += hits[0] == ep.steps[-1].step
    assert silent and stops_there == silent
