"""What defines one search episode, and what it yields: the contract between `pomp-run` and
`pomp-eval`. An episode is a pure function of its spec: same spec, same result."""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field
from typing import Any

from common.config import canonical_json
from pipelines.avdb.metrics import EpisodeMetrics
from pipelines.episode.settings import EpisodeSettings

#: The evidence rule's version in the keys of the episodes that use it (`EpisodeSpec.key_fields`):
#: episodes run under the counting rule before it are not the same experiment, and are run again.
EVIDENCE_RULE = "log-odds-1"



@dataclass(frozen=True)
class EpisodeSpec:
    """Inputs of one episode.

    Attributes:
        bundle_dir: map bundle directory (absolute path recommended).
        target: AVD instance name or EAT equivalence-group name.
        start_image: AVD image name of the start pose.
        method: a registered method (`pipelines.episode.registry`).
        detector: detector spec (``gt``, ``noisy:miss=R,fp=Q,seed=S[,model=counts|per-box]``, ``file:PATH``, ``torchscript:PATH``).
        max_steps: move budget (moves, not poses).
        seed: seed of every random draw in the episode (planner, random walk).
        settings: the resolved planner, docking and success-rule settings
            (`pipelines.episode.settings.EpisodeSettings`).
    """

    bundle_dir: str
    target: str
    start_image: str
    method: str = "pomp"
    detector: str = "gt"
    max_steps: int = 100
    seed: int = 0
    settings: EpisodeSettings = field(default_factory=EpisodeSettings)

    def __post_init__(self) -> None:
        from common.errors import PompError
        from pipelines.episode.registry import method

        try:
            method(self.method)  # an outside policy's address is loaded here
        except PompError as exc:
            raise ValueError(str(exc)) from None

    def key_fields(self) -> dict[str, Any]:
        """What `key` hashes: the spec's fields, the settings as the overrides that rebuild them
        from the defaults (`pipelines.episode.settings.EpisodeSettings.changed`), under the names
        episodes carried when they held override strings (``planner_overrides``, the success
        rule's as ``destination_overrides``, docking's only when there are any), so report
        folders written then still resume where their overrides were written canonically: the
        paper's rule (``evidence.enabled=false``) is keyed as its old planner override
        ``verification.enabled=false``; the evidence rule as ``evidence_rule``, its version
        `EVIDENCE_RULE` and its resolved settings, so the counting rule's episodes are run again)."""
        fields = asdict(self)
        del fields["settings"]
        fields["planner_overrides"] = list(self.settings.changed("planner"))
        fields["destination_overrides"] = list(self.settings.changed("success_rule"))
        docking = self.settings.changed("docking")
        if docking:
            fields["docking_overrides"] = list(docking)
        from pipelines.episode.registry import method

        if "evidence" in method(self.method).settings:
            if self.settings.evidence.enabled:
                fields["evidence_rule"] = {"version": EVIDENCE_RULE, **asdict(self.settings.evidence)}  # resolved: a new default is a new experiment
            else:  # the paper's rule, keyed as it was when it was a planner setting
                fields["planner_overrides"].append("verification.enabled=false")
        return fields

    def key(self) -> str:
        """Stable identifier of the inputs (sha256 of their canonical JSON, 16 hex digits)."""
        return hashlib.sha256(canonical_json(self.key_fields()).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of one episode: the benchmark's metrics plus bookkeeping.

    Attributes:
        spec: what was run.
        metrics: the AVD benchmark's metrics (`pipelines.avdb.metrics.EpisodeMetrics`).
        wall_seconds: wall time of the whole episode, seconds.
        final_image: image name of the final pose.
        path: the actions taken, by name (what AVD's evaluator replays from the start).
    """

    spec: EpisodeSpec
    metrics: EpisodeMetrics
    wall_seconds: float
    final_image: str
    path: tuple[str, ...] = ()

    def metrics_json(self) -> dict[str, Any]:
        """The content of ``metrics.json``: the metrics, then the final image and the wall time."""
        return {**self.metrics.to_dict(), "final_image": self.final_image, "wall_seconds": self.wall_seconds}

    def row(self) -> dict[str, Any]:
        """Flat dict for episodes.csv (``path``: the action names, space-separated)."""
        s, m = self.spec, self.metrics
        return {
            "key": s.key(),
            "bundle": s.bundle_dir,
            "target": s.target,
            "start": s.start_image,
            "method": s.method,
            "detector": s.detector,
            "seed": s.seed,
            "max_steps": s.max_steps,
            "success": int(m.success),
            "eat_success": int(m.eat_success),
            "path_length": m.path_length,
            "shortest_path_length": m.shortest_path_length,
            "closest_path_length": m.closest_path_length,
            "spl_ratio": round(m.spl_ratio, 6),
            "detected_at_step": m.detected_at_step,
            "final_image": self.final_image,
            "path": " ".join(self.path),
            "planning_step_seconds": round(m.planning_step_seconds, 6),
            "wall_seconds": round(self.wall_seconds, 4),
        }

