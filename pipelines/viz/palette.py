"""The one table of names and colours that every recording and figure shares.

- `GRID_CLASSES`: the grid's classes (`mapping.grid.Label`), each with a display name, a colour
  and what it means. Rerun gets them as an `AnnotationContext` whose class ids are the label values
  (so a `SegmentationImage` of the label grid shows the names); matplotlib figures get `grid_rgb`.
- `method_colour` / `method_label`: each method's colour and label, as it registered them
  (`pipelines.episode.registry`); `SWEEP_KINDS`: the sweep kinds' axis labels.
- `OVERLAY`: the colours of what is drawn over the map (agent, trail, docking, belief), chosen
  apart from the grid's and from each other, so a person (and `scripts/viewer_check.py`) can tell
  them apart.

Nothing here imports Rerun at module level: figures use this module too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mapping.grid import Label

RGB = tuple[int, int, int]


@dataclass(frozen=True)
class GridClass:
    """One class of the labelled grid as people see it."""

    label: Label
    """The value stored in ``grid.npz`` (and the Rerun class id)."""
    name: str
    """Display name."""
    colour: RGB
    """Display colour, RGB 0-255."""
    meaning: str
    """One line for legends and tooltips."""


GRID_CLASSES: tuple[GridClass, ...] = (
    GridClass(Label.UNKNOWN, "unknown", (125, 125, 125), "never observed; never a candidate"),
    GridClass(Label.EMPTY, "empty", (242, 242, 242), "free space the agent may stand in"),
    GridClass(Label.OCCLUSION, "occlusion", (40, 40, 40), "an obstacle at camera height: blocks sight"),
    GridClass(Label.CANDIDATE, "candidate", (150, 190, 235), "observed, not free: the target may be here"),
)

#: Display colour of each label (RGB).
LABEL_COLOURS: dict[Label, RGB] = {c.label: c.colour for c in GRID_CLASSES}

#: Colours of the map overlays (RGB), shared by run.rrd, build.rrd and trajectory.png.
OVERLAY: dict[str, RGB] = {
    "agent": (30, 70, 255),
    "trail": (0, 175, 90),
    "target_estimate": (225, 0, 0),
    "destination": (170, 0, 210),
    "planned_path": (170, 0, 210),
    "belief": (255, 140, 0),
    "trajectory": (255, 160, 0),
    "pose_graph_edges": (0, 200, 120),
    "pose_graph_nodes": (0, 120, 255),
    "success_set": (170, 0, 210),
}

#: The axis label of each sweep kind (`pipelines.evaluation.config.SWEEPS`), in tables and figures.
SWEEP_KINDS = {"missing": "missing-detection ratio", "false-positive": "false-positive ratio"}


def method_colour(method: str, index: int) -> RGB:
    """The colour a method registered (`pipelines.episode.registry`); one that is not registered
    gets a spare colour by its position `index`."""
    from pipelines.episode.registry import colour

    return colour(method, index)


def method_label(method: str) -> str:
    """The display label a method registered; its name where it is not registered."""
    from pipelines.episode.registry import label

    return label(method)


def grid_rgb(labels: np.ndarray) -> np.ndarray:
    """uint8 (rows, cols, 3) picture of a (rows, cols) label array, north up (row 0 at the bottom)."""
    labels = np.asarray(labels)
    rgb = np.zeros(labels.shape + (3,), dtype=np.uint8)
    for c in GRID_CLASSES:
        rgb[labels == np.uint8(c.label)] = c.colour
    return rgb[::-1]


def belief_rgba(heat: np.ndarray) -> np.ndarray:
    """uint8 (rows, cols, 4) translucent heat layer of `heat` (values in [0, 1], north up
    already): one hue (`OVERLAY["belief"]`), opacity growing with the value, 0 where it is 0."""
    heat = np.clip(np.asarray(heat, dtype=np.float32), 0.0, 1.0)
    rgba = np.zeros(heat.shape + (4,), dtype=np.uint8)
    rgba[..., :3] = OVERLAY["belief"]
    rgba[..., 3] = np.where(heat > 0, 50 + 180 * np.sqrt(heat), 0).astype(np.uint8)
    return rgba


def annotation_context() -> Any:
    """`rr.AnnotationContext` of the grid classes: class id = label value, with name and colour."""
    import rerun as rr

    return rr.AnnotationContext([rr.AnnotationInfo(id=int(c.label), label=c.name, color=c.colour) for c in GRID_CLASSES])


def mpl_colour(rgb: RGB) -> tuple[float, float, float]:
    """An RGB 0-255 colour as matplotlib's 0-1 triple."""
    return (rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0)
