"""``partial-pomp``: the paper's ablation of `pipelines.methods.pomp` without replanning: the first
localised detection fixes the docking destination and its plan is followed to its end."""

from __future__ import annotations

from pipelines.episode.context import EpisodeContext
from pipelines.episode.registry import Method, register
from pipelines.methods.pomp import search_then_dock
from pipelines.methods.search_then_dock import SearchThenDock


def make_policy(ctx: EpisodeContext) -> SearchThenDock:
    return search_then_dock(ctx, replan=False)


register(Method("partial-pomp", "Partial-POMP", (255, 127, 14), settings=("planner", "docking", "evidence"), make_policy=make_policy, order=1))
