"""eval.rrd read back: per-method running success rates on each method's own episode index (so
they overlay), bar charts named by method for SR, APL and ASPPL, a narrow summary, the sweep on
its ratio timeline, and the blueprint that shows them."""

from __future__ import annotations

from pipelines.evaluation.report import SceneColumn, results_block, sweep_rows
from pipelines.viz.rerun_eval import summary_markdown, write_eval_rrd
from tests.viz.rrd import archetypes, blueprint_views, component_values, logged_at, view_entities


def _row(scene, method, success, length, shortest):
    return {"scene": scene, "method": method, "success": str(int(success)), "eat_success": str(int(success)), "path_length": str(length),
            "shortest_path_length": str(shortest), "closest_path_length": str(shortest),
            "spl_ratio": str(shortest / length if success else 0.0), "detected_at_step": "2" if success else "-1", "planning_step_seconds": "0.001"}


ROWS = [_row("A", "pomp", 1, 10, 5), _row("A", "random", 0, 125, 5), _row("A", "pomp", 0, 125, 3), _row("B", "pomp", 1, 8, 2),
        _row("A", "random", 1, 30, 3), _row("B", "random", 0, 125, 2), _row("B", "pomp", 1, 4, 4)]
SCENES = [SceneColumn("A", "easy"), SceneColumn("B", "hard")]
METHODS = ["pomp", "random"]


def test_running_sr_per_method_and_bars(tmp_path):
    block = results_block(ROWS, SCENES, METHODS)
    path = write_eval_rrd(tmp_path / "eval.rrd", block, METHODS, ROWS)
    a = archetypes(path)
    assert logged_at(path, "/episodes/success_rate/pomp", "episode") == [1, 2, 3, 4]  # each method's own count: overlaid
    assert logged_at(path, "/episodes/success_rate/random", "episode") == [1, 2, 3]
    values = [v[0] for v in component_values(path, "/episodes/success_rate/pomp", "Scalars:scalars")]
    assert values == [1.0, 0.5, 2 / 3, 0.75]
    for metric in ("SR", "APL", "ASPPL"):
        for label in ("POMP", "Random-walk"):
            assert "BarChart" in a[f"/{metric}/{label}"], (metric, label)
    (sr_pomp,) = component_values(path, "/SR/POMP", "BarChart:values")
    assert list(sr_pomp[0]["buffer"]) == [0.5, 1.0]  # scenes A, B in the report's order
    views = blueprint_views(path)
    kinds = {(v.kind, v.origin) for v in views}
    assert {("TextDocument", "summary"), ("TimeSeries", "episodes/success_rate"), ("BarChart", "SR"), ("BarChart", "APL"), ("BarChart", "ASPPL")} <= kinds
    for v in views:
        assert all(e in a or any(x.startswith(e + "/") for x in a) for e in view_entities(v)), v


def test_summary_is_narrow():
    block = results_block(ROWS, SCENES, METHODS)
    md = summary_markdown(block, METHODS)
    tables = [ln for ln in md.splitlines() if ln.startswith("|")]
    assert tables and all(ln.count("|") == 5 for ln in tables)  # 4 columns: method, SR, APL, ASPPL (std)
    assert "**A (easy), 2 episodes per method**" in md and "**B (hard), episodes POMP 2, Random walk 1**" in md
    assert "Mean over scenes" in md
    assert "| POMP | 0.50 |" in md and "| Random walk | 0.50 | 30.0 |" in md


def test_sweep(tmp_path):
    blocks = [(r, results_block([dict(x, success="0") if r > 0.5 and x["method"] == "pomp" else x for x in ROWS], SCENES, METHODS))
              for r in (0.0, 0.4, 0.8)]
    srows = sweep_rows("missing", blocks, METHODS)
    path = write_eval_rrd(tmp_path / "eval.rrd", blocks[0][1], METHODS, ROWS, srows)
    a = archetypes(path)
    assert logged_at(path, "/sweep/success_rate/pomp", "ratio") == [0, 40, 80]
    assert logged_at(path, "/sweep_per_scene/success_rate/random/B", "ratio") == [0, 40, 80]
    assert not any(p.startswith("/episodes") for p in a)  # a sweep's episodes mix ratios
    origins = {v.origin for v in blueprint_views(path)}
    assert {"sweep/success_rate", "sweep/apl", "sweep_per_scene/success_rate", "SR"} <= origins


def test_sweep_over_both_kinds_keeps_them_apart(tmp_path):
    blocks = [(r, results_block(ROWS, SCENES, METHODS)) for r in (0.0, 0.4)]
    srows = sweep_rows("missing", blocks, METHODS) + sweep_rows("false-positive", blocks, METHODS)
    path = write_eval_rrd(tmp_path / "eval.rrd", blocks[0][1], METHODS, ROWS, srows)
    for kind in ("missing", "false-positive"):
        assert logged_at(path, f"/sweep/{kind}/success_rate/pomp", "ratio") == [0, 40]
        assert logged_at(path, f"/sweep_per_scene/{kind}/apl/random/A", "ratio") == [0, 40]
    assert not any(p.startswith("/sweep/success_rate") for p in archetypes(path))  # one kind would hide the other
    views = blueprint_views(path)
    assert {"sweep/missing/success_rate", "sweep/false-positive/apl", "sweep_per_scene/false-positive/success_rate"} <= {v.origin for v in views}
    for v in views:
        assert all(e in archetypes(path) or any(x.startswith(e + "/") for x in archetypes(path)) for e in view_entities(v)), v
