"""A greedy agent: turns toward the detector's best box and walks up to it, else explores.

- A box in view: rotate toward it until its centre is within the middle third of the frame, then
  walk forward; stop once the box fills `NEAR_FRACTION` of the frame's height or the way forward is
  blocked. A forward move that loses the box (too close, or past it) is undone, then it stops.
- Nothing in view: look around once at each new spot (a full turn, 12 rotations of 30 degrees),
  then walk forward; where a move is blocked, turn a random way (seeded).

Score it beside POMP (from the repository root)::

    pomp-eval BUNDLE --protocol avdb --methods examples.greedy_agent:make,pomp -o report

or run one episode through Gymnasium: ``python -m examples.greedy_agent BUNDLE TARGET``.
"""

from __future__ import annotations

import sys

import numpy as np

FORWARD, BACKWARD, ROTATE_CW, ROTATE_CCW, STOP = range(5)  # the environment's actions (AVD's numbering)
#: Stop when the best box is at least this tall, a fraction of the frame's height.
NEAR_FRACTION = 0.3
#: Rotations of a full turn (AVD's views are 30 degrees apart).
TURN = 12


class GreedyAgent:
    """See the module."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, observation: dict, info: dict) -> None:
        self.width, self.height = info["frame_size"]
        self.pose, self.last = int(observation["pose"]), None
        self.turns_left = TURN  # look around at the start spot
        self.approaching = False  # the last move was a forward move toward a box
        self.backing_off = False  # the last move undid one that lost the box

    def act(self, observation: dict) -> int:
        pose = int(observation["pose"])
        blocked = self.last in (FORWARD, BACKWARD) and pose == self.pose
        self.pose = pose
        self.last = self._choose(observation, blocked)
        return self.last

    def _choose(self, observation: dict, blocked: bool) -> int:
        if self.backing_off:
            return STOP
        sees = observation["n_boxes"] > 0
        if self.approaching and not sees and not blocked:
            self.approaching, self.backing_off = False, True
            return BACKWARD  # that step lost the box: go back to where it was in view
        self.approaching = False
        if sees:
            return self._toward(observation["boxes"][0], blocked)  # the detector's best box
        if self.last == FORWARD and not blocked:
            self.turns_left = TURN  # a new spot: look around it
        if self.turns_left > 0:
            self.turns_left -= 1
            return ROTATE_CW
        if blocked:
            return int(self.rng.choice([ROTATE_CW, ROTATE_CCW]))
        return FORWARD

    def _toward(self, box: np.ndarray, blocked: bool) -> int:
        xmin, ymin, xmax, ymax = box[:4]
        offset = (xmin + xmax) / 2 / self.width - 0.5  # -0.5 (left edge) .. 0.5 (right edge)
        if offset < -1 / 6:
            return ROTATE_CCW  # turning left is counter-clockwise seen from above
        if offset > 1 / 6:
            return ROTATE_CW
        if (ymax - ymin) >= NEAR_FRACTION * self.height or (blocked and self.last == FORWARD):
            return STOP
        self.approaching = True
        return FORWARD


def make(seed: int = 0) -> GreedyAgent:
    """One agent per episode (what ``pomp-eval --methods examples.greedy_agent:make`` calls)."""
    return GreedyAgent(seed)


make.label = "Greedy agent (Gymnasium)"
make.observation = {"image_size": None}  # it reads only the boxes: skip loading the frames


if __name__ == "__main__":
    from examples.random_agent import run_one

    final = run_one(make, sys.argv[1], sys.argv[2])
    print({k: final[k] for k in ("success", "eat_success", "path_length", "shortest_path_length", "final_image")})
