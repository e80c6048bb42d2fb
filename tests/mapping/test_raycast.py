"""The compiled ray-casting kernels of `mapping.online_map` against the numpy formulation they
replaced (kept here as the reference): the same fans, the same kept cells on random grids and fans
(fans leaving the grid, own-cell samples), walked sample by sample or as runs of one cell, and the
predicted-view cache recomputing a view exactly when a cell on its rays changed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping import _raycast
from mapping.grid import GridSpec, Label, LabelledGrid
from mapping.online_map import OnlineMap, RayFan, _fan_inputs, ray_fan
from mapping.posegraph import ACTION_NAMES, BLOCKED, PoseGraph

_OCC = np.uint8(Label.OCCLUSION)
_LABELS = np.array([Label.EMPTY, Label.OCCLUSION, Label.CANDIDATE, Label.UNKNOWN], dtype=np.uint8)


# -- the numpy reference (the formulation before the kernels) ------------------------------------
def ray_fan_reference(spec: GridSpec, xy_m: np.ndarray, heading_rad: float, hfov_rad: float, range_m: tuple[float, float]) -> RayFan:
    step = 0.5 * spec.cell_size_m
    dist = np.arange(1, int(np.ceil(range_m[1] / step)) + 1) * step
    n_rays = max(2, int(np.ceil(hfov_rad * range_m[1] / step)) + 1)
    ang = heading_rad + np.linspace(-0.5 * hfov_rad, 0.5 * hfov_rad, n_rays)
    pts = np.asarray(xy_m, dtype=np.float64)[None, None, :] + dist[None, :, None] * np.stack([np.cos(ang), np.sin(ang)], -1)[:, None, :]
    rc = spec.world_to_cell(pts)
    cells = np.where(spec.contains(rc), spec.flat_index(rc), -1)
    own_cell = spec.flat_index(spec.world_to_cell(np.asarray(xy_m)))
    return RayFan(cells.astype(np.int64), dist >= range_m[0], (cells == own_cell).all(axis=0) & (dist < spec.cell_size_m * 1.5))


def unique_sorted(a: np.ndarray) -> np.ndarray:
    a = np.sort(a, axis=None)
    return a[np.concatenate(([True], a[1:] != a[:-1]))] if a.size else a


def before_occluder(fan: RayFan, labels_flat: np.ndarray) -> np.ndarray:
    """bool (R, S): samples up to and including the first occluding one (outside the grid stops a ray)."""
    lab = np.where(fan.cells >= 0, labels_flat[np.maximum(fan.cells, 0)], _OCC)
    occ = (lab == _OCC) & ~fan.own[None, :]
    return (np.cumsum(occ, axis=1) - occ) == 0


def kept_reference(fan: RayFan, take: np.ndarray, labels_flat: np.ndarray, drop: np.ndarray) -> np.ndarray:
    cells = unique_sorted(fan.cells[before_occluder(fan, labels_flat) & take[None, :] & (fan.cells >= 0)])
    return cells[~drop[labels_flat[cells]]]


def predicted_view_reference(m: OnlineMap, pose: int) -> np.ndarray:
    fan = ray_fan_reference(m.truth.spec, m.graph.position_xy_m[pose], float(m.graph.heading_rad[pose]), m.hfov_rad, m.range_m)
    flat = m.labels.ravel()
    cells = unique_sorted(fan.cells[before_occluder(fan, flat) & fan.far_enough[None, :] & (fan.cells >= 0)])
    lab = flat[cells]
    return cells[(lab != Label.EMPTY) & (lab != Label.OCCLUSION)]


# -- fans ------------------------------------------------------------------------------------------
def test_ray_fan_is_the_numpy_fan_cell_for_cell():
    """Poses inside, on the border of and outside a grid, any heading, several fields of view and
    ranges: the same sample cells, own samples and far-enough samples as the numpy formulation (and
    the runs made straight from the geometry are those of the fan)."""
    rng = np.random.default_rng(0)
    spec = GridSpec((-1.3, 0.7), 0.1, (23, 31))
    n_own = n_leaving = 0
    for _ in range(300):
        xy = rng.uniform([-2.0, 0.0], [2.6, 3.6])  # part of them outside the grid
        if rng.random() < 0.3:  # on a cell corner or edge, where flooring is touchy
            xy = np.round(xy, 1)
        args = (spec, xy, float(rng.uniform(-4, 4)), float(rng.uniform(0.2, 2.5)), (float(rng.uniform(0, 0.5)), float(rng.uniform(0.3, 2.5))))
        got, want = ray_fan(*args), ray_fan_reference(*args)
        assert got.cells.dtype == np.int64 and got.cells.shape == want.cells.shape
        assert np.array_equal(got.cells, want.cells) and np.array_equal(got.own, want.own) and np.array_equal(got.far_enough, want.far_enough)
        inputs, far_enough, near = _fan_inputs(*args)
        runs = _raycast.fan_runs_at(*inputs, near, far_enough)  # the runs made without the fan: the fan's runs
        for got_part, want_part in zip(runs, _raycast.fan_runs(want.cells, want.own, want.far_enough)):
            assert got_part.dtype == want_part.dtype and np.array_equal(got_part, want_part)
        n_own += int(want.own.any())
        n_leaving += int((want.cells == -1).any())
    assert n_own > 0 and n_leaving > 0  # the own-cell and outside-the-grid rules were exercised


# -- kept cells --------------------------------------------------------------------------------------
def _random_fan(rng: np.random.Generator, n_cells: int) -> RayFan:
    """Random cells (a tenth outside the grid, runs of one cell as half-cell samples give), random own
    and far-enough samples."""
    n_r, n_s = int(rng.integers(1, 9)), int(rng.integers(1, 40))
    cells = np.repeat(rng.integers(0, n_cells, size=(n_r, (n_s + 1) // 2)), 2, axis=1)[:, :n_s]
    cells[rng.random((n_r, n_s)) < 0.1] = -1
    own = rng.random(n_s) < 0.2
    if rng.random() < 0.3:
        own[: int(rng.integers(0, n_s + 1))] = True  # an own prefix, as a camera's cell gives
    return RayFan(cells.astype(np.int64), rng.random(n_s) < 0.7, own)


@pytest.mark.parametrize("drop_labels", [[], [Label.OCCLUSION], [Label.EMPTY, Label.OCCLUSION]])
def test_kept_cells_are_the_numpy_walk_on_random_grids_and_fans(drop_labels):
    rng = np.random.default_rng(len(drop_labels))
    drop = np.isin(np.arange(256), drop_labels)
    for _ in range(500):
        n_cells = int(rng.integers(1, 60))
        labels = rng.choice(_LABELS, size=n_cells, p=[0.3, 0.2, 0.3, 0.2])
        fan = _random_fan(rng, n_cells)
        take = fan.far_enough if rng.random() < 0.7 else np.ones_like(fan.far_enough)
        mark = np.zeros(n_cells, dtype=bool)
        want = kept_reference(fan, take, labels, drop)
        got = _raycast.kept_cells(fan.cells, fan.own, take, labels, drop, mark)
        assert got.dtype == np.int64 and np.array_equal(got, want)
        assert not mark.any()  # the scratch is left clean
        runs = _raycast.fan_runs(fan.cells, fan.own, take)
        got = _raycast.kept_runs(*runs, labels, drop, mark)
        assert got.dtype == np.int64 and np.array_equal(got, want) and not mark.any()


def test_kept_cells_of_real_fans_on_a_random_map():
    """The geometry's fans (leaving the grid, own samples near the camera) on random labels."""
    rng = np.random.default_rng(7)
    spec = GridSpec((0.0, 0.0), 0.1, (20, 25))
    drop = np.isin(np.arange(256), [Label.EMPTY, Label.OCCLUSION])
    mark = np.zeros(spec.n_cells, dtype=bool)
    for _ in range(200):
        labels = rng.choice(_LABELS, size=spec.n_cells, p=[0.4, 0.05, 0.3, 0.25])
        fan = ray_fan(spec, rng.uniform([-0.2, -0.2], [2.7, 2.2]), float(rng.uniform(-4, 4)), math.radians(70), (0.3, 2.0))
        want = kept_reference(fan, fan.far_enough, labels, drop)
        assert np.array_equal(_raycast.kept_cells(fan.cells, fan.own, fan.far_enough, labels, drop, mark), want)
        runs = _raycast.fan_runs(fan.cells, fan.own, fan.far_enough)
        assert runs[2].max() < fan.cells.shape[1]  # half-cell samples: fewer runs than samples
        assert np.array_equal(_raycast.kept_runs(*runs, labels, drop, mark), want)


# -- the predicted-view cache -----------------------------------------------------------------------
def _room(rng: np.random.Generator) -> tuple[LabelledGrid, PoseGraph]:
    """A 24x30 grid of random labels (walls, furniture, free space) and 130 random poses in and around
    it (more than one 64-pose word of the staleness bitset), each forward move leading to a random
    other pose."""
    spec = GridSpec((0.0, 0.0), 0.1, (24, 30))
    labels = rng.choice(_LABELS[:3], size=spec.shape, p=[0.6, 0.1, 0.3]).astype(np.uint8)
    n = 130
    nxt = np.full((n, len(ACTION_NAMES)), BLOCKED, dtype=np.int32)
    nxt[:, ACTION_NAMES.index("forward")] = rng.integers(0, n, size=n)
    xy = rng.uniform([-0.1, -0.1], [3.1, 2.5], size=(n, 2))
    graph = PoseGraph(tuple(f"p{i}" for i in range(n)), xy, np.ones(n), rng.uniform(-np.pi, np.pi, n), nxt, np.arange(n, dtype=np.int32))
    return LabelledGrid(spec, labels), graph


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_predicted_views_equal_a_fresh_numpy_view_and_recompute_only_when_a_ray_cell_changed(seed):
    """Through a random walk of observations, every pose's predicted view (asked for in batches and
    one at a time, before and after it is known) equals the numpy view computed from scratch; a
    cached view is returned as is unless a cell its rays cross changed since it was computed (the old
    rule: the latest `changed_at` among its ray cells above the version it was computed at)."""
    rng = np.random.default_rng(seed)
    truth, graph = _room(rng)
    m = OnlineMap(truth, graph, math.radians(60), (0.3, 1.8))
    computed_at: dict[int, int] = {}
    previous: dict[int, np.ndarray] = {}
    for pose in rng.integers(0, graph.n_poses, size=15):
        m.observe(int(pose))
        poses = rng.permutation(graph.n_poses)[: int(rng.integers(1, graph.n_poses + 1))]
        views = m.predicted_views(poses) if rng.random() < 0.7 else [m.predicted_view(int(p)) for p in poses]
        for p, view in zip(poses.tolist(), views):
            assert view.dtype == np.int64 and np.array_equal(view, predicted_view_reference(m, p))
            fan = ray_fan_reference(truth.spec, graph.position_xy_m[p], float(graph.heading_rad[p]), m.hfov_rad, m.range_m)
            ray_cells = unique_sorted(fan.cells[fan.cells >= 0])
            stale = p not in computed_at or (ray_cells.size > 0 and m.changed_at[ray_cells].max() > computed_at[p])
            if stale:
                assert p not in previous or view is not previous[p]  # recomputed
                computed_at[p] = m.version
            else:
                assert view is previous[p]  # kept: no cell on its rays changed
            previous[p] = view
    assert m.visited.sum() > 3 and len(computed_at) == graph.n_poses


def test_observe_gives_the_numpy_revealed_and_seen_cells():
    """The ray sensor's revealed cells (the camera's own cell included) and seen cells, as numpy's."""
    rng = np.random.default_rng(3)
    truth, graph = _room(rng)
    m = OnlineMap(truth, graph, math.radians(60), (0.3, 1.8))
    t = truth.labels.ravel()
    for pose in rng.integers(0, graph.n_poses, size=12).tolist():
        before = m.labels.ravel().copy()
        revealed, seen = m.observe(pose)
        fan = ray_fan_reference(truth.spec, graph.position_xy_m[pose], float(graph.heading_rad[pose]), m.hfov_rad, m.range_m)
        keep = before_occluder(fan, t)
        cells = unique_sorted(fan.cells[keep & (fan.cells >= 0)])
        own = truth.spec.flat_index(truth.spec.world_to_cell(graph.position_xy_m[pose]))
        cells = np.union1d(cells, [own]) if 0 <= own < t.size else cells
        want_seen = unique_sorted(fan.cells[keep & fan.far_enough[None, :] & (fan.cells >= 0)])
        assert np.array_equal(revealed, cells[before[cells] == Label.UNKNOWN])
        assert np.array_equal(seen, want_seen[t[want_seen] != _OCC])
