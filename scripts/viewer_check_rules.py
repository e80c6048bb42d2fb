"""What the screenshots of `scripts/viewer_check.py` must show, per recording: where each view of
the default blueprint lies in the window, and the numpy checks on its pixels (no view blank, the
map view of run.rrd drawing the grid with the agent, trail and belief over it, the 3-D views
showing the trail or the pose graph, eval.rrd's lines, bars and a summary that fits).

The layouts mirror the `blueprint` functions of `pipelines.viz.rerun_build`, `rerun_run` and
`rerun_eval` (change both together); the colours come from `pipelines.viz.palette`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

#: The viewer's own rows at the top (menu bar) and bottom (collapsed time panel), and a view's
#: title bar, in CSS pixels (Rerun 0.41's web viewer at device scale 1).
TOP_BAR, TIME_BAR, TITLE_BAR = 36, 30, 28

#: The default layouts of pipelines/viz (keep in step with their `blueprint` functions): a layout
#: is a view's name, or (``H`` | ``V``, shares, children).
LAYOUTS = {
    "run": ("H", [3.0, 2.4, 1.6], ["map", ("V", [1, 1], ["camera", "3-D"]), ("V", [1, 1, 1], ["belief entropy", "action value", "planning time"])]),
    "build": ("H", [1.1, 1.0], ["3-D", ("V", [1, 1], [("H", [1, 1], ["grid", "visibility"]), ("H", [1, 1], ["colour", "depth"])])]),
    "eval": ("H", [0.8, 1.7], ["results", ("V", [1, 1], ["running SR", ("H", [1, 1, 1], ["SR bars", "APL bars", "ASPPL bars"])])]),
}
Box = tuple[int, int, int, int]


def sweep_layout(per_scene: bool) -> tuple:
    plots = ["SR vs ratio", "APL vs ratio"] + (["SR per scene", "APL per scene"] if per_scene else [])
    return ("H", [0.8, 1.7], ["results", ("V", [1, 1], [("H", [1] * len(plots), plots), ("H", [1, 1, 1], ["SR bars", "APL bars", "ASPPL bars"])])])


def panel_boxes(layout: Any, box: Box) -> dict[str, Box]:
    """Each view's content rectangle (x0, y0, x1, y1), its title bar and borders left out."""
    if isinstance(layout, str):
        x0, y0, x1, y1 = box
        return {layout: (x0 + 6, y0 + TITLE_BAR + 4, x1 - 6, y1 - 6)}
    kind, shares, children = layout
    x0, y0, x1, y1 = box
    total, edge, out = float(sum(shares)), 0.0, {}
    for share, child in zip(shares, children):
        a, edge = edge, edge + share / total
        sub = (round(x0 + a * (x1 - x0)), y0, round(x0 + edge * (x1 - x0)), y1) if kind == "H" else (x0, round(y0 + a * (y1 - y0)), x1, round(y0 + edge * (y1 - y0)))
        out.update(panel_boxes(child, sub))
    return out


def crop(rgb: np.ndarray, box: Box) -> np.ndarray:
    x0, y0, x1, y1 = box
    return rgb[y0:y1, x0:x1]


def near(rgb: np.ndarray, colour: tuple[int, int, int], tol: int = 24) -> np.ndarray:
    return np.max(np.abs(rgb.astype(np.int16) - np.int16(colour)), axis=-1) <= tol


def tinted(rgb: np.ndarray, colour: tuple[int, int, int], tol: int = 14) -> np.ndarray:
    """Pixels of `colour` drawn translucent over white (bar charts), at any opacity from 0.35."""
    hits = np.zeros(rgb.shape[:2], bool)
    for a in np.linspace(0.35, 1.0, 14):
        hits |= near(rgb, tuple(int(round(a * c + (1 - a) * 255)) for c in colour), tol)
    return hits


def is_blank(rgb: np.ndarray) -> bool:
    """Nearly one colour: under 0.3 % of the pixels differ from the commonest by more than 30."""
    flat = rgb.reshape(-1, 3)
    cols, counts = np.unique(flat[:: max(1, len(flat) // 20000)] // 8, axis=0, return_counts=True)
    common = cols[np.argmax(counts)].astype(np.int16) * 8 + 4
    return float(np.mean(np.max(np.abs(flat.astype(np.int16) - common), axis=-1) > 30)) < 0.003


def map_box(rgb: np.ndarray) -> Box | None:
    """The drawn grid inside a map view: the largest blob of grid-class colours (not the legend)."""
    import cv2

    from pipelines.viz.palette import GRID_CLASSES

    mask = np.zeros(rgb.shape[:2], np.uint8)
    for c in GRID_CLASSES:
        mask |= near(rgb, c.colour, 6).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
    if n < 2:
        return None
    i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h = (int(v) for v in stats[i, :4])
    return (x, y, x + w, y + h)


def count_line(name: str, n: int, at_least: int) -> tuple[bool, str]:
    return n >= at_least, f"{name}: {n} px (want >= {at_least})"


def grid_view_lines(view: np.ndarray, name: str, classes: str) -> tuple[np.ndarray | None, list[tuple[bool, str]]]:
    """The grid inside a map view (None if it draws none) and the lines checking that it does and
    that every known label class shows (`classes` prefixes their names)."""
    from pipelines.viz.palette import LABEL_COLOURS

    box = map_box(view)
    out = [(box is not None, f"{name} view draws the grid")]
    if box is None:
        return None, out
    g = crop(view, box)
    out += [count_line(f"{name} view, {classes}{lab.name.lower()}", int(near(g, LABEL_COLOURS[lab], 6).sum()), 100) for lab in LABEL_COLOURS
            if lab.name != "UNKNOWN"]
    return g, out


def check_run(shot: np.ndarray, boxes: dict[str, Box], methods: list[str]) -> list[tuple[bool, str]]:
    from pipelines.viz.palette import OVERLAY

    g, out = grid_view_lines(crop(shot, boxes["map"]), "map", "grid class ")
    if g is not None:
        out += [count_line(f"map view, {k} over the grid", int(near(g, OVERLAY[k], 30).sum()), 15) for k in ("agent", "trail")]
        g16 = g.astype(np.int16)
        orange = (g16[..., 0] >= 200) & (g16[..., 1] >= 100) & (g16[..., 1] <= 185) & (g16[..., 2] <= 150)
        out.append(count_line("map view, belief heat over the grid", int(orange.sum()), 4))
    out.append(count_line("3-D view, trail", int(near(crop(shot, boxes["3-D"]), OVERLAY["trail"], 40).sum()), 10))
    return out


def check_build(shot: np.ndarray, boxes: dict[str, Box], methods: list[str]) -> list[tuple[bool, str]]:
    from pipelines.viz.palette import OVERLAY

    three = crop(shot, boxes["3-D"])
    out = [count_line(f"3-D view, {k}", int(near(three, OVERLAY[k], 40).sum()), 20) for k in ("pose_graph_edges", "trajectory")]
    inner, lines = grid_view_lines(crop(shot, boxes["grid"]), "grid", "class ")
    out += lines
    if inner is not None:
        out.append(count_line("grid view, pose graph over the grid", int(near(inner, OVERLAY["pose_graph_edges"], 40).sum()), 50))
    v = crop(shot, boxes["visibility"]).astype(np.int16)
    yellow = (v[..., 0] >= 170) & (v[..., 1] >= 170) & (v[..., 2] <= 110)
    out.append(count_line("visibility view, well-seen (yellow) cells", int(yellow.sum()), 50))
    return out


#: Line plots of eval.rrd: view → the entity prefix of its per-method series.
LINE_PLOTS = {"running SR": "/episodes/success_rate/", "SR vs ratio": "/sweep/success_rate/", "APL vs ratio": "/sweep/apl/"}


def series(rrd: Path, entity: str) -> list[float]:
    """The values of the scalar series `entity` in file order."""
    from rerun.chunk import RrdReader

    out: list[float] = []
    for ch in RrdReader(str(rrd)).store().stream().filter(content=entity):
        rb = ch.to_record_batch()
        if ch.entity_path == entity and "Scalars:scalars" in rb.schema.names:
            out += [float(v[0]) for v in rb.column("Scalars:scalars").to_pylist()]
    return out


def check_lines(rrd: Path, shot: np.ndarray, boxes: dict[str, Box], methods: list[str]) -> list[tuple[bool, str]]:
    """Each method's line is drawn (more of its colour than its legend dot has), unless its values
    are another method's: then it lies under that line."""
    from pipelines.viz.palette import method_colour

    out = []
    for view, prefix in LINE_PLOTS.items():
        if view not in boxes:
            continue
        values = {m: series(rrd, prefix + m) for m in methods}
        drawn = {m: int(near(crop(shot, boxes[view]), method_colour(m, j), 30).sum()) for j, m in enumerate(methods)}
        for m, n in drawn.items():
            twin = next((o for o in methods if o != m and values[o] == values[m] and drawn[o] >= 150), None)
            if n < 150 and twin is not None:
                out.append((True, f"{view}, {m}'s line: under {twin}'s (same values)"))
            else:
                out.append(count_line(f"{view}, {m}'s line", n, 150))
    return out


def check_eval(shot: np.ndarray, boxes: dict[str, Box], methods: list[str]) -> list[tuple[bool, str]]:
    from pipelines.viz.palette import method_colour

    out = []
    for j, m in enumerate(methods):
        c = method_colour(m, j)
        out += [count_line(f"{k}, {m}'s bar", int(tinted(crop(shot, boxes[k]), c).sum()), 100) for k in ("SR bars", "APL bars", "ASPPL bars")]
    text = crop(shot, boxes["results"]).astype(np.int16)
    dark = text.max(axis=-1) < 110
    edge = dark[:, -8:]  # text cut off by the view's right edge would run into it; wrapped text stops short
    out.append(count_line("results view, text", int(dark.sum()), 500))
    out.append((int(edge.sum()) == 0, f"results view, the text fits the width ({int(edge.sum())} dark px at the right edge)"))
    return out


CHECKS: dict[str, Callable[[np.ndarray, dict[str, Box], list[str]], list[tuple[bool, str]]]] = {
    "run": check_run, "build": check_build, "eval": check_eval, "sweep": check_eval}


def recording_kind(rrd: Path) -> tuple[str, Any, list[str]]:
    """(kind, layout, methods) of a recording, from its application id and entity paths."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(rrd))
    app = reader.recordings()[0].application_id
    paths = [str(p) for p in reader.store().schema().entity_paths()]
    if app == "pomp-run":
        return "run", LAYOUTS["run"], []
    if app == "pomp-build-map":
        return "build", LAYOUTS["build"], []
    sweep = any(p.startswith("/sweep/") for p in paths)
    prefix = "/sweep/success_rate/" if sweep else "/episodes/success_rate/"
    methods = sorted({p[len(prefix):].split("/")[0] for p in paths if p.startswith(prefix)})
    if sweep:
        return "sweep", sweep_layout(any(p.startswith("/sweep_per_scene/") for p in paths)), methods
    return "eval", LAYOUTS["eval"], methods


def check_screenshot(rrd: Path, shot: np.ndarray) -> list[tuple[bool, str]]:
    """(passed, what) for every check of the screenshot `shot` of recording `rrd`."""
    kind, layout, methods = recording_kind(rrd)
    h, w = shot.shape[:2]
    boxes = panel_boxes(layout, (0, TOP_BAR, w, h - TIME_BAR))
    out = [(not is_blank(crop(shot, b)), f"view '{name}' is not blank") for name, b in boxes.items()]
    out += CHECKS[kind](shot, boxes, methods)
    return out + (check_lines(rrd, shot, boxes, methods) if kind in ("eval", "sweep") else [])
