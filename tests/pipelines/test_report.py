"""Report: the benchmark metrics on hand-computed rows, Table 1's layout, sweep files, eval.rrd."""

from __future__ import annotations

import csv
import math

import pytest

from pipelines.avdb.metrics import mean_over_scenes
from pipelines.avdb.metrics import summarise_rows as metrics
from pipelines.evaluation.report import SceneColumn, ordered_scenes, results_block, sweep_csv_text, sweep_rows, table_markdown
from pipelines.viz.sweep_plot import plot_sweep
from pipelines.viz.rerun_eval import write_eval_rrd


def _row(scene, method, success, length, shortest):
    return {"scene": scene, "method": method, "success": str(int(success)), "eat_success": str(int(success)), "path_length": str(length),
            "shortest_path_length": str(shortest), "closest_path_length": str(shortest),
            "spl_ratio": str(shortest / length if success and length else (1.0 if success else 0.0)),
            "detected_at_step": "2" if success else "-1", "planning_step_seconds": "0.001"}


ROWS = [
    _row("A", "pomp", 1, 10, 5), _row("A", "pomp", 1, 4, 4), _row("A", "pomp", 0, 125, 3), _row("A", "pomp", 1, 20, 5),
    _row("A", "random", 0, 125, 5), _row("A", "random", 1, 30, 3),
    _row("B", "pomp", 0, 125, 5), _row("B", "pomp", 1, 8, 2),
    _row("B", "random", 0, 125, 5), _row("B", "random", 0, 125, 2),
]
SCENES = [SceneColumn("B", "hard"), SceneColumn("A", "easy")]


def test_metrics_by_hand():
    m = metrics([r for r in ROWS if r["scene"] == "A" and r["method"] == "pomp"])
    ratios = [0.5, 1.0, 0.25]
    mean = sum(ratios) / 3
    assert m["sr"] == 0.75 and m["apl"] == pytest.approx(34 / 3, abs=1e-4) and m["n_episodes"] == 4 and m["n_success"] == 3
    assert m["asppl"] == pytest.approx(mean, abs=1e-4)
    assert m["asppl_std"] == pytest.approx(math.sqrt(sum((x - mean) ** 2 for x in ratios) / 3), abs=1e-4)
    none = metrics([r for r in ROWS if r["scene"] == "B" and r["method"] == "random"])
    assert none["sr"] == 0.0 and none["apl"] is None and none["asppl"] is None
    assert metrics([])["sr"] is None


def test_mean_over_scenes_is_unweighted_and_skips_missing_values():
    m = mean_over_scenes([{"sr": 1.0, "apl": 10.0, "asppl": 0.5, "asppl_std": 0.1, "n_episodes": 10, "n_success": 10},
                          {"sr": 0.0, "apl": None, "asppl": None, "asppl_std": None, "n_episodes": 2, "n_success": 0}])
    assert m == {"sr": 0.5, "apl": 10.0, "asppl": 0.5, "asppl_std": 0.1, "asppl_closest": None, "n_episodes": 12, "n_success": 10, "n_scenes": 2}


def test_table_has_the_layout_of_table_1():
    assert [s.scene for s in ordered_scenes(SCENES + [SceneColumn("C", "medium"), SceneColumn("T", "tiny")])] == ["A", "C", "B", "T"]
    block = results_block(ROWS, SCENES, ["random", "pomp"])
    assert list(block["scenes"]) == ["A", "B"]
    assert block["mean"]["pomp"]["sr"] == pytest.approx((0.75 + 0.5) / 2, abs=1e-4)
    md = table_markdown(block, ["random", "pomp"]).splitlines()
    assert md[0] == "| Method | A (easy) SR | APL | ASPPL (std) | B (hard) SR | APL | ASPPL (std) | Avg. SR | APL | ASPPL (std) |"
    assert md[2].startswith("| Random walk | 0.50 | 30.0 | 0.10 (0.00) | 0.00 | – | – (–) | 0.25 | 30.0 |")
    assert md[3].startswith("| POMP | 0.75 | 11.3 | 0.58 (0.31) | 0.50 | 8.0 | 0.25 (0.00) | 0.62 |")


def test_sweep_csv_png_and_rrd(tmp_path):
    blocks = [(r, results_block([dict(x, success="0") if r > 0.5 and x["method"] == "pomp" else x for x in ROWS], SCENES, ["pomp", "random"])) for r in (0.0, 0.4, 0.8)]
    rows = sweep_rows("missing", blocks, ["pomp", "random"])
    text = sweep_csv_text(rows)
    parsed = list(csv.DictReader(text.splitlines()))
    assert len(parsed) == 3 * 2 * 3
    mean_pomp = [p for p in parsed if p["method"] == "pomp" and p["scene"] == "mean"]
    assert [p["sr"] for p in mean_pomp] == ["0.625", "0.625", "0.0"] and mean_pomp[-1]["apl"] == ""
    plot_sweep(tmp_path / "sweep.png", rows, ["pomp"])
    assert (tmp_path / "sweep.png").read_bytes()[:4] == b"\x89PNG"

    from rerun.chunk import RrdReader

    write_eval_rrd(tmp_path / "eval.rrd", blocks[0][1], ["pomp", "random"], ROWS, rows)
    schema = RrdReader(str(tmp_path / "eval.rrd")).store().schema()
    paths = set(schema.entity_paths())
    assert {"/summary", "/SR/POMP", "/APL/Random-walk", "/ASPPL/POMP", "/sweep/success_rate/pomp", "/sweep/apl/random",
            "/sweep_per_scene/success_rate/pomp/A"} <= paths
    assert {"rerun.archetypes.Scalars", "rerun.archetypes.BarChart", "rerun.archetypes.TextDocument"} <= set(schema.archetypes())
    assert "ratio" in {str(c).removeprefix("Index(timeline:").rstrip(")") for c in schema.index_columns()}
