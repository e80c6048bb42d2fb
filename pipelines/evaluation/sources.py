"""The report's *Sources* line per scene: where the success set, the starts and the shortest path
lengths of the evaluation's episodes came from, fallbacks named.

A scene's ``AVDB/destination_images.json`` may list no images for a target (an entry ``[]``, no
entry, or a file ``{}``): that target's success set is the derived rule's
(`pipelines.avdb.success_set`). A start that ``AVDB/shortest_path_lengths.json`` does not list gets
its lengths by breadth-first search. Neither is silent: the line says how many of the planned
targets and starts fell back, and which.
"""

from __future__ import annotations

from collections.abc import Sequence

from data_manifests import load_manifest
from pipelines.evaluation.plan import PlannedEpisode
from pipelines.evaluation.protocols import SceneInfo

#: How many fallen-back targets or starts a Sources line names (all are counted).
LISTED = 5


def _target_ids(info: SceneInfo, target: str) -> frozenset[int]:
    if target in info.instance_ids:
        return frozenset({info.instance_ids[target]})
    return frozenset(int(i) for i in load_manifest("eat")["equivalence_groups"].get(target, ()))


def _named(items: Sequence[str]) -> str:
    more = f", ... ({len(items)} in all)" if len(items) > LISTED else ""
    return ", ".join(items[:LISTED]) + more


def scene_sources(info: SceneInfo, plan: Sequence[PlannedEpisode], use_benchmark_files: bool) -> dict[str, str]:
    """`SceneInfo.benchmark_sources` of one scene for the planned episodes of it, with the
    fallbacks named (see the module docstring)."""
    out = dict(info.benchmark_sources)
    mine = [p for p in plan if p.scene == info.scene]
    targets = sorted({p.spec.target for p in mine})
    if not use_benchmark_files and info.destination_ids is not None:
        out["success_set"] = "derived rule (success_rule.use_benchmark_files=false)"
    elif info.destination_ids is not None:
        derived = [t for t in targets if not _target_ids(info, t) & info.destination_ids]
        if derived:
            out["success_set"] = (f"{out.get('success_set')}, but from the derived rule for {len(derived)} of {len(targets)} targets "
                                  f"it lists no images of ({_named(derived)})")
    if info.listed_starts is not None:
        starts = sorted({(p.spec.target, p.spec.start_image) for p in mine})
        searched = [f"{t}/{s}" for t, s in starts if not any((i, s) in info.listed_starts for i in _target_ids(info, t))]
        if searched:
            out["shortest_path_lengths"] = (f"{out.get('shortest_path_lengths')}, but from breadth-first search for {len(searched)} of "
                                            f"{len(starts)} starts it does not list ({_named(searched)})")
    return out
