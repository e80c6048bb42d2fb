"""Refining a scene's camera poses against its own depth frames (multiway registration).

AVD's poses come from COLMAP; a synthetic ``kinect`` scene's carry COLMAP-like errors
(`mapping.synthetic.pose_noise`: per position a 2 cm drift and 0.5 degree yaw shared by its 12
views, a 1 % global scale error). Docking decides between lattice poses a few centimetres apart
(a floor object's success-set views lie in a 9 cm ring), so those errors matter; the depth frames
are metric and overlap heavily, so they can be fixed. As in Open3D's reconstruction system
(Choi et al. 2015, "Robust reconstruction of indoor scenes"):

1. one *fragment* per AVD position: the filtered depth pixels of its views (`mapping.depth_filter`),
   back-projected with their input poses into the world and voxel-downsampled. The views of a spot
   are captured together (one turn of the robot), so they share one rigid correction;
2. point-to-plane ICP between the fragments of neighbouring positions (coarse, then fine
   correspondence distance), each pair with enough overlap an edge of a pose graph whose nodes are
   the positions' corrections (identity to start: the input poses are close);
3. Open3D's global optimisation (Levenberg-Marquardt with line processes that prune bad edges);
   with `RefineConfig.planar` each correction keeps only its yaw and x-y translation (AVD's camera
   is level, at one height, on a robot driving on a flat floor: drift is planar, and the tilt and
   height ICP finds are noise, weakly held where the floor reads badly). Then the gauge: the rigid
   (planar) transform that best maps the refined camera centres onto the input ones (no scale:
   depth is metric), so the map stays in the scene's frame.

Each view's refined pose is ``correction[position] @ T_world_cam``. Positions outside the graph's
largest connected component (no fragment, no overlapping neighbour) keep their input poses. When
the median correction of the camera centres is below `RefineConfig.min_median_correction_m`, the
input poses are kept (``applied`` False): they are already as consistent as the registration can
tell, and exact poses stay exact.

Frames: world z up, metres; ``T_world_cam`` maps camera (OpenCV) points to the world;
corrections map world points to world points.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mapping.avd import DEPTH_UNITS_PER_M, AvdScene
from mapping.build_config import ReconstructConfig, RefineConfig
from mapping.depth_filter import filter_depth_mm
from common.prefetch import prefetched
from mapping.posegraph import PoseGraph

#: Fragments are back-projected from at most this many pixel columns per frame (a 1080p frame is
#: subsampled; the voxel grid keeps one point per voxel anyway).
MAX_FRAGMENT_COLUMNS = 320
#: The version of the refinement's decisions, part of the refine stage's cache key: a bundle whose
#: poses an earlier rule decided is refined again. 2: the screen judges by the positions it
#: registered (1 counted the others as uncorrected and skipped a needed refinement).
REFINE_RULE = 2
#: Decimals the applied poses and corrections are rounded to (metres: a picometre).
ROUND_DECIMALS = 12
#: The screening pass (`refine_poses`) reads a quarter of the fragments' columns, downsamples to
#: twice the voxel and runs one ICP pass, at the coarse correspondence distance (it catches the
#: larger errors, and overstates small ones: the safe side for a screen), of at most this many
#: iterations. It only has to tell a correction from `RefineConfig.min_median_correction_m`
#: (1 cm): on the synthetic easy preset (640x360) it finds 2.2 mm on exact poses and 27 mm on the
#: Kinect-like ones (the full pass finds 0.4 mm and 21 mm), in about a tenth of the full pass's time.
SCREEN_COLUMN_DIVISOR = 4
SCREEN_VOXEL_FACTOR = 2.0
SCREEN_ICP_ITERATIONS = 10


@dataclass(frozen=True)
class PoseRefinement:
    """Refined poses and how they were found.

    Attributes:
        T_world_cam: float64 (N, 4, 4) refined camera-to-world poses, scene image order (the input
            poses when not `applied`).
        correction: float64 (P, 4, 4) world-to-world rigid correction per position id (gauge
            included; identity for positions left as they were).
        applied: whether the refined poses replaced the input ones.
        info: JSON-able figures: fragments, edges, pairs dropped, median / p90 correction of the
            camera centres (metres) and of the rotations (degrees).
    """

    T_world_cam: np.ndarray
    correction: np.ndarray
    applied: bool
    info: dict[str, Any] = field(default_factory=dict)


def depth_filter_config(cfg: RefineConfig) -> ReconstructConfig:
    """The reconstruct stage's depth filter with the refinement's depth range (the flying-pixel
    and speckle settings are the reconstruction's defaults)."""
    return ReconstructConfig(depth_min_m=cfg.depth_min_m, depth_max_m=cfg.depth_max_m)


def frame_points_world(depth_mm: np.ndarray, fx: float, fy: float, cx: float, cy: float, T_world_cam: np.ndarray, cfg: RefineConfig,
                       max_columns: int = MAX_FRAGMENT_COLUMNS) -> np.ndarray:  # fmt: skip
    """float64 (M, 3) world points of one uint16 millimetre depth frame (0 = missing), filtered
    like the reconstruction's frames and subsampled to at most `MAX_FRAGMENT_COLUMNS` columns; with
    fewer `max_columns` (the screening pass), subsampled first and filtered at that resolution (the
    filter's window is an angle, so it reads a subsampled frame alike, at a fraction of the cost)."""
    if max_columns < MAX_FRAGMENT_COLUMNS:
        step = max(1, int(np.ceil(depth_mm.shape[1] / max_columns)))
        small = depth_mm[::step, ::step]
        pts = frame_points_world(small, fx / step, fy / step, cx / step, cy / step, T_world_cam, cfg)
        return pts
    raw = depth_mm.copy()
    raw[raw < round(cfg.depth_min_m * DEPTH_UNITS_PER_M)] = 0
    raw = filter_depth_mm(raw, fx, depth_filter_config(cfg))
    raw[raw > round(cfg.depth_max_m * DEPTH_UNITS_PER_M)] = 0
    step = max(1, int(np.ceil(raw.shape[1] / MAX_FRAGMENT_COLUMNS)))
    sub = raw[::step, ::step]
    v, u = np.nonzero(sub)
    z = sub[v, u].astype(np.float64) / DEPTH_UNITS_PER_M
    u, v = u * step, v * step
    # `CameraIntrinsics.back_project`'s pinhole model, with its operations in this order (the refined
    # poses of existing bundles depend on the last bit of these points)
    cam = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
    return cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def position_fragments(scene: AvdScene, graph: PoseGraph, cfg: RefineConfig, views_per_position: int | None = None,
                       max_columns: int = MAX_FRAGMENT_COLUMNS) -> dict[int, Any]:  # fmt: skip
    """Position id → Open3D ``PointCloud`` (world frame, input poses, downsampled, with normals) of
    the views with a COLMAP pose and a readable depth frame; positions without points are absent.
    With `views_per_position`, only that many of a position's views, evenly spread over its turn,
    and at most `max_columns` pixel columns of each (the screening pass)."""
    import open3d as o3d

    K = scene.intrinsics
    pid = np.asarray(graph.position_id, dtype=np.int64)
    groups = []
    for p in np.unique(pid):
        views = np.flatnonzero(pid == p)
        if views_per_position is not None and 0 < views_per_position < len(views):
            views = views[:: int(np.ceil(len(views) / views_per_position))]
        groups += [(int(p), int(i)) for i in views if scene.images[int(i)].pose_from_colmap]

    def points(group: tuple[int, int]) -> np.ndarray | None:
        im = scene.images[group[1]]
        raw, _ = scene.read_depth_mm(im.name)
        if raw is None:
            return None
        return frame_points_world(raw, K.fx, K.fy, K.cx, K.cy, im.T_world_cam, cfg, max_columns)

    by_position: dict[int, list[np.ndarray]] = {int(p): [] for p in np.unique(pid)}
    for (p, _), pts in zip(groups, prefetched(points, groups)):
        if pts is not None:
            by_position[p].append(pts)
    out: dict[int, Any] = {}
    for p, pts in by_position.items():
        cloud = np.concatenate(pts) if pts else np.zeros((0, 3))
        if len(cloud) < 100:
            continue
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud)).voxel_down_sample(cfg.voxel_size_m)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * cfg.voxel_size_m, max_nn=30))
        out[p] = pc
    return out


def register_pair(source: Any, target: Any, cfg: RefineConfig, distances_m: tuple[float, ...] | None = None) -> tuple[np.ndarray, float, np.ndarray]:
    """(T float64 (4, 4) world-to-world transform aligning `source` onto `target`, fitness of the
    last pass, information matrix (6, 6)) by point-to-plane ICP from identity, one pass per
    correspondence distance of `distances_m` (metres; default ``cfg.max_correspondence_m``, coarse
    then fine)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    distances_m = tuple(cfg.max_correspondence_m) if distances_m is None else distances_m
    T = np.eye(4)
    fitness = 0.0
    for dist in distances_m:
        r = reg.registration_icp(source, target, dist, T, reg.TransformationEstimationPointToPlane(),
                                 reg.ICPConvergenceCriteria(max_iteration=cfg.icp_iterations))
        T, fitness = np.asarray(r.transformation), float(r.fitness)
    info = np.asarray(reg.get_information_matrix_from_point_clouds(source, target, distances_m[-1], T))
    return T, fitness, info


def rigid_fit(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """float64 (4, 4) rigid transform (no scale) minimising ``sum |T a_i - b_i|^2`` (Kabsch);
    `a`, `b`: (M, 3) corresponding points."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    T = np.eye(4)
    T[:3, :3] = Vt.T @ D @ U.T
    T[:3, 3] = cb - T[:3, :3] @ ca
    return T


def yaw_of(R: np.ndarray) -> float:
    """The rotation about world z nearest to the rotation matrix `R` (3, 3), radians."""
    return float(np.arctan2(R[1, 0] - R[0, 1], R[0, 0] + R[1, 1]))


def planar_part(T: np.ndarray, about_m: np.ndarray) -> np.ndarray:
    """float64 (4, 4): the planar part of the world-to-world rigid transform `T`: its yaw
    (`yaw_of`) and where it moves the point `about_m` (3,) (a position's camera centre) in x-y;
    no tilt, no change of height."""
    c, s = np.cos(yaw_of(T[:3, :3])), np.sin(yaw_of(T[:3, :3]))
    out = np.eye(4)
    out[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    out[:2, 3] = (T[:3, :3] @ about_m + T[:3, 3] - out[:3, :3] @ about_m)[:2]
    return out


def planar_fit(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """float64 (4, 4) rotation about z plus x-y translation minimising ``sum |T a_i - b_i|^2`` in
    x-y; `a`, `b`: (M, 3) corresponding points."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    da, db = a[:, :2] - ca[:2], b[:, :2] - cb[:2]
    yaw = np.arctan2(np.sum(da[:, 0] * db[:, 1] - da[:, 1] * db[:, 0]), np.sum(da[:, 0] * db[:, 0] + da[:, 1] * db[:, 1]))
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:2, 3] = (cb - T[:3, :3] @ ca)[:2]
    return T


def _largest_component(nodes: list[int], edges: list[tuple[int, int]]) -> set[int]:
    parent = {n: n for n in nodes}

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in edges:
        parent[find(a)] = find(b)
    groups: dict[int, list[int]] = {}
    for n in nodes:
        groups.setdefault(find(n), []).append(n)
    # Largest first; ties by the smallest member (deterministic).
    return set(max(groups.values(), key=lambda g: (len(g), -min(g)))) if groups else set()


def stacked_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """float64 (N, I, K) products ``a[n] @ b[n]`` of (N, I, J) and (N, J, K) stacks, summed over j
    in a fixed order. ``np.einsum`` and ``np.matmul`` may pick SIMD paths by memory alignment,
    which changes the last bit from run to run; a pose rounded to a picometre (`ROUND_DECIMALS`)
    that lands on a rounding boundary then changes its bytes."""
    return sum(a[:, :, j, None] * b[:, None, j, :] for j in range(a.shape[2]))


def _rotation_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angles (degrees) of float (..., 3, 3) rotation matrices."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _multiway(frags: dict[int, Any], T_in: np.ndarray, pid: np.ndarray, n_pos: int, cfg: RefineConfig,
              distances_m: tuple[float, ...] | None = None) -> tuple[np.ndarray, dict[str, Any], np.ndarray]:  # fmt: skip
    """Per position id, the world-to-world correction (P, 4, 4) that multiway registration of the
    fragments `frags` finds for the input poses `T_in` (views grouped by `pid`), its info, and
    bool (P,) the positions it registered (the graph's largest component; the others keep the
    identity); `distances_m`: the ICP passes' correspondence distances (`register_pair`)."""
    distances_m = tuple(cfg.max_correspondence_m) if distances_m is None else distances_m
    import open3d as o3d

    reg = o3d.pipelines.registration
    ids = sorted(frags)
    centre = {p: T_in[pid == p, :3, 3].mean(axis=0) for p in ids}
    pairs: list[tuple[int, int, np.ndarray, np.ndarray]] = []
    dropped = 0
    for k, a in enumerate(ids):
        for b in ids[k + 1 :]:
            if np.hypot(*(centre[a][:2] - centre[b][:2])) > cfg.neighbour_radius_m:
                continue
            T, fitness, info = register_pair(frags[b], frags[a], cfg, distances_m)
            if fitness < cfg.min_fitness:
                dropped += 1
                continue
            pairs.append((b, a, T, info))
    main = _largest_component(ids, [(s, t) for s, t, _, _ in pairs])
    correction = np.repeat(np.eye(4)[None], n_pos, axis=0)
    registered = np.zeros(n_pos, dtype=bool)
    info_out: dict[str, Any] = {"fragments": len(ids), "edges": 0, "pairs_dropped": dropped, "positions_refined": 0}
    if len(main) >= 2:
        nodes = sorted(main)
        node = {p: j for j, p in enumerate(nodes)}
        G = reg.PoseGraph()
        for _ in nodes:
            G.nodes.append(reg.PoseGraphNode(np.eye(4)))
        for s, t, T, info in pairs:
            if s in main and t in main:
                # Node poses map fragment points to the world: pose_s = pose_t @ T_st.
                G.edges.append(reg.PoseGraphEdge(node[s], node[t], T, info, uncertain=True))
        option = reg.GlobalOptimizationOption(max_correspondence_distance=distances_m[-1], edge_prune_threshold=0.25,
                                              preference_loop_closure=1.0, reference_node=0)
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            reg.global_optimization(G, reg.GlobalOptimizationLevenbergMarquardt(), reg.GlobalOptimizationConvergenceCriteria(), option)
        P = {p: np.asarray(G.nodes[node[p]].pose) for p in nodes}
        if cfg.planar:
            P = {p: planar_part(P[p], centre[p]) for p in nodes}
        views = np.flatnonzero(np.isin(pid, nodes))
        moved = stacked_matmul(np.stack([P[int(pid[i])] for i in views]), np.c_[T_in[views, :3, 3], np.ones(len(views))][:, :, None])[:, :3, 0]
        gauge = (planar_fit if cfg.planar else rigid_fit)(moved, T_in[views, :3, 3])
        for p in nodes:
            correction[p] = gauge @ P[p]
        registered[nodes] = True
        info_out.update(edges=len(G.edges), positions_refined=len(nodes))
    return correction, info_out, registered


def _median_shift_m(correction: np.ndarray, T_in: np.ndarray, pid: np.ndarray, views: np.ndarray | None = None) -> float:
    """Median move of the camera centres (of the bool (N,) `views`, default all) under the corrections, metres."""
    sel = np.ones(len(T_in), dtype=bool) if views is None else np.asarray(views, dtype=bool)
    moved = np.einsum("nij,nj->ni", correction[pid[sel]], np.c_[T_in[sel, :3, 3], np.ones(int(sel.sum()))])[:, :3]
    shift = np.linalg.norm(moved - T_in[sel, :3, 3], axis=1)
    return float(np.median(shift)) if len(shift) else 0.0


def refine_poses(scene: AvdScene, graph: PoseGraph, cfg: RefineConfig) -> PoseRefinement:
    """The scene's poses refined by multiway registration of its positions' depth fragments (see
    the module docstring). `graph` is ``scene.pose_graph()`` (its ``position_id`` groups the views).

    First a screening pass (`RefineConfig.screen_views_per_position` views of each position, a
    quarter of the columns, twice the voxel, one coarse pass of `SCREEN_ICP_ITERATIONS`): when the correction it finds is below
    `RefineConfig.min_median_correction_m`, the poses already agree as far as registration can
    tell and the input poses are kept without the full pass, which reads every frame."""
    T_in = np.stack([im.T_world_cam for im in scene.images]).astype(np.float64)
    pid = np.asarray(graph.position_id, dtype=np.int64)
    n_pos = int(pid.max()) + 1 if len(pid) else 0
    identity = np.repeat(np.eye(4)[None], n_pos, axis=0)
    screened: float | None = None
    if cfg.screen_views_per_position > 0:
        coarse = replace(cfg, voxel_size_m=min(SCREEN_VOXEL_FACTOR * cfg.voxel_size_m, 0.5), icp_iterations=min(cfg.icp_iterations, SCREEN_ICP_ITERATIONS))
        frags = position_fragments(scene, graph, coarse, cfg.screen_views_per_position, MAX_FRAGMENT_COLUMNS // SCREEN_COLUMN_DIVISOR)
        correction, screen_info, registered = _multiway(frags, T_in, pid, n_pos, coarse, cfg.max_correspondence_m[:1])
        # Only the views of the positions the screen registered say how far the poses are off (the
        # others keep the identity and would pull the median to 0: on the Kinect-like hard preset
        # at 320x180 the screen registered 78 of 153 positions, 3.5 cm off, a 2.4 mm median over
        # all); and a median over fewer than half the views says nothing of the median of all.
        seen = registered[pid]
        screened = round(_median_shift_m(correction, T_in, pid, seen), 5)
        if 2 * int(seen.sum()) > len(seen) and screened < cfg.min_median_correction_m:
            info = {**screen_info, "applied": False, "screened": True, "screen_correction_median_m": screened, "correction_median_m": screened}
            return PoseRefinement(T_in, identity, False, info)
    correction, info_out, _ = _multiway(position_fragments(scene, graph, cfg), T_in, pid, n_pos, cfg)
    if screened is not None:
        info_out.update(screened=False, screen_correction_median_m=screened)
    T_ref = stacked_matmul(correction[pid], T_in)
    shift = np.linalg.norm(T_ref[:, :3, 3] - T_in[:, :3, 3], axis=1)
    turn = _rotation_deg(np.einsum("nji,njk->nik", T_in[:, :3, :3], T_ref[:, :3, :3]))
    median = float(np.median(shift)) if len(shift) else 0.0
    applied = median >= cfg.min_median_correction_m and info_out["positions_refined"] > 0
    info_out.update(
        applied=applied,
        correction_median_m=round(median, 5),
        correction_p90_m=round(float(np.percentile(shift, 90)), 5) if len(shift) else 0.0,
        rotation_median_deg=round(float(np.median(turn)), 4) if len(turn) else 0.0,
        rotation_p90_deg=round(float(np.percentile(turn, 90)), 4) if len(turn) else 0.0,
    )
    if not applied:
        return PoseRefinement(T_in, identity, False, info_out)
    # Open3D's threaded reductions differ in the last bits from run to run; rounded to a picometre
    # the same inputs give the same bytes (and the later stages' cache keys stay put).
    return PoseRefinement(np.round(T_ref, ROUND_DECIMALS), np.round(correction, ROUND_DECIMALS), True, info_out)


def graph_with_poses(graph: PoseGraph, T_world_cam: np.ndarray) -> PoseGraph:
    """`graph` with its camera centres and headings taken from `T_world_cam` (float (N, 4, 4), pose
    order), as `mapping.avd` derives them: x-y and z of the centre, yaw of the optical axis."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (graph.n_poses, 4, 4):
        raise ValueError(f"T_world_cam must be ({graph.n_poses}, 4, 4), got {T.shape}")
    axis = T[:, :3, 2]
    return PoseGraph(
        image_names=graph.image_names,
        position_xy_m=T[:, :2, 3].copy(),
        camera_z_m=T[:, 2, 3].copy(),
        heading_rad=np.arctan2(axis[:, 1], axis[:, 0]),
        next_pose=graph.next_pose,
        position_id=graph.position_id,
    )


def scene_with_poses(scene: AvdScene, T_world_cam: np.ndarray) -> AvdScene:
    """`scene` with every image's ``T_world_cam`` replaced (float (N, 4, 4), scene image order)."""
    import dataclasses

    images = tuple(dataclasses.replace(im, T_world_cam=np.asarray(T, dtype=np.float64).copy()) for im, T in zip(scene.images, T_world_cam))
    return dataclasses.replace(scene, images=images)
