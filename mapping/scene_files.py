"""What a map bundle records of the scene folder it was built from, and the comparison with the
folder as it is now (`mapping.bundle.check_scene_files`, run by `mapping.bundle.load_bundle`).

Two kinds of scene files are recorded in the manifest's ``scene`` block:

- the metadata files (`mapping.avd_files.metadata_files`): their sha256 are the ingest stage's
  ``inputs``, their sizes and mtimes ``scene.files`` (``{name: {bytes, mtime_ns}}``);
- the frames an episode reads (`frame_files`): every image's depth frame, which docking reads
  whenever the scene has depth, and its colour frame, which a detector may read:
  ``scene.frames`` (``{"high_res_depth/<file>" or "jpg_rgb/<file>": {bytes, mtime_ns, sha256}}``)
  for the frames that exist.

The comparison stats every recorded or present file and hashes only those whose size or mtime
differ from the record (a touched but unchanged file passes). Hashing the frames at build time is
the cost of covering them; a rebuild reuses the record of a frame whose size and mtime are
unchanged (`frame_records`), so only rewritten frames are hashed again. A bundle written before
frames were recorded has no ``scene.frames``: its frames are not compared (a rebuild records them).

Nothing here hashes by itself: the callers pass the hash function (`mapping.bundle.sha256_file`).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from mapping.avd_files import DEPTH_DIR, RGB_DIR, depth_file_name

HashFile = Callable[[Path], str]
#: The manifest's ``scene`` keys that hold the scene files' records.
FILES_KEY, FRAMES_KEY = "files", "frames"


def file_stats(paths: Mapping[str, Path]) -> dict[str, dict[str, int]]:
    """``{name: {"bytes", "mtime_ns"}}`` of files. Take it before hashing them, so a file
    rewritten in between shows a newer mtime rather than a stale hash."""
    out = {}
    for name, p in paths.items():
        st = os.stat(p)
        out[name] = {"bytes": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}
    return out


def _listing(folder: Path) -> set[str]:
    try:
        with os.scandir(folder) as it:
            return {e.name for e in it}
    except OSError:
        return set()


def frame_files(scene_dir: Path, image_names: Iterable[str]) -> dict[str, Path]:
    """The frame files of `image_names` that exist in `scene_dir`, by their name relative to it
    (``high_res_depth/<name[:13]>03.png``, ``jpg_rgb/<name>``), sorted."""
    root = Path(scene_dir)
    depth, rgb = _listing(root / DEPTH_DIR), _listing(root / RGB_DIR)
    out = {}
    for name in image_names:
        for folder, file, present in ((DEPTH_DIR, depth_file_name(name), depth), (RGB_DIR, name, rgb)):
            if file in present and (root / folder / file).is_file():
                out[f"{folder}/{file}"] = root / folder / file
    return dict(sorted(out.items()))


def frame_records(scene_dir: Path, image_names: Iterable[str], hash_file: HashFile,
                  previous: Mapping[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    """``scene.frames`` of a build: size, mtime and sha256 of every frame file that exists.
    `previous` (the same scene folder's earlier record) gives the hash of a frame whose size and
    mtime are unchanged."""
    previous = previous or {}
    paths = frame_files(scene_dir, image_names)
    out: dict[str, dict[str, Any]] = {}
    for name, st in file_stats(paths).items():
        old = previous.get(name)
        if isinstance(old, dict) and old.get("bytes") == st["bytes"] and old.get("mtime_ns") == st["mtime_ns"] and old.get("sha256"):
            out[name] = {**st, "sha256": old["sha256"]}
        else:
            out[name] = {**st, "sha256": hash_file(paths[name])}
    return out


def frames_digest(frames: Mapping[str, Any] | None, folder: str) -> str | None:
    """sha256 of the recorded content of one frame folder's files (``{name: sha256}``, canonical
    JSON), what an episode's provenance keys on; None when the bundle records no frames."""
    if frames is None:
        return None
    content = {n: r.get("sha256") for n, r in sorted(frames.items()) if n.startswith(folder + "/") and isinstance(r, dict)}
    return hashlib.sha256(json.dumps(content, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def compare_files(recorded: Mapping[str, tuple[str | None, Mapping[str, Any]]], current: Mapping[str, Path],
                  hash_file: HashFile, where: Path, scene_dir: Path) -> str | None:
    """Why the scene files differ from their records (one line), or None if they match.

    `recorded`: name → (sha256 at the build, ``{bytes, mtime_ns}`` or {}); `current`: the files
    present now, name → path. A file whose size and mtime match its record is taken as unchanged;
    any other is hashed."""
    rebuild = f"({scene_dir}); rebuild with pomp-build-map"
    for name in sorted(set(recorded) | set(current)):
        path = current.get(name)
        if path is None:
            return f"{where}: scene file {name} is gone since the build {rebuild}"
        if name not in recorded:
            return f"{where}: scene file {name} appeared since the build {rebuild}"
        sha, rec = recorded[name]
        try:
            st = os.stat(path)
        except OSError:
            return f"{where}: scene file {name} is gone since the build {rebuild}"
        if rec.get("bytes") == st.st_size and rec.get("mtime_ns") == st.st_mtime_ns:
            continue
        try:
            same = hash_file(path) == sha
        except OSError as exc:
            return f"{where}: scene file {name} cannot be read ({exc.strerror or exc}; {scene_dir})"
        if not same:
            return f"{where}: scene file {name} changed since the build {rebuild}"
    return None


def check_frames(scene: Mapping[str, Any], scene_dir: Path, image_names: Iterable[str], hash_file: HashFile, where: Path) -> str | None:
    """`compare_files` of the frames recorded in a manifest's ``scene`` block (None, unchecked,
    for a bundle that records none)."""
    frames = scene.get(FRAMES_KEY)
    if not isinstance(frames, dict):
        return None
    recorded = {n: (r.get("sha256"), r) for n, r in frames.items() if isinstance(r, dict)}
    return compare_files(recorded, frame_files(scene_dir, image_names), hash_file, where, scene_dir)
