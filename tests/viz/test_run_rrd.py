"""run.rrd read back: the entity tree of build.rrd in world metres (the agent's camera with its
pinhole and pose every step), the class table, the belief at every step through docking, and a
default blueprint whose views name entities that exist."""

from __future__ import annotations

import pytest

from mapping.grid import Label
from pipelines.episode.runner import play_episode, run_episode
from pipelines.episode.spec import EpisodeSpec
from tests.avd_fixtures import starts_by_name
from tests.viz.rrd import archetypes, blueprint_views, component_values, logged_at, view_entities


@pytest.fixture(scope="module")
def docked_run(tiny_scene, tiny_bundle, tmp_path_factory):
    """(run.rrd, episode) of a POMP episode on the tiny scene that searches, detects the target and
    docks to the end."""
    for target, starts in sorted(starts_by_name(tiny_scene).items()):
        for start in starts[:3]:
            spec = EpisodeSpec(str(tiny_bundle), target, start, "pomp", "gt", 40, 0)
            episode = play_episode(spec)
            detected = episode.result.metrics.detected_at_step
            if 0 < detected < len(episode.steps) - 2 and all(s.phase == "dock" for s in episode.steps[detected:]):
                out = tmp_path_factory.mktemp("run") / "run"
                run_episode(spec, out, rrd=True)
                return out / "run.rrd", episode
    pytest.skip("no tiny-scene episode detects the target before its last step")


def test_entity_tree_is_build_rrds_in_world_metres(docked_run):
    path, _ = docked_run
    a = archetypes(path)
    want = {
        "/world": {"ViewCoordinates"},
        "/world/camera": {"Pinhole", "Transform3D"},
        "/world/camera/image/rgb": {"EncodedImage"},
        "/world/camera/image/detections": {"Boxes2D"},
        "/world/reconstruction": {"Mesh3D"},
        "/world/map": {"Pinhole", "Transform3D", "AnnotationContext"},
        "/world/map/grid": {"SegmentationImage"},
        "/world/map/belief": {"Image"},
        "/world/map/legend/grid": {"Points2D"},
        "/world/agent": {"Arrows3D"},
        "/world/trail": {"LineStrips3D"},
        "/world/target_estimate": {"Points3D"},
        "/world/destination": {"Points3D"},
        "/world/planned_path": {"LineStrips3D"},
        "/metrics/belief_entropy": {"Scalars", "SeriesLines"},
        "/metrics/action_value": {"Scalars", "SeriesLines"},
        "/metrics/planning_seconds": {"Scalars", "SeriesLines"},
    }
    missing = {e: sorted(w - a.get(e, set())) for e, w in want.items() if not w <= a.get(e, set())}
    assert not missing, missing


def test_class_table_is_the_grid_labels(docked_run):
    path, _ = docked_run
    (row,) = component_values(path, "/world/map", "AnnotationContext:context")  # one row: one context of many classes
    ids = {c["class_id"]: c["class_description"]["info"]["label"] for c in row[0]}
    assert ids == {int(lab): lab.name.lower() for lab in Label}
    (legend,) = component_values(path, "/world/map/legend/grid", "Points2D:class_ids")
    assert sorted(legend) == sorted(int(lab) for lab in Label)


def test_camera_and_belief_every_step_through_docking(docked_run):
    path, episode = docked_run
    steps = list(range(len(episode.steps)))
    detected = episode.result.metrics.detected_at_step
    assert logged_at(path, "/world/camera", "step", "Transform3D:translation") == steps
    assert logged_at(path, "/world/map/belief", "step") == steps  # docking keeps the last search belief visible
    assert logged_at(path, "/world/agent", "step") == steps
    assert logged_at(path, "/world/camera/image/rgb", "step") == steps
    assert logged_at(path, "/world/destination", "step")[0] >= detected


def test_blueprint_is_saved_and_names_existing_entities(docked_run):
    path, _ = docked_run
    views = blueprint_views(path)
    entities = set(archetypes(path))
    by_origin = {v.origin: v for v in views}
    top_down = by_origin["world/map"]
    assert top_down.kind == "2D"
    assert {"/world/agent", "/world/trail", "/world/planned_path", "/world/destination", "/world/target_estimate", "/world/map"} <= set(view_entities(top_down))
    assert by_origin["world/camera"].kind == "2D"
    assert by_origin["world"].kind == "3D" and "EyeControls3D" in by_origin["world"].properties
    series = [v for v in views if v.kind == "TimeSeries"]
    assert {v.origin for v in series} == {"metrics/belief_entropy", "metrics/action_value", "metrics/planning_seconds"}
    assert all("/" not in v.name and len(v.name) < 40 for v in series)  # readable titles, not ".../action_value"
    for v in views:
        assert "/" + v.origin in entities, v
        missing = [e for e in view_entities(v) if e not in entities and not any(x.startswith(e + "/") for x in entities)]
        assert not missing, (v.name, missing)


def test_logging_off_computes_no_belief(tiny_scene, tiny_bundle, monkeypatch):
    """With the do-nothing logger the episode never asks the policy for its belief."""
    from pipelines.methods import search_then_dock as policies

    calls = []
    original = policies.SearchThenDock.belief
    monkeypatch.setattr(policies.SearchThenDock, "belief", lambda self: calls.append(1) or original(self))
    target, starts = sorted(starts_by_name(tiny_scene).items())[0]
    play_episode(EpisodeSpec(str(tiny_bundle), target, starts[0], "pomp", "gt", 10, 0))
    assert calls == []


def test_online_run_records_the_map_growing(tiny_scene, tiny_bundle, tmp_path):
    """pomp-online: the agent's own map is logged at the start and at every step it grew (not at
    steps where it stayed the same), over the bundle's grid."""
    target, starts = sorted(starts_by_name(tiny_scene).items())[0]
    spec = EpisodeSpec(str(tiny_bundle), target, starts[0], "pomp-online", "gt", 30, 0)
    episode = play_episode(spec)
    run_episode(spec, tmp_path / "run", rrd=True)
    path = tmp_path / "run" / "run.rrd"
    assert archetypes(path)["/world/map/known"] == {"SegmentationImage"}
    logged = logged_at(path, "/world/map/known", "step")
    counts = [s.known_cells for s in episode.steps]  # after each step's move
    grew = {i + 1 for i in range(len(counts) - 1) if counts[i] != (counts[i - 1] if i else None)}
    assert logged[0] == 0 and len(logged) >= 2
    assert grew - {len(counts)} <= set(logged)  # every growth shows at the next step
    assert len(logged) < len(episode.steps) or len(set(counts)) == len(counts)  # unchanged steps are not re-logged
