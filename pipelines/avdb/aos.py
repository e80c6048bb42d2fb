"""AVD's Active Object Search (AOS) model-output format, and scoring by AVD's evaluator's rules.

The format (AVDB_evaluation's README): one JSON object
``{scene: {str(instance_id): {start image: [action ids]}}}`` with ``0`` forward, ``1`` backward,
``2`` rotate_cw, ``3`` rotate_ccw (AVD allows no left/right moves here). `pomp-eval` writes one such
file per method (`aos_paths`); `score_aos` (``pomp-data score-aos``) scores any such file, ours or
another system's, as AVD's ``AOS_eval.py`` does:

- the episodes are, per scene and per instance id present in the file, the starts listed in the
  scene's ``AVDB/shortest_path_lengths.json``; a start without a path in the file is an error;
- a path is replayed from its start over ``annotations.json``'s move pointers; a blocked move (an
  empty pointer) leaves the agent where it is and still counts as a move;
- success iff the final image is in ``AVDB/destination_images.json`` for that instance;
- SR = successes / episodes, APL = mean path length over successes, ASPPL = mean over successes of
  the file's shortest length / path length (``closest``: its second number), all pooled over the
  scenes as AVD's evaluator pools them; per-scene figures are given too.

An EAT equivalence group (several instance ids) is written under its smallest instance id.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.errors import DataError
from common.json_files import read_json_file
from pipelines.avdb.files import DESTINATIONS, SHORTEST_PATH_LENGTHS, read_benchmark_files

#: AVD's action ids of the AOS format.
AOS_ACTIONS = ("forward", "backward", "rotate_cw", "rotate_ccw")


def action_ids(path: Iterable[str]) -> list[int]:
    """Action names → AOS ids; `DataError` for a move AVD's format cannot hold (left, right)."""
    out = []
    for a in path:
        if a not in AOS_ACTIONS:
            raise DataError(f"action {a!r} has no id in AVD's AOS format (only {', '.join(AOS_ACTIONS)})")
        out.append(AOS_ACTIONS.index(a))
    return out


def aos_paths(rows: Iterable[Mapping[str, Any]], instance_id: Mapping[tuple[str, str], int]) -> dict[str, dict[str, dict[str, list[int]]]]:
    """The AOS file of episodes.csv rows (one method's): scene → instance id → start → action ids.

    `instance_id` maps (scene, target name) to the id the row is written under.
    """
    out: dict[str, dict[str, dict[str, list[int]]]] = {}
    for r in sorted(rows, key=lambda r: (r["scene"], r["target"], r["start"])):
        iid = str(instance_id[(r["scene"], r["target"])])
        path = r["path"].split() if isinstance(r["path"], str) else list(r["path"])
        out.setdefault(r["scene"], {}).setdefault(iid, {}).setdefault(r["start"], action_ids(path))
    return out


def read_aos_file(path: str | Path) -> dict[str, dict[str, dict[str, list[int]]]]:
    """A model-output file, checked for shape (`DataError` naming the entry)."""
    p = Path(path)
    data = read_json_file(p, DataError, "paths file")  # a regular file, bounded (`common.json_files`)
    if not isinstance(data, dict):
        raise DataError(f"{p}: expected {{scene: {{instance id: {{start image: [action ids]}}}}}}")
    if not data:
        raise DataError(f"{p}: holds no paths (expected {{scene: {{instance id: {{start image: [action ids]}}}}}})")
    for scene, per_id in data.items():
        if not isinstance(per_id, dict):
            raise DataError(f"{p}: scene {scene!r} is not an object keyed by instance id")
        for iid, per_start in per_id.items():
            if not (iid.isascii() and iid.isdigit() and str(int(iid)) == iid):
                raise DataError(f"{p}: {scene}/{iid}: not an instance id in canonical form (digits 0-9, no leading zero: one instance, one key)")
            if not isinstance(per_start, dict):
                raise DataError(f"{p}: {scene}/{iid} is not an object keyed by start image")
            for start, actions in per_start.items():
                if not isinstance(actions, list) or not all(isinstance(a, int) and not isinstance(a, bool) and 0 <= a < 4 for a in actions):
                    raise DataError(f"{p}: {scene}/{iid}/{start} is not a list of action ids 0-3")
    return data


def _move_pointers(scene_dir: Path) -> dict[str, dict[str, str]]:
    """The AOS moves of every image (``""``: blocked), from the scene's validated annotations
    (`mapping.avd_files.read_annotations`: every pointer names an annotated image)."""
    from mapping.avd_files import read_annotations

    ann = read_annotations(scene_dir / "annotations.json")
    return {name: {a: moves.get(a) or "" for a in AOS_ACTIONS} for name, (_, moves) in ann.items()}


def replay(pointers: Mapping[str, Mapping[str, str]], start: str, actions: Sequence[int]) -> str:
    """The image a path ends on, by AVD's rule: an empty move pointer leaves the agent in place."""
    here = start
    for a in actions:
        nxt = pointers[here][AOS_ACTIONS[a]]
        here = nxt if nxt else here
    return here


@dataclass
class AosScore:
    """Scores of one scene or of all of them pooled.

    Attributes:
        episodes, successes: counts.
        sr: successes / episodes; None without episodes.
        apl: mean path length over successes (moves); None without successes.
        asppl: mean shortest / path length over successes; `asppl_closest` with the closest
            destination's length; None without successes.
    """

    episodes: int = 0
    successes: int = 0
    total_length: int = 0
    total_ratio: float = 0.0
    total_ratio_closest: float = 0.0
    per_scene: dict[str, "AosScore"] = field(default_factory=dict)

    def add(self, success: bool, length: int, shortest: tuple[int, int]) -> None:
        self.episodes += 1
        if success:
            self.successes += 1
            self.total_length += length
            self.total_ratio += 1.0 if length == 0 else shortest[0] / length
            self.total_ratio_closest += 1.0 if length == 0 else shortest[1] / length

    def summary(self) -> dict[str, Any]:
        n, k = self.episodes, self.successes
        out: dict[str, Any] = {
            "episodes": n, "successes": k,
            "sr": round(k / n, 4) if n else None,
            "apl": round(self.total_length / k, 4) if k else None,
            "asppl": round(self.total_ratio / k, 4) if k else None,
            "asppl_closest": round(self.total_ratio_closest / k, 4) if k else None,
        }
        if self.per_scene:
            out["scenes"] = {s: sc.summary() for s, sc in sorted(self.per_scene.items())}
        return out


def score_aos(paths: Mapping[str, Mapping[str, Mapping[str, Sequence[int]]]], scene_dirs: Sequence[str | Path]) -> AosScore:
    """Score a model-output dict against the scenes' AVDB files (see the module docstring).
    `DataError` for two scene folders of one name, a scene the paths name but no folder is given
    for, an instance id not in canonical form, a listed start without a path, and a file that
    scores no episode at all."""
    by_name: dict[str, Path] = {}
    for d in scene_dirs:
        if Path(d).name in by_name and by_name[Path(d).name].resolve() != Path(d).resolve():
            raise DataError(f"scene folders {by_name[Path(d).name]} and {d} have the same name {Path(d).name!r}: the paths file cannot tell them apart")
        by_name[Path(d).name] = Path(d)
    missing = sorted(set(paths) - set(by_name))
    if missing:
        raise DataError(f"the paths file has scene {missing[0]!r}, which is none of the scene folders given")
    total = AosScore()
    for scene_name, per_id in sorted(paths.items()):
        root = by_name[scene_name]
        pointers = _move_pointers(root)
        files = read_benchmark_files(root, frozenset(pointers), _known_ids(root))
        if files.destinations is None or files.shortest_path_lengths is None:
            raise DataError(f"{root}: scoring needs AVDB/{DESTINATIONS} and AVDB/{SHORTEST_PATH_LENGTHS}")
        scene = total.per_scene.setdefault(scene_name, AosScore())
        for iid_text, per_start in sorted(per_id.items()):
            iid_text = str(iid_text)
            if not (iid_text.isascii() and iid_text.isdigit() and str(int(iid_text)) == iid_text):
                raise DataError(f"{scene_name}/{iid_text}: not an instance id in canonical form (digits 0-9, no leading zero: one instance, one key)")
            iid = int(iid_text)
            for start, shortest in sorted(files.shortest_path_lengths.get(iid, {}).items()):
                if start not in per_start:
                    raise DataError(f"{scene_name}/{iid}: no path for start {start!r} (listed in AVDB/{SHORTEST_PATH_LENGTHS})")
                actions = per_start[start]
                success = replay(pointers, start, actions) in files.destinations.get(iid, ())
                for acc in (total, scene):
                    acc.add(success, len(actions), shortest)
    if not total.episodes:
        raise DataError(f"the paths file scores no episode: none of its instance ids has a start in the scenes' AVDB/{SHORTEST_PATH_LENGTHS}")
    return total


def _known_ids(scene_dir: Path) -> frozenset[int]:
    from mapping.avd_files import find_instance_id_map, read_instance_id_map

    return frozenset(read_instance_id_map(find_instance_id_map(scene_dir)))
