"""Outside policies (`pipelines.methods.outside`): Gymnasium agents named ``pkg.module:factory``
or by a ``pomp.methods`` entry point are scored by ``pomp-eval`` beside the built-in methods:
tabled, exported to ``aos/``, resumed, and re-run when their module's file changes."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipelines.episode import registry
from pipelines.episode.provenance import provenance
from pipelines.episode.runner import play_episode
from pipelines.episode.spec import EpisodeSpec
from tests.avd_fixtures import starts_by_name

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = "examples.random_agent:make,examples.greedy_agent:make"

AGENT = '''
"""A test agent: {body}"""
import numpy as np


class Agent:
    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def reset(self, observation, info):
        SPY.append(("reset", observation, info))

    def act(self, observation):
        SPY.append(("act", observation))
        return {answer}


SPY = []


def make(seed=0):
    return Agent(seed)


make.observation = {{"image_size": None}}
'''


def _env(*paths: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([*map(str, paths), str(ROOT), os.environ.get("PYTHONPATH", "")])}


def _eval(bundle: Path, methods: str, out: Path, env: dict[str, str], episodes: int = 3, workers: int = 1) -> subprocess.CompletedProcess:
    cmd = [str(Path(sys.executable).parent / "pomp-eval"), str(bundle), "--protocol", "avdb", "--methods", methods, "--episodes", str(episodes),
           "--workers", str(workers), "--no-progress", "-o", str(out)]  # fmt: skip
    return subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)


def _rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(path.read_text().splitlines()))


@pytest.mark.slow
def test_the_examples_are_scored_beside_pomp_in_one_report(tiny_bundle, tmp_path):
    """What CI runs: ``pomp-eval TINY --methods examples.random_agent:make,examples.greedy_agent:make,pomp``
    (two workers: spawned processes load the agents by their addresses)."""
    report = tmp_path / "report"
    ev = _eval(tiny_bundle, f"{EXAMPLES},pomp", report, _env(), workers=2)
    assert ev.returncode == 0, ev.stderr
    table = (report / "table.md").read_text()
    for label in ("| Random agent (Gymnasium) |", "| Greedy agent (Gymnasium) |", "| POMP |"):
        assert label in table
    rows = _rows(report / "episodes.csv")
    assert sorted({r["method"] for r in rows}) == ["examples.greedy_agent:make", "examples.random_agent:make", "pomp"]
    assert len(rows) == 9
    for name in ("examples.random_agent:make", "examples.greedy_agent:make", "pomp"):
        assert (report / "aos" / f"{name}.json").is_file()
    assert (report / "eval.rrd").is_file()
    results = json.loads((report / "results.json").read_text())
    assert set(results["mean"]) == {"examples.random_agent:make", "examples.greedy_agent:make", "pomp"}
    again = _eval(tiny_bundle, f"{EXAMPLES},pomp", report, _env())
    assert again.returncode == 0 and "9 episodes (0 run, 9 resumed)" in again.stdout, again.stdout + again.stderr


def test_an_edited_agent_is_run_again_and_an_unchanged_one_resumed(tiny_bundle, tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    module = site / "edited_agent.py"
    module.write_text(AGENT.format(body="turns on the spot", answer=2))
    report = tmp_path / "report"
    first = _eval(tiny_bundle, "edited_agent:make,random", report, _env(site), episodes=2)
    assert first.returncode == 0 and "4 episodes (4 run, 0 resumed)" in first.stdout, first.stderr
    assert "| edited_agent:make |" in (report / "table.md").read_text()  # no label: its address
    same = _eval(tiny_bundle, "edited_agent:make,random", report, _env(site), episodes=2)
    assert "4 episodes (0 run, 4 resumed)" in same.stdout, same.stdout + same.stderr
    module.write_text(AGENT.format(body="turns the other way", answer=3))
    edited = _eval(tiny_bundle, "edited_agent:make,random", report, _env(site), episodes=2)
    assert "4 episodes (2 run, 2 of them stale" in edited.stdout and "2 resumed" in edited.stdout, edited.stdout + edited.stderr
    paths = {r["path"].split()[0] for r in _rows(report / "episodes.csv") if r["method"] == "edited_agent:make"}
    assert paths == {"rotate_ccw"}


def test_provenance_hashes_the_agent_module_and_the_built_ins_keep_their_keys(tiny_scene, tiny_bundle):
    target, starts = sorted(starts_by_name(tiny_scene).items())[0]
    spec = EpisodeSpec(str(tiny_bundle), target, starts[0], "examples.greedy_agent:make")
    digest = hashlib.sha256((ROOT / "examples" / "greedy_agent.py").read_bytes()).hexdigest()
    assert provenance(spec)["method_source"] == digest
    assert "method_source" not in provenance(EpisodeSpec(str(tiny_bundle), target, starts[0], "pomp"))
    assert registry.label("examples.greedy_agent:make") == "Greedy agent (Gymnasium)"


def test_the_agent_sees_only_the_environment_s_observation(tiny_scene, tiny_bundle, tmp_path, monkeypatch):
    site = tmp_path / "site"
    site.mkdir()
    (site / "spy_agent.py").write_text(AGENT.format(body="moves at random", answer="int(self.rng.integers(4))"))
    monkeypatch.syspath_prepend(str(site))
    target, starts = sorted(starts_by_name(tiny_scene).items())[0]
    episode = play_episode(EpisodeSpec(str(tiny_bundle), target, starts[0], "spy_agent:make", max_steps=20, seed=1))
    import spy_agent

    calls = spy_agent.SPY
    assert calls[0][0] == "reset" and [c[0] for c in calls[1:]] == ["act"] * 20  # not asked at the last pose
    assert set(calls[0][2]) == {"step", "image", "blocked", "target", "target_ids", "start_image", "max_steps", "bundle_dir",
                                "frame_size", "actions"}  # fmt: skip
    assert all(set(c[1]) == {"pose", "boxes", "n_boxes"} for c in calls)
    assert not set(map(str, calls[0][2].values())) & set(episode.success_images)
    from pipelines.episode.context import bundle_and_scene

    graph = bundle_and_scene(tiny_bundle)[0].pose_graph
    assert [int(c[1]["pose"]) for c in calls[1:]] == [graph.index_of(st.pose) for st in episode.steps[:-1]]


@pytest.mark.parametrize(("methods", "message"), [
    ("no_such_agent_module:make", "method 'no_such_agent_module:make': cannot import 'no_such_agent_module' (ModuleNotFoundError"),
    ("examples.random_agent:nothing", "method 'examples.random_agent:nothing': 'examples.random_agent' has no callable 'nothing'"),
])
def test_a_bad_address_is_one_line(tiny_bundle, tmp_path, methods, message):
    ev = _eval(tiny_bundle, methods, tmp_path / "r", _env())
    lines = [ln for ln in ev.stderr.splitlines() if ln.strip()]
    assert ev.returncode != 0 and len(lines) == 1 and lines[0].startswith("Error:") and message in lines[0], ev.stderr
    assert not (tmp_path / "r").exists()


def test_an_answer_that_is_not_an_action_fails_naming_the_agent(tiny_scene, tiny_bundle, tmp_path, monkeypatch):
    site = tmp_path / "site"
    site.mkdir()
    (site / "bad_agent.py").write_text(AGENT.format(body="answers 7", answer=7))
    monkeypatch.syspath_prepend(str(site))
    target, starts = sorted(starts_by_name(tiny_scene).items())[0]
    with pytest.raises(Exception, match=r"method 'bad_agent:make': act\(\) returned 7, not an action 0-4"):
        play_episode(EpisodeSpec(str(tiny_bundle), target, starts[0], "bad_agent:make"))


@pytest.mark.slow
def test_an_entry_point_names_an_outside_policy(tiny_scene, tiny_bundle, tmp_path):
    site = tmp_path / "site"
    dist = site / "greedy_plugin-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: greedy-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[pomp.methods]\ngreedy = examples.greedy_agent:make\n")
    report = tmp_path / "report"
    ev = _eval(tiny_bundle, "greedy,random", report, _env(site), episodes=2)
    assert ev.returncode == 0, ev.stderr
    assert "| Greedy agent (Gymnasium) |" in (report / "table.md").read_text()
    assert {r["method"] for r in _rows(report / "episodes.csv")} == {"greedy", "random"}
    target, starts = sorted(starts_by_name(tiny_scene).items())[0]
    run = subprocess.run([str(Path(sys.executable).parent / "pomp-run"), str(tiny_bundle), "--target", target, "--start", starts[0],
                          "--method", "greedy", "--no-rrd", "-o", str(tmp_path / "run")], env=_env(site), capture_output=True, text=True)  # fmt: skip
    assert run.returncode == 0, run.stderr
