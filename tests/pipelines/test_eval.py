"""pomp-eval's machinery with a deterministic fake episode runner: planning, aggregation, the local
executor, resume after a kill (torn last line), and the command's errors.

The fake runner stands in for `pipelines.episode.runner.run_episode` (tested end to end in
test_eval_e2e.py): its result is a pure function of the spec, like the real one's."""

from __future__ import annotations

import csv
import hashlib
import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from common.errors import PompError
from pipelines.episode.spec import EpisodeResult, EpisodeSpec
from pipelines.avdb.metrics import EpisodeMetrics
from pipelines.evaluation.config import EvalConfig, ExecutorConfig
from pipelines.evaluation.episode_store import COLUMNS, EpisodeStore
from pipelines.evaluation.evaluate import evaluate
from pipelines.evaluation.plan import plan_episodes
from pipelines.evaluation.protocols import ProtocolConfig, SceneInfo

CALLS_ENV = "POMP_TEST_FAKE_CALLS"


def fake_runner(spec: EpisodeSpec) -> EpisodeResult:
    """Deterministic stand-in for run_episode: outcome from a hash of the spec (timing fixed at 0)."""
    h = int(hashlib.sha256(spec.key().encode()).hexdigest(), 16)
    calls = os.environ.get(CALLS_ENV)
    if calls:  # one line per call, so tests can count what ran (in any process)
        with open(calls, "a") as fh:
            fh.write(spec.key() + "\n")
    shortest = 2 + h % 5
    success = (h >> 8) % 4 != 0 or spec.method == "pomp"
    length = shortest + (h >> 16) % 7 if success else spec.max_steps
    ratio = shortest / length if success else 0.0
    path = ("forward",) * length
    return EpisodeResult(spec, EpisodeMetrics(success, success, length, shortest, shortest, ratio, 3 if success else -1, 0.0), 0.0, "final.jpg", path)


def failing_runner(spec: EpisodeSpec) -> EpisodeResult:
    """Fails on the episodes of one start image: the others finish and are kept."""
    if spec.start_image == "img_003.jpg":
        raise RuntimeError("boom")
    return fake_runner(spec)


def fake_infos(tmp: Path | None = None) -> list[SceneInfo]:
    """Two small scenes (easy, hard) with AVDB initial positions."""
    out = []
    for scene, diff, n in (("scene_a", "easy", 6), ("scene_b", "hard", 5)):
        images = tuple(f"img_{i:03d}.jpg" for i in range(n))
        out.append(
            SceneInfo(
                bundle_dir=f"/bundles/{scene}", scene=scene, difficulty=diff, scene_dir=Path(f"/scenes/{scene}"),
                image_names=images, instances=("coca_cola_glass_bottle", "tapatio_hot_sauce"),
                images_showing={"coca_cola_glass_bottle": frozenset(images[:1])},
                instance_ids={"coca_cola_glass_bottle": 5, "tapatio_hot_sauce": 26},
                initial_positions={"coca_cola_glass_bottle": images[1:4], "tapatio_hot_sauce": images[2:5]},
            )
        )
    return out


class FakeProvenance:
    """Stands in for reading bundle content: every episode's provenance is its key plus a version,
    so a test can "change the content" by changing the version."""

    def __init__(self, version: str = "v1") -> None:
        self.version = version

    def check(self, specs) -> None:
        pass

    def key(self, spec: EpisodeSpec) -> str:
        return f"{self.version}-{spec.key()}"


def _run(tmp_path: Path, name: str = "r", **kw) -> tuple:
    kw.setdefault("runner", fake_runner)
    kw.setdefault("workers", 1)
    kw.setdefault("provenance", FakeProvenance())
    out = evaluate([], kw.pop("protocol", "avdb"), tmp_path / name, infos=fake_infos(), progress=False, **kw)
    return out, (tmp_path / name / "episodes.csv").read_text()


def test_plan_crosses_triples_methods_and_keeps_seeds_per_triple():
    plan = plan_episodes(fake_infos(), "avdb", ["pomp", "random"], seed=3)
    assert len(plan) == 2 * 2 * 2 * 3  # scenes × targets × methods × starts
    by_triple = {}
    for p in plan:
        by_triple.setdefault((p.scene, p.spec.target, p.spec.start_image), set()).add(p.spec.seed)
    assert all(len(s) == 1 for s in by_triple.values())  # same seed for every method
    assert len({p.spec.key() for p in plan}) == len(plan)
    assert plan == plan_episodes(fake_infos(), "avdb", ["pomp", "random"], seed=3)
    assert {p.spec.max_steps for p in plan} == {ProtocolConfig().avdb_max_steps}


def test_plan_episodes_sample_is_the_same_for_every_method():
    plan = plan_episodes(fake_infos(), "avdb", ["pomp", "partial-pomp", "random"], episodes=2, seed=1)
    for scene in ("scene_a", "scene_b"):
        per_method = {}
        for p in plan:
            if p.scene == scene:
                per_method.setdefault(p.spec.method, set()).add((p.spec.target, p.spec.start_image))
        assert len(per_method) == 3 and all(len(v) == 2 for v in per_method.values())
        assert len({frozenset(v) for v in per_method.values()}) == 1


def test_sweep_plan_has_each_ratio_and_a_noisy_detector():
    cfg = EvalConfig()
    plan = plan_episodes(fake_infos(), "avdb", ["pomp", "partial-pomp"], sweep="missing", episodes=1, seed=0, config=cfg)
    assert sorted({p.ratio for p in plan}) == list(cfg.sweep.ratios)
    p = next(p for p in plan if p.ratio == 0.4)
    assert p.spec.detector == "noisy:miss=0.4,fp=0,seed=0"  # the paper's counts, one noisy scene per (scene, target, seed)
    fp = plan_episodes(fake_infos(), "avdb", ["pomp"], sweep="false-positive", episodes=1, seed=7, config=cfg)
    assert all(q.spec.detector == f"noisy:miss=0,fp={q.ratio:g},seed=7" for q in fp)


def test_sweep_seed_is_the_same_for_every_start_of_a_target_and_per_box_is_per_episode():
    plan = plan_episodes(fake_infos(), "avdb", ["pomp"], sweep="false-positive", seed=3)
    at = [p for p in plan if p.ratio == 0.4]
    assert len({(p.spec.target, p.spec.start_image) for p in at}) > 1
    assert {p.spec.detector for p in at} == {"noisy:miss=0,fp=0.4,seed=3"}
    per_box = plan_episodes(fake_infos(), "avdb", ["pomp"], detector="noisy:model=per-box", sweep="false-positive", seed=3)
    q = next(p for p in per_box if p.ratio == 0.4)
    assert q.spec.detector == f"noisy:miss=0,fp=0.4,seed={q.spec.seed},model=per-box"


def test_figure4_stacks_the_two_sweeps(tmp_path):
    from pipelines.viz.sweep_plot import main

    _run(tmp_path, "m", methods=("pomp", "partial-pomp"), sweep="missing", episodes=1)
    _run(tmp_path, "f", methods=("pomp", "partial-pomp"), sweep="false-positive", episodes=1)
    out = tmp_path / "figure4.png"
    main([str(tmp_path / "m" / "sweep.csv"), str(tmp_path / "f" / "sweep.csv"), "-o", str(out)])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sweep_records_its_noise_model(tmp_path):
    _run(tmp_path, "s", methods=("pomp",), sweep="missing", episodes=1)
    rows = list(csv.DictReader((tmp_path / "s" / "sweep.csv").read_text().splitlines()))
    assert {r["noise_model"] for r in rows} == {"counts"}
    res = json.loads((tmp_path / "s" / "results.json").read_text())
    assert res["sweep"]["noise_model"] == "counts" and "round(r * N)" in res["sweep"]["definition"]
    _run(tmp_path, "p", methods=("pomp",), sweep="missing", episodes=1, detector="noisy:model=per-box")
    rows = list(csv.DictReader((tmp_path / "p" / "sweep.csv").read_text().splitlines()))
    assert {r["noise_model"] for r in rows} == {"per-box"}
    assert json.loads((tmp_path / "p" / "results.json").read_text())["sweep"]["noise_model"] == "per-box"


def test_bad_inputs_are_pomp_errors():
    with pytest.raises(PompError, match="method"):
        plan_episodes(fake_infos(), "avdb", ["pomp", "greedy"])
    with pytest.raises(PompError, match="protocol"):
        plan_episodes(fake_infos(), "avd", ["pomp"])
    with pytest.raises(PompError, match="must be gt"):
        plan_episodes(fake_infos(), "avdb", ["pomp"], detector="file:x.json", sweep="missing")
    with pytest.raises(PompError, match="must be gt"):
        plan_episodes(fake_infos(), "avdb", ["pomp"], detector="noisy:fp=0.2", sweep="missing")
    with pytest.raises(PompError, match="more than one bundle"):
        plan_episodes(fake_infos() + fake_infos()[:1], "avdb", ["pomp"])


def test_evaluate_writes_the_report_with_known_metrics(tmp_path):
    out, text = _run(tmp_path, methods=("pomp", "random"))
    rows = list(csv.DictReader(text.splitlines()))
    assert list(rows[0]) == COLUMNS and len(rows) == out.n_planned == 24 and out.n_run == 24
    res = json.loads((tmp_path / "r" / "results.json").read_text())
    for scene in ("scene_a", "scene_b"):
        for m in ("pomp", "random"):
            sub = [r for r in rows if r["scene"] == scene and r["method"] == m]
            wins = [r for r in sub if r["success"] == "1"]
            got = res["scenes"][scene]["methods"][m]
            assert got["n_episodes"] == len(sub) == 6
            assert got["sr"] == pytest.approx(len(wins) / len(sub), abs=1e-4)
            assert got["apl"] == pytest.approx(sum(int(r["path_length"]) for r in wins) / len(wins), abs=1e-4)
            ratios = [int(r["shortest_path_length"]) / int(r["path_length"]) for r in wins]
            assert got["asppl"] == pytest.approx(sum(ratios) / len(ratios), abs=1e-4)
    assert res["mean"]["pomp"]["sr"] == pytest.approx((res["scenes"]["scene_a"]["methods"]["pomp"]["sr"] + res["scenes"]["scene_b"]["methods"]["pomp"]["sr"]) / 2, abs=1e-4)
    assert res["mean"]["pomp"]["sr"] == 1.0  # the fake's pomp always succeeds
    table = (tmp_path / "r" / "table.md").read_text()
    assert "scene_a (easy) SR" in table and "scene_b (hard) SR" in table and "Avg. SR" in table
    assert "| POMP | 1.00 |" in table and "| Random walk |" in table
    assert table.index("scene_a (easy)") < table.index("scene_b (hard)")
    assert (tmp_path / "r" / "eval.rrd").stat().st_size > 0
    assert json.loads((tmp_path / "r" / "config.json").read_text())["protocol"] == "avdb"


def test_same_seed_same_file_in_process_and_in_worker_processes(tmp_path):
    _, one = _run(tmp_path, "one", workers=1, methods=("pomp", "random"), episodes=3)
    _, two = _run(tmp_path, "two", workers=2, methods=("pomp", "random"), episodes=3, config=EvalConfig(executor=ExecutorConfig(chunk_size=1)))
    assert one == two
    _, other_seed = _run(tmp_path, "three", workers=1, methods=("pomp", "random"), episodes=3, seed=1)
    assert other_seed != one


def test_resume_runs_only_what_is_missing_and_drops_a_torn_line(tmp_path, monkeypatch):
    _, full = _run(tmp_path, "full", methods=("pomp",))
    with pytest.raises(PompError, match="failed: RuntimeError: boom"):
        _run(tmp_path, "r", methods=("pomp",), runner=failing_runner)
    path = tmp_path / "r" / "episodes.csv"
    kept = path.read_text().splitlines()[1:]
    assert 0 < len(kept) < 12  # the finished episodes were written before the failure
    with open(path, "a") as fh:  # a kill in the middle of a write
        fh.write(kept[0][: len(kept[0]) // 2])
    calls = tmp_path / "calls.txt"
    monkeypatch.setenv(CALLS_ENV, str(calls))
    out, text = _run(tmp_path, "r", methods=("pomp",))
    assert out.n_resumed == len(kept) and out.n_run == 12 - len(kept)
    assert len(calls.read_text().splitlines()) == 12 - len(kept)
    assert text == full  # same rows, same order as an uninterrupted run
    calls.unlink()
    out, _ = _run(tmp_path, "r", methods=("pomp",))
    assert out.n_run == 0 and not calls.exists()


def test_store_drops_rows_with_a_wrong_field_count_and_rejects_other_columns(tmp_path):
    path = tmp_path / "episodes.csv"
    path.write_text(",".join(COLUMNS) + "\n" + ",".join(["x"] * len(COLUMNS)) + "\n" + "a,b\n")
    rows = EpisodeStore(path).load()
    assert list(rows) == ["x"]
    path.write_text("scene,key\nx,y\n")
    with pytest.raises(PompError, match="another version of pomp-eval"):
        EpisodeStore(path).load()


def test_sweep_writes_csv_png_and_per_ratio_results(tmp_path):
    _run(tmp_path, "s", methods=("pomp", "partial-pomp"), sweep="false-positive", episodes=1)
    d = tmp_path / "s"
    rows = list(csv.DictReader((d / "sweep.csv").read_text().splitlines()))
    assert {float(r["ratio"]) for r in rows} == {0.0, 0.2, 0.4, 0.6, 0.8}
    assert {r["scene"] for r in rows} == {"scene_a", "scene_b", "mean"}
    assert (d / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = json.loads((d / "results.json").read_text())
    assert [b["ratio"] for b in res["sweep"]["results"]] == [0.0, 0.2, 0.4, 0.6, 0.8]
    assert res["scenes"] == res["sweep"]["results"][0]["scenes"]
    assert (d / "table.md").read_text().count("### false-positive ratio") == 5


def test_command_reports_bad_method_in_one_line(tmp_path, monkeypatch):
    from pipelines.cli.eval import command

    monkeypatch.setattr("pipelines.evaluation.evaluate.scene_info", lambda b: fake_infos()[0])
    res = CliRunner().invoke(command, ["b1", "--protocol", "avdb", "--methods", "pomp,greedy", "-o", str(tmp_path / "x")])
    assert res.exit_code == 1 and "Error: method 'greedy'" in res.output
    res = CliRunner().invoke(command, ["b1", "--protocol", "avdb", "--set", "protocol.eat_max_step=3", "-o", str(tmp_path / "x")])
    assert res.exit_code == 1 and "eat_max_steps" in res.output


def test_changed_content_makes_rows_stale_and_they_run_again(tmp_path, monkeypatch):
    first, text = _run(tmp_path, methods=("pomp",), episodes=2)
    calls = tmp_path / "calls.txt"
    monkeypatch.setenv(CALLS_ENV, str(calls))
    out, again = _run(tmp_path, methods=("pomp",), episodes=2, provenance=FakeProvenance("v2"))
    assert (out.n_stale, out.n_run, out.n_resumed) == (first.n_planned, first.n_planned, 0)
    assert len(calls.read_text().splitlines()) == first.n_planned  # every stale row ran again
    assert {r["provenance"].split("-")[0] for r in csv.DictReader(again.splitlines())} == {"v2"}
    out, _ = _run(tmp_path, methods=("pomp",), episodes=2, provenance=FakeProvenance("v2"))
    assert (out.n_stale, out.n_run) == (0, 0)


@pytest.mark.parametrize("change", [{"seed": 1}, {"episodes": 1}, {"methods": ("pomp", "random")}, {"detector": "noisy:miss=0.5"}])
def test_a_folder_holding_another_experiment_is_refused_and_keeps_its_rows(tmp_path, change):
    base = {"methods": ("pomp",), "episodes": 2, "seed": 0}
    _, text = _run(tmp_path, **base)
    before = {str(p): p.read_bytes() for p in (tmp_path / "r").rglob("*") if p.is_file()}
    key = next(iter(change))
    with pytest.raises(PompError, match=rf"holds another experiment \({key}: .*--restart"):
        _run(tmp_path, **{**base, **change})
    assert {str(p): p.read_bytes() for p in (tmp_path / "r").rglob("*") if p.is_file()} == before  # config.json included
    out, other = _run(tmp_path, **{**base, **change}, restart=True)
    assert out.n_resumed == 0 and other != text


def test_a_failed_check_writes_nothing_and_no_rrd_removes_a_stale_recording(tmp_path):
    class Refusing(FakeProvenance):
        def check(self, specs):
            raise PompError("bad detector")

    with pytest.raises(PompError, match="bad detector"):
        _run(tmp_path, "new", methods=("pomp",), provenance=Refusing())
    assert not (tmp_path / "new").exists()
    _run(tmp_path, methods=("pomp",), episodes=1)
    assert (tmp_path / "r" / "eval.rrd").is_file()
    _run(tmp_path, methods=("pomp",), episodes=1, rrd=False)
    assert not (tmp_path / "r" / "eval.rrd").exists()


def test_a_second_run_on_a_locked_folder_fails_at_once(tmp_path):
    import os

    from common.locks import FolderLock

    _run(tmp_path, methods=("pomp",), episodes=1)
    with FolderLock(tmp_path / "r", "pomp-eval"):  # as a running pomp-eval holds it
        with pytest.raises(PompError, match=rf"another pomp-eval \(pid {os.getpid()}\) is running"):
            _run(tmp_path, methods=("pomp",), episodes=1)
    out, _ = _run(tmp_path, methods=("pomp",), episodes=1)  # the lock is free again: taken over
    assert out.n_run == 0
