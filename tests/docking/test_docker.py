from __future__ import annotations

import numpy as np
import pytest

from docking.docker import Docker
from docking.path import MoveGraph
from mapping.posegraph import POMP_ACTIONS
from tests.docking.test_destination import G, OTHER_CELL, SPEC, TARGET_CELL, _visibility

VIS = _visibility({TARGET_CELL: [0, 4, 8], OTHER_CELL: [5]})
A = np.array([3.25, 0.25, 0.5])  # seen facing +x; closest seeing pose is 8 (x = 1.25)
B = np.array([0.75, 0.75, 0.5])  # seen only from pose 5 (x = 0.75 facing +y)
TRANS = G.transitions(POMP_ACTIONS)


def run(docker: Docker, start: int, detections: dict[int, np.ndarray | None], budget: int = 20) -> list[int]:
    """Step the docker: at step t, a detection localised at detections[t] (if any). Returns poses."""
    poses = [start]
    for t in range(budget):
        if t in detections:
            docker.on_detection(detections[t], poses[-1])
        action = docker.next_action(poses[-1])
        if action is None:
            break
        poses.append(int(TRANS[poses[-1], action]))
    return poses


def test_single_detection_reaches_the_destination_on_a_shortest_path():
    d = Docker(G, VIS, SPEC, replan=True)
    poses = run(d, 0, {0: A})
    assert poses == [0, 4, 8]
    assert d.plan.destination == 8 and len(d.history) == 1
    assert MoveGraph(G).distances_from(0)[8] == len(poses) - 1


def test_pomp_replans_on_every_detection():
    d = Docker(G, VIS, SPEC, replan=True)
    poses = run(d, 0, {0: A, 1: B})
    assert poses == [0, 4, 5]
    assert [p.destination for p in d.history] == [8, 5]


def test_partial_pomp_follows_the_first_plan():
    d = Docker(G, VIS, SPEC, replan=False)
    poses = run(d, 0, {0: A, 1: B})
    assert poses == [0, 4, 8]
    assert [p.destination for p in d.history] == [8]


def test_no_detection_or_failed_localisation_keeps_the_plan():
    d = Docker(G, VIS, SPEC, replan=True)
    first = d.on_detection(A, 0)
    assert d.on_detection(None, 0) is first
    assert run(d, 0, {1: None}) == [0, 4, 8]
    assert len(d.history) == 1


def test_off_plan_pose_replans_to_the_same_destination():
    d = Docker(G, VIS, SPEC, replan=False)
    d.on_detection(A, 0)
    # Pretend the agent ended up at x = 0.25 facing -x (pose 2): it must turn and drive to 8.
    poses = run(d, 2, {})
    assert poses[-1] == 8 and len(poses) - 1 == MoveGraph(G).distances_from(2)[8]


def test_arrival_and_misuse():
    d = Docker(G, VIS, SPEC, replan=True)
    with pytest.raises(RuntimeError):
        d.next_action(0)
    assert not d.active
    d.on_detection(A, 8)  # already at the destination
    assert d.active and d.next_action(8) is None


def test_destination_is_restricted_to_reachable_poses():
    nxt = G.next_pose.copy()
    nxt[[0, 1, 2, 3], :2] = -1  # poses at x = 0.25 cannot drive: only rotations
    g = type(G)(G.image_names, G.position_xy_m, G.camera_z_m, G.heading_rad, nxt, G.position_id)
    d = Docker(g, VIS, SPEC, replan=True)
    plan = d.on_detection(A, 1)
    assert plan.destination == 0 and plan.choice.rule == "in-view"


def test_accessors_for_logging():
    d = Docker(G, VIS, SPEC, replan=True)
    assert d.destination is None and d.destination_image is None and d.target_xy_m is None
    assert d.path_xy_m(0).shape == (0, 2)
    d.on_detection(A, 0)
    assert d.destination == 8 and d.destination_image == G.image_names[8]
    np.testing.assert_allclose(d.target_xy_m, A[:2])
    np.testing.assert_allclose(d.destination_xy_m, G.position_xy_m[8])
    np.testing.assert_allclose(d.path_xy_m(4), G.position_xy_m[[4, 8]])
    assert d.path_xy_m(17).shape == (2, 2)  # off the plan: straight to the destination


def test_view_check_states_a_hole_falls_back_to_the_cache_a_bool_mask_still_works():
    """The closest seeing pose 8 has a depth hole (UNKNOWN): it stays the destination; marked
    HIDDEN, the confirmed pose 4 wins; a yes/no check (bool) has no holes: confirming only 4
    picks 4, confirming nothing leaves the 2-D rule (8)."""
    from docking.view_check import HIDDEN, SEEN, UNKNOWN

    def states_with(pose8: int):
        return lambda xyz, cand: np.array([SEEN if p == 4 else (pose8 if p == 8 else HIDDEN) for p in cand], dtype=np.int8)

    hole = Docker(G, VIS, SPEC, replan=True, view_check=states_with(UNKNOWN))
    assert hole.on_detection(A, 0).destination == 8 and hole.plan.choice.rule == "depth-confirmed"
    hidden = Docker(G, VIS, SPEC, replan=True, view_check=states_with(HIDDEN))
    assert hidden.on_detection(A, 0).destination == 4
    yes_no = Docker(G, VIS, SPEC, replan=True, view_check=lambda xyz, cand: np.asarray(cand) == 4)
    assert yes_no.on_detection(A, 0).destination == 4
    none = Docker(G, VIS, SPEC, replan=True, view_check=lambda xyz, cand: np.zeros(len(cand), dtype=bool))
    assert none.on_detection(A, 0).destination == 8 and none.plan.choice.rule == "in-view"


def test_a_refined_estimate_replans_however_little_it_moved():
    """A shift under `replan_min_shift_m` keeps the plan, unless the caller says the new point is a
    better kind of estimate (a first depth reading after a box-height guess)."""
    guess = A.copy()
    moved = A + np.array([-0.1, 0.0, 0.0])  # 0.1 m: under the 0.2 m threshold
    kept = Docker(G, VIS, SPEC, replan=True)
    kept.on_detection(guess, 0)
    kept.on_detection(moved, 0)
    assert len(kept.history) == 1
    refined = Docker(G, VIS, SPEC, replan=True)
    refined.on_detection(guess, 0)
    refined.on_detection(moved, 0, refined=True)
    assert len(refined.history) == 2 and np.allclose(refined.plan.target_xyz, moved)
    partial = Docker(G, VIS, SPEC, replan=False)
    partial.on_detection(guess, 0)
    partial.on_detection(moved, 0, refined=True)
    assert len(partial.history) == 1  # partial-pomp never re-plans
