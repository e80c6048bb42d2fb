"""A random agent: uniformly random moves until the detector reports the target, then ``stop``.

Score it beside POMP (from the repository root)::

    pomp-eval BUNDLE --protocol avdb --methods examples.random_agent:make,pomp -o report

or run one episode through Gymnasium: ``python -m examples.random_agent BUNDLE TARGET``.
"""

from __future__ import annotations

import sys

import numpy as np

FORWARD, BACKWARD, ROTATE_CW, ROTATE_CCW, STOP = range(5)  # the environment's actions (AVD's numbering)


class RandomAgent:
    """Moves at random; stops at the first frame in which the detector reports the target."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, observation: dict, info: dict) -> None:
        pass

    def act(self, observation: dict) -> int:
        if observation["n_boxes"] > 0:
            return STOP
        return int(self.rng.integers(STOP))  # one of the four moves


def make(seed: int = 0) -> RandomAgent:
    """One agent per episode (what ``pomp-eval --methods examples.random_agent:make`` calls)."""
    return RandomAgent(seed)


make.label = "Random agent (Gymnasium)"
make.observation = {"image_size": None}  # it reads no pixels: skip loading the frames


def run_one(agent_factory, bundle: str, target: str, seed: int = 0) -> dict:
    """One episode of ``pomp/AVDSearch-v0`` driven by an agent of `agent_factory`; the final ``info``."""
    import gymnasium

    import pipelines  # noqa: F401  (registers pomp/AVDSearch-v0)

    env = gymnasium.make("pomp/AVDSearch-v0", bundle=bundle, target=target, **getattr(agent_factory, "observation", {}))
    agent = agent_factory(seed=seed)
    observation, info = env.reset(seed=seed)
    agent.reset(observation, info)
    done = False
    while not done:
        observation, reward, terminated, truncated, info = env.step(agent.act(observation))
        done = terminated or truncated
    return info


if __name__ == "__main__":
    final = run_one(make, sys.argv[1], sys.argv[2])
    print({k: final[k] for k in ("success", "eat_success", "path_length", "shortest_path_length", "final_image")})
