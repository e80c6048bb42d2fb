"""The settings an episode reads, as one config tree: ``planner.*`` (`planning.config.PlannerConfig`),
``docking.*`` (`docking.destination.DestinationConfig`) and ``success_rule.*``
(`pipelines.avdb.success_set.SuccessRuleConfig`). Every command names them the same way
(``--set GROUP.KEY=VALUE``, listed by ``--show-config``); an episode spec carries them resolved.

Old forms still read, each with a one-line notice naming the new key (`episode_legacy`): a bare
planner key of ``pomp-run --set`` (``search.n_simulations=64``, now
``planner.search.n_simulations=64``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from common.config import changed_settings, load_config, translate_overrides
from docking.destination import DestinationConfig
from pipelines.avdb.success_set import SuccessRuleConfig
from planning.config import PlannerConfig

#: The groups of the episode's config tree.
EPISODE_GROUPS = ("planner", "docking", "success_rule")


@dataclass(frozen=True)
class EpisodeSettings:
    """The resolved settings of one episode."""

    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """The POMCP planner and the false-positive handling (``planner.verification.*``)."""
    docking: DestinationConfig = field(default_factory=DestinationConfig)
    """Docking's destination choice and re-planning."""
    success_rule: SuccessRuleConfig = field(default_factory=SuccessRuleConfig)
    """How the success set is found: AVD's ``AVDB/destination_images.json``, else the derived rule."""

    def changed(self, group: str) -> tuple[str, ...]:
        """``key=value`` of the group's settings that differ from the defaults, in field order."""
        return changed_settings(getattr(self, group))


def episode_legacy(key: str, raw: str) -> list[str]:
    """`pomp-run`'s old form: a bare key is a planner key."""
    return [f"planner.{key}={raw}"]


def parse_episode_settings(overrides: Sequence[str] = ()) -> tuple[EpisodeSettings, list[str]]:
    """`EpisodeSettings` from ``GROUP.KEY=VALUE`` texts (old forms translated), and the notices
    of the old forms; an unknown key raises `ConfigError` naming the nearest one."""
    texts, notices = translate_overrides(overrides, EPISODE_GROUPS, episode_legacy)
    return load_config(EpisodeSettings, None, texts), notices


def episode_settings(overrides: Sequence[str] = ()) -> EpisodeSettings:
    """`parse_episode_settings` without the notices (for code and tests that write new forms)."""
    return parse_episode_settings(overrides)[0]
