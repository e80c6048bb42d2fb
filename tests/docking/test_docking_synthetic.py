"""Docking end to end on the tiny synthetic scene: from every frame that sees a target, localise
it from depth, choose the destination and plan; the destination must be one of the scene's
benchmark destination images (AVDB/destination_images.json) and the plan a shortest path."""

from __future__ import annotations

import numpy as np
import pytest

from docking import Docker, MoveGraph, localise_from_depth
from mapping.avd import load_scene
from mapping.grid import LabelledGrid


@pytest.fixture(scope="module")
def docked(tiny_scene):
    from mapping.line_of_sight import compute_visibility
    from pipelines.avdb.success_set import success_images

    scene = load_scene(tiny_scene)
    g = scene.pose_graph()
    grid = LabelledGrid.load_npz(str(tiny_scene / "ground_truth" / "grid.npz"))
    vis = compute_visibility(grid, g.position_xy_m, g.heading_rad, scene.intrinsics.horizontal_fov_rad, (0.3, 4.0), device="cpu")
    mg = MoveGraph(g)
    out = []
    for iid in sorted({b.instance_id for im in scene.images for b in im.boxes}):
        dest = {g.index_of(n) for n in success_images(scene, frozenset({iid}))}
        for im in scene.images:
            boxes = sorted((b for b in im.boxes if b.instance_id == iid), key=lambda b: -b.area_px)
            if not boxes:
                continue
            xyz = localise_from_depth(scene.load_depth_m(im.name), boxes[0], scene.intrinsics, im.T_world_cam)
            start = g.index_of(im.name)
            plan = Docker(g, vis, grid.spec, replan=True, move_graph=mg).on_detection(xyz, start)
            out.append((iid, start, plan, dest, mg))
    return out


def test_destinations_are_benchmark_destinations(docked):
    hits = [plan.destination in dest for _, _, plan, dest, _ in docked]
    assert len(hits) >= 10
    assert np.mean(hits) >= 0.9, f"{sum(hits)}/{len(hits)} docking destinations in AVDB's set"


def test_plans_are_shortest_paths(docked):
    for _, start, plan, _, mg in docked:
        assert len(plan.steps) == mg.distances_from(start)[plan.destination]
