"""Triangle meshes of a synthetic layout's solids (internal world frame, z-up, metres)."""

from __future__ import annotations

import numpy as np
import trimesh

from mapping.synthetic.layout import Layout, Solid

#: Facets of a cylinder's side.
CYLINDER_SECTIONS = 24


def solid_mesh(solid: Solid) -> trimesh.Trimesh:
    """The closed, outward-facing triangle mesh of one solid."""
    lo, hi = np.asarray(solid.min_xyz_m, dtype=np.float64), np.asarray(solid.max_xyz_m, dtype=np.float64)
    if solid.shape == "box":
        return trimesh.creation.box(bounds=np.stack([lo, hi]))
    if solid.shape == "cylinder":
        radius = float(min(hi[0] - lo[0], hi[1] - lo[1]) / 2.0)
        mesh = trimesh.creation.cylinder(radius=radius, height=float(hi[2] - lo[2]), sections=CYLINDER_SECTIONS)
        mesh.apply_translation((lo + hi) / 2.0)
        return mesh
    raise ValueError(f"solid {solid.name!r} has unknown shape {solid.shape!r}")


def scene_mesh(layout: Layout) -> trimesh.Trimesh:
    """All solids as one mesh, with per-face colours (uint8 RGBA) from the solids' base colours."""
    parts = []
    for s in layout.solids:
        m = solid_mesh(s)
        rgba = np.append(np.round(np.asarray(s.colour_rgb) * 255.0), 255).astype(np.uint8)
        m.visual.face_colors = np.tile(rgba, (len(m.faces), 1))
        parts.append(m)
    return trimesh.util.concatenate(parts)
