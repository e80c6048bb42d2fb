"""A picture of one episode for people: the grid, the agent's trail, the target estimate and the
success set (``trajectory.png`` in the run directory). The same data is in run.rrd over time, in
the same colours (`pipelines.viz.palette`), and the legend names the grid classes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.atomic import atomic_path
from mapping.bundle import MapBundle
from pipelines.viz.palette import GRID_CLASSES, OVERLAY, grid_rgb, mpl_colour


def plot_episode(path: Path, bundle: MapBundle, trail_poses: list[int], success_poses: list[int],
                 target_xy_m: np.ndarray | None, title: str) -> None:
    """Write a PNG of the north-up grid with the trail (start ○, end ■), the poses of the target's
    success set (◆) and the docking estimate (★), atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = bundle.grid.spec
    (ox, oy), s, (rows, cols) = spec.origin_xy_m, spec.cell_size_m, spec.shape
    extent = (ox, ox + cols * s, oy, oy + rows * s)
    g = bundle.pose_graph
    fig, ax = plt.subplots(figsize=(8.6, 7 * rows / max(cols, 1) + 0.6))
    ax.imshow(grid_rgb(bundle.grid.labels), extent=extent, interpolation="nearest")
    for c in GRID_CLASSES:  # legend entries for the grid classes
        ax.plot([], [], "s", color=mpl_colour(c.colour), mec="0.3", ms=8, label=c.name)
    trail, agent = mpl_colour(OVERLAY["trail"]), mpl_colour(OVERLAY["agent"])
    xy = g.position_xy_m[trail_poses]
    ax.plot(xy[:, 0], xy[:, 1], "-", color=trail, lw=2, label="trail")
    ax.plot(*xy[0], "o", color=trail, ms=9, mfc="white", label="start")
    ax.plot(*xy[-1], "s", color=agent, ms=8, label="end")
    end_heading = g.heading_rad[trail_poses[-1]]
    ax.arrow(xy[-1, 0], xy[-1, 1], 0.3 * np.cos(end_heading), 0.3 * np.sin(end_heading), color=agent, width=0.02)
    if success_poses:
        d = g.position_xy_m[success_poses]
        ax.plot(d[:, 0], d[:, 1], "D", color=mpl_colour(OVERLAY["success_set"]), ms=6, mfc="none", label="success set")
    if target_xy_m is not None:
        ax.plot(target_xy_m[0], target_xy_m[1], "*", color=mpl_colour(OVERLAY["target_estimate"]), ms=16, label="target estimate")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.85)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
