"""A hypothesis seen from two places (``verification.triangulated_unseen_per_view``,
``lone_stop_positions``) and docking toward the only hypothesis (``lone_docks_to_destination``):
where detections are missed, the only hypothesis, seen from two positions, stops the agent at its
destination though that frame is silent (``lone_stop_positions=2``), unless it shows another object there; with a rival
hypothesis in the episode it does not. And
docking toward the only hypothesis goes on to its destination when silent views on the way stop
it being live, where without the rule it turns back. And the last guess may go back to a
destination already tried (``last_guess_any_destination``)."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.avd import load_scene
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors.base import BACKGROUND_ID, Detection
from pipelines.episode.spec import EpisodeSpec
from pipelines.methods.verified import VerifiedSearchThenDock
from tests.pipelines.conftest import SEEN_ONCE_TARGET
from tests.pipelines.scenes import planner_settings

TARGET = SEEN_ONCE_TARGET  # the seen_once fixture's target, also the gt episodes'
#: Contradictions need depth and `detect_others`: off, the tiny scene's hypotheses follow the
#: unseen-count rule, as bearing-only ones do on AVD's metadata.
NO_CONTRADICTION = "verification.other_objects_contradict=false"
#: The silent-destination stop of the only hypothesis seen from two places (the default).
LONE_STOP = "verification.lone_stop_positions=2"


def _policy(tiny_scene, tiny_bundle, overrides=()):
    start = load_scene(tiny_scene).images[0].name
    ctx = EpisodeContext.load(EpisodeSpec(str(tiny_bundle), TARGET, start, "pomp", "gt", 60, 0, planner_settings((NO_CONTRADICTION, *overrides))))
    return ctx, VerifiedSearchThenDock(ctx, replan=True)


def _target_views(ctx):
    """{position id: (pose, box)}: each position's largest view of the target."""
    g, out = ctx.bundle.pose_graph, {}
    for pose in range(g.n_poses):
        for b in ctx.scene.image(g.image_names[pose]).boxes:
            if b.instance_id in ctx.target_ids and b.area_px > 150:
                pos = int(g.position_id[pose])
                if pos not in out or b.area_px > out[pos][1].area_px:
                    out[pos] = (pose, b)
    return out


def _other_view(ctx, far_from):
    """(pose, box) of another object's view localised over 2 m from `far_from` (x-y, metres)."""
    g = ctx.bundle.pose_graph
    pol = VerifiedSearchThenDock(ctx, replan=True)
    for pose in range(g.n_poses):
        image = g.image_names[pose]
        for b in ctx.scene.image(image).boxes:
            if b.instance_id not in ctx.target_ids and b.instance_id != BACKGROUND_ID and b.area_px > 150:
                one = pol.new_localiser().localise(image, ctx.camera_pose(image), b)
                if one is not None and np.hypot(*(one.xyz_m[:2] - far_from[:2])) > 2.0:
                    return pose, b
    raise AssertionError("no other object far from the target")


def _dock_silently(ctx, pol, pose, step, until=None, limit=60):
    """Follow the policy from `pose` with every frame silent, until it stops or has decided at
    pose `until`; (final pose, [(step, event, phase)], last step)."""
    events = []
    for step in range(step, step + limit):
        decision = pol.decide(pose, at_end=False)  # its events (a stop, a second look) first
        events.append((step, pol.evidence()["event"], pol.phase()))
        if decision.action is None or pose == until:
            return pose, events, step
        nxt = int(ctx.moves.transitions[pose, decision.action])
        pol.after_move(decision.action, nxt, lambda: 0)
        pose = nxt
        pol.perceive(step + 1, pose, ctx.image_of(pose), [])
        events.append((step + 1, pol.evidence()["event"], pol.phase()))
    return pose, events, step


@pytest.fixture(scope="module")
def two_places(tiny_scene, tiny_bundle):
    ctx, _ = _policy(tiny_scene, tiny_bundle)
    views = _target_views(ctx)
    assert len(views) >= 2, "the target is seen from fewer than two positions"
    (pa, (a, box_a)), (pb, (b, box_b)) = sorted(views.items(), key=lambda kv: -kv[1][1].area_px)[:2]
    return (a, box_a), (b, box_b)


def _seen_from_two_places(tiny_scene, tiny_bundle, two_places, overrides=(), rival=False):
    ctx, pol = _policy(tiny_scene, tiny_bundle, (LONE_STOP, *overrides))
    (a, box_a), (b, box_b) = two_places
    pol.perceive(0, a, ctx.image_of(a), [Detection(box_a)])
    if rival:  # a detection elsewhere: the episode has seen a false positive (or two targets)
        h0 = pol.hypotheses.items[0]
        o, box_o = _other_view(ctx, h0.xyz_m)
        label = min(ctx.target_ids)
        fake = type(box_o)(box_o.xmin, box_o.ymin, box_o.xmax, box_o.ymax, label, 0)
        pol.perceive(1, o, ctx.image_of(o), [Detection(fake, 1.0, relabelled_from=box_o.instance_id)])
    pol.perceive(2, b, ctx.image_of(b), [Detection(box_b)])
    h = pol.hypotheses.items[0]
    assert h.support == {a, b} and pol.hypotheses.positions(h) == 2 and pol.hypotheses.confirmed(h)
    return ctx, pol, h, b


def test_the_only_hypothesis_seen_from_two_places_stops_at_a_silent_destination(tiny_scene, tiny_bundle, two_places):
    ctx, pol, h, b = _seen_from_two_places(tiny_scene, tiny_bundle, two_places)
    destination = pol.docker.destination
    pose, events, _ = _dock_silently(ctx, pol, b, 3)
    assert pose == destination and events and events[-1][1] == f"verified {h.id}", events
    assert pose not in h.support  # the frame there is silent: the positions decided


def test_another_object_where_the_hypothesis_lies_vetoes_the_silent_stop(tiny_scene, tiny_bundle, two_places):
    """A false detection is another object taken for the target: a destination frame that shows
    another object's box across the hypothesis' column does not stop the agent."""
    ctx, pol, h, b = _seen_from_two_places(tiny_scene, tiny_bundle, two_places)
    k = ctx.scene.intrinsics
    other_id = next(i for i in range(1, 10_000) if i not in ctx.target_ids)
    across = type(two_places[0][1])(0, 0, k.width - 1, k.height - 1, other_id, 0)  # spans every column
    pol._detect_others = lambda image, target_ids: [Detection(across, 1.0)]
    destination = pol.docker.destination
    pose, events, _ = _dock_silently(ctx, pol, b, 3, until=destination)
    assert pose == destination, events
    assert not [e for _, e, _ in events if e and e.startswith("verified")], events
    assert events[-1][1] is not None, events  # the destination decided: a second look, or hold


def test_without_the_rule_or_with_a_rival_a_silent_destination_does_not_stop(tiny_scene, tiny_bundle, two_places):
    for overrides, rival in ((("verification.lone_stop_positions=none",), False), ((), True)):
        ctx, pol, h, b = _seen_from_two_places(tiny_scene, tiny_bundle, two_places, overrides, rival)
        destination = pol.docker.destination
        pose, events, _ = _dock_silently(ctx, pol, b, 3, until=destination)
        assert pose == destination, events
        assert not [e for _, e, _ in events if e and e.startswith("verified")], (overrides, rival, events)
        assert events[-1][1] is not None, events  # the destination decided: a second look, or hold


def _dock_from_one_sighting(tiny_scene, tiny_bundle, view, on):
    """Dock from one sighting `view` = (pose, box) with every later frame silent, a silent view
    making it not live (``lone_unseen_per_view=0.5``); (reached its first destination, events)."""
    ctx, pol = _policy(tiny_scene, tiny_bundle, ("verification.lone_unseen_per_view=0.5", f"verification.lone_docks_to_destination={on}"))
    a, box_a = view
    pol.perceive(0, a, ctx.image_of(a), [Detection(box_a)])
    destination = pol.docker.destination
    if destination is None or destination == a:
        return None
    pose, events, _ = _dock_silently(ctx, pol, a, 0, until=destination)
    turned = [t for t, _, phase in events if phase != "dock" and t < events[-1][0]]  # before the destination decided
    return pose == destination and not turned, [e for _, e, _ in events if e]


def test_docking_toward_the_only_hypothesis_goes_on_to_its_destination(tiny_scene, tiny_bundle):
    """A view of the target from which, without the rule, docking turns back before its
    destination: with the rule, the same docking reaches the destination, which decides."""
    ctx, _ = _policy(tiny_scene, tiny_bundle)
    tried = []
    for pos, view in sorted(_target_views(ctx).items()):
        off = _dock_from_one_sighting(tiny_scene, tiny_bundle, view, "false")
        if off is None or off[0]:
            tried.append((pos, off))
            continue
        assert any(e.startswith("dropped") for e in off[1]), off
        reached, events = _dock_from_one_sighting(tiny_scene, tiny_bundle, view, "true")
        assert reached, events
        assert events[-1].startswith(("not in view", "needs another view", "looking again")), events
        return
    raise AssertionError(f"no view of the target from which docking turns back: {tried}")


def test_the_last_guess_may_return_to_a_tried_destination(tiny_bundle, seen_once):
    """One sighting, its destinations silent: the last guess docks to one of them again (the best
    for the estimate) with the rule, and to another one without it."""
    from pipelines.episode.runner import play_episode

    path, start = seen_once
    firsts, guesses = {}, {}
    for on in ("true", "false"):
        spec = EpisodeSpec(str(tiny_bundle), TARGET, start, "pomp", f"file:{path}", 100, 0,
                           planner_settings((NO_CONTRADICTION, f"verification.last_guess_any_destination={on}")))  # fmt: skip
        ep = play_episode(spec)
        events = [(s.step, s.evidence["event"]) for s in ep.steps if s.evidence["event"]]
        guess = [t for t, e in events if e.startswith("last guess")]
        assert guess, events
        # the destinations reached before the guess (a first one, a second look) that did not confirm it
        tried = {ep.steps[t].pose for t, e in events if t < guess[0] and e.startswith(("looking again", "not in view", "needs another view"))}
        assert tried, events
        firsts[on], guesses[on] = tried, ep.steps[guess[0]].destination
    assert firsts["true"] == firsts["false"]
    assert guesses["true"] in firsts["true"], (firsts, guesses)
    assert guesses["false"] not in firsts["false"], (firsts, guesses)
