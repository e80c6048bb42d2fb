"""``pomp``: the paper's method. POMCP explores until a detection localises the target; docking
then picks a destination pose and follows the shortest path there, re-localising and re-planning
on later detections (`docking.docker.Docker` holds the rule). With ``evidence.enabled`` (the
default) a detection is evidence for a target hypothesis and the agent commits, stops or searches
on by value (`pipelines.evidence`); with it off, the paper's rule: the first detection ends the
search (`pipelines.methods.search_then_dock`)."""

from __future__ import annotations

from pipelines.episode.context import EpisodeContext
from pipelines.episode.registry import Method, register
from pipelines.evidence.policy import EvidenceSearchThenDock
from pipelines.methods.search_then_dock import SearchThenDock


def search_then_dock(ctx: EpisodeContext, replan: bool) -> SearchThenDock:
    """The policy of ``pomp`` (`replan`) or ``partial-pomp``: with the false-positive handling
    unless ``evidence.enabled`` is false (the paper's rule)."""
    if ctx.evidence.enabled:
        return EvidenceSearchThenDock(ctx, replan=replan)
    return SearchThenDock(ctx, replan=replan)


def make_policy(ctx: EpisodeContext) -> SearchThenDock:
    return search_then_dock(ctx, replan=True)


register(Method("pomp", "POMP", (31, 119, 180), settings=("planner", "docking", "evidence"), make_policy=make_policy, order=2))
