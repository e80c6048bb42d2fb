"""eval.rrd: the evaluation's recording for people (no stage reads it back).

- ``summary``: the results as Markdown narrow enough for the default window: one small table per
  scene (method, SR, APL, ASPPL (std)), then the mean over scenes when there are several.
- ``SR/<method label>``, ``APL/<method label>``, ``ASPPL/<method label>``: `rr.BarChart`, one bar
  per scene (scenes in the report's order, x = scene index; methods side by side), one entity per
  method: a bar chart's legend shows the entity path, so it reads "/SR/POMP" (spaces in a label
  become "-": the legend would show them escaped); colours from
  `pipelines.viz.palette`. With a sweep they show the first ratio, as ``summary`` does.
- ``episodes/success_rate/<method>``: the method's running success rate on the ``episode``
  timeline, which counts that method's own episodes (1, 2, …; episodes.csv order), so the methods
  overlay in one plot. Not logged for a sweep, whose episodes mix detector ratios.
- with a sweep: ``sweep/<metric>/<method>`` (`rr.Scalars`, the mean over scenes) on the ``ratio``
  timeline, a sequence in percent (0, 20, …, 80), and with several scenes
  ``sweep_per_scene/<metric>/<method>/<scene>``; a sweep over several kinds puts each kind's under
  ``sweep/<kind>/…`` and ``sweep_per_scene/<kind>/…``.

The default blueprint shows all of them; its time panel selects the timeline the plots use.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from pipelines.viz.palette import SWEEP_KINDS, method_colour, method_label
from pipelines.viz.rrd_file import RrdWriter

#: Bar-chart metrics: entity name → (results key, view title).
BARS = {"SR": ("sr", "SR"), "APL": ("apl", "APL (moves)"), "ASPPL": ("asppl", "ASPPL")}
SWEEP = {"success_rate": ("sr", "SR"), "apl": ("apl", "APL (moves)")}
BAR_WIDTH = 0.8


def _label(m: str) -> str:
    return method_label(m)


def _fmt(x: float | None, nd: int) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def _table(title: str, entries: dict[str, Any], methods: Sequence[str]) -> list[str]:
    lines = [f"**{title}**", "", "| method | SR | APL | ASPPL (std) |", "|---|--:|--:|--:|"]
    for m in methods:
        e = entries[m]
        lines.append(f"| {_label(m)} | {_fmt(e['sr'], 2)} | {_fmt(e['apl'], 1)} | {_fmt(e['asppl'], 2)} ({_fmt(e['asppl_std'], 2)}) |")
    return lines + [""]


def summary_markdown(block: dict[str, Any], methods: Sequence[str], note: str = "") -> str:
    """The results `block` as narrow Markdown tables: one per scene, then the mean over scenes."""
    lines = [f"## Results{note}", ""]
    for s, entry in block["scenes"].items():
        counts = [entry["methods"][m]["n_episodes"] for m in methods]
        n = f"{counts[0]} episodes per method" if len(set(counts)) == 1 else "episodes " + ", ".join(f"{_label(m)} {c}" for m, c in zip(methods, counts))
        lines += _table(f"{s} ({entry['difficulty']}), {n}", entry["methods"], methods)
    if len(block["scenes"]) > 1 and "mean" in block:
        lines += _table("Mean over scenes (unweighted)", block["mean"], methods)
    lines += ["SR: success rate. APL: average path length (moves) over successes. "
              "ASPPL: mean over successes of shortest / actual path length (std)."]
    return "\n".join(lines) + "\n"


def _kinds(sweep: Sequence[dict[str, Any]] | None) -> list[str]:
    """The sweep's kinds in row order; [] without a sweep."""
    return list(dict.fromkeys(r["kind"] for r in sweep or ()))


def _sweep_root(base: str, kind: str, kinds: Sequence[str]) -> str:
    """``base`` for a one-kind sweep, ``base/<kind>`` when the recording holds several."""
    return base if len(kinds) == 1 else f"{base}/{kind}"


def _blueprint(scenes: Sequence[str], kinds: Sequence[str]) -> rrb.Blueprint:
    x = ", ".join(f"{i}: {s}" for i, s in enumerate(scenes))
    bars = [rrb.BarChartView(origin=k, name=f"{title} per scene ({x})") for k, (_, title) in BARS.items()]
    if kinds:
        plots: list[Any] = []
        for kind in kinds:
            what = "ratio" if len(kinds) == 1 else SWEEP_KINDS.get(kind, kind)
            plots += [rrb.TimeSeriesView(origin=f"{_sweep_root('sweep', kind, kinds)}/{k}", name=f"{title} vs {what} (%)") for k, (_, title) in SWEEP.items()]
            if len(scenes) > 1:
                plots += [rrb.TimeSeriesView(origin=f"{_sweep_root('sweep_per_scene', kind, kinds)}/{k}", name=f"{title} vs {what} (%), per scene")
                          for k, (_, title) in SWEEP.items()]
        top: Any = rrb.Horizontal(*plots) if len(kinds) == 1 else rrb.Grid(*plots)
        timeline = "ratio"
    else:
        top = rrb.TimeSeriesView(origin="episodes/success_rate", name="running SR over each method's episodes",
                                 axis_y=rrb.ScalarAxis(range=(0.0, 1.05)))
        timeline = "episode"
    return rrb.Blueprint(
        rrb.Horizontal(rrb.TextDocumentView(origin="summary", name="results"), rrb.Vertical(top, rrb.Horizontal(*bars)), column_shares=[0.8, 1.7]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"), rrb.TimePanel(state="collapsed", timeline=timeline),
    )


def _log_bars(rec: Any, block: dict[str, Any], methods: Sequence[str]) -> None:
    scenes = list(block["scenes"])
    width = BAR_WIDTH / max(len(methods), 1)
    for k, (key, _) in BARS.items():
        for j, m in enumerate(methods):
            values = [block["scenes"][s]["methods"][m][key] or 0.0 for s in scenes]
            x = [i - BAR_WIDTH / 2 + width * (j + 0.5) for i in range(len(scenes))]
            part = _label(m).replace(" ", "-")  # the legend shows a space escaped
            rec.log([k, part], rr.BarChart(values, abscissa=x, widths=[width] * len(scenes), color=method_colour(m, j)), static=True)


def _log_running_sr(rec: Any, methods: Sequence[str], rows: Sequence[dict[str, Any]]) -> None:
    for j, m in enumerate(methods):
        rec.log(f"episodes/success_rate/{m}", rr.SeriesLines(names=_label(m), colors=method_colour(m, j), widths=2.0), static=True)
    counts = {m: [0, 0] for m in methods}
    for r in rows:
        m = r["method"]
        if m not in counts:
            continue
        counts[m][0] += int(r["success"])
        counts[m][1] += 1
        rec.set_time("episode", sequence=counts[m][1])
        rec.log(f"episodes/success_rate/{m}", rr.Scalars(counts[m][0] / counts[m][1]))


def _log_sweep(rec: Any, methods: Sequence[str], sweep: Sequence[dict[str, Any]], several_scenes: bool) -> None:
    kinds = _kinds(sweep)
    for kind in kinds:
        for k in SWEEP:
            for j, m in enumerate(methods):
                rec.log(f"{_sweep_root('sweep', kind, kinds)}/{k}/{m}", rr.SeriesLines(names=_label(m), colors=method_colour(m, j), widths=2.0), static=True)
    for r in sweep:
        per_scene = r["scene"] != "mean"
        if per_scene and not several_scenes:
            continue
        rec.set_time("ratio", sequence=int(round(float(r["ratio"]) * 100)))
        for k, (key, _) in SWEEP.items():
            if r[key] is not None:
                root = _sweep_root("sweep_per_scene" if per_scene else "sweep", r["kind"], kinds)
                path = f"{root}/{k}/{r['method']}/{r['scene']}" if per_scene else f"{root}/{k}/{r['method']}"
                rec.log(path, rr.Scalars(float(r[key])))


def write_eval_rrd(path: Path, block: dict[str, Any], methods: Sequence[str], rows: Sequence[dict[str, Any]], sweep: Sequence[dict[str, Any]] | None = None, recording_id: str | None = None) -> Path:
    """Write eval.rrd from the report's results `block`, the episode `rows` and the `sweep` rows."""
    scenes = list(block["scenes"])
    recording = RrdWriter("pomp_eval", recording_id, _blueprint(scenes, _kinds(sweep)))
    rec = recording.rec
    note = f" at {SWEEP_KINDS.get(sweep[0]['kind'], sweep[0]['kind'])} {min(float(r['ratio']) for r in sweep):g}" if sweep else ""
    rec.log("summary", rr.TextDocument(summary_markdown(block, methods, note), media_type=rr.MediaType.MARKDOWN), static=True)
    _log_bars(rec, block, methods)
    if sweep:
        _log_sweep(rec, methods, sweep, len(scenes) > 1)
    else:
        _log_running_sr(rec, methods, rows)
    recording.write(path)
    return path
