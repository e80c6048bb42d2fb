"""The agent's growing map on a hand-made corridor: what a pose reveals, what it predicts, which
poses and moves it knows."""

from __future__ import annotations

import math

import numpy as np

from mapping.grid import GridSpec, Label, LabelledGrid
from mapping.online_map import OnlineMap
from mapping.posegraph import ACTION_NAMES, BLOCKED, PoseGraph


def _world():
    """A 10x30 grid of 0.1 m cells: candidates, a wall at column 15 with nothing behind it visible
    from the west; three poses along row 5 at x = 0.55, 0.85, 1.15 m facing +x."""
    labels = np.full((10, 30), np.uint8(Label.CANDIDATE), dtype=np.uint8)
    labels[4:7, 3:13] = Label.EMPTY
    labels[:, 15] = Label.OCCLUSION
    truth = LabelledGrid(GridSpec((0.0, 0.0), 0.1, (10, 30)), labels)
    n = 3
    nxt = np.full((n, len(ACTION_NAMES)), BLOCKED, dtype=np.int32)
    fwd, back = ACTION_NAMES.index("forward"), ACTION_NAMES.index("backward")
    nxt[0, fwd], nxt[1, fwd], nxt[1, back], nxt[2, back] = 1, 2, 0, 1
    graph = PoseGraph(("a", "b", "c"), np.array([[0.55, 0.55], [0.85, 0.55], [1.15, 0.55]]), np.ones(n), np.zeros(n), nxt, np.arange(n, dtype=np.int32))
    return truth, graph


def test_starts_unknown_and_reveals_the_true_labels_up_to_the_wall():
    truth, graph = _world()
    m = OnlineMap(truth, graph, math.radians(60), (0.3, 4.0))
    assert m.n_known_cells == 0 and not m.known.any()
    revealed, seen = m.observe(0)
    lab = m.labels.ravel()
    assert revealed.size == m.n_known_cells > 0
    assert np.array_equal(lab[revealed], truth.labels.ravel()[revealed])  # revealed cells take the true label
    cols = revealed % 30
    assert cols.max() == 15  # the wall is revealed, nothing behind it
    assert (lab.reshape(10, 30)[:, 16:] == Label.UNKNOWN).all()
    assert set(np.unique(truth.labels.ravel()[seen])) <= {Label.CANDIDATE, Label.EMPTY}
    assert m.visited.tolist() == [True, False, False] and m.known.tolist() == [True, True, False]


def test_predicted_view_sees_through_unknown_and_stops_at_known_walls():
    truth, graph = _world()
    m = OnlineMap(truth, graph, math.radians(60), (0.3, 4.0))
    far = m.predicted_view(2)  # nothing known: see-through to the range limit
    assert (far % 30).max() > 15
    m.observe(0)
    near = m.predicted_view(2)  # the wall is known now
    assert (near % 30).max() < 15
    assert not np.isin(near, np.flatnonzero(m.labels.ravel() == Label.EMPTY)).any()
    _, seen = m.observe(2)
    hyp = m.hypothesis_mask()
    assert np.array_equal(m.predicted_view(2), np.intersect1d(seen, np.flatnonzero(hyp)))  # a visited pose predicts what it saw


def test_known_graph_blocks_the_moves_of_poses_not_stood_on():
    truth, graph = _world()
    m = OnlineMap(truth, graph, math.radians(60), (0.3, 4.0))
    m.observe(0)
    kg = m.known_graph()
    fwd = ACTION_NAMES.index("forward")
    assert kg.next_pose[0, fwd] == 1 and (kg.next_pose[1] == BLOCKED).all()


def test_sliced_frames_open_floor_is_empty_only_clear_of_anything_raised():
    """Frames as masks: floor seen over the whole corridor, a box (raised) at one cell and the wall
    (band, OCCLUSION) at column 15. Open floor is EMPTY except within the footprint of the box or
    the wall; the box's neighbours stay CANDIDATE; the seen cells are the fan's hypothesis cells."""
    truth, graph = _world()
    shape = truth.spec.shape
    occ = np.zeros(shape, dtype=bool)
    occ[:, 15] = True
    floor = np.zeros(shape, dtype=bool)
    floor[:, :15] = True
    raised = np.zeros(shape, dtype=bool)
    raised[2, 8] = True
    observed = floor | occ | raised
    m = OnlineMap(truth, graph, math.radians(60), (0.3, 4.0), frames=lambda pose: (occ, observed, floor, raised & (pose == 0)))
    _, seen = m.observe(0)
    lab = m.labels
    assert (lab[:, 15] == Label.OCCLUSION).all() and (lab[:, 14] == Label.CANDIDATE).all()  # next to the wall: no room
    assert (lab[1:4, 7:10] == Label.CANDIDATE).all() and lab[0, 8] == Label.EMPTY  # around the box, and two cells off it
    assert lab[0, 0] == Label.EMPTY and (lab[:, 16:] == Label.UNKNOWN).all()
    assert set(lab.ravel()[seen]) <= {Label.CANDIDATE, Label.UNKNOWN}
    m.observe(1)  # a later frame that does not see the box does not clear it
    assert (m.labels[1:4, 7:10] == Label.CANDIDATE).all()
