"""What an episode's outcome depends on, as one hash: its provenance key.

A stored episode row is reused only when its provenance key equals the one its spec has now. The key
hashes the *content* that produced the outcome, never a path or a name:

- the map bundle's content (`bundle_content`): the schema version, the source, the sha256 of every
  file an episode reads (``posegraph.npz``, ``cameras.npz``, ``grid.npz``, ``visibility.npz``), and
  the inputs the bundle was built from (the scene's metadata files' hashes, which also fix the
  ground-truth boxes, and the frames' fingerprint for an ``rgbd`` bundle, whose depth docking reads);
- the detector's content (`pipelines.episode.detectors.parse.DetectorSpec.fingerprint`: options,
  and the sha256 of a detections file or model, not their paths);
- the target, start image, method, move budget and seed; for an outside policy
  (`pipelines.methods.outside`) also the sha256 of its module's file (``method_source``);
- the resolved configs (planner, success-set rule, docking), so ``--set`` of a default value is the
  same episode and a changed default is not;
- `RESULTS_VERSION`, bumped whenever the toolkit's code changes an episode's outcome for the same
  inputs on purpose.
"""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path
from typing import Any

from mapping.bundle import FILES, read_manifest
from common.config import canonical_json, to_dict
from common.errors import BundleError
from pipelines.episode.detectors.parse import parse_detector_spec
from pipelines.episode.registry import method
from pipelines.episode.settings import EpisodeSettings
from pipelines.episode.spec import EpisodeSpec

#: Version of the episode semantics: bump it when a code change alters outcomes for the same inputs.
RESULTS_VERSION = 1
#: The bundle files an episode reads.
EPISODE_FILES = (FILES["posegraph"], FILES["cameras"], FILES["grid"], FILES["visibility"])
#: The stages whose inputs an episode depends on beyond the files (scene metadata, depth frames).
INPUT_STAGES = ("ingest", "reconstruct")


def bundle_content(manifest: dict[str, Any]) -> dict[str, Any]:
    """The parts of a complete bundle's manifest an episode's outcome depends on."""
    stages = manifest.get("stages", {})
    outputs = {}
    for record in stages.values():
        for name, rec in (record.get("outputs") or {}).items():
            if name in EPISODE_FILES:
                outputs[name] = rec.get("sha256")
    return {
        "schema_version": manifest.get("schema_version"),
        "source": manifest.get("source"),
        "outputs": outputs,
        "inputs": {name: stages[name].get("inputs") for name in INPUT_STAGES if name in stages},
        "visibility_config": stages.get("visibility", {}).get("config_hash"),
    }


@lru_cache(maxsize=32)
def _bundle_hash(manifest_path: str, size: int, mtime_ns: int) -> str:
    manifest = read_manifest(Path(manifest_path).parent)
    if manifest is None:
        raise BundleError(f"{Path(manifest_path).parent}: not a map bundle (no manifest.json)")
    return hashlib.sha256(canonical_json(bundle_content(manifest)).encode()).hexdigest()


def bundle_hash(bundle_dir: str | Path) -> str:
    """sha256 of `bundle_content` of a bundle (read once per manifest version in this process)."""
    path = Path(bundle_dir).resolve() / "manifest.json"
    try:
        st = path.stat()
    except OSError:
        raise BundleError(f"{Path(bundle_dir)}: not a map bundle (no manifest.json)") from None
    return _bundle_hash(str(path), st.st_size, st.st_mtime_ns)


@lru_cache(maxsize=64)
def resolved_configs(settings: EpisodeSettings) -> dict[str, Any]:
    """The episode's resolved configs as plain data."""
    return {"planner": to_dict(settings.planner), "success_rule": to_dict(settings.success_rule), "docking": to_dict(settings.docking)}


def provenance(spec: EpisodeSpec) -> dict[str, Any]:
    """Everything `provenance_key` hashes, as plain data (see the module docstring)."""
    source = method(spec.method).source  # None for the toolkit's own methods: their keys stay as they were
    return ({"method_source": source} if source else {}) | {
        "results_version": RESULTS_VERSION,
        "bundle": bundle_hash(spec.bundle_dir),
        "detector": parse_detector_spec(spec.detector).fingerprint(),
        "target": spec.target,
        "start_image": spec.start_image,
        "method": spec.method,
        "max_steps": spec.max_steps,
        "seed": spec.seed,
        "config": resolved_configs(spec.settings),
    }


def provenance_key(spec: EpisodeSpec) -> str:
    """sha256 (16 hex digits) of the episode's `provenance`."""
    return hashlib.sha256(canonical_json(provenance(spec)).encode()).hexdigest()[:16]


class ContentProvenance:
    """What `pipelines.evaluation.evaluate` asks of provenance: check the inputs, key the episodes.

    `check` reads every (detector, scene) pair of an evaluation once in this process, so a bad
    detector spec, detections file or model fails before anything is written; `key` is
    `provenance_key`.
    """

    def check(self, specs: "list[EpisodeSpec]") -> None:
        from pipelines.episode.context import bundle_and_scene, cached_detector

        for detector, bundle_dir in sorted({(s.detector, s.bundle_dir) for s in specs}):
            bundle, _ = bundle_and_scene(bundle_dir)
            cached_detector(detector, str(Path(bundle.scene_dir).resolve()))

    def key(self, spec: EpisodeSpec) -> str:
        return provenance_key(spec)
