"""Small scenes for the planner tests."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.posegraph import ACTION_NAMES, BLOCKED, PoseGraph
from mapping.visibility import VisibilityCache


def line_graph(n: int) -> PoseGraph:
    """n poses in a row facing +x: forward i -> i+1, backward i -> i-1, every other move blocked."""
    nxt = np.full((n, len(ACTION_NAMES)), BLOCKED, dtype=np.int32)
    fwd, bwd = ACTION_NAMES.index("forward"), ACTION_NAMES.index("backward")
    nxt[:-1, fwd] = np.arange(1, n)
    nxt[1:, bwd] = np.arange(n - 1)
    return PoseGraph(
        image_names=tuple(f"{i:06d}.jpg" for i in range(n)),
        position_xy_m=np.stack([np.arange(n) * 0.3, np.zeros(n)], axis=1),
        camera_z_m=np.ones(n),
        heading_rad=np.zeros(n),
        next_pose=nxt,
        position_id=np.arange(n, dtype=np.int32),
    )


@pytest.fixture
def corridor():
    """Three poses 0 -> 1 -> 2; pose 0 sees nothing, pose 1 sees cell 1, pose 2 sees cell 0."""
    graph = line_graph(3)
    dense = np.zeros((3, 2), dtype=bool)
    dense[1, 1] = True
    dense[2, 0] = True
    return graph, VisibilityCache.from_dense(np.array([10, 20]), dense)


@pytest.fixture(scope="session")
def small_scene():
    """A 5 × 4 lattice room (up to 240 poses) with one obstacle, from `tests.planning.lattice_scenes`."""
    from tests.planning.lattice_scenes import lattice_scene

    return lattice_scene(nx=5, ny=4, margin_m=0.45, n_obstacles=1, max_range_m=2.0, seed=3)
