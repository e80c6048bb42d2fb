"""The agent's growing map for search in an unknown environment (the POMP++ setting, Giuliari et
al., IROS 2021): a label grid of the bundle's shape that starts all UNKNOWN and is filled in with
what the agent observes, plus the poses and moves it knows.

The simulated sensor (`OnlineMap.observe`) stands in for a depth frame on a pose-graph bundle: from
the visited pose, rays fan over the camera's horizontal field of view out to the maximum range on
the *true* grid; every cell a ray crosses up to and including the first OCCLUSION cell is revealed
with its true label (the camera's own cell never occludes, as in `mapping.line_of_sight`).
Rays are sampled every half cell, so a cell is revealed when a sample falls in it.

With depth frames (`OnlineMap.frames` set), the frame at a visited pose is sliced instead, by the
same z-band rules as `pomp-build-map` (`mapping.frame_zband`): band cells OCCLUSION, the cells of
the frame's surfaces CANDIDATE, the footprint of the known poses' positions EMPTY, and — the one
addition, stated — open floor EMPTY: cells some frame saw at floor height, with nothing any frame
saw standing on the floor (`mapping.frame_zband.floor_and_raised`) or OCCLUSION within the
footprint radius (where the robot could stand: the floor in a 0.4 m gap between a sofa and a table
is not open, and a walking-distance map through it sends the robot to poses that are not there).
Without it the floor beyond the known positions stays CANDIDATE: furniture to the planner and the
walking-distance map (medium preset SR 0.55 against the ray sensor's 0.85). The cells seen
for the belief are the hypothesis cells (CANDIDATE or still UNKNOWN) the pose's rays reach on the
agent's map once the frame is in — the planner's observation model, the same fan as the ray sensor's
and the bundle's visibility. UNKNOWN cells count: the frame misses the floor nearer than the
vertical field of view allows (about 2 m for a camera 1 m up with ±27°), and a fan that skipped
them left them predicted visible, with their mass, from every pose around (medium preset: floor
targets never found in 100 moves). The true grid is then read by nobody.

The agent's prediction (`OnlineMap.predicted_view`) marches the same rays on the *agent's* map:
UNKNOWN cells are see-through, only known OCCLUSION cells stop a ray. What a pose is predicted to
see is the hypothesis cells (not known EMPTY or OCCLUSION) in [min range, max range] before the
first known occluder. For a visited pose the prediction equals what it observed.

Known poses: those stood on, plus every pose one move away from them (the agent knows the moves out
of a pose it has stood on). Deviation, stated: at a spot (AVD position) of a known pose, all its
views and their rotations are known too — rotating in place is assumed to work — so docking can turn
to face a target it detected sideways, and the planner values stepping to a new spot by all the
views it opens (with only the pose one move out known, POMCP's simulations dead-end there and
prefer spinning in place through every heading of the spots already reached). Nothing here reads the true grid except `observe` at a visited pose.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mapping import _raycast
from mapping.grid import GridSpec, Label, LabelledGrid
from mapping.posegraph import ACTION_NAMES, BLOCKED, PoseGraph
from mapping.slice import footprint_mask
from mapping.visibility import VisibilityCache

_OCC = np.uint8(Label.OCCLUSION)
_EMPTY = np.uint8(Label.EMPTY)
_UNKNOWN = np.uint8(Label.UNKNOWN)
_CAND = np.uint8(Label.CANDIDATE)
# bool (256,) by label, the labels `_raycast.kept_cells` drops: not a hypothesis cell (known EMPTY or
# OCCLUSION); OCCLUSION; none
_NOT_HYPOTHESIS = np.isin(np.arange(256), [Label.EMPTY, Label.OCCLUSION])
_IS_OCCLUSION = np.arange(256) == Label.OCCLUSION
_KEEP_ALL = np.zeros(256, dtype=bool)


@dataclass(frozen=True)
class RayFan:
    """The sample cells of one pose's rays (fixed geometry, independent of labels).

    Attributes:
        cells: int64 (R, S) flat cell of sample s of ray r; -1 outside the grid.
        far_enough: bool (S,) sample at or beyond the minimum range.
        own: bool (S,) sample inside the camera's own cell's radius (never occludes).
    """

    cells: np.ndarray
    far_enough: np.ndarray
    own: np.ndarray


def ray_fan(spec: GridSpec, xy_m: np.ndarray, heading_rad: float, hfov_rad: float, range_m: tuple[float, float]) -> RayFan:
    """The rays of a camera at world `xy_m` facing `heading_rad`, sampled every half cell."""
    args, far_enough, near = _fan_inputs(spec, xy_m, heading_rad, hfov_rad, range_m)
    cells, all_own = _raycast.fan_cells(*args)
    return RayFan(cells, far_enough, all_own & near)


def _fan_inputs(spec: GridSpec, xy_m: np.ndarray, heading_rad: float, hfov_rad: float, range_m: tuple[float, float]) -> tuple:
    """(the arguments of `_raycast.fan_cells`, far-enough samples, near-enough-to-be-own samples) of a fan."""
    dist, offsets, far_enough, near = _fan_geometry(spec.cell_size_m, hfov_rad, tuple(range_m))
    xy = np.asarray(xy_m, dtype=np.float64)
    ang = heading_rad + offsets
    ox, oy = spec.origin_xy_m
    args = (float(xy[0]), float(xy[1]), np.cos(ang), np.sin(ang), dist, float(ox), float(oy), float(spec.cell_size_m), int(spec.shape[0]), int(spec.shape[1]))
    return args, far_enough, near


@functools.lru_cache(maxsize=16)
def _fan_geometry(cell_size_m: float, hfov_rad: float, range_m: tuple[float, float]) -> tuple[np.ndarray, ...]:
    """A fan's pose-independent part (read-only): the samples' distances (metres), the rays' angles
    off the heading (radians), which samples are far enough, which are near enough to be own."""
    step = 0.5 * cell_size_m
    dist = np.arange(1, int(np.ceil(range_m[1] / step)) + 1) * step
    n_rays = max(2, int(np.ceil(hfov_rad * range_m[1] / step)) + 1)
    out = (dist, np.linspace(-0.5 * hfov_rad, 0.5 * hfov_rad, n_rays), dist >= range_m[0], dist < cell_size_m * 1.5)
    for a in out:
        a.flags.writeable = False
    return out


@dataclass
class OnlineMap:
    """The map the agent builds as it moves (see the module).

    Attributes:
        truth: the world's grid (read only by `observe`, at visited poses).
        graph: the world's pose graph (positions and headings of known poses; moves of visited ones).
        hfov_rad, range_m: the camera's horizontal field of view (radians) and (min, max) range (metres).
        labels: uint8 (rows, cols) the agent's labels, UNKNOWN where unobserved.
        visited: bool (N,) poses stood on.
        known: bool (N,) poses stood on or one move from one, and every view of their spots.
        changed_at: int64 (rows*cols,) the `version` at which each cell was last revealed (-1: never).
        version: how many times `observe` changed the map (revealed cells or learnt moves).
        frames: None for the simulated ray sensor; else pose → (occlusion, observed, floor, raised)
            bool (rows, cols) masks of its depth frame sliced by the z-band (`mapping.frame_zband`).
        footprint_radius_m: with `frames`, cells within this of a known pose's position are
            EMPTY unless OCCLUSION (the slice config's `footprint_radius_m`), metres.
    """

    truth: LabelledGrid
    graph: PoseGraph
    hfov_rad: float
    range_m: tuple[float, float]
    labels: np.ndarray = field(init=False)
    visited: np.ndarray = field(init=False)
    known: np.ndarray = field(init=False)
    changed_at: np.ndarray = field(init=False)
    version: int = 0
    frames: Callable[[int], tuple[np.ndarray, np.ndarray]] | None = None
    footprint_radius_m: float = 0.15

    def __post_init__(self) -> None:
        self.labels = np.full(self.truth.spec.shape, _UNKNOWN, dtype=np.uint8)
        self.visited = np.zeros(self.graph.n_poses, dtype=bool)
        self.known = np.zeros(self.graph.n_poses, dtype=bool)
        self.changed_at = np.full(self.truth.spec.n_cells, -1, dtype=np.int64)
        self._occ = np.zeros(self.truth.spec.shape, dtype=bool)
        self._observed = np.zeros(self.truth.spec.shape, dtype=bool)
        self._foot = np.zeros(self.truth.spec.shape, dtype=bool)
        self._floor = np.zeros(self.truth.spec.shape, dtype=bool)  # some frame saw floor there
        self._raised = np.zeros(self.truth.spec.shape, dtype=bool)  # some frame saw something on it
        self._disc: np.ndarray | None = None  # the footprint disc as a structuring element (`_near`)
        self._footprinted = np.zeros(0, dtype=self.graph.position_id.dtype)
        self._fans: dict[int, RayFan] = {}
        # the predicted-view cache: a pose's view, computed at map version `_view_at` (-1: never), is
        # stale once `_ray_max` (the latest `changed_at` among the cells its rays cross) exceeds that;
        # `_bits[p // 64, c]` has bit p % 64 set when pose p's rays cross cell c, so `observe` updates
        # `_ray_max` from the cells it changed (`_raycast.mark_changed`) without looking at every pose
        # (n_cells x n_poses bits: 1.6 MB on Home_003_2)
        n = self.graph.n_poses
        self._views: dict[int, np.ndarray] = {}
        self._runs: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # `_raycast.fan_runs` of each registered pose
        self._view_at = np.full(n, -1, dtype=np.int64)
        self._ray_max = np.full(n, -1, dtype=np.int64)
        self._registered = np.zeros(n, dtype=bool)
        self._bits = np.zeros(((n + 63) // 64, self.truth.spec.n_cells), dtype=np.uint64)
        self._mark = np.zeros(self.truth.spec.n_cells, dtype=bool)  # scratch of the `_raycast` kernels

    @property
    def grid(self) -> LabelledGrid:
        """The agent's map as a `LabelledGrid` (shares `labels`: it grows with the map)."""
        return LabelledGrid(self.truth.spec, self.labels)

    @property
    def n_known_cells(self) -> int:
        """Cells whose label the agent knows, count."""
        return int((self.labels != _UNKNOWN).sum())

    def fan(self, pose: int) -> RayFan:
        """The ray fan of a known pose (cached)."""
        f = self._fans.get(pose)
        if f is None:
            g = self.graph
            f = ray_fan(self.truth.spec, g.position_xy_m[pose], float(g.heading_rad[pose]), self.hfov_rad, self.range_m)
            self._fans[pose] = f
        return f

    def observe(self, pose: int) -> tuple[np.ndarray, np.ndarray]:
        """The agent stands on `pose`: add its frame to the map, learn its moves.

        Returns (changed, seen): int64 flat cells whose label changed (the ray sensor only reveals
        UNKNOWN cells; sliced frames may also turn a cell seen before into OCCLUSION or EMPTY), and
        int64 flat cells seen (in range, before the first occluder, not OCCLUSION; with sliced
        frames, on the agent's map, neither OCCLUSION nor EMPTY) — the cells this frame rules the
        target in or out of.
        """
        pose = int(pose)
        nxt = self.graph.next_pose[pose]
        nxt = nxt[nxt != BLOCKED]
        # rotating in place is assumed to work: every view of a spot the agent knows a pose of
        here = np.isin(self.graph.position_id, self.graph.position_id[np.append(nxt, pose)])
        learnt = not self.visited[pose] or not self.known[here].all()
        self.visited[pose] = True
        self.known[here] = True  # the pose, its neighbours and every view of their spots
        changed, seen = self._ray_sensor(pose) if self.frames is None else self._sliced_frame(pose)
        if changed.size or learnt:
            self.version += 1  # the map changed: what was planned on it is stale
        self.changed_at[changed] = self.version
        if changed.size:
            _raycast.mark_changed(self._bits, changed, self._ray_max, self.version)
        return changed, seen

    def _ray_sensor(self, pose: int) -> tuple[np.ndarray, np.ndarray]:
        """The simulated sensor (the module's): reveal the true labels up to the first occluder."""
        fan = self.fan(pose)
        truth = self.truth.labels.ravel()
        cells = _raycast.kept_cells(fan.cells, fan.own, np.ones(fan.own.size, dtype=bool), truth, _KEEP_ALL, self._mark)
        flat = self.labels.ravel()
        own = self.truth.spec.flat_index(self.truth.spec.world_to_cell(self.graph.position_xy_m[pose]))
        if 0 <= own < flat.size:  # the camera's own cell, in order (what `np.union1d` gives, without its sort)
            i = int(np.searchsorted(cells, own))
            if i == cells.size or cells[i] != own:
                cells = np.concatenate((cells[:i], np.array([own], dtype=cells.dtype), cells[i:]))
        revealed = cells[flat[cells] == _UNKNOWN]
        flat[revealed] = truth[revealed]
        seen = _raycast.kept_cells(fan.cells, fan.own, fan.far_enough, truth, _IS_OCCLUSION, self._mark)
        return revealed, seen

    def _sliced_frame(self, pose: int) -> tuple[np.ndarray, np.ndarray]:
        """The depth frame sliced by the z-band (`mapping.frame_zband`), accumulated with the
        whole-scene slice's precedence: observed cells CANDIDATE, band cells OCCLUSION, the
        footprint of the known poses' positions EMPTY unless OCCLUSION; open floor EMPTY unless
        OCCLUSION or some frame saw anything on it (a cell is floor only if every frame agrees)."""
        spec = self.truth.spec
        occ, observed, floor, raised = self.frames(pose)
        self._occ |= occ
        self._observed |= observed
        self._raised |= raised
        self._floor |= floor
        new_spots = np.setdiff1d(np.unique(self.graph.position_id[self.known]), self._footprinted)
        if new_spots.size:
            at = np.isin(self.graph.position_id, new_spots)
            self._foot |= footprint_mask(spec, self.graph.position_xy_m[at], self.footprint_radius_m)
            self._footprinted = np.union1d(self._footprinted, new_spots)
        labels = np.full(spec.shape, _UNKNOWN, dtype=np.uint8)
        labels[self._observed] = Label.CANDIDATE
        labels[self._occ] = _OCC
        labels[(self._foot | (self._floor & ~self._near(self._raised | self._occ))) & ~self._occ] = _EMPTY
        changed = np.flatnonzero(labels.ravel() != self.labels.ravel())
        self.labels[...] = labels
        fan = self.fan(pose)
        flat = self.labels.ravel()
        return changed, _raycast.kept_cells(fan.cells, fan.own, fan.far_enough, flat, _NOT_HYPOTHESIS, self._mark)

    def _near(self, mask: np.ndarray) -> np.ndarray:
        """bool (rows, cols): cells whose square overlaps the footprint disc around a cell of `mask`
        (`mapping.slice.footprint_mask`'s rule, centred on the cell's centre)."""
        from scipy.ndimage import binary_dilation

        if self._disc is None:
            s = self.truth.spec.cell_size_m
            k = int(np.ceil(self.footprint_radius_m / s)) + 1
            small = GridSpec((0.0, 0.0), s, (2 * k + 1, 2 * k + 1))
            self._disc = footprint_mask(small, np.array([[(k + 0.5) * s, (k + 0.5) * s]]), self.footprint_radius_m)
        return binary_dilation(mask, structure=self._disc) if mask.any() else mask.copy()

    def hypothesis_mask(self) -> np.ndarray:
        """bool (rows*cols,) cells the target may be in: not known EMPTY or OCCLUSION."""
        flat = self.labels.ravel()
        return (flat != _EMPTY) & (flat != _OCC)

    def predicted_view(self, pose: int) -> np.ndarray:
        """int64 flat hypothesis cells a known pose is predicted to see (UNKNOWN is see-through),
        ascending; recomputed only when a cell on its rays was revealed since the last call."""
        return self.predicted_views(np.array([pose], dtype=np.int64))[0]

    def predicted_views(self, poses: np.ndarray) -> list[np.ndarray]:
        """`predicted_view` of each of `poses`, in order (one staleness check for them all)."""
        poses = np.asarray(poses, dtype=np.int64)
        for p in poses[~self._registered[poses]]:
            self._register(int(p))
        at = self._view_at[poses]
        stale = poses[(at < 0) | (self._ray_max[poses] > at)]
        if stale.size:
            flat = self.labels.ravel()
            for p in stale.tolist():
                self._views[p] = _raycast.kept_runs(*self._runs[p], flat, _NOT_HYPOTHESIS, self._mark)
            self._view_at[stale] = self.version
        views = self._views
        return [views[p] for p in poses.tolist()]

    def _register(self, pose: int) -> None:
        """Make `pose`'s fan runs (`_runs`, what its predicted view walks); track which cells its rays
        cross (`_bits`), and the latest change among them (`_ray_max`)."""
        g = self.graph
        args, far_enough, near = _fan_inputs(self.truth.spec, g.position_xy_m[pose], float(g.heading_rad[pose]), self.hfov_rad, self.range_m)
        runs = _raycast.fan_runs_at(*args, near, far_enough)  # the fan itself is made only if `fan` asks
        self._runs[pose] = runs
        self._ray_max[pose] = _raycast.register_rays(self._bits, runs[0], runs[2], pose, self.changed_at)
        self._registered[pose] = True

    def known_visibility(self, candidate_cells: np.ndarray) -> VisibilityCache:
        """The predicted views of the known poses (`predicted_views`) as a visibility cache over
        the bundle's `candidate_cells` (sorted flat cells; a predicted cell outside them is left
        out, and the poses not known see nothing): what docking's destination rule reads."""
        cand = candidate_cells
        counts = np.zeros(self.graph.n_poses, dtype=np.int64)
        parts = []
        known = np.flatnonzero(self.known)
        for p, view in zip(known.tolist(), self.predicted_views(known)):
            j = np.searchsorted(cand, view)
            cols = j[(j < cand.size) & (cand[np.minimum(j, cand.size - 1)] == view)].astype(np.int32)
            parts.append(cols)
            counts[p] = cols.size
        indptr = np.concatenate(([0], np.cumsum(counts)))
        parts.append(np.zeros(0, dtype=np.int32))
        return VisibilityCache(cand, indptr, np.concatenate(parts))

    def known_graph(self) -> PoseGraph:
        """The world's pose graph with the unknown moves BLOCKED: moves out of unvisited poses, except
        rotations at a known spot."""
        nxt = np.where(self.visited[:, None], self.graph.next_pose, BLOCKED).astype(np.int32)
        spot = self.known
        rot = [ACTION_NAMES.index("rotate_cw"), ACTION_NAMES.index("rotate_ccw")]
        nxt[np.ix_(spot, rot)] = self.graph.next_pose[np.ix_(spot, rot)]
        return PoseGraph(self.graph.image_names, self.graph.position_xy_m, self.graph.camera_z_m, self.graph.heading_rad, nxt, self.graph.position_id)
