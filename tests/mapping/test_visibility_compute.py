"""Visibility computation against a brute-force reference and cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapping.grid import GridSpec, Label, LabelledGrid
from mapping.line_of_sight import compute_visibility


def _segment_enters_open_square(p: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Liang-Barsky: does the segment p->q pass through the open box (lo, hi)?"""
    t0, t1 = 0.0, 1.0
    d = q - p
    for axis in range(2):
        if abs(d[axis]) < 1e-15:
            if not (lo[axis] < p[axis] < hi[axis]):
                return False
            continue
        a = (lo[axis] - p[axis]) / d[axis]
        b = (hi[axis] - p[axis]) / d[axis]
        a, b = min(a, b), max(a, b)
        t0, t1 = max(t0, a), min(t1, b)
    return t1 - t0 > 1e-12


def brute_force(grid: LabelledGrid, pos: np.ndarray, heading: np.ndarray, hfov: float, rng: tuple[float, float]) -> np.ndarray:
    spec = grid.spec
    s = spec.cell_size_m
    cand = grid.candidate_cells
    centres = spec.cell_to_world(spec.unflatten(cand))
    occ_rc = spec.unflatten(grid.cells_with(Label.OCCLUSION))
    out = np.zeros((len(pos), len(cand)), dtype=bool)
    for i, (p, h) in enumerate(zip(pos, heading)):
        own = spec.world_to_cell(p)
        for j, c in enumerate(centres):
            d = c - p
            dist = float(np.hypot(*d))
            if not (rng[0] <= dist <= rng[1]):
                continue
            ang = (math.atan2(d[1], d[0]) - h + math.pi) % (2 * math.pi) - math.pi
            if abs(ang) > hfov / 2:
                continue
            ok = True
            for rc in occ_rc:
                if rc[0] == own[0] and rc[1] == own[1]:
                    continue
                lo = np.array([spec.origin_xy_m[0] + rc[1] * s, spec.origin_xy_m[1] + rc[0] * s])
                if _segment_enters_open_square(p, c, lo, lo + s):
                    ok = False
                    break
            out[i, j] = ok
    return out


def _random_case(seed: int, shape=(14, 17), n_pos=4):
    rng = np.random.default_rng(seed)
    labels = rng.choice(np.array([0, 1, 2, 2, 2, 255], dtype=np.uint8), size=shape)
    spec = GridSpec((-0.7, 0.3), 0.1, shape)
    grid = LabelledGrid(spec, labels)
    lo = np.array(spec.origin_xy_m)
    hi = lo + np.array([shape[1], shape[0]]) * 0.1
    positions = rng.uniform(lo + 0.05, hi - 0.05, size=(n_pos, 2))
    # 12 headings per position, like AVD.
    pos = np.repeat(positions, 12, axis=0)
    heading = np.tile(np.arange(12) * (2 * math.pi / 12) - math.pi + 0.01, n_pos)
    return grid, pos, heading


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_matches_brute_force_on_random_grids(seed: int) -> None:
    grid, pos, heading = _random_case(seed)
    hfov, rng = math.radians(84), (0.15, 1.2)
    got = compute_visibility(grid, pos, heading, hfov, rng, device="cpu").to_scipy().toarray()
    want = brute_force(grid, pos, heading, hfov, rng)
    assert got.shape == want.shape
    assert (got != want).sum() == 0


def test_small_chunks_give_the_same_answer() -> None:
    grid, pos, heading = _random_case(7, shape=(20, 20), n_pos=6)
    hfov, rng = math.radians(70), (0.0, 1.5)
    big = compute_visibility(grid, pos, heading, hfov, rng, device="cpu")
    small = compute_visibility(grid, pos, heading, hfov, rng, device="cpu", chunk_elements=1024)
    np.testing.assert_array_equal(big.indptr, small.indptr)
    np.testing.assert_array_equal(big.indices, small.indices)


def test_chunks_smaller_than_one_position_give_the_same_answer() -> None:
    # ~800 candidates: one position's (1, K, 2) range offsets already exceed 1024 elements, so every
    # range block and every trace holds a single position.
    grid, pos, heading = _random_case(11, shape=(40, 40), n_pos=3)
    hfov, rng = math.radians(70), (0.0, 2.0)
    assert 2 * grid.candidate_cells.size > 1024
    big = compute_visibility(grid, pos, heading, hfov, rng, device="cpu")
    small = compute_visibility(grid, pos, heading, hfov, rng, device="cpu", chunk_elements=1024)
    np.testing.assert_array_equal(big.indptr, small.indptr)
    np.testing.assert_array_equal(big.indices, small.indices)


def _open_room(shape=(11, 11)) -> LabelledGrid:
    labels = np.full(shape, np.uint8(Label.CANDIDATE))
    return LabelledGrid(GridSpec((0.0, 0.0), 0.1, shape), labels)


def test_field_of_view_and_range_known_answers() -> None:
    grid = _open_room()
    spec = grid.spec
    pos = np.array([[0.55, 0.55]])  # centre of cell (5, 5)
    vis = compute_visibility(grid, pos, np.array([0.0]), math.radians(90), (0.15, 0.35), device="cpu")
    seen = {tuple(rc) for rc in spec.unflatten(grid.candidate_cells[vis.seen_from(0)])}
    # Facing +x with a 90 degree FOV and range [0.15, 0.35] m: cells ahead within the cone.
    expect = set()
    for r in range(11):
        for c in range(11):
            d = spec.cell_to_world(np.array([r, c])) - pos[0]
            dist = np.hypot(*d)
            if 0.15 <= dist <= 0.35 and abs(math.atan2(d[1], d[0])) <= math.pi / 4 + 1e-9:
                expect.add((r, c))
    assert seen == expect
    assert (5, 7) in seen and (5, 3) not in seen and (5, 5) not in seen


def test_a_wall_blocks_what_lies_behind_it() -> None:
    labels = np.full((5, 12), np.uint8(Label.CANDIDATE))
    labels[:, 6] = Label.OCCLUSION
    grid = LabelledGrid(GridSpec((0.0, 0.0), 0.1, (5, 12)), labels)
    vis = compute_visibility(grid, np.array([[0.15, 0.25]]), np.array([0.0]), math.radians(120), (0.0, 5.0), device="cpu")
    seen_cols = {int(c) for c in grid.spec.unflatten(grid.candidate_cells[vis.seen_from(0)])[:, 1]}
    assert seen_cols and max(seen_cols) <= 5


def test_occlusion_in_the_cameras_own_cell_is_ignored() -> None:
    labels = np.full((3, 8), np.uint8(Label.CANDIDATE))
    labels[1, 1] = Label.OCCLUSION
    grid = LabelledGrid(GridSpec((0.0, 0.0), 0.1, (3, 8)), labels)
    vis = compute_visibility(grid, np.array([[0.15, 0.15]]), np.array([0.0]), math.radians(60), (0.0, 1.0), device="cpu")
    assert grid.spec.flat_index(np.array([1, 6])) in set(grid.candidate_cells[vis.seen_from(0)])


def test_no_candidates_gives_empty_rows() -> None:
    grid = LabelledGrid(GridSpec((0.0, 0.0), 0.1, (3, 3)), np.zeros((3, 3), np.uint8))
    vis = compute_visibility(grid, np.zeros((5, 2)), np.zeros(5), 1.0, (0.0, 1.0), device="cpu")
    assert vis.n_poses == 5 and vis.n_candidates == 0 and vis.indices.size == 0


def test_position_ids_share_one_trace_with_the_same_answer_for_coincident_centres() -> None:
    grid, pos, heading = _random_case(11, shape=(16, 16), n_pos=5)
    pid = np.repeat(np.arange(5), 12)
    hfov, rng = math.radians(84), (0.1, 1.4)
    a = compute_visibility(grid, pos, heading, hfov, rng, device="cpu")
    b = compute_visibility(grid, pos, heading, hfov, rng, device="cpu", position_id=pid)
    np.testing.assert_array_equal(a.indptr, b.indptr)
    np.testing.assert_array_equal(a.indices, b.indices)
