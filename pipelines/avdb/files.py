"""AVD's benchmark files of a scene folder (``<scene>/AVDB/``), in AVD's own format, and their one
validated reader.

The full AVD download ships them per scene; synthetic scenes write the same files
(`mapping.synthetic.benchmark_files`); the real metadata here has none, and then the derived
success-set rule and sampled starts apply (`pipelines.avdb.success_set`,
`pipelines.evaluation.protocols`). Keys are AVD instance ids as strings:

- ``destination_images.json``: ``{"<id>": [image names]}``, the success set per instance;
- ``AOS_initial_positions.json``: ``{"<id>": [start image names]}``, the starts of the ``avdb``
  protocol;
- ``shortest_path_lengths.json``: ``{"<id>": {"<start image>": [to any destination, to the
  closest destination]}}``, in moves; AVD's evaluator scores exactly the starts listed here.

Every file is optional. A file that is present is checked whole: one-line `DataError` naming the
file and the entry for malformed JSON, a key given twice, a key that is no instance id (in its
canonical form: ``"5"``, never ``"05"`` or ``"٥"``), an instance the scene's
``instance_id_map.txt`` does not know, an image that is not the scene's, or a length that is no
non-negative integer, is not below the number of images, whose first number exceeds its second,
or that is 0 for a start outside the instance's destination images. An instance the destinations
file lists no images for, and a start the lengths file does not list, fall back to the derived
rule and to breadth-first search (`pipelines.avdb.success_set`), and the report's Sources line
says so (`pipelines.evaluation.sources`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from common.errors import DataError
from common.json_files import read_json_object
from common.json_keys import check_unique_keys
from mapping.bundle import sha256_file

BENCHMARK_DIR = "AVDB"
DESTINATIONS = "destination_images.json"
INITIAL_POSITIONS = "AOS_initial_positions.json"
SHORTEST_PATH_LENGTHS = "shortest_path_lengths.json"
FILES = (DESTINATIONS, INITIAL_POSITIONS, SHORTEST_PATH_LENGTHS)


@dataclass(frozen=True)
class BenchmarkFiles:
    """The AVDB files of one scene, read and checked (None where a file is absent).

    Attributes:
        destinations: instance id → success-set image names.
        initial_positions: instance id → start image names.
        shortest_path_lengths: instance id → start image → (moves to the nearest destination,
            moves to the closest destination).
    """

    scene_dir: Path
    destinations: dict[int, tuple[str, ...]] | None = None
    initial_positions: dict[int, tuple[str, ...]] | None = None
    shortest_path_lengths: dict[int, dict[str, tuple[int, int]]] | None = None

    def source(self, name: str) -> str | None:
        """``AVDB/<file>`` if that file was read, else None."""
        present = {DESTINATIONS: self.destinations, INITIAL_POSITIONS: self.initial_positions, SHORTEST_PATH_LENGTHS: self.shortest_path_lengths}
        return f"{BENCHMARK_DIR}/{name}" if present[name] is not None else None


def benchmark_path(scene_dir: str | Path, name: str) -> Path:
    """``<scene_dir>/AVDB/<name>``."""
    return Path(scene_dir) / BENCHMARK_DIR / name


def _load(path: Path) -> dict[str, Any] | None:
    data = read_json_object(path, DataError, "benchmark file (an object keyed by instance id)")
    if data is not None:
        check_unique_keys(path.read_text(encoding="utf-8"), DataError, path)
    return data


def _instance(key: Any, path: Path, instance_ids: set[int]) -> int:
    try:
        iid = int(key)
    except (TypeError, ValueError):
        iid = None
    if iid is None or str(iid) != str(key):
        raise DataError(f"{path}: key {key!r} is not an instance id")
    if iid not in instance_ids:
        raise DataError(f"{path}: instance {iid} is not in the scene's instance_id_map.txt")
    return iid


def _images(value: Any, path: Path, where: str, images: set[str]) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(s, str) for s in value):
        raise DataError(f"{path}: {where} is not a list of image names")
    for name in value:
        if name not in images:
            raise DataError(f"{path}: {where} lists {name!r}, which is not an image of the scene")
    return tuple(value)


def _lengths(value: Any, path: Path, where: str, n_images: int) -> tuple[int, int]:
    """[to any destination, to the closest one]: integers in [0, `n_images`) (a shortest path
    visits each pose once), the first no larger than the second."""
    ok = isinstance(value, list) and len(value) == 2 and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)
    if not ok:
        raise DataError(f"{path}: {where} is {value!r}, expected [moves to any destination, moves to the closest destination]")
    if max(value) >= max(n_images, 1):
        raise DataError(f"{path}: {where} is {value!r}: more moves than the scene has images ({n_images}), no shortest path")
    if value[0] > value[1]:
        raise DataError(f"{path}: {where} is {value!r}: the nearest destination cannot be farther than the closest one")
    return int(value[0]), int(value[1])


def _check_lengths_against_destinations(files: dict[str, Any], path: Path) -> None:
    """A start outside an instance's success set is at least one move from it."""
    dests, lengths = files.get("destinations"), files.get("shortest_path_lengths")
    if dests is None or lengths is None:
        return
    for iid, per_start in sorted(lengths.items()):
        for start, (nearest, _) in sorted(per_start.items()):
            if nearest < 1 and dests.get(iid) and start not in dests[iid]:
                raise DataError(f"{path}: entry '{iid}' start {start!r} has length {nearest}, but the start is not among the "
                                f"instance's destination images ({DESTINATIONS}): it is at least one move away")


def read_benchmark_files(scene_dir: str | Path, images: set[str] | frozenset[str], instance_ids: set[int] | frozenset[int]) -> BenchmarkFiles:
    """The AVDB files of `scene_dir`, checked against the scene's `images` and `instance_ids`."""
    root = Path(scene_dir)
    ids = set(instance_ids)
    out: dict[str, Any] = {}
    for name, field in ((DESTINATIONS, "destinations"), (INITIAL_POSITIONS, "initial_positions")):
        path = benchmark_path(root, name)
        data = _load(path)
        if data is not None:
            out[field] = {_instance(k, path, ids): _images(v, path, f"entry {k!r}", images) for k, v in data.items()}
    path = benchmark_path(root, SHORTEST_PATH_LENGTHS)
    data = _load(path)
    if data is not None:
        lengths: dict[int, dict[str, tuple[int, int]]] = {}
        for k, per_start in data.items():
            iid = _instance(k, path, ids)
            if not isinstance(per_start, dict):
                raise DataError(f"{path}: entry {k!r} is not an object {{start image: [lengths]}}")
            _images(list(per_start), path, f"entry {k!r}", images)
            lengths[iid] = {s: _lengths(v, path, f"entry {k!r} start {s!r}", len(images)) for s, v in per_start.items()}
        out["shortest_path_lengths"] = lengths
        _check_lengths_against_destinations(out, path)
    return BenchmarkFiles(root, **out)


_READ: dict[tuple, BenchmarkFiles] = {}


def _stat(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_size, st.st_mtime_ns


@lru_cache(maxsize=256)
def _sha256_by_stat(path: str, size: int, mtime_ns: int) -> str:
    return sha256_file(path)


def benchmark_file_hashes(scene_dir: str | Path) -> dict[str, str | None]:
    """``{file name: sha256, None where absent}`` of a scene's AVDB files (what an episode's
    provenance keys on), each hashed once per (size, mtime) in this process."""
    out: dict[str, str | None] = {}
    for name in FILES:
        path = benchmark_path(scene_dir, name)
        st = _stat(path) if path.is_file() else None
        out[name] = None if st is None else _sha256_by_stat(str(path.resolve()), *st)
    return out


def scene_benchmark_files(scene) -> BenchmarkFiles:
    """`read_benchmark_files` of a loaded `mapping.avd.AvdScene` (its images and instance ids),
    read once per version of the files in this process."""
    root = Path(scene.root).resolve()
    key = (str(root), tuple(_stat(benchmark_path(root, f)) for f in FILES), len(scene.index))
    if key not in _READ:
        if len(_READ) > 64:
            _READ.clear()
        _READ[key] = read_benchmark_files(root, frozenset(scene.index), frozenset(scene.instance_names))
    return _READ[key]
