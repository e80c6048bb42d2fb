"""One config tree, one syntax: ``--set GROUP.KEY=VALUE`` on every command, ``--show-config``,
the old forms with a notice, episodes keyed as before, old report folders resumed."""

from __future__ import annotations

import hashlib
import json

import pytest
from click.testing import CliRunner

from common.config import canonical_json, changed_settings
from common.errors import ConfigError
from pipelines.episode.settings import EpisodeSettings, episode_settings, parse_episode_settings
from pipelines.episode.spec import EpisodeSpec
from pipelines.evaluation.config import EvalConfig, parse_eval_config, upgrade_recorded_config
from planning.config import PlannerConfig
from tests.pipelines.test_eval import _run


@pytest.mark.parametrize("module", ["run", "eval", "build_map"])
def test_show_config_lists_every_key_with_value_default_unit_and_doc(module):
    import importlib

    command = importlib.import_module(f"pipelines.cli.{module}").command
    group = "slice.cell_size_m" if module == "build_map" else "planner.search.n_simulations"
    res = CliRunner().invoke(command, ["--show-config", "--json", "--set", f"{group}=7" if module != "build_map" else f"{group}=0.2"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)
    assert rows and all(set(r) == {"key", "value", "default", "unit", "doc"} and r["doc"] for r in rows)
    row = next(r for r in rows if r["key"] == group)
    assert row["value"] != row["default"]  # the --set value, beside the default
    if module == "build_map":
        assert row["unit"] == "m"
    text = CliRunner().invoke(command, ["--show-config"])
    assert text.exit_code == 0 and group in text.output


def test_every_command_names_a_setting_the_same_way():
    """`pomp-run` and `pomp-eval` share the episode's groups, key for key."""
    run_keys = {k for k, _ in _leaves(EpisodeSettings())}
    eval_keys = {k for k, _ in _leaves(EvalConfig())}
    assert run_keys <= eval_keys and {"protocol.eat_max_steps", "sweep.ratios", "executor.chunk_size"} <= eval_keys


def _leaves(cfg):
    from common.config import leaves

    return leaves(cfg)


def test_old_forms_still_work_with_a_notice_naming_the_new_key():
    settings, notices = parse_episode_settings(["search.n_simulations=64", "docking.replan_min_shift_m=0.5"])
    assert settings.planner.search.n_simulations == 64 and settings.docking.replan_min_shift_m == 0.5
    assert len(notices) == 1 and "planner.search.n_simulations=64" in notices[0]
    cfg, notices = parse_eval_config(None, ['planner_overrides=["verification.enabled=false"]', 'docking_overrides=["replan_min_shift_m=0.5"]',
                                            "sweep_ratios=[0.0,0.4]", "chunk_size=3", "protocol.eat_max_steps=9"])  # fmt: skip
    assert not cfg.evidence.enabled and cfg.docking.replan_min_shift_m == 0.5
    assert cfg.sweep.ratios == (0.0, 0.4) and cfg.executor.chunk_size == 3 and cfg.protocol.eat_max_steps == 9
    assert len(notices) == 5 and any("planner.verification.enabled=false" in n for n in notices)
    assert any("use --set evidence.enabled=false" in n for n in notices)
    assert any("executor.chunk_size=3" in n for n in notices)


def test_old_forms_in_a_config_file_are_read_too(tmp_path):
    f = tmp_path / "old.toml"
    f.write_text('planner_overrides = ["search.n_simulations=32"]\nsweep_ratios = [0.0, 0.8]\n[protocol]\neat_max_steps = 50\n')
    cfg, notices = parse_eval_config(f)
    assert cfg.planner.search.n_simulations == 32 and cfg.sweep.ratios == (0.0, 0.8) and cfg.protocol.eat_max_steps == 50
    assert len(notices) == 2


def test_a_misspelt_key_names_the_nearest_one():
    with pytest.raises(ConfigError, match="planner.search.n_simulations"):
        episode_settings(["planner.search.n_simulatons=5"])
    with pytest.raises(ConfigError, match="docking.replan_min_shift_m"):
        parse_eval_config(None, ["docking.replan_min_shif_m=5"])


def test_the_cli_prints_the_notice_on_stderr(tiny_bundle):
    from pipelines.cli.run import command

    res = CliRunner().invoke(command, ["--show-config", "--set", "search.n_simulations=64"])
    assert res.exit_code == 0 and "Notice: --set search.n_simulations=64: an old form; use --set planner.search.n_simulations=64" in res.output


def _legacy_key(spec: EpisodeSpec, planner: list[str], success_rule: list[str] = (), docking: list[str] = ()) -> str:
    """The key as episodes computed it when they carried override strings (the formula report
    folders written then hold)."""
    fields = {"bundle_dir": spec.bundle_dir, "target": spec.target, "start_image": spec.start_image, "method": spec.method,
              "detector": spec.detector, "max_steps": spec.max_steps, "seed": spec.seed, "planner_overrides": list(planner),
              "destination_overrides": list(success_rule)}  # fmt: skip
    if docking:
        fields["docking_overrides"] = list(docking)
    return hashlib.sha256(canonical_json(fields).encode()).hexdigest()[:16]


@pytest.mark.parametrize("method, overrides, planner, rule, docking", [
    ("random", (), [], [], []),
    # the paper's rule keeps its old key, in either form
    ("pomp", ("evidence.enabled=false",), ["verification.enabled=false"], [], []),
    ("partial-pomp", ("planner.verification.enabled=false",), ["verification.enabled=false"], [], []),
    # (max_centre_offset=0.5 is the default since issue 21: a folder written with it re-runs once, its
    # episodes' resolved success rule now has the `derived` key)
    ("random", ("planner.search.n_simulations=64", "success_rule.max_centre_offset=0.25", "docking.replan_min_shift_m=0.5"),
     ["search.n_simulations=64"], ["max_centre_offset=0.25"], ["replan_min_shift_m=0.5"]),
])  # fmt: skip
def test_episodes_keep_their_keys(method, overrides, planner, rule, docking):
    spec = EpisodeSpec("/b", "t", "s.jpg", method, "gt", 100, 3, episode_settings(overrides))
    assert spec.key() == _legacy_key(spec, planner, rule, docking)


def test_the_evidence_rule_is_another_experiment_than_the_counting_rule_before_it():
    from pipelines.episode.spec import EVIDENCE_RULE

    spec = EpisodeSpec("/b", "t", "s.jpg", "pomp", "gt", 100, 3, episode_settings(["evidence.view_margin=0.2"]))
    rule = spec.key_fields()["evidence_rule"]
    assert rule["version"] == EVIDENCE_RULE and rule["view_margin"] == 0.2 and rule["view_miss_probability"] == 0.2
    assert spec.key() != _legacy_key(spec, [], [], [])


def test_changed_settings_rebuild_the_config():
    cfg = episode_settings(["planner.search.n_simulations=64", "planner.actions=[\"forward\",\"rotate_cw\"]",
                            "planner.search.time_budget_s=0.05", "planner.detector.miss_probability=0.25"]).planner  # fmt: skip
    from common.config import load_config

    assert load_config(PlannerConfig, None, changed_settings(cfg)) == cfg


def test_an_old_report_folder_resumes(tmp_path):
    """config.json written before the one tree (override strings) is the same experiment."""
    cfg = EvalConfig(evidence=episode_settings(["evidence.enabled=false"]).evidence)
    first, _ = _run(tmp_path, "old", config=cfg)
    path = tmp_path / "old" / "config.json"
    recorded = json.loads(path.read_text())
    recorded["config"] = {"chunk_size": 0, "docking_overrides": [], "planner_overrides": ["verification.enabled=false"],
                          "protocol": recorded["config"]["protocol"], "success_rule_overrides": [], "sweep_ratios": [0.0, 0.2, 0.4, 0.6, 0.8]}  # fmt: skip
    path.write_text(json.dumps(recorded))
    assert upgrade_recorded_config(recorded["config"]) == json.loads(canonical_json(__import__("dataclasses").asdict(cfg)))
    again, _ = _run(tmp_path, "old", config=cfg)
    assert again.n_run == 0 and again.n_resumed == first.n_planned
