"""Target names: an AVD instance name or an EAT equivalence group, resolved to instance ids."""

from __future__ import annotations

import difflib

from data_manifests import load_manifest
from mapping.avd import AvdScene
from common.errors import PompError


class TargetError(PompError):
    """The target name is unknown, or the target does not appear in the scene."""


def resolve_target(name: str, scene: AvdScene) -> frozenset[int]:
    """Instance ids a target name stands for: an AVD instance name, or an EAT equivalence group.

    Raises `TargetError` (one line) if the name is neither, or if no image of the scene has a box
    of any of its ids (a target absent from the scene cannot be searched for).
    """
    groups: dict[str, list[int]] = load_manifest("eat").get("equivalence_groups", {})
    if name in scene.instance_ids:
        ids = frozenset({scene.instance_ids[name]})
    elif name in groups:
        ids = frozenset(int(i) for i in groups[name])
    else:
        valid = list(scene.instance_ids) + list(groups)
        near = difflib.get_close_matches(name, valid, n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise TargetError(f"unknown target {name!r}: not an AVD instance name nor an EAT equivalence group{hint}")
    if not any(b.instance_id in ids for im in scene.images for b in im.boxes):
        present = ", ".join(scene.present_instances[:5]) + (", ..." if len(scene.present_instances) > 5 else "")
        raise TargetError(f"target {name!r} does not appear in scene {scene.name} (no image has a box of it; present: {present})")
    return ids
