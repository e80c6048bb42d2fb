"""AVD's benchmark files of a synthetic scene (``AVDB/``), in AVD's own format (the full AVD download's
``destination_images.json``, ``AOS_initial_positions.json``, ``shortest_path_lengths.json``, keyed by
``str(instance_id)``), so every test runs the code path a user with the real files runs. How the
contents are chosen (see ``data_manifests/synthetic_scenes.md``):

- ``destination_images.json``: ``{"<id>": [image names]}`` — poses close to and facing the
  target with it well in view. Criteria, tried in order until at least one image qualifies:

  ====  ==============  ===================  ==================  ===============
  tier  distance (3-D)  |yaw to centre|      sample points seen  AVD difficulty
  ====  ==============  ===================  ==================  ===============
  0     <= 1.5 m        <= 20 deg            >= 50 %             <= 4
  1     <= 2.0 m        <= 30 deg            >= 30 %             <= 5
  2     <= 3.0 m        <= 45 deg            > 0                 <= 5
  ====  ==============  ===================  ==================  ===============

  and, as a last resort, the 3 images with the largest box of the target. Every tier needs the
  target annotated in the image. "Sample points seen": of the target's centre and its 8 box
  corners pulled 30 % towards the centre, the fraction whose ray from the camera first hits the
  target (occlusion).
- ``AOS_initial_positions.json``: ``{"<id>": [image names]}`` — up to 10 start images per target,
  drawn with the seed, among those that do not see it (no box) and can reach a destination.
- ``shortest_path_lengths.json``: ``{"<id>": {"<start>": [n_any, n_closest]}}`` for those starts:
  the fewest moves of the benchmark move set (forward, backward, rotate_cw, rotate_ccw; blocked
  moves are no edges) to the nearest destination, and to the closest one (the destination whose
  camera centre is nearest the start's in x-y to the millimetre, ties by name, as
  `pipelines.avdb.success_set.closest_success_pose` reads AVD's second number).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path

from mapping.posegraph import ACTION_NAMES, POMP_ACTIONS
from mapping.synthetic.layout import Solid
from mapping.synthetic.render import SceneRenderer

DESTINATION_TIERS: tuple[tuple[float, float, float, int], ...] = (
    (1.5, 20.0, 0.5, 4),
    (2.0, 30.0, 0.3, 5),
    (3.0, 45.0, 1e-9, 5),
)
N_INITIAL_PER_TARGET = 10


def _sample_points(t: Solid) -> np.ndarray:
    c = t.centre_m
    lo, hi = np.asarray(t.min_xyz_m), np.asarray(t.max_xyz_m)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return np.vstack([c, c + 0.7 * (corners - c)])


def destinations_for(target: Solid, solid_index: int, renderer: SceneRenderer, poses: np.ndarray, names: list[str], boxes: list[list[list[int]]]) -> list[str]:
    """Destination image names of one target (see module docstring)."""
    pts = _sample_points(target)
    centres = poses[:, :3, 3]
    axes = poses[:, :3, 2]
    to_c = target.centre_m[None, :] - centres
    dist = np.linalg.norm(to_c, axis=1)
    yaw_err = np.degrees(np.abs((np.arctan2(to_c[:, 1], to_c[:, 0]) - np.arctan2(axes[:, 1], axes[:, 0]) + np.pi) % (2 * np.pi) - np.pi))
    box = [next((b for b in bs if b[4] == target.instance_id), None) for bs in boxes]
    annotated = np.array([b is not None for b in box])
    difficulty = np.array([b[5] if b is not None else 99 for b in box])
    area = np.array([(b[2] - b[0] + 1) * (b[3] - b[1] + 1) if b is not None else 0 for b in box])

    seen = np.zeros(len(names))
    cand = np.flatnonzero(annotated & (dist <= DESTINATION_TIERS[-1][0]))
    if cand.size:
        origins = np.repeat(centres[cand], len(pts), axis=0)
        d = np.tile(pts, (cand.size, 1)) - origins
        rng_ = np.linalg.norm(d, axis=1)
        hit = renderer.cast(origins, d / rng_[:, None])
        ok = (hit["solid"] == solid_index).reshape(cand.size, len(pts))
        seen[cand] = ok.mean(axis=1)
    for max_d, max_yaw, min_seen, max_diff in DESTINATION_TIERS:
        sel = annotated & (dist <= max_d) & (yaw_err <= max_yaw) & (seen >= min_seen) & (difficulty <= max_diff)
        if sel.any():
            return sorted(names[i] for i in np.flatnonzero(sel))
    if annotated.any():
        best = np.argsort(-area, kind="stable")[: min(3, int(annotated.sum()))]
        return sorted(names[i] for i in best)
    return []


def move_graph(next_image: np.ndarray, actions: tuple[str, ...] = POMP_ACTIONS):
    """Sparse (N, N) adjacency of the benchmark moves (blocked moves are no edges)."""
    n = next_image.shape[0]
    cols = [ACTION_NAMES.index(a) for a in actions]
    dst = next_image[:, cols]
    src = np.repeat(np.arange(n), len(cols)).reshape(n, len(cols))
    keep = dst >= 0
    return coo_matrix((np.ones(int(keep.sum())), (src[keep], dst[keep])), shape=(n, n)).tocsr()


def moves_to_nearest(next_image: np.ndarray, destinations: np.ndarray) -> np.ndarray:
    """float (N,) fewest benchmark moves from each image to any destination (inf if none)."""
    graph = move_graph(next_image)
    # Distances *to* the destinations: search from them over the reversed edges.
    d = shortest_path(graph.T.tocsr(), directed=True, unweighted=True, indices=np.asarray(destinations, dtype=np.int64))
    return np.min(np.atleast_2d(d), axis=0)


#: The file names of `benchmark_files`' dicts, AVD's.
FILE_NAMES = {"destinations": "destination_images.json", "initial_positions": "AOS_initial_positions.json", "shortest_path_lengths": "shortest_path_lengths.json"}


def closest_destination(start: int, dest: list[int], poses: np.ndarray, names: list[str]) -> int:
    """The destination whose camera centre is nearest the start's in x-y, to the millimetre (ties:
    image name), as `pipelines.avdb.success_set.closest_success_pose` reads it."""
    xy = poses[:, :2, 3]
    return min(dest, key=lambda g: (round(float(np.hypot(*(xy[g] - xy[start]))), 3), names[g]))


def benchmark_files(targets: tuple[Solid, ...], solid_indices: list[int], renderer: SceneRenderer, poses: np.ndarray, names: list[str], boxes: list[list[list[int]]], next_image: np.ndarray, rng: np.random.Generator) -> dict[str, Any]:
    """The three AVDB dicts (keys of `FILE_NAMES`), keyed by ``str(instance_id)``."""
    destinations: dict[str, list[str]] = {}
    initial: dict[str, list[str]] = {}
    lengths: dict[str, dict[str, list[int]]] = {}
    index = {n: i for i, n in enumerate(names)}
    for t, si in zip(targets, solid_indices):
        key = str(t.instance_id)
        dest = destinations_for(t, si, renderer, poses, names, boxes)
        destinations[key] = dest
        if not dest:
            initial[key], lengths[key] = [], {}
            continue
        goals = [index[n] for n in dest]
        d = moves_to_nearest(next_image, np.array(goals))
        sees = np.array([any(b[4] == t.instance_id for b in bs) for bs in boxes])
        pool = np.flatnonzero(np.isfinite(d) & ~sees)
        k = min(N_INITIAL_PER_TARGET, pool.size)
        initial[key] = sorted(names[i] for i in rng.choice(pool, size=k, replace=False)) if k else []
        lengths[key] = {}
        for s in initial[key]:
            i = index[s]
            closest = moves_to_nearest(next_image, np.array([closest_destination(i, goals, poses, names)]))[i]
            lengths[key][s] = [int(d[i]), int(closest) if np.isfinite(closest) else -1]
    return {"destinations": destinations, "initial_positions": initial, "shortest_path_lengths": lengths}
