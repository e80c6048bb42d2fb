from __future__ import annotations

from collections import deque

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from docking.path import UNREACHABLE, MoveGraph, bfs_distances_to_set, shortest_path
from mapping.posegraph import ACTION_NAMES, POMP_ACTIONS, PoseGraph
from tests.docking.graphs import lattice_graph


def random_graph(n: int, seed: int, p_blocked: float) -> PoseGraph:
    rng = np.random.default_rng(seed)
    nxt = rng.integers(0, n, size=(n, len(ACTION_NAMES))).astype(np.int32)
    nxt[rng.random(nxt.shape) < p_blocked] = -1
    return PoseGraph(
        image_names=tuple(str(i) for i in range(n)),
        position_xy_m=rng.random((n, 2)),
        camera_z_m=np.ones(n),
        heading_rad=np.zeros(n),
        next_pose=nxt,
        position_id=np.arange(n, dtype=np.int32),
    )


def brute_bfs(trans: np.ndarray, start: int) -> np.ndarray:
    dist = np.full(trans.shape[0], -1)
    dist[start] = 0
    q = deque([start])
    while q:
        u = q.popleft()
        for v in trans[u]:
            if dist[v] < 0:
                dist[v] = dist[u] + 1
                q.append(int(v))
    return dist


graphs = st.builds(random_graph, st.integers(1, 14), st.integers(0, 10**6), st.floats(0.0, 0.9))


@settings(max_examples=150, deadline=None)
@given(graph=graphs, data=st.data())
def test_shortest_path_matches_brute_force_bfs(graph, data):
    n = graph.n_poses
    start = data.draw(st.integers(0, n - 1))
    goal = data.draw(st.integers(0, n - 1))
    trans = graph.transitions(POMP_ACTIONS)
    expected = brute_bfs(trans, start)[goal]
    path = shortest_path(graph, start, goal)
    if expected < 0:
        assert path is None
        return
    assert path is not None and len(path) == expected
    pose = start
    for action, reached in path:
        assert trans[pose, action] == reached != pose
        pose = reached
    assert pose == goal


@settings(max_examples=150, deadline=None)
@given(graph=graphs, data=st.data())
def test_distances_to_set_match_brute_force(graph, data):
    n = graph.n_poses
    goals = data.draw(st.lists(st.integers(0, n - 1), max_size=4))
    trans = graph.transitions(POMP_ACTIONS)
    got = bfs_distances_to_set(graph, goals)
    for v in range(n):
        d = brute_bfs(trans, v)
        reach = [d[g] for g in goals if d[g] >= 0]
        assert got[v] == (min(reach) if reach else UNREACHABLE)


def test_path_on_lattice_turns_then_drives():
    g = lattice_graph(4, 1, n_headings=4)  # heading 0 is +x
    mg = MoveGraph(g)
    start, goal = 0 * 4 + 2, 3 * 4 + 0  # at x=0 facing -x, to x=3 facing +x
    path = mg.path(start, goal)
    assert len(path) == 5  # two rotations, three forward moves
    assert mg.path(goal, goal) == []
    assert mg.path_to_set(start, [goal, 4 * 1 + 2]) == mg.path(start, 4 * 1 + 2)  # nearer goal wins


def test_feasible_actions_exclude_blocked_moves():
    g = lattice_graph(2, 1, n_headings=4)
    mg = MoveGraph(g)
    # pose 0: x=0 facing +x: forward ok, backward blocked (no x=-1), rotations ok
    assert mg.feasible_actions(0).tolist() == [0, 2, 3]
    assert mg.action_between(0, 4) == POMP_ACTIONS.index("forward")
