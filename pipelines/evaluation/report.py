"""The evaluation report: the AVD benchmark's metrics (`pipelines.avdb.metrics`) per scene and
method in ``results.json``, the paper's Table 1 as Markdown (``table.md``), the robustness sweep
(the paper's Figure 4) as ``sweep.csv`` and ``sweep.png``, and ``eval.rrd``.

Everything here reads rows (dicts as in episodes.csv) and writes files; nothing runs episodes.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.atomic import atomic_path, atomic_write_json, atomic_write_text
from pipelines.avdb.metrics import mean_over_scenes, summarise_rows
from pipelines.evaluation.config import Experiment
from pipelines.episode.detectors.noisy import NOISE_MODEL_DEFINITIONS, NOISE_MODELS
from pipelines.evaluation.plan import PlannedEpisode, in_sweep, sweep_kinds, sweep_noise_model
from pipelines.evaluation.protocols import DIFFICULTY_ORDER
from pipelines.viz.palette import SWEEP_KINDS, method_label

METRIC_KEYS = ("sr", "apl", "asppl", "asppl_std", "asppl_closest", "n_episodes", "n_success")
CRITERION_LABELS = {"avdb": "success: avdb (final image in AVD's success set)", "eat": "success: eat (EAT's rule: final proposed box IoU > 0.3)"}


@dataclass(frozen=True)
class SceneColumn:
    """A scene as a column of the table: its name and difficulty label."""

    scene: str
    difficulty: str


def ordered_scenes(scenes: Iterable[SceneColumn]) -> list[SceneColumn]:
    """Easy, medium, hard (the paper's order), then other labels, each by name."""
    rank = {d: i for i, d in enumerate(DIFFICULTY_ORDER)}
    return sorted(set(scenes), key=lambda s: (rank.get(s.difficulty, len(rank)), s.difficulty, s.scene))


def results_block(rows: Sequence[dict[str, Any]], scenes: Sequence[SceneColumn], methods: Sequence[str], criterion: str = "avdb",
                  sources: dict[str, dict[str, str]] | None = None) -> dict[str, Any]:
    """``{"scenes": {scene: {"difficulty", "sources", "methods": {method: metrics}}}, "mean": {method: metrics}}``
    under the success `criterion`; `sources`: per scene, where its success set, starts and
    shortest paths came from."""
    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault((r["scene"], r["method"]), []).append(r)
    block: dict[str, Any] = {"scenes": {}, "mean": {}}
    for sc in ordered_scenes(scenes):
        entry: dict[str, Any] = {"difficulty": sc.difficulty}
        if sources is not None:
            entry["sources"] = sources.get(sc.scene, {})
        entry["methods"] = {m: summarise_rows(by.get((sc.scene, m), []), criterion) for m in methods}
        block["scenes"][sc.scene] = entry
    for m in methods:
        per = [block["scenes"][s]["methods"][m] for s in block["scenes"] if block["scenes"][s]["methods"][m]["n_episodes"]]
        block["mean"][m] = mean_over_scenes(per)
    return block


def _fmt(x: float | None, nd: int) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def table_markdown(block: dict[str, Any], methods: Sequence[str], title: str | None = None) -> str:
    """The layout of the paper's Table 1: per scene (easy, medium, hard, …) SR, APL, ASPPL (std), then Avg."""
    scenes = list(block["scenes"])
    head = ["Method"]
    for s in scenes:
        head += [f"{s} ({block['scenes'][s]['difficulty']}) SR", "APL", "ASPPL (std)"]
    head += ["Avg. SR", "APL", "ASPPL (std)"]
    lines = []
    if title:
        lines += [f"### {title}", ""]
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + [":-:"] * (len(head) - 1)) + "|"]
    for m in methods:
        cells = [method_label(m)]
        for entry in [block["scenes"][s]["methods"][m] for s in scenes] + [block["mean"][m]]:
            cells += [_fmt(entry["sr"], 2), _fmt(entry["apl"], 1), f"{_fmt(entry['asppl'], 2)} ({_fmt(entry['asppl_std'], 2)})"]
        lines.append("| " + " | ".join(cells) + " |")
    counts = ", ".join(f"{s}: {block['scenes'][s]['methods'][methods[0]]['n_episodes']}" for s in scenes) if methods else ""
    lines += ["", f"Episodes per method — {counts}. SR: success rate; APL: average path length (moves) over successes; "
              "ASPPL: mean over successes of shortest / actual path length (std). Avg.: unweighted mean over scenes."]
    return "\n".join(lines) + "\n"


SWEEP_COLUMNS = ("kind", "noise_model", "ratio", "method", "scene", "difficulty", *METRIC_KEYS)


def sweep_rows(kind: str, by_ratio: Sequence[tuple[float, dict[str, Any]]], methods: Sequence[str],
               noise_model: str = NOISE_MODELS[0]) -> list[dict[str, Any]]:  # fmt: skip
    """Flat rows of sweep.csv: per ratio and method, each scene and ``mean`` over scenes; every row
    names the sweep's `noise_model` (`pipelines.episode.detectors.NOISE_MODELS`)."""
    out = []
    for ratio, block in by_ratio:
        for m in methods:
            head = {"kind": kind, "noise_model": noise_model, "ratio": ratio, "method": m}
            for s, entry in block["scenes"].items():
                out.append({**head, "scene": s, "difficulty": entry["difficulty"], **{k: entry["methods"][m][k] for k in METRIC_KEYS}})
            out.append({**head, "scene": "mean", "difficulty": "", **{k: block["mean"][m][k] for k in METRIC_KEYS}})
    return out


def sweep_block(kind: str, detector: str, blocks: Sequence[tuple[float, dict[str, Any]]]) -> dict[str, Any]:
    """results.json's ``sweep``: the kind, the noise model and its definition, the ratios and the
    results per ratio."""
    model = sweep_noise_model(detector)
    return {"kind": kind, "noise_model": model, "definition": NOISE_MODEL_DEFINITIONS[model][kind],
            "ratios": [r for r, _ in blocks], "results": [{"ratio": r, **b} for r, b in blocks]}


def sweep_csv_text(rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SWEEP_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if r[k] is None else r[k] for k in SWEEP_COLUMNS})
    return buf.getvalue()


def sources_markdown(block: dict[str, Any]) -> str:
    """One line per scene: where its success set, starts and shortest path lengths came from."""
    lines = []
    for scene, entry in block["scenes"].items():
        src = entry.get("sources") or {}
        if src:
            lines.append(f"- {scene}: success set from {src.get('success_set')}; starts from {src.get('starts')}; "
                         f"shortest path lengths from {src.get('shortest_path_lengths')}.")
    return ("\nSources:\n" + "\n".join(lines) + "\n") if lines else ""


def sweep_points(plan: Sequence[PlannedEpisode], kinds: Sequence[str]) -> list[tuple[str, float]]:
    """The (kind, ratio) points of a sweep over `kinds`, in report order (each kind's ratios rising)."""
    ratios = sorted({p.ratio for p in plan if p.ratio is not None})
    return [(k, r) for k in kinds for r in ratios if any(in_sweep(p, k, r) for p in plan)]


def write_aos_files(out: Path, plan: Sequence[PlannedEpisode], rows: Sequence[dict[str, str]], methods: Sequence[str],
                    instance_id: dict[tuple[str, str], int], kinds: Sequence[str] = ()) -> tuple[dict[str, Path], list[str]]:
    """``aos/<method>.json`` in AVD's model-output format (`pipelines.avdb.aos`); with a sweep
    ``aos/<method>-<ratio>.json`` per ratio, or ``aos/<method>-<kind>-<ratio>.json`` when it sweeps
    several `kinds`. A method whose paths AVD's format cannot hold is skipped and named in the
    returned notes."""
    from common.errors import DataError
    from pipelines.avdb.aos import aos_paths

    (out / "aos").mkdir(exist_ok=True)
    files, notes = {}, []
    points: list[tuple[str | None, float | None]] = [(None, None)]
    if kinds:
        points = list(sweep_points(plan, kinds))
    for m in methods:
        for kind, ratio in points:
            name = m if kind is None else f"{m}-{ratio:g}" if len(kinds) == 1 else f"{m}-{kind}-{ratio:g}"
            sel = [row for p, row in zip(plan, rows) if p.spec.method == m and (kind is None or in_sweep(p, kind, ratio or 0.0))]
            try:
                data = aos_paths(sel, instance_id)
            except DataError as exc:
                notes.append(f"aos/{name}.json not written: {exc}")
                (out / "aos" / f"{name}.json").unlink(missing_ok=True)  # an earlier run's would contradict the note
                continue
            atomic_write_json(out / "aos" / f"{name}.json", data, sort_keys=True)
            files[f"aos_{name}"] = out / "aos" / f"{name}.json"
    return files, notes


@dataclass(frozen=True)
class ReportContext:
    """What the report needs beyond the rows: per scene, the sources of its benchmark data, and the
    instance id each (scene, target) is written under in the AOS files."""

    sources: dict[str, dict[str, str]]
    instance_id: dict[tuple[str, str], int]


def write_report(out: Path, experiment: Experiment, plan: Sequence[PlannedEpisode], rows: Sequence[dict[str, str]],
                 context: ReportContext, rrd: bool = True) -> tuple[dict[str, Any], dict[str, Path]]:
    """results.json, table.md, aos/, with a sweep sweep.csv and sweep.png, and eval.rrd. `rows` align with `plan`.

    With a sweep, results.json's top-level results are the first sweep point's (ratio 0: no noise)
    and its ``sweep`` holds every ratio (`sweep_block`); a sweep over several kinds makes ``sweep``
    a list of such blocks, one per kind."""
    e = experiment
    kinds = sweep_kinds(e.sweep)
    scenes = [SceneColumn(p.scene, p.difficulty) for p in plan]
    by_kind: dict[str, list[tuple[float, dict[str, Any]]]] = {}  # per kind, its (ratio, results block)s
    for k, r in sweep_points(plan, kinds):
        sel = [row for p, row in zip(plan, rows) if in_sweep(p, k, r)]
        by_kind.setdefault(k, []).append((r, results_block(sel, scenes, e.methods, e.success, context.sources)))
    first = next(iter(by_kind.values()))[0] if by_kind else None
    main = first[1] if first else results_block(rows, scenes, e.methods, e.success, context.sources)
    files, notes = write_aos_files(out, plan, rows, e.methods, context.instance_id, kinds)
    results: dict[str, Any] = {
        "protocol": e.protocol, "detector": e.detector, "seed": e.seed, "methods": list(e.methods), "episodes_per_scene": e.episodes,
        "success_criterion": e.success,
        "metrics": "sr, apl (moves), asppl, asppl_std (population std), asppl_closest (AVD's closest-destination variant); mean: unweighted over scenes",
        **main,
    }
    if notes:
        results["notes"] = notes
    if first:
        results["detector"] = f"{e.detector} with {e.sweep} ratio {first[0]:g}"
        per_kind = [sweep_block(k, e.detector, points) for k, points in by_kind.items()]
        results["sweep"] = per_kind[0] if len(per_kind) == 1 else per_kind
    atomic_write_json(out / "results.json", results)
    files["results"] = out / "results.json"
    label = CRITERION_LABELS[e.success]
    if by_kind:
        table = "\n".join(table_markdown(b, e.methods, f"{SWEEP_KINDS[k]} {r:g}, {label}") for k, points in by_kind.items() for r, b in points)
    else:
        table = table_markdown(main, e.methods, f"{e.protocol} protocol, detector {e.detector}, {label}")
    atomic_write_text(out / "table.md", table + sources_markdown(main))
    files["table"] = out / "table.md"
    files.update(_write_sweep_and_rrd(out, e, by_kind, main, rows, rrd))
    return results, files


def _write_sweep_and_rrd(out: Path, e: Experiment, by_kind: dict[str, list[tuple[float, dict[str, Any]]]], main: dict[str, Any],
                         rows: Sequence[dict[str, str]], rrd: bool) -> dict[str, Path]:
    files: dict[str, Path] = {}
    srows = None
    if by_kind:
        model = sweep_noise_model(e.detector)
        srows = [row for k, points in by_kind.items() for row in sweep_rows(k, points, e.methods, model)]
        atomic_write_text(out / "sweep.csv", sweep_csv_text(srows))
        from pipelines.viz.sweep_plot import plot_sweep

        plot_sweep(out / "sweep.png", srows, [m for m in e.methods if m != "random"] or list(e.methods), model)
        files["sweep_csv"] = out / "sweep.csv"
        files["sweep_png"] = out / "sweep.png"
    if rrd:
        from pipelines.viz.rerun_eval import write_eval_rrd

        with atomic_path(out / "eval.rrd") as tmp:
            write_eval_rrd(tmp, main, e.methods, rows, srows)
        files["rrd"] = out / "eval.rrd"
    return files
