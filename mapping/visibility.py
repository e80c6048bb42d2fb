"""The visibility cache L[pose, candidate]: which candidate cells each pose sees.

A cell is seen from a pose when its centre lies inside the camera's horizontal field of view,
within the range limits, and the 2-D segment from the camera to it crosses no OCCLUSION cell
other than the camera's own (see `mapping.line_of_sight`).
Stored as a boolean CSR matrix: row = pose index (`PoseGraph` order), column = index into
`candidate_cells` (flat row-major cell indices of the grid, ascending).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VisibilityCache:
    """Sparse boolean visibility matrix (n_poses × n_candidates), CSR.

    Attributes:
        candidate_cells: int64 (K,) flat grid index of each column.
        indptr: int64 (N+1,) CSR row pointers.
        indices: int32 (nnz,) column indices, ascending within each row.
    """

    candidate_cells: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray

    @property
    def n_poses(self) -> int:
        return int(self.indptr.shape[0] - 1)

    @property
    def n_candidates(self) -> int:
        return int(self.candidate_cells.shape[0])

    def seen_from(self, pose: int) -> np.ndarray:
        """Column indices (int32) of the candidates seen from `pose`."""
        return self.indices[self.indptr[pose] : self.indptr[pose + 1]]

    def to_scipy(self):
        """The matrix as a `scipy.sparse.csr_array` of bools."""
        from scipy.sparse import csr_array

        data = np.ones(self.indices.shape[0], dtype=bool)
        return csr_array((data, self.indices, self.indptr), shape=(self.n_poses, self.n_candidates))

    def poses_seeing(self) -> tuple[np.ndarray, np.ndarray]:
        """The transpose as CSR (indptr (K+1,), pose indices): which poses see each candidate."""
        csc = self.to_scipy().tocsc()
        csc.sort_indices()
        return csc.indptr.astype(np.int64), csc.indices.astype(np.int32)

    def column_of_cell(self, flat_cell: int) -> int:
        """Column of a flat grid cell, or -1 if the cell is not a candidate."""
        j = int(np.searchsorted(self.candidate_cells, flat_cell))
        return j if j < self.n_candidates and self.candidate_cells[j] == flat_cell else -1

    @staticmethod
    def from_dense(candidate_cells: np.ndarray, dense: np.ndarray) -> "VisibilityCache":
        """From a dense boolean (N, K) matrix (tests and small scenes)."""
        from scipy.sparse import csr_array

        m = csr_array(np.asarray(dense, dtype=bool))
        m.sort_indices()
        return VisibilityCache(np.asarray(candidate_cells, dtype=np.int64), m.indptr.astype(np.int64), m.indices.astype(np.int32))

    def save_npz(self, path: str) -> None:
        with open(path, "wb") as f:
            np.savez_compressed(f, candidate_cells=self.candidate_cells, indptr=self.indptr, indices=self.indices)

    @staticmethod
    def load_npz(path: str) -> "VisibilityCache":
        try:
            with np.load(path, allow_pickle=False) as z:
                vis = VisibilityCache(
                    np.asarray(z["candidate_cells"], dtype=np.int64),
                    np.asarray(z["indptr"], dtype=np.int64),
                    np.asarray(z["indices"], dtype=np.int32),
                )
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"{path}: not a visibility file ({exc})") from None
        if vis.indptr[-1] != vis.indices.shape[0] or (vis.indices.size and vis.indices.max() >= vis.n_candidates):
            raise ValueError(f"{path}: visibility CSR arrays are inconsistent")
        return vis
