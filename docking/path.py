"""Shortest paths on the pose graph (scipy.sparse.csgraph, unweighted: every move costs 1).

The move graph has an edge ``u -> v`` for every action of the move set that takes pose ``u`` to a
different pose ``v`` (a blocked move leaves the pose unchanged and is no edge). Action indices in
this module index the ``actions`` tuple passed in (by default `POMP_ACTIONS`, the benchmark's
move set: forward, backward, rotate_cw, rotate_ccw), i.e. the columns of
``pose_graph.transitions(actions)``.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import cached_property

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import dijkstra

from mapping.posegraph import POMP_ACTIONS, PoseGraph

#: Distance reported for a pose from which no goal can be reached.
UNREACHABLE = -1


class MoveGraph:
    """The pose graph under one move set, as a sparse matrix, with path queries.

    Build once per episode (or bundle) and reuse: every query is one csgraph call.

    Attributes:
        pose_graph: the poses.
        actions: the move set; action indices below index this tuple.
        transitions: int32 (N, A) pose reached by each action, the pose itself where blocked.
    """

    def __init__(self, pose_graph: PoseGraph, actions: tuple[str, ...] = POMP_ACTIONS) -> None:
        self.pose_graph = pose_graph
        self.actions = tuple(actions)
        self.transitions = pose_graph.transitions(self.actions)

    @property
    def n_poses(self) -> int:
        return int(self.transitions.shape[0])

    @cached_property
    def matrix(self) -> csr_array:
        """float64 (N, N) CSR adjacency, 1 where some action moves u to v != u."""
        n = self.n_poses
        src = np.repeat(np.arange(n), self.transitions.shape[1])
        dst = self.transitions.reshape(-1).astype(np.int64)
        keep = src != dst
        m = csr_array((np.ones(int(keep.sum())), (src[keep], dst[keep])), shape=(n, n))
        m.sum_duplicates()
        m.data[:] = 1.0  # two actions to the same pose are still one move
        return m

    @cached_property
    def _reversed(self) -> csr_array:
        return self.matrix.T.tocsr()

    def distances_from(self, start: int) -> np.ndarray:
        """int64 (N,) moves from `start` to every pose; `UNREACHABLE` where none."""
        d = dijkstra(self.matrix, directed=True, indices=int(start), unweighted=True)
        return _to_int(d)

    def distances_to_set(self, goals: Iterable[int]) -> np.ndarray:
        """int64 (N,) moves from every pose to the nearest pose of `goals`; `UNREACHABLE` where none.

        One multi-source search on the reversed graph (``min_only``): the distance from the goal
        set to v there is the distance from v to the goal set here.
        """
        goals = np.unique(np.asarray(list(goals), dtype=np.int64))
        if goals.size == 0:
            return np.full(self.n_poses, UNREACHABLE, dtype=np.int64)
        self._check(goals)
        d = dijkstra(self._reversed, directed=True, indices=goals, unweighted=True, min_only=True)
        return _to_int(d)

    def reachable_from(self, start: int) -> np.ndarray:
        """bool (N,): poses reachable from `start` (including itself)."""
        return self.distances_from(start) != UNREACHABLE

    def path(self, start: int, goal: int) -> list[tuple[int, int]] | None:
        """Shortest path as ``[(action_index, pose_reached), ...]``; ``[]`` if start == goal, None if unreachable."""
        self._check(np.array([start, goal]))
        start, goal = int(start), int(goal)
        if start == goal:
            return []
        _, pred = dijkstra(self.matrix, directed=True, indices=start, unweighted=True, return_predecessors=True)
        if pred[goal] < 0:
            return None
        poses = [goal]
        while poses[-1] != start:
            poses.append(int(pred[poses[-1]]))
        poses.reverse()
        return [(self.action_between(u, v), v) for u, v in zip(poses[:-1], poses[1:])]

    def path_to_set(self, start: int, goals: Iterable[int]) -> list[tuple[int, int]] | None:
        """Shortest path from `start` to the nearest pose of `goals` (ties: lowest pose index)."""
        goals = np.unique(np.asarray(list(goals), dtype=np.int64))
        if goals.size == 0:
            return None
        d = self.distances_from(start)[goals]
        ok = d != UNREACHABLE
        if not ok.any():
            return None
        best = goals[ok][np.argmin(d[ok])]
        return self.path(start, int(best))

    def action_between(self, u: int, v: int) -> int:
        """Lowest action index taking pose u to pose v; ValueError if none does."""
        hits = np.flatnonzero(self.transitions[u] == v)
        if hits.size == 0:
            raise ValueError(f"no action of {self.actions} moves pose {u} to pose {v}")
        return int(hits[0])

    def feasible_actions(self, pose: int) -> np.ndarray:
        """int64 action indices that change the pose (not blocked), ascending."""
        return np.flatnonzero(self.transitions[int(pose)] != int(pose)).astype(np.int64)

    def _check(self, poses: np.ndarray) -> None:
        if poses.size and (poses.min() < 0 or poses.max() >= self.n_poses):
            raise IndexError(f"pose index out of range [0, {self.n_poses}): {poses.tolist()}")


def _to_int(d: np.ndarray) -> np.ndarray:
    out = np.full(d.shape, UNREACHABLE, dtype=np.int64)
    fin = np.isfinite(d)
    out[fin] = np.rint(d[fin]).astype(np.int64)
    return out


def shortest_path(pose_graph: PoseGraph, start: int, goal: int, actions: tuple[str, ...] = POMP_ACTIONS) -> list[tuple[int, int]] | None:
    """Shortest path ``[(action_index, pose_reached), ...]`` from `start` to `goal`.

    ``[]`` when ``start == goal``; None when `goal` cannot be reached. Builds a `MoveGraph`; for
    repeated queries build one and call `MoveGraph.path`.
    """
    return MoveGraph(pose_graph, actions).path(start, goal)


def bfs_distances_to_set(pose_graph: PoseGraph, goals: Iterable[int], actions: tuple[str, ...] = POMP_ACTIONS) -> np.ndarray:
    """int64 (N,) moves from every pose to the nearest of `goals`; `UNREACHABLE` (-1) where none."""
    return MoveGraph(pose_graph, actions).distances_to_set(goals)
