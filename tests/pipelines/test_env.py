"""``pomp/AVDSearch-v0`` (`pipelines.env`): Gymnasium's own checker passes on a synthetic and on a
real pose-graph bundle, the same seed gives the same episode, the rewards and ends are the
POMDP's, vector environments work, and nothing before the end reveals the success set or the
ground-truth boxes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pipelines  # noqa: F401  (registers the environment)
from mapping.avd import load_scene
from pipelines.env import ENV_ID
from pipelines.env.observation import ACTIONS, STOP
from pipelines.episode.context import EpisodeContext
from pipelines.episode.spec import EpisodeSpec
from planning.config import RewardConfig
from tests.avd_fixtures import starts_by_name

ROOT = Path(__file__).resolve().parents[2]
#: What `info` may hold before the episode ends (`pipelines.env.observation.Observer`).
STEP_INFO = {"step", "image", "blocked"}
RESET_INFO = STEP_INFO | {"target", "target_ids", "start_image", "max_steps", "bundle_dir", "frame_size", "actions"}
VERDICTS = {"success", "eat_success", "is_success", "path_length", "shortest_path_length", "closest_path_length", "spl_ratio", "final_image"}


def _checked(env: gymnasium.Env) -> list[str]:
    """Run Gymnasium's checker; the warnings it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    return [str(w.message) for w in caught]


def _episode(env: gymnasium.Env, seed: int, actions: list[int]) -> list:
    """Everything the agent gets over `actions` (stopping early at the end) after ``reset(seed)``."""
    obs, info = env.reset(seed=seed)
    seen = [(obs, info)]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        seen.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return seen


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


def test_registered_on_import_and_made_by_module_name_in_a_fresh_interpreter(tiny_bundle):
    assert ENV_ID in gymnasium.registry
    # Gymnasium 1.x imports the module before the colon: nothing needs importing first
    code = ("import gymnasium; env = gymnasium.make('pipelines:pomp/AVDSearch-v0', bundle=%r, image_size=None); "
            "obs, info = env.reset(seed=0); print(sorted(obs), info['target'])") % str(tiny_bundle)  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("['boxes', 'n_boxes', 'pose']")


def test_check_env_passes_on_the_tiny_bundle(tiny_bundle):
    env = gymnasium.make(ENV_ID, bundle=tiny_bundle)
    assert set(env.observation_space.spaces) == {"pose", "boxes", "n_boxes", "rgb", "depth"}  # an rgbd scene
    assert _checked(env) == []
    online = gymnasium.make(ENV_ID, bundle=tiny_bundle, image_size=None, online=True)
    assert set(online.observation_space.spaces) == {"pose", "boxes", "n_boxes", "known_map"}
    assert _checked(online) == []
    obs, _ = online.reset(seed=0)
    first = int((obs["known_map"] != 255).sum())
    for _ in range(3):
        obs, *_ = online.step(ACTIONS.index("rotate_cw"))
    assert 0 < first < int((obs["known_map"] != 255).sum())  # the known map grows as the agent looks around


@pytest.mark.real_avd
def test_check_env_passes_on_a_real_pose_graph_bundle(tmp_path_factory):
    from mapping.datasets import default_avd_root
    from pipelines.mapbuild.orchestrator import build_map

    root = default_avd_root()
    if not (root / "Home_005_2").is_dir():
        pytest.skip(f"real AVD metadata not found at {root} (set POMP_AVD_ROOT)")  # as every real_avd test
    bundle = tmp_path_factory.mktemp("real") / "Home_005_2"
    build_map(root / "Home_005_2", bundle, source="posegraph", rrd=False)
    env = gymnasium.make(ENV_ID, bundle=bundle, target="coca_cola_glass_bottle", max_steps=125)
    assert set(env.observation_space.spaces) == {"pose", "boxes", "n_boxes"}  # AVD's metadata: no frames, no depth
    assert _checked(env) == []
    rng = np.random.default_rng(0)
    seen = _episode(env, 7, [int(a) for a in rng.integers(0, STOP, 200)])
    assert seen[-1][3] and set(seen[-1][4]) == STEP_INFO | VERDICTS  # truncated at the budget, with the verdicts
    assert seen[-1][4]["path_length"] == 125


def test_the_same_seed_gives_the_same_episode(tiny_bundle):
    env = gymnasium.make(ENV_ID, bundle=tiny_bundle, detector="noisy:miss=0.3,fp=0.2,seed=4", max_steps=40)
    actions = [int(a) for a in np.random.default_rng(1).integers(0, len(ACTIONS), 60)]
    first = _episode(env, 11, actions)
    again = _episode(gymnasium.make(ENV_ID, bundle=tiny_bundle, detector="noisy:miss=0.3,fp=0.2,seed=4", max_steps=40), 11, actions)
    assert _same(first, again)
    starts = {_episode(env, s, [])[0][1]["start_image"] for s in range(8)}
    assert len(starts) > 1  # the seed draws the episode (target and start) when they are not given


def test_rewards_ends_and_blocked_moves(tiny_scene, tiny_bundle):
    target, starts = sorted(starts_by_name(tiny_scene).items())[0]
    r = RewardConfig()
    env = gymnasium.make(ENV_ID, bundle=tiny_bundle, target=target, start=starts[0], max_steps=6, image_size=None)
    obs, info = env.reset(seed=0)
    assert set(info) == RESET_INFO and info["step"] == 0 and info["max_steps"] == 6
    ctx = EpisodeContext.load(EpisodeSpec(str(tiny_bundle), target, starts[0]))
    blocked = [a for a in range(4) if ctx.moves.transitions[int(obs["pose"]), a] == int(obs["pose"])]
    found = int(obs["n_boxes"]) > 0
    visited = {int(obs["pose"])}
    for k, a in enumerate([blocked[0] if blocked else 2, 2, 2, 0, 3, 1]):
        obs, reward, terminated, truncated, info = env.step(a)
        pose = int(obs["pose"])
        if int(obs["n_boxes"]) and not found:
            expected, found = r.found_reward, True
        else:
            found |= int(obs["n_boxes"]) > 0
            expected = r.revisit_reward if pose in visited else r.step_reward
        visited.add(pose)
        assert reward == expected and info["step"] == k + 1 and not terminated
        if k == 0 and blocked:
            assert info["blocked"] and reward == r.revisit_reward  # a blocked move stays, counts, and is a revisit
        assert truncated == (k == 5) and (set(info) == STEP_INFO | VERDICTS) == truncated
    assert info["path_length"] == 6
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(0)
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(STOP)
    assert terminated and not truncated and reward == 0.0 and info["path_length"] == 0 and not info["blocked"]
    assert info["final_image"] == starts[0] and info["is_success"] == info["success"]


def test_a_sync_vector_env_steps_two_episodes(tiny_bundle):
    envs = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(ENV_ID, bundle=tiny_bundle, max_steps=5) for _ in range(2)])
    obs, info = envs.reset(seed=[0, 1])
    assert obs["boxes"].shape == (2, 8, 6) and obs["rgb"].shape == (2, 90, 160, 3) and obs["pose"].shape == (2,)
    ended = np.zeros(2, dtype=bool)
    for _ in range(6):  # past the budget: the vector env resets each episode at the next step
        obs, reward, terminated, truncated, info = envs.step(np.array([0, 2]))
        ended |= truncated
        assert reward.shape == (2,) and envs.observation_space.contains(obs)
    assert ended.all()
    envs.close()


def _walk_values(value, depth: int = 0):
    """Every leaf reachable from `value` through containers and public attributes (a few levels)."""
    if depth > 4:
        return
    yield value
    if isinstance(value, dict):
        for k, v in value.items():
            yield k
            yield from _walk_values(v, depth + 1)
    elif isinstance(value, (list, tuple, set, frozenset)):
        for v in value:
            yield from _walk_values(v, depth + 1)
    elif hasattr(value, "__dict__") and not isinstance(value, type):
        for k, v in vars(value).items():
            if not k.startswith("_"):
                yield from _walk_values(v, depth + 1)


def test_nothing_before_the_end_reveals_the_success_set_or_ground_truth(tiny_scene, tiny_bundle, tmp_path):
    """A detector that reports nothing: an agent that looks everywhere, and reads every public
    attribute of the environment, learns neither where the target is nor where success is."""
    scene = load_scene(tiny_scene)
    target, starts = sorted(starts_by_name(tiny_scene).items())[0]
    dets = tmp_path / "nothing.json"
    dets.write_text(json.dumps({im.name: [] for im in scene.images}))
    ctx = EpisodeContext.load(EpisodeSpec(str(tiny_bundle), target, starts[0], detector=f"file:{dets}"))
    secrets = set(ctx.success_images) | {frozenset(ctx.success_images), frozenset(ctx.success_poses)}
    truth = {tuple(float(v) for v in (b.xmin, b.ymin, b.xmax, b.ymax)) for im in scene.images for b in im.boxes if b.instance_id in ctx.target_ids}
    assert truth and ctx.success_images

    env = gymnasium.make(ENV_ID, bundle=tiny_bundle, target=target, start=starts[0], detector=f"file:{dets}", max_steps=400)
    obs, info = env.reset(seed=0)
    assert set(info) == RESET_INFO
    rng = np.random.default_rng(0)
    seen_poses, rewards = set(), set()
    for _ in range(399):
        for leaf in _walk_values((obs, info, env, env.unwrapped)):
            if isinstance(leaf, (str, frozenset)):
                assert leaf not in secrets or leaf == info["image"], f"{leaf!r} reveals the success set"
        assert int(obs["n_boxes"]) == 0 and not obs["boxes"].any()  # the detector's boxes: none, wherever the target is
        assert not any(tuple(row[:4]) in truth for row in obs["boxes"])
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(0, STOP)))
        seen_poses.add(int(obs["pose"]))
        rewards.add(reward)
        assert not (terminated or truncated) and set(info) == STEP_INFO  # no verdict before the end
    assert seen_poses & ctx.success_poses  # it stood on the success set, and was not told
    assert rewards <= {RewardConfig().step_reward, RewardConfig().revisit_reward}  # no reward gave it away
    obs, reward, terminated, truncated, info = env.step(STOP)
    assert terminated and VERDICTS <= set(info)  # at the end, the verdicts
