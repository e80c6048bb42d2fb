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
file and the entry for malformed JSON, a key that is no instance id, an instance the scene's
``instance_id_map.txt`` does not know, an image that is not the scene's, or a length that is no
non-negative integer.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.errors import DataError
from common.json_files import read_json_object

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
    return read_json_object(path, DataError, "benchmark file (an object keyed by instance id)")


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


def _lengths(value: Any, path: Path, where: str) -> tuple[int, int]:
    ok = isinstance(value, list) and len(value) == 2 and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)
    if not ok:
        raise DataError(f"{path}: {where} is {value!r}, expected [moves to any destination, moves to the closest destination]")
    return int(value[0]), int(value[1])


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
            lengths[iid] = {s: _lengths(v, path, f"entry {k!r} start {s!r}") for s, v in per_start.items()}
        out["shortest_path_lengths"] = lengths
    return BenchmarkFiles(root, **out)


_READ: dict[tuple, BenchmarkFiles] = {}


def _stat(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_size, st.st_mtime_ns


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
