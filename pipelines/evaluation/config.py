"""Settings of `pomp-eval` beyond its options: one config tree (``--config FILE``,
``--set GROUP.KEY=VALUE``), and what a report directory records of an experiment."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from common.config import canonical_json, from_data, override_list, read_toml, translate_overrides
from docking.destination import DestinationConfig
from pipelines.avdb.success_set import SuccessRuleConfig
from pipelines.episode.settings import KEPT_VERIFICATION_KEYS, EpisodeSettings, moved_verification_keys
from pipelines.evidence.config import EvidenceConfig
from pipelines.evaluation.protocols import ProtocolConfig
from planning.config import PlannerConfig

SWEEP_RATIOS = (0.0, 0.2, 0.4, 0.6, 0.8)
SWEEPS = ("missing", "false-positive")


@dataclass(frozen=True)
class SweepConfig:
    """The robustness sweep of ``--sweep`` (the paper's Figure 4)."""

    ratios: tuple[float, ...] = SWEEP_RATIOS
    """Missing-detection or false-positive ratios swept, fractions in [0, 1]."""

    def __post_init__(self) -> None:
        if not self.ratios or any(not 0.0 <= r <= 1.0 for r in self.ratios) or len(set(self.ratios)) != len(self.ratios):
            raise ValueError(f"ratios must be distinct ratios in [0, 1], got {list(self.ratios)}")


@dataclass(frozen=True)
class ExecutorConfig:
    """How episodes are handed to workers."""

    chunk_size: int = 0
    """Episodes per task sent to a worker, count; 0 picks about four tasks per worker (at most 8 each)."""

    def __post_init__(self) -> None:
        if not 0 <= self.chunk_size <= 10_000:
            raise ValueError(f"chunk_size must be in [0, 10000], got {self.chunk_size}")


@dataclass(frozen=True)
class EvalConfig:
    """The settings of `pomp-eval` beyond its options, one tree (``--config FILE``, ``--set GROUP.KEY=VALUE``):
    the episodes' settings (`pipelines.episode.settings.EpisodeSettings`: ``planner``, ``docking``,
    ``evidence``, ``success_rule``), the protocols', the sweep's and the executor's."""

    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """The POMCP planner, for every episode."""
    docking: DestinationConfig = field(default_factory=DestinationConfig)
    """Docking's destination choice and re-planning, for every episode."""
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)
    """The false-positive handling, for every episode."""
    success_rule: SuccessRuleConfig = field(default_factory=SuccessRuleConfig)
    """How the success set is found (AVDB/ files, else the derived rule)."""
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    """Episode lists and move budgets of the protocols."""
    sweep: SweepConfig = field(default_factory=SweepConfig)
    """The ratios of ``--sweep``."""
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    """How episodes are split among workers."""

    @property
    def episode(self) -> EpisodeSettings:
        """The settings every episode carries."""
        return EpisodeSettings(self.planner, self.docking, self.evidence, self.success_rule)


#: The groups of `EvalConfig`.
EVAL_GROUPS = ("planner", "docking", "evidence", "success_rule", "protocol", "sweep", "executor")
#: Old top-level keys of `EvalConfig` (before the one tree) → the group their strings go to.
LEGACY_LISTS = {"planner_overrides": "planner", "docking_overrides": "docking", "success_rule_overrides": "success_rule"}
LEGACY_KEYS = {"sweep_ratios": "sweep.ratios", "chunk_size": "executor.chunk_size"}


def eval_legacy(key: str, raw: str) -> list[str] | None:
    """The new texts of an old `pomp-eval --set` form, None if `key` is not one."""
    if key in LEGACY_LISTS:
        return [f"{LEGACY_LISTS[key]}.{s}" for s in override_list(raw, f"--set {key}")]
    if key in LEGACY_KEYS:
        return [f"{LEGACY_KEYS[key]}={raw}"]
    return None


def _legacy_file(data: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """A ``--config`` file's data with old top-level keys moved into the tree, and the notices."""
    data, texts, notices = dict(data), [], []
    for key in list(data):
        if key in LEGACY_LISTS and isinstance(data[key], list):
            texts += [f"{LEGACY_LISTS[key]}.{s}" for s in data.pop(key)]
            notices.append(f"config key {key!r}: an old form; write its keys under [{LEGACY_LISTS[key]}]")
        elif key in LEGACY_KEYS:
            group, name = LEGACY_KEYS[key].split(".")
            data.setdefault(group, {})[name] = data.pop(key)
            notices.append(f"config key {key!r}: an old form; use {LEGACY_KEYS[key]}")
    return data, texts, notices


def load_eval_config(file: str | Path | None = None, overrides: Sequence[str] = ()) -> EvalConfig:
    """`EvalConfig` from a TOML `file` and ``GROUP.KEY=VALUE`` overrides (old forms translated,
    their notices dropped: `parse_eval_config` returns them)."""
    return parse_eval_config(file, overrides)[0]


def parse_eval_config(file: str | Path | None = None, overrides: Sequence[str] = ()) -> tuple[EvalConfig, list[str]]:
    """`load_eval_config`, and the one-line notices of the old forms it met."""
    data = read_toml(file) if file is not None else {}
    data, file_texts, notices = _legacy_file(data)
    texts, more = translate_overrides(list(overrides), EVAL_GROUPS, eval_legacy)
    texts, moved = moved_verification_keys(file_texts + texts)
    return from_data(EvalConfig, data, texts), notices + more + moved


def upgrade_recorded_config(config: dict[str, Any]) -> dict[str, Any]:
    """A ``config.json`` ``config`` block as this version writes it: one written before the one
    tree (override strings, ``sweep_ratios``, ``chunk_size``) is resolved into the tree, so its
    report folder is the same experiment and resumes."""
    verification = config.get("planner", {}).get("verification") if isinstance(config.get("planner"), dict) else None
    if isinstance(verification, dict):  # before the evidence rule: its kept keys move, the rest was derived since
        config = {**config, "planner": {k: v for k, v in config["planner"].items() if k != "verification"}}
        config["evidence"] = {**{k: verification[k] for k in KEPT_VERIFICATION_KEYS if k in verification}, **config.get("evidence", {})}
    if not any(k in config for k in (*LEGACY_LISTS, *LEGACY_KEYS)):
        return config
    data, texts, _ = _legacy_file(config)
    texts, _ = moved_verification_keys(texts)
    return json.loads(canonical_json(asdict(from_data(EvalConfig, data, texts))))


@dataclass(frozen=True)
class Experiment:
    """What one report directory holds: the settings of a `pomp-eval` run (``config.json``).

    Attributes:
        protocol: ``avdb`` or ``eat``.
        methods: the methods, in report order.
        detector: the detector spec (with a sweep, the ground truth the sweep corrupts).
        sweep: ``missing``, ``false-positive`` or None.
        episodes: at most this many episodes per scene (a seeded sample), None for all.
        seed: the user's seed.
        success: the success criterion, ``avdb`` or ``eat`` (`pipelines.avdb.metrics.CRITERIA`).
        bundles: the bundle directories, absolute.
        config: the resolved `EvalConfig`.
    """

    protocol: str
    methods: tuple[str, ...]
    detector: str
    sweep: str | None
    episodes: int | None
    seed: int
    success: str
    bundles: tuple[str, ...]
    config: EvalConfig

    def settings(self) -> dict:
        """As ``config.json`` records it (and compares it with the next run's)."""
        return {
            "protocol": self.protocol, "methods": list(self.methods), "detector": self.detector, "sweep": self.sweep,
            "episodes": self.episodes, "seed": self.seed, "success": self.success, "bundles": list(self.bundles),
            "config": json.loads(canonical_json(asdict(self.config))),
        }
