"""What an episode writes down: one `StepRecord` per step (``episode.json``'s ``steps``), built in
one place, and the finished `Episode`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipelines.episode.detectors import Detection
from pipelines.episode.policy import Decision, Policy
from pipelines.episode.spec import EpisodeResult


@dataclass
class StepRecord:
    """One step of an episode, as written to episode.json.

    Attributes:
        step: step index (0 = the start pose).
        pose: image name of the pose at this step.
        phase: ``search``, ``dock`` or ``random``.
        action: the action taken from this pose, None at the last step.
        observation: 1 if the detector reported the target in this frame, else 0.
        detections: the reported boxes, ``[xmin, ymin, xmax, ymax, instance_id, score]``.
        belief_entropy: belief entropy, nats (None without a belief).
        planning_seconds: planner wall time at this step, seconds.
        simulations: POMCP simulations at this step.
        action_value: the planner's value of the chosen action, None when nothing was planned.
        target_estimate_xyz_m: world target estimate made at this step, metres, or None.
        destination: image name of the docking destination pose in force, or None.
        known_cells: cells of the agent's own map with a known label at the end of this step (the
            frame after its move integrated; ``pomp-online``), None for the methods given the map.
        evidence: the false-positive handling's state after this frame
            (``{"event", "committed", "n_hypotheses"}``, see
            `pipelines.evidence.policy.EvidenceSearchThenDock`), None under the paper's rule.
    """

    step: int
    pose: str
    phase: str
    action: str | None
    observation: int
    detections: list[list[float]]
    belief_entropy: float | None
    planning_seconds: float
    simulations: int
    action_value: float | None
    target_estimate_xyz_m: list[float] | None = None
    destination: str | None = None
    evidence: dict[str, Any] | None = None
    known_cells: int | None = None

    def to_json(self) -> dict[str, Any]:
        """As episode.json holds it (non-finite floats become null)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in self.__dict__.items()}


def step_record(
    step: int,
    image: str,
    phase: str,
    action_name: str | None,
    detections: list[Detection],
    decision: Decision,
    policy: Policy,
    estimate: np.ndarray | None,
) -> StepRecord:
    """The record of a step: the frame, the decision, and the policy's belief and docking state."""
    entropy = decision.belief_entropy if decision.belief_entropy is not None else policy.belief_entropy()
    docker = policy.docker
    return StepRecord(
        step=step,
        pose=image,
        phase=phase,
        action=action_name,
        observation=int(bool(detections)),
        detections=[list(d.row()) for d in detections],
        belief_entropy=entropy,
        planning_seconds=decision.planning_seconds,
        simulations=decision.simulations,
        action_value=decision.value,
        target_estimate_xyz_m=None if estimate is None else [float(v) for v in estimate],
        destination=docker.destination_image if docker is not None and docker.active else None,
        evidence=policy.evidence(),
        known_cells=getattr(policy, "n_known_cells", None),
    )


@dataclass
class Episode:
    """A finished episode: its result, every step, and the target's success set."""

    result: EpisodeResult
    steps: list[StepRecord] = field(default_factory=list)
    success_images: tuple[str, ...] = ()
