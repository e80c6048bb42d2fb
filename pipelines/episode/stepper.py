"""The one definition of an episode's step: where the agent stands, what the detector reports
there, and what a move does (`EpisodeStepper`).

Both drivers of an episode step through it: `pipelines.episode.runner.play_episode`, which asks a
method's `pipelines.episode.policy.Policy` for each move, and the Gymnasium environment
`pipelines.env.avd_search.AVDSearchEnv`, which takes each move from ``env.step(action)``. The
rules, as in AVD's evaluator: a move follows the pose graph's pointer; a blocked move stays where
it is and counts as a move; the episode ends when the agent stops, or after ``max_steps`` moves.
"""

from __future__ import annotations

from dataclasses import dataclass

from mapping.avd import AvdScene
from pipelines.avdb.metrics import EpisodeMetrics, compute_metrics, eat_succeeds
from pipelines.episode.context import EpisodeContext
from pipelines.episode.detectors import Detection


class FrameDetections:
    """The detector's boxes per frame, run once per frame (the belief update looks one pose ahead)."""

    def __init__(self, ctx: EpisodeContext) -> None:
        self.ctx = ctx
        self._seen: dict[str, list[Detection]] = {}

    def __call__(self, image: str) -> list[Detection]:
        if image not in self._seen:
            self._seen[image] = self.ctx.detector.detect(image, self.ctx.target_ids)
        return self._seen[image]


@dataclass(frozen=True)
class Frame:
    """What the agent has at a step.

    Attributes:
        step: moves made so far (0 at the start pose).
        pose: pose index (a node of the bundle's pose graph).
        image: the AVD image name of that pose.
        detections: the detector's boxes of the target in that frame, best first.
        blocked: the move that led here was blocked (the agent stayed where it was).
    """

    step: int
    pose: int
    image: str
    detections: list[Detection]
    blocked: bool = False


class EpisodeStepper:
    """One episode's world, stepped move by move (see the module).

    Attributes:
        ctx: the episode's resolved inputs.
        trail: pose indices, the start first, then the pose after each move.
        stopped: the agent stopped (rather than running out of moves).
        detected_at: the first step whose frame had a detection, -1 while none had.
    """

    def __init__(self, ctx: EpisodeContext) -> None:
        self.ctx = ctx
        self.detect = FrameDetections(ctx)
        self.reset()

    def reset(self) -> Frame:
        """Back to the start pose; its frame."""
        self.trail: list[int] = [self.ctx.start]
        self.stopped = False
        self.detected_at = -1
        self.frame = self._frame(self.ctx.start, blocked=False)
        return self.frame

    def _frame(self, pose: int, blocked: bool) -> Frame:
        image = self.ctx.image_of(pose)
        detections = self.detect(image)
        step = len(self.trail) - 1
        if detections and self.detected_at < 0:
            self.detected_at = step
        return Frame(step, pose, image, detections, blocked)

    @property
    def pose(self) -> int:
        return self.trail[-1]

    @property
    def at_end(self) -> bool:
        """The move budget is spent: no move is left."""
        return len(self.trail) - 1 >= self.ctx.spec.max_steps

    @property
    def done(self) -> bool:
        return self.stopped or self.at_end

    def move(self, action: int) -> Frame:
        """Make move `action` (an index of ``ctx.actions``); the frame reached."""
        if self.done:
            raise RuntimeError(f"the episode is over ({'stopped' if self.stopped else 'move budget spent'}); no move is left")
        if not 0 <= action < len(self.ctx.actions):
            raise ValueError(f"action {action!r} is not an index of the moves {self.ctx.actions}")
        pose = self.pose
        nxt = int(self.ctx.moves.transitions[pose, action])
        self.trail.append(nxt)
        self.frame = self._frame(nxt, blocked=nxt == pose)
        return self.frame

    def stop(self) -> Frame:
        """The agent stops where it stands (the episode ends there)."""
        self.stopped = True
        return self.frame

    def final_eat_success(self) -> bool:
        """EAT's criterion at the current frame (`eat_success`)."""
        return eat_success(self.ctx, self.frame.image, self.frame.detections)

    def metrics(self, planning_seconds: list[float]) -> EpisodeMetrics:
        """The benchmark's metrics of the episode as it stands (`pipelines.avdb.metrics`)."""
        sp = self.ctx.shortest_paths
        return compute_metrics(self.trail, self.ctx.success_poses, sp.nearest, self.detected_at, planning_seconds, sp.closest,
                               self.final_eat_success())  # fmt: skip


def eat_success(ctx: EpisodeContext, final_image: str, detections: list[Detection]) -> bool:
    """EAT's criterion at the final frame: the detector's best box there (the agent's proposal)
    overlaps a ground-truth box of the target with IoU > 0.3 (`pipelines.avdb.metrics`)."""
    return eat_success_at(ctx.scene, ctx.target_ids, final_image, detections)


def eat_success_at(scene: AvdScene, target_ids: frozenset[int], final_image: str, detections: list[Detection]) -> bool:
    """`eat_success` given the scene and the target's ids (a resumed row is checked with it)."""
    proposed = detections[0].box_xyxy if detections else None  # detectors report best first
    truth = [(b.xmin, b.ymin, b.xmax, b.ymax) for b in scene.image(final_image).boxes if b.instance_id in target_ids]
    return eat_succeeds(proposed, truth)
