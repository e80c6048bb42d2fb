"""Evaluation protocols: which (scene, target, start image) triples an evaluation runs.

Two protocols, both returning plain `ProtocolEpisode` triples per scene (methods, detectors and
sweep ratios are crossed with them later, in `pipelines.evaluation.evaluate`):

- ``avdb`` (AVD benchmark, Ammirato et al. 2017, as used by the POMP paper): every instance present
  in the scene (annotated in at least one image) is a target in turn. Start images are AVD's
  ``AVDB/AOS_initial_positions.json`` where the scene has it (the full AVD download, synthetic
  scenes), otherwise a seeded sample of the scene's images that do not already show the target
  (the real metadata here has no AVDB files).
- ``eat`` (Schmid et al., "Explore, Approach, and Terminate", IROS 2019): its five targets, each
  searched as its equivalence group where it belongs to one. For real scenes the episodes are the
  rows of the EAT test list (``eat_test_setups/exploration_familiar_objects_familiar_scenes.csv``
  under the AVD root); for scenes the list does not cover (synthetic ones) the starts come as for
  ``avdb``.

Every random choice draws from a generator seeded by `derive_seed` from the user's seed and names,
so the same seed gives the same episode list on every machine.
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from data_manifests import load_manifest
from common.errors import DataError
from common.json_files import read_json_object
from pipelines.avdb.files import DESTINATIONS, INITIAL_POSITIONS, SHORTEST_PATH_LENGTHS, scene_benchmark_files

PROTOCOLS = ("avdb", "eat")
#: Upper bound of the protocols' counts (move budgets, starts per target).
MAX_COUNT = 100_000
DIFFICULTY_ORDER = ("easy", "medium", "hard")


def derive_seed(*parts: Any, bits: int = 31) -> int:
    """A non-negative integer seed from any JSON-able parts (sha256 of their JSON; stable across runs)."""
    text = json.dumps(list(parts), sort_keys=True, separators=(",", ":"), default=str)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") % (1 << bits)


@dataclass(frozen=True)
class ProtocolConfig:
    """Settings of the protocols (``pomp-eval --config FILE`` / ``--set key=value``)."""

    eat_max_steps: int = 125
    """Move budget of an ``eat`` episode (the EAT protocol allows 125 steps)."""
    avdb_max_steps: int = 100
    """Move budget of an ``avdb`` episode."""
    starts_per_target: int = 10
    """Start images sampled per target where the scene has no list of its own (real scenes under
    ``avdb``, synthetic scenes under ``eat`` without initial positions)."""
    eat_episode_list: str = "exploration"
    """Which EAT list of ``data_manifests/eat.json`` ``episode_files`` to read (``exploration`` or
    ``approaching``)."""

    def __post_init__(self) -> None:
        for name in ("eat_max_steps", "avdb_max_steps", "starts_per_target"):
            if not 1 <= getattr(self, name) <= MAX_COUNT:
                raise ValueError(f"{name} must be in [1, {MAX_COUNT}], got {getattr(self, name)}")
        lists = sorted(load_manifest("eat")["episode_files"])
        if self.eat_episode_list not in lists:
            near = difflib.get_close_matches(self.eat_episode_list, lists, n=1, cutoff=0.0)
            raise ValueError(f"eat_episode_list {self.eat_episode_list!r} is not one of {lists}" + (f"; did you mean {near[0]!r}?" if near else ""))

    def max_steps(self, protocol: str) -> int:
        return self.eat_max_steps if protocol == "eat" else self.avdb_max_steps


@dataclass(frozen=True, eq=False)
class SceneInfo:
    """What the protocols need to know about the scene behind a bundle.

    Attributes:
        bundle_dir: the map bundle directory, absolute.
        scene: scene name (``Home_005_2``, or the synthetic scene's folder name).
        difficulty: ``easy`` / ``medium`` / ``hard`` (the POMP paper's label, or the synthetic
            preset), another preset name, or ``unknown``.
        scene_dir: the AVD scene folder the bundle was built from.
        image_names: the bundle's poses (AVD image names), sorted.
        instances: instance names annotated in at least one image, sorted.
        images_showing: instance name → names of images with a box of it.
        instance_ids: instance name → AVD instance id.
        initial_positions: ``AVDB/AOS_initial_positions.json`` by instance name, or None.
        benchmark_sources: where the success set and the shortest path lengths come from
            (``success_set``, ``shortest_path_lengths``: an ``AVDB/`` file or how they are derived).
        destination_ids: the instance ids ``AVDB/destination_images.json`` lists images for (a
            target none of whose ids it lists falls back to the derived rule), None without the file.
        listed_starts: the (instance id, start image) pairs ``AVDB/shortest_path_lengths.json``
            lists (any other start falls back to breadth-first search), None without the file.
    """

    bundle_dir: str
    scene: str
    difficulty: str
    scene_dir: Path
    image_names: tuple[str, ...]
    instances: tuple[str, ...]
    images_showing: dict[str, frozenset[str]] = field(default_factory=dict)
    instance_ids: dict[str, int] = field(default_factory=dict)
    initial_positions: dict[str, tuple[str, ...]] | None = None
    benchmark_sources: dict[str, str] = field(default_factory=dict)
    destination_ids: frozenset[int] | None = None
    listed_starts: frozenset[tuple[int, str]] | None = None


@dataclass(frozen=True, order=True)
class ProtocolEpisode:
    """One (scene, target, start image) triple of a protocol."""

    scene: str
    target: str
    start_image: str


def _difficulty(scene_name: str, scene_dir: Path) -> str:
    truth = scene_dir / "ground_truth" / "scene.json"
    data = read_json_object(truth, DataError, "ground truth")  # a regular file, bounded (`common.json_files`)
    if data is not None:
        preset = data.get("preset")
        return str(preset) if preset else "unknown"
    info = load_manifest("avd_scenes")["scenes"].get(scene_name, {})
    return str(info.get("difficulty", "unknown"))


def scene_info_from_scene(bundle_dir: str | Path, scene_dir: str | Path, image_names: tuple[str, ...] | None = None, scene_name: str | None = None) -> SceneInfo:
    """`SceneInfo` read from the AVD scene folder (``image_names`` default: all the scene's images)."""
    from mapping.avd import load_scene

    scene = load_scene(scene_dir)
    showing: dict[str, set[str]] = {}
    for im in scene.images:
        for b in im.boxes:
            name = scene.instance_names.get(b.instance_id)
            if name is not None:
                showing.setdefault(name, set()).add(im.name)
    present = set(scene.present_instances) & set(showing)
    name = scene_name or scene.name
    files = scene_benchmark_files(scene)
    initial = None
    if files.initial_positions is not None:
        initial = {scene.instance_names[i]: starts for i, starts in files.initial_positions.items()}
    return SceneInfo(
        bundle_dir=str(Path(bundle_dir).resolve()),
        scene=name,
        difficulty=_difficulty(name, Path(scene_dir)),
        scene_dir=Path(scene_dir),
        image_names=tuple(sorted(image_names if image_names is not None else (im.name for im in scene.images))),
        instances=tuple(sorted(present)),
        images_showing={k: frozenset(v) for k, v in showing.items()},
        instance_ids=dict(scene.instance_ids),
        initial_positions=initial,
        destination_ids=None if files.destinations is None else frozenset(i for i, ims in files.destinations.items() if ims),
        listed_starts=None if files.shortest_path_lengths is None
        else frozenset((i, s) for i, per in files.shortest_path_lengths.items() for s in per),
        benchmark_sources={
            "success_set": files.source(DESTINATIONS) or "derived rule (pipelines/avdb/success_set.py)",
            "shortest_path_lengths": files.source(SHORTEST_PATH_LENGTHS) or "breadth-first search over the pose graph",
        },
    )


def scene_info(bundle_dir: str | Path) -> SceneInfo:
    """`SceneInfo` of a map bundle (its manifest names the scene folder it was built from)."""
    from mapping.bundle import load_bundle

    bundle = load_bundle(bundle_dir)
    return scene_info_from_scene(bundle_dir, bundle.scene_dir, tuple(bundle.pose_graph.image_names), bundle.scene_name or None)


def _sample_starts(info: SceneInfo, target: str, n: int, seed: int) -> list[str]:
    """`n` images that do not show `target` (fewer if the scene has fewer), seeded by scene and target."""
    showing = info.images_showing.get(target, frozenset())
    pool = [im for im in info.image_names if im not in showing]
    rng = np.random.default_rng(derive_seed(seed, "starts", info.scene, target))
    picks = rng.choice(len(pool), size=min(n, len(pool)), replace=False) if pool else []
    return [pool[i] for i in sorted(int(i) for i in picks)]


def eat_target_name(instance: str, instance_ids: dict[str, int]) -> str:
    """The EAT target searched for `instance`: its equivalence group's name where it has one."""
    groups = load_manifest("eat")["equivalence_groups"]
    iid = instance_ids.get(instance)
    for group, ids in sorted(groups.items()):
        if iid is not None and iid in ids:
            return group
    return instance


def read_eat_list(avd_root: Path, which: str = "exploration") -> list[tuple[str, str, str]]:
    """Rows (scene, target instance, start image) of an EAT test list under `avd_root` (UTF-8, a
    byte-order mark allowed); `DataError` naming the file and line for anything else."""
    manifest = load_manifest("eat")
    files = manifest["episode_files"]
    if which not in files:
        raise DataError(f"EAT list {which!r} unknown; valid: {sorted(files)}")
    path = avd_root / files[which]
    if not path.is_file():
        raise DataError(f"{path}: EAT episode list not found (set POMP_AVD_ROOT to the AVD root)")
    return read_eat_list_file(path)


def read_eat_list_file(path: Path) -> list[tuple[str, str, str]]:
    """The rows of one EAT list file (see `read_eat_list`)."""
    header = list(load_manifest("eat")["csv_columns"])
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = path.read_bytes()[: exc.start].count(b"\n") + 1
        raise DataError(f"{path}:{line}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read the EAT episode list ({exc.strerror or exc})") from None
    rows = []
    for i, row in enumerate(csv.reader(io.StringIO(text, newline=""))):
        if not row or [c.strip() for c in row] == header:
            continue
        if len(row) != 3:
            raise DataError(f"{path}:{i + 1}: expected scene,target,start_image; got {row}")
        rows.append((row[0].strip(), row[1].strip(), row[2].strip()))
    return rows


def _eat_roots(info: SceneInfo) -> list[Path]:
    from mapping.datasets import default_avd_root

    roots = [default_avd_root(), info.scene_dir.parent]
    return [r for i, r in enumerate(roots) if r not in roots[:i]]


def _eat_list_path(info: SceneInfo, cfg: ProtocolConfig) -> Path | None:
    """The EAT list file `cfg` names under the first AVD root that has it, None if none does."""
    for root in _eat_roots(info):
        path = root / load_manifest("eat")["episode_files"][cfg.eat_episode_list]
        if path.is_file():
            return path
    return None


def _eat_listed(info: SceneInfo, cfg: ProtocolConfig) -> list[tuple[str, str, str]]:
    """The EAT list's rows of this scene (empty if no list under the AVD roots covers it); a row
    whose target is not an instance of the scene (``instance_id_map.txt``) is a `DataError`."""
    path = _eat_list_path(info, cfg)
    if path is None:
        return []
    rows = [r for r in read_eat_list_file(path) if r[0] == info.scene]
    unknown = sorted({t for _, t, _ in rows if t not in info.instance_ids})
    if unknown:
        raise DataError(f"{path}: target {unknown[0]!r} of scene {info.scene!r} is not an instance of the scene (instance_id_map.txt)")
    return rows


def eat_list_digest(info: SceneInfo, cfg: ProtocolConfig = ProtocolConfig()) -> str | None:
    """sha256 of the EAT list's rows of this scene, as a sorted set (what the ``eat`` episodes of
    the scene were read from, part of their provenance: an edit of them makes the rows stale, a
    reordering does not), None where no list covers the scene."""
    rows = _eat_listed(info, cfg)
    if not rows:
        return None
    return hashlib.sha256(json.dumps(sorted(set(rows)), separators=(",", ":")).encode()).hexdigest()


def starts_source(protocol: str, info: SceneInfo, cfg: ProtocolConfig = ProtocolConfig()) -> str:
    """Where the protocol's start images of this scene come from (for the report)."""
    if protocol == "eat" and _eat_listed(info, cfg):
        return f"EAT list ({load_manifest('eat')['episode_files'][cfg.eat_episode_list]})"
    if info.initial_positions is not None:
        return f"AVDB/{INITIAL_POSITIONS}"
    return f"seeded sample of {cfg.starts_per_target} images per target that do not show it"


def protocol_episodes(protocol: str, info: SceneInfo, cfg: ProtocolConfig = ProtocolConfig(), seed: int = 0) -> list[ProtocolEpisode]:
    """The protocol's episode list for one scene, sorted (target, start image)."""
    if protocol not in PROTOCOLS:
        raise DataError(f"protocol {protocol!r} is not one of {PROTOCOLS}")
    images = set(info.image_names)
    out: list[ProtocolEpisode] = []
    if protocol == "avdb":
        for target in info.instances:
            if info.initial_positions is not None:
                starts = [s for s in info.initial_positions.get(target, ()) if s in images]
            else:
                starts = _sample_starts(info, target, cfg.starts_per_target, seed)
            out += [ProtocolEpisode(info.scene, target, s) for s in starts]
        return sorted(set(out))

    listed = _eat_listed(info, cfg)
    if listed:
        missing = sorted({s for _, _, s in listed if s not in images})
        if missing:
            raise DataError(f"{info.bundle_dir}: {len(missing)} EAT start images are not poses of the bundle, e.g. {missing[0]!r}")
        out = [ProtocolEpisode(info.scene, eat_target_name(t, info.instance_ids), s) for _, t, s in listed]
        return sorted(set(out))
    for instance in load_manifest("eat")["targets"]:
        if instance not in info.instances:
            continue
        if info.initial_positions is not None and info.initial_positions.get(instance):
            starts = [s for s in info.initial_positions[instance] if s in images]
        else:
            starts = _sample_starts(info, instance, cfg.starts_per_target, seed)
        out += [ProtocolEpisode(info.scene, eat_target_name(instance, info.instance_ids), s) for s in starts]
    return sorted(set(out))


def sample_episodes(episodes: list[ProtocolEpisode], n: int | None, seed: int) -> list[ProtocolEpisode]:
    """At most `n` episodes per scene: a seeded sample (same for every method), in list order."""
    if n is None:
        return list(episodes)
    if n < 0:
        raise DataError(f"--episodes must be >= 0, got {n}")
    by_scene: dict[str, list[ProtocolEpisode]] = {}
    for e in episodes:
        by_scene.setdefault(e.scene, []).append(e)
    out: list[ProtocolEpisode] = []
    for scene in sorted(by_scene):
        eps = by_scene[scene]
        if len(eps) <= n:
            out += eps
            continue
        rng = np.random.default_rng(derive_seed(seed, "episodes", scene))
        picks = sorted(int(i) for i in rng.choice(len(eps), size=n, replace=False))
        out += [eps[i] for i in picks]
    return out
