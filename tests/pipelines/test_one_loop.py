"""One definition of a step (`pipelines.episode.stepper.EpisodeStepper`): `pomp-run` and the
Gymnasium environment step the same episode. For the same seed, POMP driven through
``pomp/AVDSearch-v0`` (its policy fed only what the environment returns) makes the moves
`pomp-run` makes; an outside agent run by `pomp-run` makes the moves it makes in the environment."""

from __future__ import annotations

import json

import gymnasium
import pytest
from click.testing import CliRunner

import pipelines  # noqa: F401  (registers the environment)
from examples.greedy_agent import make as make_greedy
from mapping.avd_files import Box
from pipelines.cli.run import command as run_command
from pipelines.env import ENV_ID
from pipelines.env.observation import ACTIONS, STOP
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection
from pipelines.episode.registry import method
from pipelines.episode.spec import EpisodeSpec
from tests.avd_fixtures import starts_by_name

MAX_STEPS = 30


def _pomp_run(bundle, target: str, start: str, method_name: str, detector: str, seed: int, out) -> dict:
    args = [str(bundle), "--target", target, "--start", start, "--method", method_name, "--detector", detector,
            "--max-steps", str(MAX_STEPS), "--seed", str(seed), "--no-rrd", "-o", str(out)]  # fmt: skip
    res = CliRunner().invoke(run_command, args)
    assert res.exit_code == 0, res.output
    return json.loads((out / "episode.json").read_text())


def _detections(obs: dict) -> list[Detection]:
    """The environment's boxes as the episode loop hands them to a policy."""
    rows = obs["boxes"][: int(obs["n_boxes"])]
    return [Detection(Box(int(r[0]), int(r[1]), int(r[2]), int(r[3]), int(r[4]), 0), float(r[5])) for r in rows]


def _pomp_through_env(bundle, target: str, start: str, detector: str, seed: int) -> tuple[list[str], dict]:
    """POMP's policy, built as ``pomp-run`` builds it, fed only the environment's observations."""
    spec = EpisodeSpec(str(bundle), target, start, "pomp", detector, MAX_STEPS, seed)
    policy = method("pomp").make_policy(EpisodeContext.load(spec))
    env = gymnasium.make(ENV_ID, bundle=bundle, target=target, start=start, detector=detector, max_steps=MAX_STEPS,
                         image_size=None, max_boxes=64)  # fmt: skip
    obs, info = env.reset(seed=seed)
    moves: list[str] = []
    while True:
        pose = int(obs["pose"])
        policy.perceive(info["step"], pose, info["image"], _detections(obs))
        decision = policy.decide(pose, at_end=False)  # the environment truncates before the last pose's decision
        action = STOP if decision.action is None else ACTIONS.index(policy.ctx.actions[decision.action])
        obs, _, terminated, truncated, info = env.step(action)
        if action == STOP:
            return moves, info
        moves.append(ACTIONS[action])
        policy.after_move(decision.action, int(obs["pose"]), lambda o=obs: int(o["n_boxes"] > 0))
        if truncated:
            return moves, info


@pytest.mark.parametrize("detector", ["gt", "noisy:miss=0.3,fp=0.1,seed=2"])
def test_pomp_run_and_pomp_through_the_environment_agree_move_for_move(tiny_scene, tiny_bundle, tmp_path, detector):
    pairs = [(t, s[0]) for t, s in sorted(starts_by_name(tiny_scene).items())][:2]
    for k, (target, start) in enumerate(pairs):
        run = _pomp_run(tiny_bundle, target, start, "pomp", detector, seed=k + 3, out=tmp_path / f"run{k}")
        moves, info = _pomp_through_env(tiny_bundle, target, start, detector, seed=k + 3)
        assert moves == [s["action"] for s in run["steps"] if s["action"] is not None]
        metrics = json.loads((tmp_path / f"run{k}" / "metrics.json").read_text())
        assert info["final_image"] == metrics["final_image"] and info["path_length"] == metrics["path_length"]
        assert (info["success"], info["eat_success"]) == (metrics["success"], metrics["eat_success"])


def test_an_outside_agent_moves_the_same_under_pomp_run_and_in_the_environment(tiny_scene, tiny_bundle, tmp_path):
    target, starts = sorted(starts_by_name(tiny_scene).items())[-1]
    run = _pomp_run(tiny_bundle, target, starts[0], "examples.greedy_agent:make", "gt", seed=5, out=tmp_path / "run")
    env = gymnasium.make(ENV_ID, bundle=tiny_bundle, target=target, start=starts[0], max_steps=MAX_STEPS, **make_greedy.observation)
    agent = make_greedy(seed=5)
    obs, info = env.reset(seed=5)
    agent.reset(obs, info)
    moves, done = [], False
    while not done:
        action = agent.act(obs)
        obs, _, terminated, truncated, info = env.step(action)
        moves += [] if action == STOP else [ACTIONS[action]]
        done = terminated or truncated
    assert moves == [s["action"] for s in run["steps"] if s["action"] is not None]
    assert info["final_image"] == run["steps"][-1]["pose"]
