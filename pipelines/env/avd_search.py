"""``pomp/AVDSearch-v0``: active visual search on a map bundle as a Gymnasium environment.

Its step is the episode's (`pipelines.episode.stepper.EpisodeStepper`: the same moves, blocked
moves, detector and budget as ``pomp-run`` and ``pomp-eval``), its observation and actions are
`pipelines.env.observation`'s. ``terminated`` when the agent stops (action 4), ``truncated`` after
``max_steps`` moves.

Rewards: the POMP paper's POMDP (`planning.config.RewardConfig`, the episode's
``planner.rewards``). In the POMDP a move whose new pose sees the target *and* whose detection fires
earns ``found_reward`` and ends the search; any other move costs ``step_reward``, or
``revisit_reward`` when it reaches a pose visited before in the episode (a blocked move stays, so
it is a revisit). The environment cannot pay on "sees the target": that is ground truth, and the
reward would reveal it. It pays on what the POMDP's observation is, the detector reporting the
target (``n_boxes > 0``), which under the paper's deterministic detector model is the same event:

- a move to a frame where the detector reports the target, the first such frame of the episode
  (the start frame included): ``found_reward`` (once: the POMDP's search ends there; the
  environment goes on, so the agent can approach the target and stop, at step costs);
- any other move: ``revisit_reward`` if its pose was visited before in the episode, else
  ``step_reward``;
- ``stop``: 0.

``info`` holds, every step, the moves made, the image name and whether the move was blocked (at
reset also the target, the budget, the bundle and the frame size: `Observer.reset_info`). At the
end of the episode (terminated or truncated) it adds the benchmark's verdicts: ``success``
(AVD's: the final image is in the target's success set), ``eat_success`` (EAT's: the final frame's
best box overlaps a ground-truth box with IoU > 0.3), ``is_success`` (the one named by
``success``), ``path_length``, ``shortest_path_length``, ``closest_path_length``, ``spl_ratio``
and ``final_image``. Before the end, neither the observation nor ``info`` holds anything of the
success set or the ground-truth boxes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium
from gymnasium import spaces

from common.errors import PompError
from pipelines.avdb.files import scene_benchmark_files
from pipelines.avdb.metrics import CRITERIA
from pipelines.env.observation import ACTIONS, STOP, ObservationConfig, Observer, move_index, observation_space
from pipelines.episode.context import EpisodeContext, bundle_and_scene
from pipelines.episode.detectors.parse import parse_detector_spec
from pipelines.episode.settings import EpisodeSettings, episode_settings
from pipelines.episode.spec import EpisodeSpec
from pipelines.episode.stepper import EpisodeStepper, Frame
from pipelines.episode.targets import resolve_target


class AVDSearchEnv(gymnasium.Env):
    """Search a bundle's scene for a target, move by move (see the module).

    Args:
        bundle: the map bundle directory (synthetic or real, ``rgbd`` or ``posegraph``).
        target: AVD instance name or EAT group name; None: drawn at each reset from the scene's
            present instances (with the reset's seed).
        start: start image name; None: drawn at each reset from the benchmark's initial positions
            of the target (``AVDB/AOS_initial_positions.json``), else from every pose.
        detector: detector spec, as ``pomp-run --detector`` (``gt``, ``noisy:...``, ``file:PATH``, ...).
        max_steps: the move budget, moves.
        success: the criterion ``info["is_success"]`` reports at the end, ``avdb`` or ``eat``.
        settings: ``GROUP.KEY=VALUE`` overrides of the episode's settings (``planner.rewards.*``,
            ``success_rule.*``), or resolved `EpisodeSettings`.
        image_size, depth, max_boxes, online: the observation's parts (`ObservationConfig`).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        bundle: str | Path,
        target: str | None = None,
        start: str | None = None,
        detector: str = "gt",
        max_steps: int = 100,
        success: str = "avdb",
        settings: Sequence[str] | EpisodeSettings = (),
        image_size: tuple[int, int] | None = (160, 90),
        depth: bool = True,
        max_boxes: int = 8,
        online: bool = False,
    ) -> None:
        if success not in CRITERIA:
            raise PompError(f"success criterion {success!r} is not one of {CRITERIA}")
        if max_steps < 1:
            raise PompError(f"max_steps must be >= 1, got {max_steps}")
        self._bundle_dir = str(Path(bundle).resolve())
        bundle_, scene = bundle_and_scene(self._bundle_dir)
        self._scene = scene
        if target is not None:
            resolve_target(target, scene)  # an unknown name fails here, not at the first reset
        parse_detector_spec(detector)  # so does a malformed detector spec
        self._target, self._start, self._detector = target, start, detector
        self._max_steps, self._success = int(max_steps), success
        self._settings = settings if isinstance(settings, EpisodeSettings) else episode_settings(settings)
        self._config = ObservationConfig(tuple(image_size) if image_size is not None else None, depth, max_boxes, online)
        self.action_space = spaces.Discrete(len(ACTIONS))
        self.observation_space = observation_space(bundle_, scene, self._config)
        self._world: EpisodeStepper | None = None

    # -- the episode ---------------------------------------------------------------------------
    def _draw_episode(self, options: dict[str, Any]) -> tuple[str, str]:
        """The reset's (target, start image): given, or drawn from ``self.np_random``."""
        rng, scene = self.np_random, self._scene
        target = options.get("target", self._target)
        if target is None:
            names = sorted(scene.present_instances)
            target = names[int(rng.integers(len(names)))]
        start = options.get("start", self._start)
        if start is None:
            ids = resolve_target(target, scene)
            initial = scene_benchmark_files(scene).initial_positions or {}
            names = sorted({n for iid, starts in initial.items() if iid in ids for n in starts})
            names = names or [im.name for im in scene.images]
            start = names[int(rng.integers(len(names)))]
        return target, start

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode (``options``: ``target``, ``start`` for this one); the same seed gives the same episode."""
        super().reset(seed=seed)
        target, start = self._draw_episode(dict(options or {}))
        spec = EpisodeSpec(self._bundle_dir, target, start, detector=self._detector, max_steps=self._max_steps,
                           seed=0 if seed is None else int(seed), settings=self._settings)  # fmt: skip
        try:
            ctx = EpisodeContext.load(spec)
        except KeyError as exc:
            raise PompError(f"{self._bundle_dir}: {exc.args[0]}") from None
        self._rewards = ctx.planner.rewards
        self._world = EpisodeStepper(ctx)
        self._observer = Observer(ctx, self._config)
        frame = self._world.frame
        self._visited = {frame.pose}
        self._found = bool(frame.detections)
        self._obs = self._observer.observe(frame)
        return self._obs, self._observer.reset_info(frame)

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        world = self._world
        if world is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        if world.done:
            raise gymnasium.error.ResetNeeded("the episode is over; call reset()")
        if not self.action_space.contains(action):
            raise gymnasium.error.InvalidAction(f"action {action!r} is not in {self.action_space}")
        action = int(action)
        if action == STOP:
            frame, reward = world.stop(), 0.0  # the agent stays: the observation is the last one
        else:
            frame = world.move(move_index(world.ctx, action))
            reward = self._reward(frame)
            self._obs = self._observer.observe(frame)
        info = self._observer.info(frame, moved=action != STOP)
        if world.done:
            info |= self._verdicts(frame)
        return self._obs, reward, world.stopped, world.at_end and not world.stopped, info

    def _reward(self, frame: Frame) -> float:
        """The move's reward (see the module)."""
        r = self._rewards
        found = bool(frame.detections) and not self._found
        self._found |= bool(frame.detections)
        revisit = frame.pose in self._visited
        self._visited.add(frame.pose)
        return float(r.found_reward if found else r.revisit_reward if revisit else r.step_reward)

    def _verdicts(self, frame: Frame) -> dict[str, Any]:
        """What ``info`` adds at the end: the benchmark's verdicts and lengths."""
        m = self._world.metrics([])
        return {
            "success": m.success, "eat_success": m.eat_success, "is_success": m.succeeded(self._success),
            "path_length": m.path_length, "shortest_path_length": m.shortest_path_length,
            "closest_path_length": m.closest_path_length, "spl_ratio": m.spl_ratio, "final_image": frame.image,
        }
