"""The settings an episode reads, as one config tree: ``planner.*`` (`planning.config.PlannerConfig`),
``docking.*`` (`docking.destination.DestinationConfig`), ``evidence.*``
(`pipelines.evidence.config.EvidenceConfig`) and ``success_rule.*``
(`pipelines.avdb.success_set.SuccessRuleConfig`). Every command names them the same way
(``--set GROUP.KEY=VALUE``, listed by ``--show-config``); an episode spec carries them resolved.

Old forms still read, each with a one-line notice naming the new key (`episode_legacy`): a bare
planner key of ``pomp-run --set`` (``search.n_simulations=64``, now
``planner.search.n_simulations=64``); and the false-positive rule's old keys
(``planner.verification.*``, `moved_verification_keys`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from common.config import changed_settings, load_config, translate_overrides
from common.errors import ConfigError
from docking.destination import DestinationConfig
from pipelines.avdb.success_set import SuccessRuleConfig
from pipelines.evidence.config import EvidenceConfig
from planning.config import PlannerConfig

#: The groups of the episode's config tree.
EPISODE_GROUPS = ("planner", "docking", "evidence", "success_rule")
#: ``planner.verification.*`` keys that live on as ``evidence.*`` keys (the others are derived now).
KEPT_VERIFICATION_KEYS = ("enabled", "agree_radius_m", "bearing_agree_radius_m", "view_margin")


@dataclass(frozen=True)
class EpisodeSettings:
    """The resolved settings of one episode."""

    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """The POMCP planner."""
    docking: DestinationConfig = field(default_factory=DestinationConfig)
    """Docking's destination choice and re-planning."""
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)
    """The false-positive handling: hypotheses, their evidence and the decisions taken from them."""
    success_rule: SuccessRuleConfig = field(default_factory=SuccessRuleConfig)
    """How the success set is found: AVD's ``AVDB/destination_images.json``, else the derived rule."""

    def changed(self, group: str) -> tuple[str, ...]:
        """``key=value`` of the group's settings that differ from the defaults, in field order."""
        return changed_settings(getattr(self, group))


def episode_legacy(key: str, raw: str) -> list[str]:
    """`pomp-run`'s old form: a bare key is a planner key."""
    return [f"planner.{key}={raw}"]


def moved_verification_keys(texts: Sequence[str]) -> tuple[list[str], list[str]]:
    """``planner.verification.KEY=V`` texts rewritten as ``evidence.KEY=V`` (the keys of
    `KEPT_VERIFICATION_KEYS`), with a notice each; any other ``planner.verification`` key raises
    `ConfigError`: the rule it tuned is derived from the detector model now."""
    out, notices = [], []
    for text in texts:
        key, eq, raw = text.partition("=")
        head, _, name = key.strip().partition("planner.verification.")
        if not eq or head or not name:
            out.append(text)
        elif name in KEPT_VERIFICATION_KEYS:
            out.append(f"evidence.{name}={raw}")
            notices.append(f"--set {text}: an old form; use --set evidence.{name}={raw}")
        else:
            raise ConfigError(f"--set {text}: planner.verification.{name} is gone; the evidence rule derives it from the detector "
                              "model (pomp-eval --show-config lists evidence.*)")  # fmt: skip
    return out, notices


def parse_episode_settings(overrides: Sequence[str] = ()) -> tuple[EpisodeSettings, list[str]]:
    """`EpisodeSettings` from ``GROUP.KEY=VALUE`` texts (old forms translated), and the notices
    of the old forms; an unknown key raises `ConfigError` naming the nearest one."""
    texts, notices = translate_overrides(overrides, EPISODE_GROUPS, episode_legacy)
    texts, moved = moved_verification_keys(texts)
    return load_config(EpisodeSettings, None, texts), notices + moved


def episode_settings(overrides: Sequence[str] = ()) -> EpisodeSettings:
    """`parse_episode_settings` without the notices (for code and tests that write new forms)."""
    return parse_episode_settings(overrides)[0]
