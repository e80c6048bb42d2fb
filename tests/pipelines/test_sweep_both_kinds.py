"""A sweep over both noise kinds in one report (the paper's Figure 4 from one ``pomp-eval``):
ratio 0 runs once, every other (kind, ratio) point has its own episodes, and the report's files
hold both kinds, each agreeing with the one-kind sweep of the same seed."""

from __future__ import annotations

import csv
import json
from collections import Counter

import pytest

from common.errors import PompError
from pipelines.evaluation.config import EvalConfig
from pipelines.evaluation.plan import canonical_sweep, in_sweep, plan_episodes, sweep_kinds
from tests.pipelines.test_eval import _run, fake_infos

BOTH = "missing,false-positive"


def test_both_kinds_plan_ratio_zero_once_and_every_other_point_apart():
    cfg = EvalConfig()
    plan = plan_episodes(fake_infos(), "avdb", ["pomp"], sweep=BOTH, episodes=2, seed=0, config=cfg)
    one = plan_episodes(fake_infos(), "avdb", ["pomp"], sweep="missing", episodes=2, seed=0, config=cfg)
    per_point = len(one) // len(cfg.sweep.ratios)
    assert len(plan) == per_point * (2 * len(cfg.sweep.ratios) - 1)
    keys = [p.spec.key() for p in plan]
    assert len(set(keys)) == len(keys)  # nothing planned twice
    counts = Counter((p.kind, p.ratio) for p in plan)
    assert counts[("missing", 0.0)] == per_point and ("false-positive", 0.0) not in counts
    for kind in ("missing", "false-positive"):
        for r in cfg.sweep.ratios:
            sel = [p for p in plan if in_sweep(p, kind, r)]
            assert len(sel) == per_point
            miss, fp = (r, 0.0) if kind == "missing" else (0.0, r)
            assert {p.spec.detector for p in sel} == {f"noisy:miss={miss:g},fp={fp:g},seed=0"}
    # the missing kind's episodes are exactly the one-kind sweep's
    assert sorted(p.spec.key() for p in plan if in_sweep(p, "missing", 0.4)) == sorted(p.spec.key() for p in one if p.ratio == 0.4)


def test_sweep_kinds_are_canonical_and_checked():
    assert sweep_kinds("false-positive, missing") == ("missing", "false-positive")
    assert canonical_sweep("false-positive,missing") == BOTH and canonical_sweep("missing") == "missing" and canonical_sweep(None) is None
    for bad, msg in (("missing,bogus", "'bogus' is not one of"), ("missing,missing", "twice"), ("", "is not one of")):
        with pytest.raises(PompError, match=msg):
            plan_episodes(fake_infos(), "avdb", ["pomp"], sweep=bad)


def test_both_kinds_report_holds_each_kind_as_its_own_sweep_does(tmp_path):
    methods = ("pomp", "partial-pomp")
    _run(tmp_path, "both", methods=methods, sweep=BOTH, episodes=1)
    _run(tmp_path, "m", methods=methods, sweep="missing", episodes=1)
    _run(tmp_path, "f", methods=methods, sweep="false-positive", episodes=1)
    d = tmp_path / "both"
    res = json.loads((d / "results.json").read_text())
    assert isinstance(res["sweep"], list) and [s["kind"] for s in res["sweep"]] == ["missing", "false-positive"]
    for block, single in zip(res["sweep"], ("m", "f")):
        alone = json.loads((tmp_path / single / "results.json").read_text())["sweep"]
        assert block == alone  # same episodes, same figures, ratio 0 included
    rows = list(csv.DictReader((d / "sweep.csv").read_text().splitlines()))
    alone_rows = [r for s in ("m", "f") for r in csv.DictReader((tmp_path / s / "sweep.csv").read_text().splitlines())]
    assert rows == alone_rows
    assert (d / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (d / "table.md").read_text()
    assert table.count("### missing-detection ratio") == 5 and table.count("### false-positive ratio") == 5
    aos = sorted(p.name for p in (d / "aos").iterdir())
    assert "pomp-missing-0.json" in aos and "pomp-false-positive-0.8.json" in aos and len(aos) == 2 * 10
    assert json.loads((d / "config.json").read_text())["sweep"] == BOTH


def test_both_kinds_resume_and_the_order_of_kinds_is_the_same_experiment(tmp_path):
    _run(tmp_path, "both", methods=("pomp",), sweep=BOTH, episodes=1)
    again, _ = _run(tmp_path, "both", methods=("pomp",), sweep="false-positive,missing", episodes=1)
    assert again.n_run == 0 and again.n_resumed == again.n_planned


def test_command_refuses_an_unknown_kind_in_one_line(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from pipelines.cli.eval import command

    monkeypatch.setattr("pipelines.evaluation.evaluate.scene_info", lambda b: fake_infos()[0])
    res = CliRunner().invoke(command, ["b1", "--protocol", "avdb", "--sweep", "missing,fp", "-o", str(tmp_path / "x")])
    assert res.exit_code == 1 and "Error: sweep 'fp' is not one of" in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()  # refused before the report folder is made
