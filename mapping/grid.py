"""The 2-D labelled grid of the POMP map: cell labels and the one conversion between grid and world.

Frames and units: the grid lies in the world frame's x-y plane (world +z is up, metres; see
`mapping.avd`). Cell ``(row, col)`` covers ``x in [ox + col*s, ox + (col+1)*s)`` and
``y in [oy + row*s, oy + (row+1)*s)`` where ``(ox, oy) = origin_xy_m`` and ``s = cell_size_m``:
rows grow along +y, columns along +x. Flat cell indices are row-major: ``row * cols + col``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class Label(IntEnum):
    """Cell labels as stored in ``grid.npz`` (uint8)."""

    EMPTY = 0
    """The agent may stand here (a viewpoint grown by the footprint): no object can be here."""
    OCCLUSION = 1
    """An obstacle cut by the horizontal z-band: blocks line of sight."""
    CANDIDATE = 2
    """Observed, not free, not blocking: the target may be here."""
    UNKNOWN = 255
    """Nothing observed it; never a candidate."""


LABEL_MEANINGS: dict[str, int] = {label.name: int(label.value) for label in Label}


@dataclass(frozen=True)
class GridSpec:
    """Geometry of a grid: where it sits in the world and how fine it is.

    Attributes:
        origin_xy_m: world (x, y) of the corner of cell (0, 0), metres.
        cell_size_m: edge length of a square cell, metres.
        shape: (rows, cols).
    """

    origin_xy_m: tuple[float, float]
    cell_size_m: float
    shape: tuple[int, int]

    @property
    def n_cells(self) -> int:
        return int(self.shape[0] * self.shape[1])

    def world_to_cell(self, xy_m: np.ndarray) -> np.ndarray:
        """World (..., 2) x-y in metres → integer (..., 2) (row, col); may lie outside the grid."""
        xy = np.asarray(xy_m, dtype=np.float64)
        col = np.floor((xy[..., 0] - self.origin_xy_m[0]) / self.cell_size_m)
        row = np.floor((xy[..., 1] - self.origin_xy_m[1]) / self.cell_size_m)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        """Integer (..., 2) (row, col) → world (..., 2) x-y of the cell centre, metres."""
        rc = np.asarray(rc, dtype=np.float64)
        x = self.origin_xy_m[0] + (rc[..., 1] + 0.5) * self.cell_size_m
        y = self.origin_xy_m[1] + (rc[..., 0] + 0.5) * self.cell_size_m
        return np.stack([x, y], axis=-1)

    def contains(self, rc: np.ndarray) -> np.ndarray:
        """Boolean (...,): whether each (row, col) lies inside the grid."""
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 0] < self.shape[0]) & (rc[..., 1] >= 0) & (rc[..., 1] < self.shape[1])

    def flat_index(self, rc: np.ndarray) -> np.ndarray:
        """(row, col) (..., 2) → row-major flat index (...,)."""
        rc = np.asarray(rc, dtype=np.int64)
        return rc[..., 0] * self.shape[1] + rc[..., 1]

    def unflatten(self, flat: np.ndarray) -> np.ndarray:
        """Row-major flat index (...,) → (row, col) (..., 2)."""
        flat = np.asarray(flat, dtype=np.int64)
        return np.stack([flat // self.shape[1], flat % self.shape[1]], axis=-1)

    @staticmethod
    def covering(min_xy_m: np.ndarray, max_xy_m: np.ndarray, cell_size_m: float, margin_cells: int = 2) -> "GridSpec":
        """The smallest grid of `cell_size_m` cells covering a world box, plus a margin of cells.

        The origin snaps to a multiple of the cell size so that grids of one scene built from
        different inputs line up cell for cell.
        """
        lo = np.floor(np.asarray(min_xy_m, dtype=np.float64) / cell_size_m) - margin_cells
        hi = np.ceil(np.asarray(max_xy_m, dtype=np.float64) / cell_size_m) + margin_cells
        cols, rows = (hi - lo).astype(int)
        return GridSpec((float(lo[0] * cell_size_m), float(lo[1] * cell_size_m)), float(cell_size_m), (int(rows), int(cols)))


@dataclass(frozen=True)
class LabelledGrid:
    """A grid and its labels.

    Attributes:
        spec: where the grid lies.
        labels: uint8 (rows, cols) of `Label` values.
    """

    spec: GridSpec
    labels: np.ndarray

    def __post_init__(self) -> None:
        if self.labels.shape != tuple(self.spec.shape) or self.labels.dtype != np.uint8:
            raise ValueError(
                f"labels must be uint8 of shape {self.spec.shape}, got {self.labels.dtype} {self.labels.shape}"
            )

    def cells_with(self, label: Label) -> np.ndarray:
        """Row-major flat indices (int64, ascending) of the cells with `label`."""
        return np.flatnonzero(self.labels.ravel() == np.uint8(label)).astype(np.int64)

    @property
    def candidate_cells(self) -> np.ndarray:
        """Flat indices of CANDIDATE cells, ascending: the column order of the visibility matrix."""
        return self.cells_with(Label.CANDIDATE)

    def save_npz(self, path: str) -> None:
        """Write ``labels``, ``origin_xy_m``, ``cell_size_m`` to an .npz (not atomic: callers rename)."""
        with open(path, "wb") as f:
            np.savez_compressed(
                f,
                labels=self.labels,
                origin_xy_m=np.asarray(self.spec.origin_xy_m, dtype=np.float64),
                cell_size_m=np.float64(self.spec.cell_size_m),
            )

    @staticmethod
    def load_npz(path: str) -> "LabelledGrid":
        """Read a grid written by `save_npz`; raises ValueError naming the file if a field is wrong."""
        try:
            with np.load(path, allow_pickle=False) as z:
                labels = np.asarray(z["labels"])
                origin = np.asarray(z["origin_xy_m"], dtype=np.float64)
                cell = float(z["cell_size_m"])
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"{path}: not a grid file ({exc})") from None
        if labels.ndim != 2 or labels.dtype != np.uint8 or origin.shape != (2,) or not cell > 0:
            raise ValueError(f"{path}: grid fields have wrong shapes or types")
        return LabelledGrid(GridSpec((float(origin[0]), float(origin[1])), cell, (int(labels.shape[0]), int(labels.shape[1]))), labels)
